"""NatNet bitstream versions.

The wire layout of frames and model definitions depends on the *NatNet* version
the server streams (from its server info or a ``Bitstream`` reply), never on the
Motive version::

    >>> v = Version.parse("4.1")
    >>> v
    Version(major=4, minor=1, build=0, revision=0)
    >>> v >= (4, 1)
    True
    >>> str(Version(3, 0))
    '3.0'

A major version of 0 is what the SDK samples treat as "latest / development";
:meth:`Version.effective` maps it to the newest layout this package knows.
"""

from __future__ import annotations

from typing import NamedTuple


class Version(NamedTuple):
    """A NatNet (or Motive) version as four small integers."""

    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    @classmethod
    def parse(cls, text: str) -> "Version":
        """Parse ``"4.1"``, ``"4.1.0.0"`` or ``"Bitstream,4.1"``.

        Raises :class:`ValueError` naming the text when it is not a version.
        """
        raw = text.strip()
        if "," in raw:
            raw = raw.rsplit(",", 1)[1].strip()
        parts = raw.split(".")
        if not 1 <= len(parts) <= 4 or not all(p.isdigit() for p in parts):
            raise ValueError(f"not a NatNet version: {text!r} (expected e.g. '4.1' or '3.0.0.0')")
        numbers = [int(p) for p in parts]
        if any(n > 255 for n in numbers):
            raise ValueError(f"not a NatNet version: {text!r} (each part must be 0..255)")
        return cls(*numbers)

    def effective(self) -> "Version":
        """The version whose layout applies: ``0.x`` means the newest known."""
        return LATEST if self.major == 0 else self

    def __str__(self) -> str:
        if self.build or self.revision:
            return f"{self.major}.{self.minor}.{self.build}.{self.revision}"
        return f"{self.major}.{self.minor}"


#: The newest layout this package decodes and encodes; later versions use it too.
LATEST = Version(4, 2)

#: Every version whose layout the test-suite round-trips.
SUPPORTED = tuple(
    Version(*v) for v in ((2, 5), (2, 6), (2, 7), (2, 9), (2, 10), (3, 0), (3, 1), (4, 0), (4, 1), (4, 2))
)
