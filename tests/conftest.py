"""Shared test configuration: where the real NatNet packets live and which version each streams.

``NATNET_FIXTURES`` is ``../shared/fixtures/natnet`` next to the project checkout
(``/work/shared/fixtures/natnet`` here); the packets and their producers are described
in its ``README.md`` and in ``../shared/reference/natnet-clients.md`` §3.2-3.3.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.natnet import Version

NATNET_FIXTURES = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "natnet"

# Message ids whose payload layout depends on the stream's NatNet version.
_VERSIONED_IDS = {5, 7}  # NAT_MODELDEF, NAT_FRAMEOFDATA


def natnet_fixture_files() -> list[Path]:
    """Every captured packet, sorted by name (empty when the shared directory is missing)."""
    return sorted(NATNET_FIXTURES.glob("*.bin"))


def natnet_fixture_stream_version(name: str) -> Version:
    """The NatNet version of the stream a fixture was captured from (by its file name)."""
    if name.startswith("frame-motive-1.5.0-"):
        return Version(2, 5)
    if name.startswith("frame-motive-1.7.2-"):
        return Version(2, 7)
    if name.startswith("frame-motive-1.9.0-"):
        return Version(2, 9)
    if name.endswith("_v2.bin"):
        return Version(2, 10)
    if "_v3" in name and name.endswith(".bin"):
        return Version(3, 0)
    raise KeyError(f"no NatNet version known for fixture {name!r}")


def natnet_fixture_version(name: str, data: bytes) -> Version | None:
    """The version to decode a fixture with: its stream's for frames and model definitions, else ``None``."""
    return natnet_fixture_stream_version(name) if data[0] in _VERSIONED_IDS and data[1] == 0 else None


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    """The directory of real Motive packets; skips the test when it is not there."""
    if not NATNET_FIXTURES.is_dir():
        pytest.skip(f"NatNet fixtures not found at {NATNET_FIXTURES}")
    return NATNET_FIXTURES
