"""Reading a small text file that a person wrote (``rig.toml``, a protocol, a topic list), safely.

::

    from rig.store.textfile import read_text_file

    text = read_text_file("rig.toml")            # str; OSError or ValueError saying what is wrong

Only a regular file is read (``/dev/zero``, a FIFO or a terminal would block or never end), at
most ``limit`` bytes of it (default 1 MiB: such files are a few kB), as UTF-8.
"""

from __future__ import annotations

import os
import stat

__all__ = ["TEXT_LIMIT", "read_text_file"]

TEXT_LIMIT = 1 << 20


def read_text_file(path: str | os.PathLike[str], *, limit: int = TEXT_LIMIT) -> str:
    """The UTF-8 text of the regular file ``path``; :class:`OSError` if it cannot be read, :class:`ValueError`
    (with the reason) if it is not a regular file, is larger than ``limit`` bytes or is not UTF-8."""
    # O_NONBLOCK: opening a FIFO with no writer must not hang before the check below refuses it
    fd = os.open(os.fspath(path), os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as f:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = "a directory" if stat.S_ISDIR(mode) else "a device or pipe, not a regular file"
            raise ValueError(f"it is {kind}")
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"it is larger than {limit} bytes (a text file of settings is a few kB)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"not UTF-8 text (byte {exc.start})") from None
