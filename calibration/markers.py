"""Dense marker trajectories of one performer, read from a finalized take.

::

    from calibration.markers import dense_markers
    traj = dense_markers(take_dir, "Performer1")       # take dir, its mocap/ dir, or motion.npz
    traj.positions.shape                               # (n frames, M markers, 3), NaN where not seen
    traj.names[:3]                                     # ('WaistLFront', 'WaistRFront', 'WaistLBack')

The marker names are those of the asset's marker set in the take's model definitions; the
lab's suit and glove layout (which names exist and the segment each marker rides on) is
:mod:`rig.devices.skeleton`, the layout the simulator streams too.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.natnet.decode import decode
from rig.natnet.errors import NatNetDecodeError
from rig.natnet.messages import MarkerParams, ModelDefinitions
from rig.natnet.version import Version
from rig.store.layout import MOCAP_DIR, MODELDEF, MOTION, STREAM, segment_dirs
from rig.store.records import RecordFileError, RecordReader

log = logging.getLogger(__name__)

__all__ = ["MarkerTrajectories", "MarkerLayoutError", "dense_markers"]


class MarkerLayoutError(ValueError):
    """The take cannot give this performer's markers (no such asset, no marker set, no motion.npz)."""


@dataclass
class MarkerTrajectories:
    """One performer's labeled markers, dense: ``positions[i, j]`` is marker ``names[j]`` in frame ``frame_number[i]``.

    Metres, Motive's world frame (Y up), float64, NaN where the marker was not seen
    (occluded, dropped, or reported as occluded/model-solved). ``fps`` is the nominal
    rate if known (None otherwise).
    """

    frame_number: np.ndarray  # (n,) int64
    positions: np.ndarray  # (n, M, 3) float64
    names: tuple[str, ...]
    asset: str = ""
    fps: float | None = None

    def __post_init__(self):
        self.frame_number = np.asarray(self.frame_number, np.int64)
        self.positions = np.asarray(self.positions, np.float64)
        self.names = tuple(self.names)
        n, m = self.frame_number.shape[0], len(self.names)
        if self.positions.shape != (n, m, 3):
            raise ValueError(f"positions has shape {self.positions.shape}, expected ({n}, {m}, 3)")

    def column(self, name: str) -> np.ndarray:
        """(n, 3) positions of one marker."""
        return self.positions[:, self.names.index(name)]

    def seen(self) -> np.ndarray:
        """(n, M) bool: where a marker was seen."""
        return np.isfinite(self.positions).all(axis=-1)


def _find_paths(source: str | os.PathLike[str]) -> tuple[Path, Path]:
    """(motion.npz, the mocap directory holding modeldef.rec) from a take dir, a mocap dir or motion.npz."""
    p = Path(source)
    if p.is_file():
        return p, p.parent
    for mocap in (p / MOCAP_DIR, p):
        if (mocap / MOTION).is_file():
            return mocap / MOTION, mocap
    raise MarkerLayoutError(f"{p}: no {MOCAP_DIR}/{MOTION} (was the take finalized?)")


def _model_definitions(mocap: Path) -> list[ModelDefinitions]:
    """Every model definition in ``modeldef.rec`` of the mocap directory and its segments, in file order."""
    out: list[ModelDefinitions] = []
    for d in segment_dirs(mocap):
        path = d / MODELDEF
        if not path.exists():
            continue
        version = None
        stream = d / STREAM
        if stream.exists():
            v = json.loads(stream.read_text(encoding="utf-8")).get("natnet_version")
            version = Version.parse(v) if v else None
        try:
            with RecordReader(path, resync=True) as reader:
                records = list(reader)
        except RecordFileError as exc:
            log.warning("%s", exc)
            continue
        for rec in records:
            try:
                message = decode(rec.payload, version)
            except NatNetDecodeError as exc:
                log.warning("%s: a model definition at byte %d does not decode: %s", path, rec.offset, exc)
                continue
            if isinstance(message, ModelDefinitions):
                out.append(message)
    return out


def dense_markers(source: str | os.PathLike[str], performer_asset: str) -> MarkerTrajectories:
    """The labeled markers of ``performer_asset`` from a finalized take, as dense arrays.

    ``source``: the take directory, its ``mocap/`` directory, or ``motion.npz`` itself. The
    marker names come from the asset's marker set in ``mocap/modeldef.rec``: a labeled
    marker's id is ``model_id << 16 | k`` with ``model_id`` the asset's skeleton (streaming)
    id and ``k`` (1-based) the index into the marker set named like the asset (Motive 1.10's
    ``<asset>_`` name prefix is stripped). Markers flagged occluded are treated as not seen.
    Frames are those of the labeled-marker table (every frame of the take).
    """
    npz_path, mocap = _find_paths(source)
    defs = _model_definitions(mocap)
    if not defs:
        raise MarkerLayoutError(f"{mocap}: no model definitions in {MODELDEF}: the marker names are unknown")
    model_id = marker_names = None
    for d in reversed(defs):  # the newest definition that has the asset
        sk = next((s for s in d.skeletons if s.name == performer_asset), None)
        ms = next((m for m in d.marker_sets if m.name == performer_asset), None)
        if sk is not None and ms is not None:
            model_id, marker_names = sk.id, ms.marker_names
            break
    if model_id is None:
        known = ", ".join(sorted({s.name for d in defs for s in d.skeletons})) or "none"
        raise MarkerLayoutError(
            f"{mocap}: no skeleton with a marker set named {performer_asset!r} (the take has {known})"
        )
    prefix = performer_asset + "_"
    names = tuple(n[len(prefix) :] if n.startswith(prefix) else n for n in marker_names)
    with np.load(npz_path, allow_pickle=False) as z:
        frame_number = z["markers/frame_number"].astype(np.int64)
        offsets = z["markers/offsets"].astype(np.int64)
        ids = z["markers/id"].astype(np.int32)
        pos = z["markers/position"].astype(np.float64)
        params = z["markers/params"].astype(np.int64) if "markers/params" in z.files else np.zeros(ids.size, np.int64)
    unsigned = ids.view(np.uint32)
    model, index = (unsigned >> 16).astype(np.int64), (unsigned & 0xFFFF).astype(np.int64)
    frame_of = np.repeat(np.arange(frame_number.size), np.diff(offsets))
    keep = (model == model_id) & (index >= 1) & (index <= len(names)) & ((params & int(MarkerParams.OCCLUDED)) == 0)
    keep &= np.isfinite(pos).all(axis=1)
    positions = np.full((frame_number.size, len(names), 3), np.nan)
    positions[frame_of[keep], index[keep] - 1] = pos[keep]
    fps = None
    stream = mocap / STREAM
    if stream.exists():
        info = json.loads(stream.read_text(encoding="utf-8")).get("server_info") or {}
        fps = info.get("fps")
    return MarkerTrajectories(frame_number, positions, names, asset=performer_asset, fps=fps)
