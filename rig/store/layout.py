"""Where every file of a take lives: the one home of the take's on-disk layout.

Every writer (the recorders, finalize) and every reader (verify, exports, features, the
simulator's judge) names a take's files through this module, never with a literal::

    <root>/<session>/<take>/
      take.json                 MANIFEST        the manifest (rig.take.manifest)
      events.jsonl              JOURNAL         operator marks, cues, warnings, device faults
      sync.npz, sync.json       SYNC_ARRAYS, SYNC_MODEL   the sync map (finalize)
      mocap/                    MOCAP_DIR
        packets.rec             PACKETS         every NatNet datagram with its receive time
        modeldef.rec            MODELDEF        model definitions as received
        stream.json             STREAM          the stream's parameters (written at start)
        motion.npz              MOTION          decoded motion (finalize)
      audio/                    AUDIO_DIR
        input.rf64              AUDIO_FILE      every captured channel, PCM_24
        blocks.rec              BLOCK_LOG       one record per callback
      pulse/                    PULSE_DIR
        events.rec              PULSE_LOG       one record per pulse
        box_events.jsonl        BOX_EVENTS      the box's restarts and out-of-sequence lines
      <role>/segment-N/         a recorder restarted within the take continues here, with the
                                same file names (N = 1, 2, ... in take order)

Use::

    from rig.store.layout import TakeLayout

    layout = TakeLayout(take_dir)
    layout.manifest                          # Path(take_dir, "take.json")
    layout.mocap / PACKETS                   # the first segment's packet file
    layout.segments("audio", BLOCK_LOG)      # every audio segment that holds a block log
    layout.relative(path)                    # "audio/segment-1/blocks.rec", as the manifest lists it
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "AUDIO_DIR",
    "AUDIO_FILE",
    "BLOCK_LOG",
    "BOX_EVENTS",
    "JOURNAL",
    "MANIFEST",
    "MOCAP_DIR",
    "MODELDEF",
    "MOTION",
    "PACKETS",
    "PULSE_DIR",
    "PULSE_LOG",
    "ROLES",
    "STREAM",
    "SYNC_ARRAYS",
    "SYNC_MODEL",
    "TakeLayout",
    "data_files",
    "is_segment_name",
    "segment_dirs",
    "segment_label",
    "take_dirs",
    "segment_name",
]

MANIFEST = "take.json"
JOURNAL = "events.jsonl"
SYNC_ARRAYS = "sync.npz"
SYNC_MODEL = "sync.json"

MOCAP_DIR = "mocap"
PACKETS = "packets.rec"
MODELDEF = "modeldef.rec"
STREAM = "stream.json"
MOTION = "motion.npz"

AUDIO_DIR = "audio"
AUDIO_FILE = "input.rf64"
BLOCK_LOG = "blocks.rec"

PULSE_DIR = "pulse"
PULSE_LOG = "events.rec"
BOX_EVENTS = "box_events.jsonl"

#: Each recorder role's folder and the record file that makes a folder one of its segments.
ROLES = {MOCAP_DIR: PACKETS, AUDIO_DIR: BLOCK_LOG, PULSE_DIR: PULSE_LOG}

_SEGMENT = re.compile(r"segment-([1-9][0-9]*)")


def segment_name(number: int) -> str:
    """The folder of a role's ``number``-th restart: ``segment-1``, ``segment-2``, ..."""
    if number < 1:
        raise ValueError(f"segment numbers start at 1, not {number}")
    return f"segment-{number}"


def is_segment_name(name: str) -> bool:
    """Whether ``name`` is a segment folder's name (``segment-N``, N positive, no leading zero)."""
    return _SEGMENT.fullmatch(name) is not None


def segment_dirs(role_dir: str | os.PathLike[str]) -> list[Path]:
    """A recorder's segment directories in take order: ``role_dir`` itself, then ``segment-N`` by N.

    ::

        >>> segment_dirs(take / "audio")                       # doctest: +SKIP
        [PosixPath('.../audio'), PosixPath('.../audio/segment-1'), PosixPath('.../audio/segment-2')]

    Only directories named ``segment-<N>`` with N a positive integer without leading zeros
    count; anything else in ``role_dir`` is not a segment. The role directory is listed even
    if it holds no files (the caller checks for the file it needs); a missing ``role_dir``
    gives ``[]``.
    """
    role_dir = Path(role_dir)
    if not role_dir.is_dir():
        return []
    numbered = []
    for child in role_dir.iterdir():
        match = _SEGMENT.fullmatch(child.name)
        if match and child.is_dir():
            numbered.append((int(match.group(1)), child))
    return [role_dir] + [path for _, path in sorted(numbered)]


def segment_label(segment: str | os.PathLike[str]) -> str:
    """A segment folder as the manifest and the warnings name it: ``mocap`` or ``mocap/segment-1``."""
    segment = Path(segment)
    return f"{segment.parent.name}/{segment.name}" if is_segment_name(segment.name) else segment.name


def data_files(take_dir: str | os.PathLike[str]) -> list[str]:
    """Every file of the take but the manifest (and leftover temporaries), as sorted relative paths."""
    take_dir = Path(take_dir)
    out = []
    for path in take_dir.rglob("*"):
        if path.is_file() and path.name != MANIFEST and not path.name.endswith(".tmp"):
            out.append(path.relative_to(take_dir).as_posix())
    return sorted(out)


def take_dirs(folder: str | os.PathLike[str], *, depth: int = 1) -> list[Path]:
    """The take folders in ``folder`` (those with a manifest), sorted: a session's (depth 1) or a storage root's (2)."""
    pattern = "/".join(["*"] * depth + [MANIFEST])
    return [manifest.parent for manifest in sorted(Path(folder).glob(pattern))]


@dataclass(frozen=True)
class TakeLayout:
    """The paths of one take folder (nothing is created or checked by making one)."""

    root: Path

    def __init__(self, root: str | os.PathLike[str]) -> None:
        object.__setattr__(self, "root", Path(root))

    @property
    def manifest(self) -> Path:
        return self.root / MANIFEST

    @property
    def journal(self) -> Path:
        return self.root / JOURNAL

    @property
    def sync_arrays(self) -> Path:
        return self.root / SYNC_ARRAYS

    @property
    def sync_model(self) -> Path:
        return self.root / SYNC_MODEL

    @property
    def mocap(self) -> Path:
        return self.root / MOCAP_DIR

    @property
    def audio(self) -> Path:
        return self.root / AUDIO_DIR

    @property
    def pulse(self) -> Path:
        return self.root / PULSE_DIR

    @property
    def motion(self) -> Path:
        return self.root / MOCAP_DIR / MOTION

    def segments(self, role: str, holding: str | None = None) -> list[Path]:
        """A role's segment folders in take order; with ``holding``, only those that hold that file."""
        dirs = segment_dirs(self.root / role)
        return dirs if holding is None else [d for d in dirs if (d / holding).exists()]

    def relative(self, path: str | os.PathLike[str]) -> str:
        """``path`` as the manifest names it: relative to the take, with forward slashes."""
        return Path(path).relative_to(self.root).as_posix()
