"""Everything ``features`` derives from one ready take, written next to each other: what ``rig features`` runs per take.

::

    from features.extract import extract_take

    result = extract_take("takes/S01/conversation1-talk-pair", "takes/features/S01")
    result["files"]      # acoustic-P01.npz, motion-P01.npz, synthesis-P01.npz, … features.json
    result["warnings"]   # e.g. a take without audio: motion only

Per participant of the take's cast (``out_dir/<take>/``):

``acoustic-<P>.npz``   the eGeMAPS LLDs at every sync-map row (:mod:`features.acoustic`):
                       ``names``, ``values`` (rows, k), ``rows``, ``times`` (genlock s),
                       ``frame_number``, ``positions`` (audio samples), ``backend``
``motion-<P>.npz``     the motion features (:mod:`features.motion`) at the performer's frames
``synthesis-<P>.npz``  the synthesis-ready inputs, targets, mask and FK tables (:mod:`features.synthesis`)

and ``features.json``: the take, its manifest's checksum, the software, the acoustic backend
that ran and its version (``backend``, ``backend_version``; ``backend_requested`` is what was
asked for, e.g. ``"auto"``; ``backends`` per participant) and the warnings. Outputs are
derived data: a rerun replaces them (atomically); the take is only read. A take that is not
ready or fails verification raises :class:`rig.take.aligned.TakeNotReadyError` with the
reason; a take without audio gets its motion and synthesis files (no acoustic columns) and a
warning.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

import rig
from rig.take.aligned import AlignedTake, open_aligned
from rig.store.atomic import atomic_file, sha256_file, write_text_atomic
from rig.store.layout import MANIFEST

from .acoustic import AcousticFeatures, FeatureError, acoustic_features, backend_version
from .motion import MotionFeatures, motion_features
from .synthesis import write_synthesis

__all__ = ["extract_take", "MOTION_KEYS"]

log = logging.getLogger(__name__)

#: the MotionFeatures arrays written to ``motion-<P>.npz``
MOTION_KEYS = (
    "frame_number",
    "rows",
    "times",
    "contiguous",
    "joint_rotvec",
    "joint_angvel",
    "wrist_position",
    "wrist_quat",
    "finger_rotvec",
    "finger_angvel",
    "fingertips_hand",
    "fingertips_world",
    "wrist_height_above_pelvis",
    "wrist_above_pelvis",
    "offsets",
)


def extract_take(
    take_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    backend: str = "auto",
    profiles: dict[str, Any] | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Write the take's features under ``out_dir/<take>/``; ``{"out", "files", "warnings"}`` (see the module docstring).

    ``profiles``: ``{participant: profile JSON}`` to use; a participant not in it gets the
    newest profile under the take's storage root, if any. ``on_stage`` is called with what
    comes next (``"P01 acoustic"``, ``"P01 motion"``, ``"P01 synthesis"``): progress.
    """
    stage = on_stage or (lambda _what: None)
    take = open_aligned(take_dir)
    out = Path(out_dir) / take.path.name
    out.mkdir(parents=True, exist_ok=True)
    warnings = list(take.warnings)
    files: list[str] = []
    ran: dict[str, str] = {}  # participant -> the backend that computed their acoustic features
    for who in take.cast:
        profile = (profiles or {}).get(who)
        stage(f"{who} acoustic")
        acoustic = _acoustic(take, who, backend, warnings)
        if acoustic is not None:
            ran[who] = acoustic.backend
            files.append(_save(out / f"acoustic-{who}.npz", _acoustic_arrays(take, acoustic)))
        stage(f"{who} motion")
        mf = motion_features(take, who, profile=profile)
        warnings += mf.warnings
        files.append(_save(out / f"motion-{who}.npz", _motion_arrays(mf)))
        stage(f"{who} synthesis")
        summary = write_synthesis(
            take,
            who,
            out / f"synthesis-{who}.npz",
            profile=profile,
            acoustic=acoustic if acoustic is not None else False,
            overwrite=True,
        )
        files.append(summary["path"])
        warnings += [w for w in summary["warnings"] if w not in warnings and "acoustic=False" not in w]
    if not take.cast:
        warnings.append(f"{take.path}: the take has no participants: nothing to extract")
    report = {
        "take": str(take.path),
        "session": take.manifest.get("session"),
        "manifest_sha256": sha256_file(take.path / MANIFEST),
        "software": {"name": "talking-hands-rig", "version": rig.__version__},
        **_backend_report(backend, ran),
        "participants": list(take.cast),
        "files": [Path(f).name for f in files],
        "warnings": warnings,
    }
    files.append(_save_json(out / "features.json", report))
    return {"out": str(out), "files": files, "warnings": warnings}


def _backend_report(requested: str, ran: dict[str, str]) -> dict[str, Any]:
    """What features.json says of the acoustic backend: what ran (and its version), and what was asked for.

    ``backend`` is the backend that computed the features (None when no acoustic features were
    computed; "mixed" if participants differ, each named in ``backends``).
    """
    used = sorted(set(ran.values()))
    name = used[0] if len(used) == 1 else ("mixed" if used else None)
    return {
        "backend": name,
        "backend_version": backend_version(name) if name not in (None, "mixed") else None,
        "backend_requested": requested,
        "backends": {who: {"backend": b, "version": backend_version(b)} for who, b in ran.items()},
    }


def _acoustic(take: AlignedTake, who: str, backend: str, warnings: list[str]) -> AcousticFeatures | None:
    if not take.has_audio:
        warnings.append(f"{take.path.name}: the take has no audio: acoustic features of {who} skipped (motion only)")
        return None
    try:
        return acoustic_features(take, who, backend=backend)
    except FeatureError as exc:
        warnings.append(f"{take.path.name}: acoustic features of {who} skipped: {exc}")
        return None


def _acoustic_arrays(take: AlignedTake, a: AcousticFeatures) -> dict[str, np.ndarray]:
    return {
        "names": np.array(a.names),
        "values": a.values,
        "rows": a.rows,
        "times": take.sync.genlock_time[a.rows],
        "frame_number": take.sync.frame_number[a.rows],
        "positions": a.positions,
        "backend": np.array(a.backend),
        "sample_rate": np.array(a.sample_rate),
        "fps": np.array(a.fps),
    }


def _motion_arrays(mf: MotionFeatures) -> dict[str, np.ndarray]:
    arrays = {key: np.asarray(getattr(mf, key)) for key in MOTION_KEYS}
    for key in ("joint_names", "finger_names", "bone_names", "wrist_names", "tip_names"):
        if hasattr(mf, key):
            arrays[key] = np.array(getattr(mf, key))
    return arrays


def _save(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Replace ``path`` with the arrays as a compressed NPZ, atomically, as readable as the access policy says."""
    with atomic_file(path) as f:
        np.savez_compressed(f, **arrays)
    return str(path)


def _save_json(path: Path, obj: dict) -> str:
    """Replace ``path`` with ``obj`` as JSON (values JSON lacks written as text), atomically."""
    write_text_atomic(path, json.dumps(obj, indent=2, default=str) + "\n")
    return str(path)
