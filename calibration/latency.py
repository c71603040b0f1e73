"""The clap test: a sanity check of a take's audio↔mocap sync with hand claps.

::

    from calibration.latency import clap_check
    report = clap_check(take, asset="Performer1", channel=0)         # one participant, their headset
    report = clap_check(take, mic_channels={"P01": 0, "P02": 1},      # both headsets hear P01's claps
                        assets={"P01": "Performer1", "P02": "Performer2"}, clappers=("P01",))
    report.mean_offset_ms, report.spread_ms, report.flags, report.ok

A clap is found three times, independently: as the impact of the hands in the motion, and as
an impulsive onset in each headset. Per clap and microphone::

    offset = audio onset − (motion impact + |contact point − mic| / 343 m/s)

with the motion impact put on the audio sample axis by the take's sync map (``sync.npz``:
per mocap frame its ``audio_sample``, mid-exposure), so a correct sync map gives offsets near
zero. The clap checks the sync map; it is not its reference (the genlock pulse is): its own
accuracy is limited by the 90 fps sampling of the hands (sub-frame by interpolation, ~0.1 ms
at clapping speeds with 0.15 mm marker noise) and by where on the hands the sound starts.

Audio side (:func:`calibration.clap_audio.clap_onsets`): a causal high-pass (1 kHz, 4th-order
Butterworth: a causal filter cannot move an onset earlier) and three tests that keep claps and
reject speech: a sharp rise (the 1 ms energy ≥ 20 dB above the 20 ms before), an impulsive
decay (the first 10 ms carry ≥ 10 dB more energy than 20–60 ms later, where a plosive's vowel
would be) and a level near the loudest event (within 25 dB) and well above the floor (30 dB).
The onset is the first sample within 5 ms before the peak whose magnitude crosses
``max(0.1 × peak, 8 × pre-event rms)``, linearly interpolated between samples.

Motion side (:func:`calibration.clap_motion.hand_impacts`): per hand the centroid of its
markers (NaN-missing markers left out), the distance between the two hands, and every minimum
that comes closer than ``max_contact_m`` (0.15 m) after an approach faster than ``min_speed``
(0.3 m/s) and stops there (the deceleration: the closing speed falls by ``min_speed`` within
two frames). The impact is where the approach, a quadratic least-squares fit over the last five
frames before contact, reaches the contact distance (the median of the frames at rest within
``contact_tol_m`` after the first contact frame; that frame itself may still be closing, and is
judged by which it lies nearer: the extrapolated approach or the rest level); a contact shorter
than two frames has no rest level, and the impact is then where the approach meets the
departure line. The contact point is the midpoint of the two hands there.

Microphone position: ``mic_positions`` (per participant an (n_frames, 3) trajectory on the
marker frames, or a callable ``(names, positions (n, M, 3)) -> (n, 3)``), else
:func:`~calibration.clap_motion.head_mic` of the head markers: ``HeadFront`` + ``mic_offset_m``
(forward, up, left of the head in its median pose, world up +Y), carried rigidly with the head
by :func:`~calibration.clap_motion.head_frame`. The default
:data:`~calibration.clap_motion.MIC_OFFSET_M` (2 cm forward, 6.65 cm down, 1.5 cm to the left
of the forehead marker) is a headset boom ~3 cm in front of the mouth, 1.5 cm to the side:
where :data:`rig.sim.skeleton.MIC_OFFSET` puts it for a 1.75 m participant (it scales with
height there; here it does not). A travel-time error is ~0.03 ms per cm, so a few cm matter
little against the one-frame (11 ms) check; give the measured offset (or ``mic_positions``)
where it matters.

Flags (``ClapReport.flags``, each ``"code: message"``; ``ok`` is False when any is set):

``too_few_claps``
    fewer than ``min_claps`` (3) claps found in the motion or in a headset
    (e.g. "found 2 of 5 claps in P01's headset: clap louder, hands in view"); the mean and
    spread are then not computed (None), never numbers from too little evidence;
``exceeds_frame``
    a clap's |offset| above one frame period;
``disagrees_with_sync``
    |mean offset| above ``sync_tolerance_s`` (a quarter frame): the sync map is wrong, or the
    audio path has a latency the map does not account for (e.g. a converter whose delay
    the sync channel does not share);
``inconsistent``
    spread (std) above ``sync_tolerance_s``: claps disagree with each other;
``mics_disagree``
    the headsets' offsets for the same clap differ by more than ``sync_tolerance_s``
    (a wrong mic position, or swapped channels: run the audio channel check);
``not_locked``
    the sync map's verdict is not ``locked`` (informational: the check is still made).

:class:`ClapCheckError` (with ``what_to_redo``) when the take cannot be checked at all (no
sync map, no audio, missing markers); :meth:`ClapReport.raise_if_failed` turns a failed
report into one.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rig.devices.acoustics import SPEED_OF_SOUND

from .clap_audio import MicClaps, clap_offsets
from .clap_motion import HAND_MARKERS, HEAD_MARKERS, MIC_OFFSET_M, hand_centroid, hand_impacts, head_mic, interp_rows
from .errors import CalibrationError

if TYPE_CHECKING:
    from rig.take.syncmap import SyncMap

__all__ = ["ClapCheckError", "ClapReport", "clap_check"]

log = logging.getLogger(__name__)


class ClapCheckError(CalibrationError, ValueError):
    """The clap test cannot be made or failed. ``what_to_redo`` is the instruction for the operator."""

    def __init__(
        self, message: str, what_to_redo: str = "redo the clap step", report: "ClapReport | None" = None
    ) -> None:
        self.what_to_redo = what_to_redo
        self.report = report
        super().__init__(message)


# ---------------------------------------------------------------------------- the take


@dataclass
class ClapReport:
    """The clap test of a take (see the module docstring for the flags)."""

    take: str
    fps: float
    sample_rate: int
    sync_verdict: str
    claps: int  # impacts found in the motion
    expected: int | None
    impacts_frame: list[float]
    impacts_sample: list[float | None]  # None: outside the sync map's audio
    mics: dict[str, dict]  # participant -> {"channel", "found", "detected", "onsets", "travel_ms", "offsets_ms"}
    offsets_ms: list[float]  # every (clap, mic) offset found
    mean_offset_ms: float | None
    spread_ms: float | None
    max_abs_offset_ms: float | None
    flags: list[str] = field(default_factory=list)
    redo: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not [f for f in self.flags if not f.startswith("not_locked")]

    def raise_if_failed(self) -> "ClapReport":
        if not self.ok:
            raise ClapCheckError("; ".join(self.flags), "; ".join(self.redo) or "redo the clap step", self)
        return self

    def to_json(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def _dense(markers, take_dir, asset):
    got = markers(take_dir, asset)
    if all(hasattr(got, k) for k in ("frame_number", "positions", "names")):
        return np.asarray(got.frame_number), np.asarray(got.positions, float), list(got.names)
    frame_number, positions, names = got
    return np.asarray(frame_number), np.asarray(positions, float), list(names)


def _columns(names: list[str], wanted: Sequence[str], who: str, take_dir) -> list[int]:
    missing = [m for m in wanted if m not in names]
    if missing:
        raise ClapCheckError(
            f"{take_dir}: {who} has no marker(s) {', '.join(missing)}",
            f"check {who}'s marker set in Motive (the labels), then redo the clap step",
        )
    return [names.index(m) for m in wanted]


def clap_check(
    take_dir: str | os.PathLike[str],
    *,
    asset: str | None = None,
    channel: int | None = None,
    mic_channels: Mapping[str, int] | None = None,
    assets: Mapping[str, str] | None = None,
    clappers: Sequence[str] | None = None,
    participant_hands: Mapping[str, tuple[Sequence[str], Sequence[str]]] | None = None,
    head_markers: Sequence[str] = HEAD_MARKERS,
    mic_offset_m=MIC_OFFSET_M,
    mic_positions: Mapping[str, np.ndarray | Callable] | None = None,
    expected_claps: int | None = 5,
    min_claps: int = 3,
    speed_of_sound: float = SPEED_OF_SOUND,
    sync_tolerance_s: float | None = None,
    markers: Callable | None = None,
    onset_options: Mapping | None = None,
) -> ClapReport:
    """The clap test of a finalized take: :class:`ClapReport`.

    Needs only what finalize leaves: ``sync.npz``/``sync.json`` (the frame → audio sample
    map), the audio (:func:`rig.take.audio_files.read_audio`) and the markers per asset
    (``markers(take_dir, asset)`` → (frame_number (n,), positions (n, M, 3) NaN-missing,
    names); default :func:`calibration.markers.dense_markers`).

    Participants: ``mic_channels`` maps each to its headset's column of the audio,
    ``assets`` to its asset in the motion (default: its own name), ``clappers`` says whose
    hands clap (default: all of them), ``participant_hands`` their hand markers (default
    :data:`~calibration.clap_motion.HAND_MARKERS`). The short form ``asset=..., channel=...`` is one participant
    (named as in the manifest if it lists exactly one, else by the asset) clapping and
    listening with the headset on ``channel``. ``expected_claps``: how many were cued (None:
    as many as the motion shows); ``sync_tolerance_s`` defaults to a quarter frame.
    """
    from rig.take import TakeError, read_manifest

    take_dir = Path(take_dir)
    try:
        manifest = read_manifest(take_dir)
    except TakeError as exc:
        raise ClapCheckError(str(exc), "record the clap step again") from None
    cast = _Cast.of(manifest, asset, channel, mic_channels, assets, clappers, participant_hands)
    if markers is None:
        from calibration.markers import dense_markers as markers  # only the default needs the NatNet decoder
    sync = _ClapSync.load(take_dir, sync_tolerance_s)
    dense = _dense_markers(markers, take_dir, cast)
    flags: list[str] = []
    redo: list[str] = []
    motion = _motion_claps(take_dir, cast, dense, sync, expected_claps, min_claps, flags, redo)
    audio, first = _clap_audio(take_dir, motion.samples, sync.rate)
    mics: dict[str, dict] = {}
    per_mic: dict[str, np.ndarray] = {}
    for p, col in cast.mic_channels.items():
        mic_at = _mic_at_impacts(
            take_dir, p, col, audio, dense[p], motion.frames, mic_positions, head_markers, mic_offset_m
        )
        dist = np.linalg.norm(motion.contact - mic_at, axis=1)
        got = clap_offsets(
            audio[:, int(col)],
            sync.rate,
            motion.samples - first,
            dist,
            speed_of_sound=speed_of_sound,
            **(onset_options or {}),
        )
        mics[p] = _mic_summary(got, int(col), first)
        per_mic[p] = got.offsets_s
        want = expected_claps if expected_claps is not None else len(motion.frames)
        if got.found < min_claps:
            flags.append(f"too_few_claps: found {got.found} of {want} claps in {p}'s headset (input {int(col) + 1})")
            redo.append(
                f"clap louder, hands in view, and check {p}'s headset (input {int(col) + 1}), then redo the clap step"
            )
    all_offsets = np.concatenate([v[np.isfinite(v)] for v in per_mic.values()]) if per_mic else np.zeros(0)
    enough = not any(f.startswith("too_few_claps") for f in flags)
    mean = spread = worst = None
    if enough and len(all_offsets):
        mean, spread, worst = _judge_offsets(all_offsets, per_mic, sync, flags, redo)
    if sync.map.verdict != "locked":
        flags.append(f"not_locked: the sync map's verdict is {sync.map.verdict!r} ({sync.map.method})")
    return ClapReport(
        take=str(take_dir),
        fps=sync.fps,
        sample_rate=sync.rate,
        sync_verdict=sync.map.verdict,
        claps=int(len(motion.frames)),
        expected=expected_claps,
        impacts_frame=[float(v) for v in motion.frames],
        impacts_sample=[float(v) if np.isfinite(v) else None for v in motion.samples],
        mics=mics,
        offsets_ms=[round(float(v) * 1e3, 4) for v in all_offsets],
        mean_offset_ms=_ms(mean),
        spread_ms=_ms(spread),
        max_abs_offset_ms=_ms(worst),
        flags=flags,
        redo=list(dict.fromkeys(redo)),
    )


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else round(seconds * 1e3, 4)


@dataclass
class _Cast:
    """Who takes part in a clap check: each listener's audio column and asset, the clappers and their hand markers."""

    mic_channels: dict[str, int]
    assets: dict[str, str]
    clappers: list[str]
    hands: dict[str, tuple[Sequence[str], Sequence[str]]]

    @classmethod
    def of(cls, manifest: dict, asset, channel, mic_channels, assets, clappers, participant_hands) -> "_Cast":
        """The cast from :func:`clap_check`'s arguments (its long form, or the short ``asset=, channel=``)."""
        if mic_channels is None:
            if asset is None or channel is None:
                raise TypeError("clap_check needs mic_channels=, or asset= and channel=")
            listed = manifest.get("participants") or []
            who = listed[0] if len(listed) == 1 else asset
            mic_channels, assets = {who: int(channel)}, {who: asset}
        assets = {p: (assets or {}).get(p, p) for p in mic_channels}
        clappers = list(clappers) if clappers is not None else list(participant_hands or mic_channels)
        hands = {p: (participant_hands or {}).get(p, HAND_MARKERS) for p in clappers}
        for p in clappers:
            assets.setdefault(p, p)
        return cls(dict(mic_channels), assets, clappers, hands)


@dataclass
class _ClapSync:
    """The take's sync map as the clap check uses it: the frame → audio sample pairs of its one mocap run."""

    map: SyncMap
    fps: float
    rate: int
    tolerance_s: float
    frames: np.ndarray  # float frame numbers that have an audio position
    samples: np.ndarray  # their audio sample positions

    @classmethod
    def load(cls, take_dir: Path, sync_tolerance_s: float | None) -> "_ClapSync":
        from rig.take.syncmap import SyncMap

        try:
            sm = SyncMap.load(take_dir)
        except (OSError, KeyError, ValueError) as exc:
            raise ClapCheckError(
                f"{take_dir}: no usable sync map ({exc})", "finalize the take (rig take finalize), then check again"
            ) from None
        fps, rate = float(sm.fps), int(sm.sample_rate)
        tol = 0.25 / fps if sync_tolerance_s is None else float(sync_tolerance_s)
        ok = np.isfinite(sm.audio_sample)
        fn_map, pos_map = sm.frame_number[ok].astype(float), sm.audio_sample[ok].astype(float)
        if len(fn_map) < 2 or np.any(np.diff(fn_map) <= 0):
            problem = "no audio positions" if len(fn_map) < 2 else "several mocap runs"
            raise ClapCheckError(
                f"{take_dir}: the sync map has {problem}",
                "record the clap step again (Motive must not restart during it)",
            )
        return cls(sm, fps, rate, tol, fn_map, pos_map)


def _dense_markers(markers: Callable, take_dir: Path, cast: _Cast) -> dict[str, tuple]:
    """Each clapper's and listener's dense markers ``(frame_number, positions, names)``."""
    dense = {}
    for p in dict.fromkeys(list(cast.clappers) + list(cast.mic_channels)):
        try:
            dense[p] = _dense(markers, take_dir, cast.assets[p])
        except ClapCheckError:
            raise
        except (KeyError, ValueError, OSError) as exc:
            raise ClapCheckError(
                f"{take_dir}: no markers of {p} (asset {cast.assets[p]!r}): {exc}",
                f"check that {p}'s asset is tracked in Motive, then redo the clap step",
            ) from None
    return dense


@dataclass
class _MotionClaps:
    """Every clapper's impacts in time order: frame positions, contact points (k, 3), audio sample positions."""

    frames: np.ndarray
    contact: np.ndarray
    samples: np.ndarray  # NaN: outside the sync map's audio


def _motion_claps(
    take_dir: Path,
    cast: _Cast,
    dense: dict[str, tuple],
    sync: _ClapSync,
    expected_claps: int | None,
    min_claps: int,
    flags: list[str],
    redo: list[str],
) -> _MotionClaps:
    """The impacts of every clapper's hands, put on the audio axis; a clapper with too few adds a flag."""
    frames_all, points = [], []
    for p in cast.clappers:
        fn, pos, names = dense[p]
        left, right = cast.hands[p]
        L = hand_centroid(pos, _columns(names, left, p, take_dir))
        R = hand_centroid(pos, _columns(names, right, p, take_dir))
        imp = hand_impacts(fn.astype(float), L, R, sync.fps)
        frames_all += list(imp.frames)
        points += list(imp.contact)
        want = expected_claps if expected_claps is not None else len(imp.frames)
        if len(imp.frames) < min(min_claps, want) or (expected_claps is not None and len(imp.frames) < min_claps):
            flags.append(f"too_few_claps: found {len(imp.frames)} of {want} claps in {p}'s hands (motion)")
            redo.append(f"{p}: clap with both hands in view of the cameras, then redo the clap step")
    order = np.argsort(frames_all)
    frames = np.asarray(frames_all, float)[order]
    contact = np.asarray(points, float).reshape(-1, 3)[order]
    samples = np.interp(frames, sync.frames, sync.samples, left=np.nan, right=np.nan)
    return _MotionClaps(frames, contact, samples)


def _clap_audio(take_dir: Path, impact_samples: np.ndarray, rate: int) -> tuple[np.ndarray, int]:
    """``(audio, first sample)``: the take's audio from a second before the first impact to a second after the last."""
    from rig.take import audio_segments, read_audio

    segments = audio_segments(take_dir)
    if not segments:
        raise ClapCheckError(f"{take_dir}: the take has no audio", "check the audio interface, then redo the clap step")
    total = segments[-1].stop_position
    if len(impact_samples) and np.any(np.isfinite(impact_samples)):
        a = int(max(0, np.nanmin(impact_samples) - rate))
        b = int(min(total, np.nanmax(impact_samples) + rate))
    else:
        a, b = 0, total
    return read_audio(take_dir, a, b, segments=segments), a


def _mic_at_impacts(
    take_dir: Path,
    p: str,
    col: int,
    audio: np.ndarray,
    dense: tuple,
    impact_frames: np.ndarray,
    mic_positions,
    head_markers: Sequence[str],
    mic_offset_m,
) -> np.ndarray:
    """(k, 3) where ``p``'s headset mic is at each impact (given, or on the head markers)."""
    if not 0 <= int(col) < audio.shape[1]:
        raise ClapCheckError(
            f"{take_dir}: {p}'s headset is column {col}, the audio has {audio.shape[1]}",
            "check the audio channel configuration, then redo the clap step",
        )
    fn, pos, names = dense
    if mic_positions is not None and p in mic_positions:
        given = mic_positions[p]
        mic = np.asarray(given(names, pos) if callable(given) else given, float)
    else:
        cols = _columns(names, head_markers, p, take_dir)
        with np.errstate(invalid="ignore"):
            mic = head_mic(pos[:, cols[0]], pos[:, cols[1]], pos[:, cols[2]], mic_offset_m)
    return interp_rows(fn.astype(float), mic, impact_frames) if len(impact_frames) else np.zeros((0, 3))


def _mic_summary(got: MicClaps, col: int, first: int) -> dict:
    """One headset's entry of :attr:`ClapReport.mics` (onsets on the take's sample axis)."""
    return {
        "channel": col,
        "found": got.found,
        "detected": got.detected,
        "onsets": [None if not np.isfinite(v) else float(v + first) for v in got.onset_samples],
        "travel_ms": [round(float(v) * 1e3, 4) for v in got.travel_s],
        "offsets_ms": [None if not np.isfinite(v) else round(float(v) * 1e3, 4) for v in got.offsets_s],
    }


def _judge_offsets(
    all_offsets: np.ndarray, per_mic: dict[str, np.ndarray], sync: _ClapSync, flags: list[str], redo: list[str]
) -> tuple[float, float, float]:
    """``(mean, spread, worst)`` of the offsets (s), flagging what is beyond a frame or the tolerance."""
    tol = sync.tolerance_s
    mean, spread = float(np.mean(all_offsets)), float(np.std(all_offsets, ddof=1)) if len(all_offsets) > 1 else 0.0
    worst = float(np.max(np.abs(all_offsets)))
    period = 1.0 / sync.fps
    if worst > period:
        flags.append(f"exceeds_frame: an offset of {worst * 1e3:.2f} ms exceeds one frame ({period * 1e3:.2f} ms)")
    if abs(mean) > tol:
        flags.append(
            f"disagrees_with_sync: the mean offset {mean * 1e3:+.2f} ms is beyond ±{tol * 1e3:.2f} ms: "
            f"the sync map ({sync.map.method}, {sync.map.verdict}) is wrong or the audio path has an "
            f"unaccounted latency"
        )
        redo.append("check the genlock and the sync channel, then finalize the take again and redo the clap step")
    if spread > tol:
        flags.append(f"inconsistent: the offsets spread {spread * 1e3:.2f} ms (std) beyond {tol * 1e3:.2f} ms")
        redo.append("redo the clap step: single sharp claps, about a second apart")
    if len(per_mic) >= 2:
        stack = np.array(list(per_mic.values()))
        both = np.all(np.isfinite(stack), axis=0)
        if both.any():
            gap = np.max(np.ptp(stack[:, both], axis=0))
            if gap > tol:
                flags.append(
                    f"mics_disagree: the headsets' offsets for one clap differ by up to {gap * 1e3:.2f} ms: "
                    f"a wrong mic position, or swapped channels"
                )
                redo.append("run the audio channel check (swapped headsets?), then redo the clap step")
    return mean, spread, worst
