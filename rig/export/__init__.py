"""Exports of a finished take: TWH-layout BVH per participant, mono WAV per headset, one XDF, a sidecar.

::

    from rig.export import export_take
    result = export_take("takes/S01/conversation1-talk-pair", "exports/S01",
                         profiles={"P01": store.load("P01").to_json(), ...},   # plain dicts, optional
                         sample_rate=44100)                                     # TWH/GENEA audio rate
    result["files"]["P01.bvh"]["duration_s"], result["warnings"]

writes ``exports/S01/<take>/``::

    take_<take>_hasFingers_deep<PID>_scale_local.bvh   per participant (TWH's name, see below)
    <PID>.bvh                                          the same file under a plain name
    take_<take>_hasFingers_deep<PID>_scale_local.wav   the participant's headset, mono
    <PID>.wav
    <take>.xdf                                         every stream on the genlock timeline
    metadata.json                                      the sidecar (rig.export.metadata)

Names. TWH calls its files ``take{M}_{hasFingers|noFingers}_{deep|shallow}{ID}_scale_local.bvh``
with a take number and a numeric participant id (``take14_noFingers_deep5_scale_local.bvh``);
our takes and participants have names (``[A-Za-z0-9_-]``), so the take is joined with an
underscore, ``take_<take>_…``, and the id is the participant's name (``deepP01``).
``hasFingers`` when the motion has all 30 finger bones, else ``noFingers`` (fingers at rest);
``deep`` / ``shallow`` is TWH's term for participants who recur over sessions or come once
(``deep=``; every participant is ``deep`` unless told). ``_scale_local`` is kept so tools that
look for ``*local.bvh`` find the files. The WAV takes the BVH's stem, as GENEA pairs ``bvh/``
and ``wav/`` by basename. The plain ``<PID>.bvh``/``.wav`` aliases are **hard links** (one file,
two names: no extra space, and, unlike symbolic links, they survive zip, tar, rsync and
Windows shares as ordinary files), copies where the filesystem refuses links.

What the files share: BVH frame 0 is the same instant for every participant (the earliest
first frame of any of them), every BVH has the same number of frames, and every WAV starts
with that frame and lasts as long (see :mod:`rig.export.wav` for the half-frame convention).

Refusals and omissions: a take that is not ``ready``/``recovered`` or fails verification
raises :class:`rig.take.aligned.TakeNotReadyError` with the reason (nothing is written); a take
without audio still exports BVH and XDF, the WAVs are skipped with a warning (logged and in
the result's ``warnings``). Such a take has no sync map; :func:`rig.take.aligned.open_aligned`
then times its frames by Motive's frame counter (``unlocked``, said in the warnings). The
export is written into a hidden sibling directory and renamed into place, so
``<out_dir>/<take>`` is either complete or absent; an existing one is refused
(:class:`FileExistsError`) unless ``overwrite=True``.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import rig
from rig.store.atomic import sha256_file
from rig.take.aligned import TakeNotReadyError

from .bwf import add_bwf_chunks, take_wav_metadata
from .bvh import BvhInfo, motive_bone_names, motive_offsets, read_bvh_header, write_bvh
from .metadata import METADATA_FORMAT, calibration_summary, parse_protocol_step
from .skeleton import MOTIVE_FINGER_BONES, offsets_from_profile
from rig.take.aligned import open_aligned as open_take
from .timeline import HostClock
from .wav import WavInfo, write_wav
from rig.take.journal import read_events

from .xdf import write_xdf

__all__ = [
    "export_take",
    "bvh_name",
    "TakeNotReadyError",
    "write_bvh",
    "write_wav",
    "write_xdf",
    "read_bvh_header",
    "offsets_from_profile",
    "BvhInfo",
    "WavInfo",
    "FORMATS",
]

log = logging.getLogger(__name__)

FORMATS = ("bvh", "wav", "xdf")


def bvh_name(take: str, participant: str, *, has_fingers: bool = True, deep: bool = True) -> str:
    """TWH's file name adapted to our names: ``take_<take>_hasFingers_deep<PID>_scale_local.bvh``."""
    fingers = "hasFingers" if has_fingers else "noFingers"
    return f"take_{take}_{fingers}_{'deep' if deep else 'shallow'}{participant}_scale_local.bvh"


def _is_deep(deep: bool | Iterable[str] | Mapping[str, bool] | None, participant: str) -> bool:
    if deep is None:
        return True
    if isinstance(deep, bool):
        return deep
    if isinstance(deep, Mapping):
        return bool(deep.get(participant, True))
    return participant in set(deep)


def _alias(target: Path, alias: Path) -> str:
    try:
        os.link(target, alias)
        return "hard link"
    except OSError:
        shutil.copyfile(target, alias)
        return "copy"


def _calibrated_offsets(profile: Mapping, motion, unmapped: str, who: str, warnings: list[str]) -> dict:
    """The BVH OFFSETs from a profile's skeleton; bones it could not estimate (the toes: the ball of the foot is
    unobservable from the suit's markers) take the offsets of Motive's own skeleton in the take, with a note."""
    bones = dict((profile.get("skeleton") or {}).get("bones") or {})
    if not bones:
        return {}
    own = motive_offsets(motion)
    filled = sorted(b for b in (profile.get("skeleton") or {}).get("missing") or {} if b not in bones and b in own)
    if filled:
        bones.update({b: own[b] for b in filled})
        warnings.append(
            f"{who}: bones not in the calibration profile ({', '.join(filled)}): "
            f"the BVH has Motive's own offsets for them"
        )
    return offsets_from_profile({"bones": bones}, unmapped=unmapped)


def export_take(
    take_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    formats: Iterable[str] = FORMATS,
    profiles: Mapping[str, Mapping] | None = None,
    sample_rate: int | None = None,
    deep: bool | Iterable[str] | Mapping[str, bool] | None = None,
    unmapped: str = "rest",
    subtype: str = "PCM_24",
    euler: str = "continuous",
    overwrite: bool = False,
    on_stage: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Export one take (module docstring).

    ``on_stage`` is called with what comes next (``"P01 bvh"``, ``"P01 wav"``, ``"xdf"``): progress.

    Returns ``{"directory" (also as "out"), "files", "participants", "timeline", "warnings", "metadata"}``.
    ``profiles``: ``{participant: profile JSON}`` (``ParticipantProfile.to_json()``); a
    participant's BVH then has the calibrated bone offsets, otherwise the TWH template's.
    ``sample_rate``: the WAVs' rate (default the take's). ``deep``: which participants are
    TWH "deep" (``True``/``False`` for all, a set of ids, or ``{id: bool}``; default all).
    ``files`` maps each written file name to ``{"kind", "path", "duration_s", ...}``.
    """
    stage = on_stage or (lambda _what: None)
    formats = tuple(formats)
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown:
        raise ValueError(f"unknown export format(s) {', '.join(unknown)} (known: {', '.join(FORMATS)})")
    take = open_take(take_dir)  # TakeNotReadyError with the reason; a take without audio (no sync map) opens too
    take_name = str(take.manifest.get("take") or Path(take_dir).name)
    out_root = Path(out_dir)
    final = out_root / take_name
    if final.exists() and not overwrite:
        raise FileExistsError(f"{final} exists (an earlier export?): pass overwrite=True to replace it")
    warnings: list[str] = list(take.warnings)
    people = _exported_people(take, warnings)
    span = _Span.of(take, people, warnings)

    out_root.mkdir(parents=True, exist_ok=True)
    work = out_root / f".{take_name}.partial-{uuid.uuid4().hex[:12]}"
    work.mkdir()  # not mkdtemp: its 0700 would stay on the renamed directory
    files: dict[str, dict[str, Any]] = {}
    participants: dict[str, dict[str, Any]] = {}
    try:
        for p in people:
            motion = take.motion(p)
            has_fingers = MOTIVE_FINGER_BONES <= set(motive_bone_names(motion))
            is_deep = _is_deep(deep, p)
            profile = (profiles or {}).get(p)
            offsets = _calibrated_offsets(profile, motion, unmapped, p, warnings) if profile else {}
            if profiles is not None and profile is None:
                warnings.append(f"{p}: no calibration profile given: the BVH has the TWH template's bone offsets")
            elif profile is not None and not offsets:
                warnings.append(
                    f"{p}: the calibration profile has no skeleton: the BVH has the TWH template's bone offsets"
                )
            entry: dict[str, Any] = {
                "asset": take.cast[p].get("asset"),
                "channel": take.cast[p].get("channel"),
                "deep": is_deep,
                "has_fingers": has_fingers,
                "calibration": calibration_summary(profile),
            }
            stem = bvh_name(take_name, p, has_fingers=has_fingers, deep=is_deep)[: -len(".bvh")]
            if "bvh" in formats and span.t0 is not None:
                stage(f"{p} bvh")
                entry |= _export_bvh(work / f"{stem}.bvh", p, motion, offsets, span, (unmapped, euler), files, warnings)
            if "wav" in formats and span.t0 is not None:
                stage(f"{p} wav")
                entry |= _export_wav(work / f"{stem}.wav", take, p, span, sample_rate, subtype, files, warnings)
            participants[p] = entry
        if "xdf" in formats:
            stage("xdf")
            _export_xdf(work / f"{take_name}.xdf", take, files, warnings)
        for name, f in files.items():
            path = work / name
            f["bytes"] = path.stat().st_size
            if "alias_of" not in f:
                f["sha256"] = sha256_file(path)
        meta = _metadata(take, take_name, participants, files, warnings, span.t0, span.frames, span.fps, span.first_row)
        text = json.dumps(meta, indent=2, allow_nan=False, default=_json_default) + "\n"
        (work / "metadata.json").write_text(text, encoding="utf-8")
        _publish(work, final)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    for name, f in files.items():
        f["path"] = str(final / name)
    for w in warnings:
        log.info("%s: %s", final, w)
    return {
        "directory": str(final),
        "out": str(final),
        "files": files,
        "participants": participants,
        "timeline": meta["timeline"],
        "warnings": warnings,
        "metadata": str(final / "metadata.json"),
    }


def _exported_people(take: Any, warnings: list[str]) -> list[str]:
    """The cast members whose skeleton the motion has; the others, and skeletons nobody plays, add a warning."""
    people = [p for p in take.cast if (take.cast[p] or {}).get("asset") in take.performers]
    for p in take.cast:
        if p not in people:
            warnings.append(
                f"{p}: the cast names skeleton {take.cast[p].get('asset')!r}, "
                f"which the take's motion does not have: no BVH"
            )
    cast_assets = {take.cast[p]["asset"] for p in people}
    for asset in take.performers:
        if asset not in cast_assets:
            warnings.append(
                f"skeleton {asset!r} is in the motion but not in the cast: "
                f"not exported as a participant (it is in the XDF)"
            )
    return people


@dataclass(frozen=True)
class _Span:
    """The exported timeline every file shares: frame 0's genlock time, the frame count, frame 0's sync-map row."""

    fps: float
    t0: float | None  # None: no participant's frame has a genlock time (no BVH, no WAV)
    frames: int
    first_row: int | None

    @classmethod
    def of(cls, take: Any, people: list[str], warnings: list[str]) -> "_Span":
        """From the earliest first frame of any participant to the latest last one."""
        fps = float(take.fps)
        starts, ends = [], []
        for p in people:
            t = take.motion(p).times
            if np.isfinite(t).any():
                starts.append(float(np.nanmin(t)))
                ends.append(float(np.nanmax(t)))
            else:
                warnings.append(f"{p}: no frame of the motion has a genlock time")
        t0 = min(starts) if starts else None
        frames = int(round((max(ends) - t0) * fps)) + 1 if starts else 0
        first_row = None
        if t0 is not None:
            near = np.flatnonzero(np.abs(np.nan_to_num(take.sync.genlock_time, nan=np.inf) - t0) < 0.25 / fps)
            first_row = int(near[0]) if len(near) else None
        return cls(fps, t0, frames, first_row)


def _export_bvh(
    path: Path,
    p: str,
    motion: Any,
    offsets: dict,
    span: _Span,
    conventions: tuple[str, str],
    files: dict[str, dict[str, Any]],
    warnings: list[str],
) -> dict[str, Any]:
    """Write ``p``'s BVH and its ``<p>.bvh`` alias; returns what the participant's entry says of them.

    ``conventions``: (what unmapped joints do, how the Euler channels run), as :func:`write_bvh` takes them.
    """
    unmapped, euler = conventions
    info = write_bvh(
        path,
        motion,
        bone_offsets_cm=offsets or None,
        fps=span.fps,
        frames=span.frames,
        start_time=span.t0,
        unmapped=unmapped,
        euler=euler,
    )
    warnings += [f"{p} BVH: {w}" for w in info.warnings]
    how = _alias(info.path, path.parent / f"{p}.bvh")
    files[info.path.name] = {
        "kind": "bvh",
        "participant": p,
        "frames": info.frames,
        "fps": span.fps,
        "duration_s": info.duration_s,
        "euler": info.euler,
    }
    files[f"{p}.bvh"] = {**files[info.path.name], "alias_of": info.path.name, "alias": how}
    return {
        "bvh": info.path.name,
        "bvh_alias": f"{p}.bvh",
        "offsets": info.offsets,
        "unmapped_joints": info.unmapped,
        "grid_frames_filled": info.grid_frames_filled,
        "bone_frames_filled": info.bone_frames_filled,
        "bone_frame": info.bone_frame,
        "missing_bones": list(info.missing_bones),
    }


def _export_wav(
    path: Path,
    take: Any,
    p: str,
    span: _Span,
    sample_rate: int | None,
    subtype: str,
    files: dict[str, dict[str, Any]],
    warnings: list[str],
) -> dict[str, Any]:
    """Write ``p``'s headset WAV and its ``<p>.wav`` alias (none, with a warning, if the audio cannot be placed)."""
    if not take.has_audio:
        msg = f"{p}: the take has no audio: no WAV"
        log.warning("%s: %s", take.path, msg)
        warnings.append(msg)
        return {}
    try:
        winfo = write_wav(
            path,
            take,
            p,
            first_row=span.first_row,
            start_time=span.t0,
            frames=span.frames,
            sample_rate=sample_rate,
            subtype=subtype,
        )
    except ValueError as exc:  # the audio cannot be placed on the timeline
        warnings.append(f"{p}: no WAV: {exc}")
        log.warning("%s: %s: no WAV: %s", take.path, p, exc)
        return {}
    bwf = take_wav_metadata(take, p, winfo, subtype)
    add_bwf_chunks(winfo.path, bwf)
    how = _alias(winfo.path, path.parent / f"{p}.wav")
    files[winfo.path.name] = {
        "kind": "wav",
        "participant": p,
        "samples": winfo.frames,
        "sample_rate": winfo.sample_rate,
        "duration_s": winfo.duration_s,
        "zero_samples": winfo.zero_samples,
        "subtype": winfo.subtype,
        "time_reference": bwf.time_reference,  # bext: WAV sample 0 in samples since midnight
    }
    files[f"{p}.wav"] = {**files[winfo.path.name], "alias_of": winfo.path.name, "alias": how}
    return {
        "wav": winfo.path.name,
        "wav_alias": f"{p}.wav",
        "wav_start_genlock_s": winfo.start_time,
        "audio_channel": winfo.channel,
    }


def _export_xdf(path: Path, take: Any, files: dict[str, dict[str, Any]], warnings: list[str]) -> None:
    """Write the take's XDF (every stream on the genlock timeline)."""
    xinfo = write_xdf(path, take, software=f"talking-hands-rig {rig.__version__}")
    warnings += [f"XDF: {w}" for w in xinfo.warnings]
    mocap = (s.get("duration_s") or 0.0 for s in xinfo.streams.values() if s["type"] == "MoCap")
    files[path.name] = {"kind": "xdf", "streams": xinfo.streams, "duration_s": max(mocap, default=0.0)}


def _publish(work: Path, final: Path) -> None:
    """Rename the finished export into place; an older one (``overwrite=True``) is moved aside, then removed."""
    if final.exists():
        trash = Path(tempfile.mkdtemp(prefix=f".{final.name}.old-", dir=final.parent))
        os.rename(final, trash / final.name)
        os.rename(work, final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.rename(work, final)


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return str(value)


def _clean(value: Any) -> Any:
    """NaN/inf -> None, recursively (JSON has neither)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        return _clean(value.item())
    return value


_SEGMENT_KEYS = ("kind", "first", "last", "mode", "slope_ppm", "residual_rms_s", "note")


def _metadata(
    take,
    take_name: str,
    participants: dict,
    files: dict,
    warnings: list[str],
    t0: float | None,
    frames: int,
    fps: float,
    first_row: int | None,
) -> dict[str, Any]:
    m = take.manifest
    step = parse_protocol_step(m.get("protocol_step"))
    clock = HostClock.of(take)
    events = []
    for e in read_events(take.path):
        if not isinstance(e.get("host_ns"), int) or e.get("kind") in ("recorder_stopped",):
            continue
        t = float(clock.genlock(e["host_ns"]))
        label = e.get("label") if e.get("kind") == "mark" else None
        events.append(
            {
                "kind": e.get("kind"),
                "label": label,
                "utc": e.get("utc"),
                "genlock_s": t,
                "frame": int(round((t - t0) * fps)) if t0 is not None and np.isfinite(t) else None,
                **{k: v for k, v in e.items() if k in ("unit", "reason", "prompt", "cue")},
            }
        )
        if step["topics"] == [] and e.get("kind") in ("topic", "prompt") and e.get("topic"):
            step["topics"].append(str(e["topic"]))
    wav = next((f for f in files.values() if f["kind"] == "wav" and "alias_of" not in f), None)
    sync = take.sync
    return _clean(
        {
            "format": METADATA_FORMAT,
            "software": {"name": "talking-hands-rig", "version": rig.__version__},
            "exported_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(),
            "session": m.get("session"),
            "take": take_name,
            "subsession": step["subsession"],
            "kind": step["kind"],
            "phase": step["phase"],
            "topics": step["topics"],
            "protocol_step": m.get("protocol_step"),
            "take_started_utc": m.get("started_utc"),
            "take_state": m.get("state"),
            "participants": participants,
            "cast": take.cast,
            "timeline": {
                "fps": fps,
                "frame_time": f"{1.0 / fps:.7f}",
                "frames": frames,
                "duration_s": frames / fps if fps else 0.0,
                "frame0_genlock_s": t0,
                "frame0_sync_row": first_row,
                "frame0_frame_number": int(sync.frame_number[first_row]) if first_row is not None else None,
                "wav_sample_rate": wav["sample_rate"] if wav else None,
                "wav_samples": wav["samples"] if wav else None,
                "convention": (
                    "BVH frame k is the mocap frame at genlock time frame0_genlock_s + k/fps "
                    "(its mid-exposure); WAV sample 0 is half a frame earlier, so frame k owns WAV samples "
                    "[k, k+1) * sample_rate/fps and its mid-exposure is at WAV time (k + 1/2)/fps"
                ),
                "bvh_position_channels": "equal to the OFFSETs on every joint but body_world "
                "(PyMO adds them: subtract first)",
            },
            "sync": {
                "verdict": sync.verdict,
                "method": sync.method,
                "warnings": list(sync.warnings),
                "gaps": list(sync.gaps),
                "segments": [{k: getattr(s, k) for k in _SEGMENT_KEYS} for s in sync.segments],
                "host_clock": clock.source,
            },
            "events": events,
            "files": files,
            "warnings": warnings,
        }
    )
