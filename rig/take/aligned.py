"""A finished take opened as aligned arrays: what feature extraction, exports and synthesis read.

::

    from rig.take.aligned import open_aligned

    take = open_aligned("takes/S01/conversation1-talk-pair")    # refuses a take that is not ready
    alice = take.motion("P01")                  # by participant (the manifest's cast), or by asset
    alice.times, alice.positions, alice.orientations   # (n,) genlock s; (n, B, 3) m; (n, B, 4) x y z w (as streamed)
    voice = take.audio("P01")                   # (samples,) float32: P01's headset, the whole take
    take.audio_positions(alice.rows)            # each frame's mid-exposure in that audio (samples)
    take.sync.verdict                           # 'locked'

Everything is on the take's genlock timeline (:mod:`rig.take.syncmap`): ``times`` are seconds
from the take's first pulse, and ``audio_positions`` are fractional sample indices into the
concatenated audio of the take (:func:`rig.take.audio_files.read_audio`), so a frame and the
samples heard during its exposure are found by counting, never by host clocks.

Bones are as Motive streams a skeleton (``rig.take.motion``): the root bone in the world
(metres, Y up), every other bone relative to its parent (a constant offset and a local
rotation); :func:`features.motion.forward_kinematics` gives world poses.

Who is who comes from the manifest's ``cast`` (``{participant: {asset, channel}}``, written by
the session runner and the calibration routine). A take recorded without one (``rig record``)
pairs the participants with the performers and the audio columns in order, and says so in
:attr:`AlignedTake.warnings`.

A take recorded without audio finalizes ``ready`` without a sync map (it needs the audio's
sync channel or pulses). It still opens: its timeline is counted from the frames themselves,
``t = (frame_number − first) / fps`` within a run of Motive's numbering (a later run, after
a Motive restart, placed by its receive times on the frame grid), with
``method="host_clock"``, ``verdict="unlocked"``, no audio positions, and
:data:`NO_SYNC_WARNING` in the warnings.

Only ``ready`` and ``recovered`` takes open, and (unless ``verify_files=False``) only when
:func:`rig.take.lifecycle.verify` finds it usable: every file still matches its checksum, or the
only damage is to whole records of record files (a bad record costs that record; e.g. a flipped
bit in ``packets.rec`` after finalize). Such a take opens with a logged warning that counts the
damaged records, in :attr:`AlignedTake.warnings` too, and :attr:`AlignedTake.damaged` says which.
Anything else is :class:`TakeNotReadyError`, which says why; so is a ``take.json`` whose values
break the rules they are made with (:func:`rig.take.lifecycle.read_manifest`: names, the cast's
assets and channels, rates, paths inside the take, ...), named by key path.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .audio_files import audio_segments, read_audio
from rig.store.layout import MANIFEST, MOCAP_DIR, MOTION, TakeLayout

from .errors import TakeError
from .lifecycle import verify
from rig.devices.limits import DEFAULT_SAMPLE_RATE

from .manifest import Manifest, read_manifest
from .syncmap import SyncMap

__all__ = ["AlignedTake", "PerformerMotion", "TakeNotReadyError", "open_aligned", "READY_STATES", "NO_SYNC_WARNING"]

log = logging.getLogger(__name__)

READY_STATES = ("ready", "recovered")
NO_SYNC_WARNING = (
    "the take has no sync map (no audio was recorded): times are counted from its first mocap frame, not genlock"
)


class TakeNotReadyError(TakeError):
    """The take is not finalized (``recording``, ``stopped``, ``failed``) or no longer verifies."""


@dataclass
class PerformerMotion:
    """One skeleton asset's frames, each on the genlock timeline.

    ``rows`` index the take's sync map (and :meth:`AlignedTake.audio_positions`); ``times`` is
    NaN for a frame the sync map could not place. ``parents[b]`` is the index of bone ``b``'s
    parent in these arrays (-1 for the root).
    """

    asset: str
    participant: str | None
    frame_number: np.ndarray  # (n,) int64
    run: np.ndarray  # (n,) int64: Motive's numbering runs (a server restart starts a new one)
    rows: np.ndarray  # (n,) int64 into the sync map, -1 if the frame is not in it
    times: np.ndarray  # (n,) float64 genlock seconds
    positions: np.ndarray  # (n, B, 3) float64 metres: the root in the world (Y up), the others in their parent's frame
    orientations: np.ndarray  # (n, B, 4) float64 quaternions x, y, z, w: the root's in the world, the others local
    valid: np.ndarray  # (n, B) bool
    bone_names: list[str]
    bone_ids: np.ndarray
    parents: np.ndarray  # (B,) int64

    def __len__(self) -> int:
        return len(self.frame_number)

    def bone(self, name: str) -> int:
        try:
            return self.bone_names.index(name)
        except ValueError:
            raise KeyError(f"{self.asset} has no bone {name!r} (it has {', '.join(self.bone_names)})") from None


@dataclass
class AlignedTake:
    path: Path
    manifest: dict[str, Any]
    sync: SyncMap
    performers: dict[str, PerformerMotion]
    cast: dict[str, dict[str, Any]]
    warnings: list[str] = field(default_factory=list)
    damaged: dict[str, list[dict]] = field(default_factory=dict)  # verify's damaged records: {file: [regions]}

    @property
    def fps(self) -> float:
        return self.sync.fps

    @property
    def sample_rate(self) -> int:
        return self.sync.sample_rate

    @property
    def participants(self) -> list[str]:
        return list(self.manifest.get("participants") or [])

    @property
    def has_audio(self) -> bool:
        return bool(self._audio_segments())

    def _audio_segments(self):
        if not hasattr(self, "_segments"):
            self._segments = audio_segments(self.path)
        return self._segments

    def motion(self, who: str) -> PerformerMotion:
        """The motion of a participant (by the cast) or of a skeleton asset."""
        if who in self.performers:
            return self.performers[who]
        asset = (self.cast.get(who) or {}).get("asset")
        if asset is None:
            raise KeyError(
                f"{self.path}: {who!r} is neither a participant in the cast ({', '.join(self.cast) or 'none'}) "
                f"nor a skeleton asset ({', '.join(self.performers) or 'none'})"
            )
        if asset not in self.performers:
            raise KeyError(
                f"{self.path}: {who}'s skeleton asset {asset!r} is not in the take's motion "
                f"(it has {', '.join(self.performers)})"
            )
        return self.performers[asset]

    def channel(self, who: str) -> int:
        """The 0-based audio column of a participant's headset."""
        role = self.cast.get(who)
        if role is None:
            raise KeyError(f"{self.path}: {who!r} is not a participant in the cast ({', '.join(self.cast) or 'none'})")
        return int(role["channel"]) - 1

    def audio(self, who: str | int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """One headset's samples ``start..stop`` (positions of the take's audio), float32; by participant or column."""
        segments = self._audio_segments()
        if not segments:
            raise FileNotFoundError(f"{self.path}: the take has no audio")
        column = who if isinstance(who, int) else self.channel(who)
        if not 0 <= column < segments[0].channels:
            raise KeyError(
                f"{self.path}: audio column {column} is outside the recording's {segments[0].channels} channels"
            )
        stop = segments[-1].stop_position if stop is None else stop
        return read_audio(self.path, start, stop, segments=segments)[:, column]

    @property
    def audio_length(self) -> int:
        segments = self._audio_segments()
        return segments[-1].stop_position if segments else 0

    def audio_positions(self, rows: np.ndarray) -> np.ndarray:
        """The fractional audio position of each sync-map row's mid-exposure (NaN for -1 or unmapped rows)."""
        rows = np.asarray(rows, np.int64)
        out = np.full(rows.shape, np.nan)
        ok = rows >= 0
        out[ok] = self.sync.audio_sample[rows[ok]]
        return out


def open_aligned(take_dir: str | os.PathLike[str], *, verify_files: bool = True) -> AlignedTake:
    """Open a finished take (see the module docstring); :class:`TakeNotReadyError` if it is not one."""
    path = Path(take_dir)
    try:  # every value of take.json held to the rules it was made with: the cast below is used as it is
        manifest = read_manifest(path)
    except TakeNotReadyError:
        raise
    except TakeError as exc:
        if not (path / MANIFEST).is_file():
            raise  # not a take at all (no directory, no take.json)
        raise TakeNotReadyError(str(exc)) from None  # a take.json that is not the rig's: not usable, with the reason
    state = manifest.get("state")
    if state not in READY_STATES:
        raise TakeNotReadyError(
            f"{path}: the take is {state!r}, not ready: "
            + ("`rig take recover` finalizes it" if state in ("recording", "stopped") else "it cannot be used")
        )
    warnings: list[str] = []
    damaged: dict[str, list[dict]] = {}
    if verify_files:
        report = verify(path)
        if not report.usable:
            raise TakeNotReadyError(f"{path}: the take failed verification: {'; '.join(report.problems[:3])}")
        if report.damaged:  # whole records lost: the rest of the take is sound, so it is used, and says so
            damaged = report.damaged
            lines = report.damage_lines()
            text = (
                f"{report.damaged_records} damaged record(s) in {', '.join(damaged)} (the take is used without them): "
                + "; ".join(lines[:3])
                + (f"; and {len(lines) - 3} more" if len(lines) > 3 else "")
            )
            warnings.append(text)
            log.warning("%s: %s", path, text)
    motion_file = TakeLayout(path).motion
    if TakeLayout(path).sync_model.exists() or not motion_file.exists():
        sync = SyncMap.load(path)
    else:
        sync = _counted_sync(motion_file, manifest)
        warnings.append(NO_SYNC_WARNING)
        log.warning("%s: %s", path, NO_SYNC_WARNING)
    performers: dict[str, PerformerMotion] = {}
    cast = dict(manifest.get("cast") or {})
    if motion_file.exists():
        with np.load(motion_file) as npz:
            assets = [str(a) for a in npz["performers"]] if "performers" in npz.files else []
            if not cast and assets:
                cast = _cast_by_order(manifest, assets, warnings)
            owner = {role["asset"]: who for who, role in cast.items()}
            keys = _row_keys(sync.mocap_segment, sync.frame_number)
            for asset in assets:
                performers[asset] = _performer(npz, asset, owner.get(asset), sync, keys)
    else:
        warnings.append(f"the take has no motion ({MOCAP_DIR}/{MOTION})")
    return AlignedTake(path, manifest, sync, performers, cast, warnings, damaged)


def _counted_sync(motion_file: Path, manifest: dict) -> SyncMap:
    """A sync map from the frames alone, for a take without one (see the module docstring)."""
    fps = float((manifest.get("mocap") or {}).get("fps") or 90.0)
    rate = Manifest(manifest).sample_rate or DEFAULT_SAMPLE_RATE
    first_recv: dict[tuple[int, int], int] = {}
    with np.load(motion_file) as npz:
        for asset in (str(a) for a in npz["performers"]) if "performers" in npz.files else ():
            for key, recv in zip(
                zip(npz[f"{asset}/run"].tolist(), npz[f"{asset}/frame_number"].tolist()),
                npz[f"{asset}/recv_ns"].tolist(),
            ):
                first_recv.setdefault(key, recv)
    keys = sorted(first_recv)
    segment = np.array([run for run, _ in keys], np.int64)
    frame_number = np.array([fn for _, fn in keys], np.int64)
    recv = np.array([first_recv[k] for k in keys], np.int64)
    times = np.full(len(keys), np.nan)
    t_next = 0.0
    for run in np.unique(segment):
        sel = np.flatnonzero(segment == run)
        base = 0.0 if run == segment[0] else max(round((recv[sel[0]] - recv[0]) / 1e9 * fps) / fps, t_next)
        times[sel] = base + (frame_number[sel] - frame_number[sel[0]]) / fps
        t_next = times[sel].max() + 1.0 / fps
    return SyncMap(
        frame_number=frame_number,
        mocap_segment=segment,
        genlock_time=times,
        audio_sample=np.full(len(keys), np.nan),
        audio_segment=np.full(len(keys), -1, np.int64),
        fps=fps,
        sample_rate=rate,
        method="host_clock",
        verdict="unlocked",
        warnings=[NO_SYNC_WARNING],
    )


def _cast_by_order(manifest: dict, assets: list[str], warnings: list[str]) -> dict[str, dict]:
    participants = list(manifest.get("participants") or [])
    cast = {p: {"asset": a, "channel": i + 1} for i, (p, a) in enumerate(zip(participants, assets))}
    if cast:
        warnings.append(
            "the take names no cast: participants paired with performers and audio columns in order ("
            + ", ".join(f"{p}={r['asset']}/ch{r['channel']}" for p, r in cast.items())
            + ")"
        )
    return cast


def _row_keys(run: np.ndarray, frame_number: np.ndarray) -> np.ndarray:
    return (np.asarray(run, np.int64) << 40) + np.asarray(frame_number, np.int64)


def _performer(npz, asset: str, participant: str | None, sync: SyncMap, sync_keys: np.ndarray) -> PerformerMotion:
    fn = npz[f"{asset}/frame_number"].astype(np.int64)
    run = npz[f"{asset}/run"].astype(np.int64)
    order = np.argsort(sync_keys, kind="stable")
    keys = _row_keys(run, fn)
    at = np.searchsorted(sync_keys[order], keys)
    at = np.clip(at, 0, max(len(order) - 1, 0))
    rows = np.where(len(order) and (sync_keys[order][at] == keys), order[at] if len(order) else -1, -1).astype(np.int64)
    times = np.full(len(fn), np.nan)
    times[rows >= 0] = sync.genlock_time[rows[rows >= 0]]
    bone_ids = npz[f"{asset}/bone_ids"].astype(np.int64)
    parent_ids = npz[f"{asset}/parent_ids"].astype(np.int64)
    index = {int(b): i for i, b in enumerate(bone_ids)}
    parents = np.array([index.get(int(p), -1) for p in parent_ids], np.int64)
    return PerformerMotion(
        asset=asset,
        participant=participant,
        frame_number=fn,
        run=run,
        rows=rows,
        times=times,
        positions=npz[f"{asset}/positions"].astype(np.float64),
        orientations=npz[f"{asset}/orientations"].astype(np.float64),
        valid=npz[f"{asset}/valid"].astype(bool),
        bone_names=[str(b) for b in npz[f"{asset}/bone_names"]],
        bone_ids=bone_ids,
        parents=parents,
    )
