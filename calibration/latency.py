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

Audio side (:func:`clap_onsets`): a causal high-pass (1 kHz, 4th-order Butterworth: a causal
filter cannot move an onset earlier) and three tests that keep claps and reject speech: a
sharp rise (the 1 ms energy ≥ 20 dB above the 20 ms before), an impulsive decay (the first
10 ms carry ≥ 10 dB more energy than 20–60 ms later, where a plosive's vowel would be) and a
level near the loudest event (within 25 dB) and well above the floor (30 dB). The onset is
the first sample within 5 ms before the peak whose magnitude crosses
``max(0.1 × peak, 8 × pre-event rms)``, linearly interpolated between samples.

Motion side (:func:`hand_impacts`): per hand the centroid of its markers (NaN-missing
markers left out), the distance between the two hands, and every minimum that comes closer
than ``max_contact_m`` (0.15 m) after an approach faster than ``min_speed`` (0.3 m/s) and
stops there (the deceleration: the closing speed falls by ``min_speed`` within two frames).
The impact is where the approach, a quadratic least-squares fit over the last five frames
before contact, reaches the contact distance (the median of the frames at rest within
``contact_tol_m`` after the first contact frame; that frame itself may still be closing, and
is judged by which it lies nearer: the extrapolated approach or the rest level); a contact
shorter than two frames has no rest level, and the impact is then where the approach meets
the departure line. The contact point is the midpoint of the two hands there.

Microphone position: ``mic_positions`` (per participant an (n_frames, 3) trajectory on the
marker frames, or a callable ``(names, positions (n, M, 3)) -> (n, 3)``), else
:func:`head_mic` of the head markers: ``HeadFront`` + ``mic_offset_m`` (forward, up, left
of the head in its median pose, world up +Y), carried rigidly with the head by
:func:`head_frame`. The default :data:`MIC_OFFSET_M` (2 cm forward, 6.65 cm
down, 1.5 cm to the left of the forehead marker) is a headset boom ~3 cm in front of the
mouth, 1.5 cm to the side: where :data:`rig.sim.skeleton.MIC_OFFSET` puts it for a 1.75 m
participant (it scales with height there; here it does not). A travel-time error is
~0.03 ms per cm, so a few cm matter little against the one-frame (11 ms) check; give the
measured offset (or ``mic_positions``) where it matters.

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

from .errors import CalibrationError

if TYPE_CHECKING:
    from rig.take.syncmap import SyncMap

log = logging.getLogger(__name__)

__all__ = ["ClapCheckError", "ClapReport", "MicClaps", "Impacts", "clap_check", "clap_onsets", "clap_offsets",
           "hand_impacts", "head_frame", "head_mic", "match_onsets", "SPEED_OF_SOUND", "MIC_OFFSET_M",
           "HAND_MARKERS", "HEAD_MARKERS"]  # fmt: skip

SPEED_OF_SOUND = 343.0  # m/s, air at ~20 °C
#: The mic in the head frame of :func:`head_frame` (forward, up, left), metres from HeadFront.
MIC_OFFSET_M = (0.020, -0.0665, 0.015)
#: Markers whose centroid is a hand (left, right): the hand bone's suit and glove markers.
HAND_MARKERS = (("LHandOut", "LHandIn"), ("RHandOut", "RHandIn"))
HEAD_MARKERS = ("HeadTop", "HeadFront", "HeadSide")


class ClapCheckError(CalibrationError, ValueError):
    """The clap test cannot be made or failed. ``what_to_redo`` is the instruction for the operator."""

    def __init__(
        self, message: str, what_to_redo: str = "redo the clap step", report: "ClapReport | None" = None
    ) -> None:
        self.what_to_redo = what_to_redo
        self.report = report
        super().__init__(message)


# ---------------------------------------------------------------------------- audio


def _highpass(x: np.ndarray, sample_rate: float, cutoff_hz: float) -> np.ndarray:
    from scipy.signal import butter, sosfilt

    sos = butter(4, cutoff_hz, btype="highpass", fs=sample_rate, output="sos")
    return sosfilt(sos, np.asarray(x, np.float64))


def _db(p):
    return 10.0 * np.log10(np.maximum(p, 1e-30))


@dataclass
class Onsets:
    """Impulsive onsets of one signal: fractional sample positions and peak levels (dBFS of the high-passed peak)."""

    samples: np.ndarray
    peak_db: np.ndarray


def clap_onsets(x: np.ndarray, sample_rate: float, *, highpass_hz: float = 1000.0, min_rise_db: float = 20.0,
                min_decay_db: float = 10.0, below_loudest_db: float = 25.0, above_floor_db: float = 30.0,
                min_separation_s: float = 0.2, rel_threshold: float = 0.1) -> Onsets:  # fmt: skip
    """Claps in one audio channel (see the module docstring): :class:`Onsets`, in time order.

    Positions are fractional sample indices of ``x`` (sample ``k`` is at ``k``).
    """
    y = _highpass(x, sample_rate, highpass_hz)
    e = y * y
    sr = float(sample_rate)
    short, before = max(1, int(round(1e-3 * sr))), max(1, int(round(20e-3 * sr)))
    head, tail_a, tail_b = int(round(10e-3 * sr)), int(round(20e-3 * sr)), int(round(60e-3 * sr))
    c = np.concatenate(([0.0], np.cumsum(e)))
    n = len(e)

    def mean(a, b):  # mean energy over [a, b) (arrays), clipped to the signal
        a, b = np.clip(a, 0, n), np.clip(b, 0, n)
        return (c[b] - c[a]) / np.maximum(b - a, 1)

    floor = float(np.percentile(mean(np.arange(0, n, short), np.arange(0, n, short) + short), 10)) + 1e-30
    hop = max(1, short // 2)
    idx = np.arange(before, n - short, hop)
    if not len(idx):
        return Onsets(np.zeros(0), np.zeros(0))
    now, past = mean(idx, idx + short), mean(idx - before, idx)
    rise = _db(now) - _db(past + floor)
    cand = idx[(rise >= min_rise_db) & (_db(now) >= _db(floor) + above_floor_db)]
    events: list[tuple[float, float]] = []
    min_sep = int(round(min_separation_s * sr))
    last = -min_sep
    for i in cand:
        if i - last < min_sep:
            continue
        seg_end = min(n, i + int(round(5e-3 * sr)))
        pk = i + int(np.argmax(np.abs(y[i:seg_end]))) if seg_end > i else i
        early = mean(np.array([pk - short]), np.array([pk - short + head]))[0]
        late = mean(np.array([pk + tail_a]), np.array([pk + tail_b]))[0]
        if _db(early) - _db(late + floor) < min_decay_db:
            continue
        amp = abs(y[pk])
        pre = np.sqrt(mean(np.array([i - before]), np.array([i - short]))[0])
        thr = max(rel_threshold * amp, 8.0 * pre)
        lo = max(1, pk - int(round(5e-3 * sr)))
        above = np.flatnonzero(np.abs(y[lo : pk + 1]) >= thr)
        k = lo + int(above[0])
        a0, a1 = abs(y[k - 1]), abs(y[k])
        frac = (thr - a0) / (a1 - a0) if a1 > a0 else 0.0
        events.append((k - 1 + float(np.clip(frac, 0.0, 1.0)), float(20 * np.log10(max(amp, 1e-15)))))
        last = i
    if not events:
        return Onsets(np.zeros(0), np.zeros(0))
    s, p = np.array(events).T
    keep = p >= p.max() - below_loudest_db
    return Onsets(s[keep], p[keep])


def match_onsets(onsets: np.ndarray, predicted: np.ndarray, *, tolerance: float, max_lag: float) -> np.ndarray:
    """For each predicted position the index of its onset (-1: none), after one common lag.

    The lag is the one (among onset − predicted differences within ``max_lag``) that pairs
    the most predictions within ``tolerance``; then each prediction takes the nearest onset
    within ``tolerance`` of prediction + lag, each onset used once. A sync map that is off
    by a lot (up to ``max_lag``) still pairs the claps right, so the offsets show it.
    """
    onsets, predicted = np.asarray(onsets, float), np.asarray(predicted, float)
    out = np.full(len(predicted), -1, np.int64)
    if not len(onsets) or not len(predicted):
        return out
    diff = onsets[None, :] - predicted[:, None]
    cands = diff[np.abs(diff) <= max_lag]
    if not len(cands):
        return out
    score = [(int(np.sum(np.any(np.abs(diff - lag) <= tolerance, axis=1))), -abs(lag), lag) for lag in cands]
    best = max(score)
    near = diff[np.abs(diff - best[2]) <= tolerance]
    lag = float(np.median(near))
    used: set[int] = set()
    for i in np.argsort(np.min(np.abs(diff - lag), axis=1)):
        j_order = np.argsort(np.abs(diff[i] - lag))
        for j in j_order:
            if abs(diff[i, j] - lag) > tolerance:
                break
            if int(j) not in used:
                out[i] = int(j)
                used.add(int(j))
                break
    return out


@dataclass
class MicClaps:
    """One microphone's view of the claps: per impact its onset (NaN: not found) and offset (s)."""

    onset_samples: np.ndarray
    offsets_s: np.ndarray
    travel_s: np.ndarray
    found: int
    detected: int  # impulsive onsets in the audio, matched or not


def clap_offsets(audio: np.ndarray, sample_rate: float, impacts_samples: np.ndarray, mic_distance_m: np.ndarray, *,
                 speed_of_sound: float = SPEED_OF_SOUND, tolerance_s: float = 0.02, max_lag_s: float = 0.2,
                 onsets: Onsets | None = None, **onset_options) -> MicClaps:  # fmt: skip
    """Offsets of the claps in one channel: ``onset − (impact + distance / c)`` in seconds.

    ``impacts_samples`` (k,) the motion impacts as fractional sample positions of ``audio``;
    ``mic_distance_m`` (k,) the distance from each contact point to this microphone.
    ``onsets`` (from :func:`clap_onsets`) saves detecting them again; other keywords go to it.
    """
    impacts = np.asarray(impacts_samples, float)
    travel = np.broadcast_to(np.asarray(mic_distance_m, float), impacts.shape) / float(speed_of_sound)
    if onsets is None:
        onsets = clap_onsets(audio, sample_rate, **onset_options)
    predicted = impacts + travel * sample_rate
    match = match_onsets(onsets.samples, predicted, tolerance=tolerance_s * sample_rate,
                         max_lag=max_lag_s * sample_rate)
    onset = np.where(match >= 0, onsets.samples[np.maximum(match, 0)] if len(onsets.samples) else np.nan, np.nan)
    offsets = (onset - predicted) / float(sample_rate)
    return MicClaps(onset, offsets, np.array(travel, float), int(np.sum(match >= 0)), int(len(onsets.samples)))


# ---------------------------------------------------------------------------- motion


@dataclass
class Impacts:
    """Hand impacts: fractional frame positions (on the given frame axis), contact points (k, 3), speeds (m/s)."""

    frames: np.ndarray
    contact: np.ndarray
    speed: np.ndarray
    distance: np.ndarray  # the contact distance between the hand centroids (m)


def _interp_rows(frames: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    out = np.empty((len(at),) + values.shape[1:])
    for d in range(values.shape[1]):
        ok = np.isfinite(values[:, d])
        out[:, d] = np.interp(at, frames[ok], values[ok, d]) if ok.sum() >= 2 else np.nan
    return out


def _approach_root(t: np.ndarray, d: np.ndarray, last: int, level: float, frames: int):
    """Where a quadratic (linear with < 4 frames) through the approach up to frame ``last`` falls to ``level``.

    ``(time or None, coefficients in t - t[last])``; the first downward crossing after
    ``t[last] - 0.25`` frame, within 1.25 frames.
    """
    a = last
    while a > 0 and last - a + 1 < frames and np.isfinite(d[a - 1]) and d[a - 1] > d[a]:
        a -= 1
    if last - a < 1:
        return None, None
    x0 = t[last]
    coef = np.polyfit(t[a : last + 1] - x0, d[a : last + 1], 2 if last - a + 1 >= 4 else 1)
    span = t[last + 1] - x0 if last + 1 < len(t) else 1.0
    roots = np.roots(np.polyadd(coef, [-level]))
    roots = roots[np.abs(roots.imag) < 1e-9].real
    falling = np.polyval(np.polyder(coef), roots) < 0
    roots = np.sort(roots[falling & (roots >= -0.25 * span) & (roots <= 1.25 * span)])
    return (x0 + float(roots[0]) if len(roots) else None), coef


def hand_impacts(frames: np.ndarray, left: np.ndarray, right: np.ndarray, fps: float, *, max_contact_m: float = 0.15,
                 min_speed: float = 0.3, contact_tol_m: float = 0.002, approach_frames: int = 5,
                 min_separation_s: float = 0.2) -> Impacts:  # fmt: skip
    """Impacts of two hands (see the module docstring). ``frames`` (n,) frame positions, ``left``/``right`` (n, 3) m."""
    t = np.asarray(frames, float)
    L, R = np.asarray(left, float), np.asarray(right, float)
    d = np.linalg.norm(L - R, axis=1)
    n = len(d)
    found, speeds, dists = [], [], []
    last = -np.inf
    f = 2
    while f < n - 1:
        # f: the first frame of contact; the hands were still closing at f - 1 (and before)
        window = d[f - 2 : f + 2]
        if not (np.all(np.isfinite(window)) and d[f] < max_contact_m and t[f] - last >= min_separation_s * fps):
            f += 1
            continue
        closing = (d[f - 2] - d[f - 1]) / (t[f - 1] - t[f - 2])  # m per frame-unit
        if closing * fps < min_speed or d[f - 1] - d[f] <= contact_tol_m:
            f += 1
            continue
        g = f
        while g + 1 < n and np.isfinite(d[g + 1]) and abs(d[g + 1] - d[f]) <= contact_tol_m:
            g += 1
        x0 = t[f - 1]
        if g > f:  # at rest in contact: the approach reaches the contact distance near frame f
            level = float(np.median(d[f + 1 : g + 1]))
            r1, q1 = _approach_root(t, d, f - 1, level, approach_frames)
            span = t[f] - t[f - 1]
            if r1 is not None and r1 <= t[f]:
                tc = r1
            elif q1 is not None and abs(d[f] - np.polyval(q1, t[f] - t[f - 1])) < abs(d[f] - level):
                r2, _ = _approach_root(t, d, f, level, approach_frames)  # frame f was still closing
                tc = t[f] if r2 is None else min(r2, t[f + 1])
            else:  # the contact came just before frame f
                tc = t[f] if r1 is None else min(r1, t[f])
            tc = float(max(tc, t[f - 1] - 0.25 * span))
            end = g
        else:  # no rest: where the approach meets the departure (the moment of closest approach)
            if f + 2 >= n or not np.all(np.isfinite(d[f + 1 : f + 3])) or d[f + 1] <= d[f]:
                f += 1
                continue
            app = np.polyfit(t[f - 2 : f] - x0, d[f - 2 : f], 1)
            dep = np.polyfit(t[f + 1 : f + 3] - x0, d[f + 1 : f + 3], 1)
            tc = x0 + float((dep[1] - app[1]) / (app[0] - dep[0])) if app[0] != dep[0] else t[f]
            tc = float(np.clip(tc, t[f - 1], t[f + 1]))
            level = float(np.polyval(app, tc - x0))
            end = f
        found.append(tc)
        speeds.append(closing * fps)
        dists.append(level)
        last = tc
        f = end + 1
    at = np.array(found, float)
    contact = _interp_rows(t, 0.5 * (L + R), at) if len(at) else np.zeros((0, 3))
    return Impacts(at, contact, np.array(speeds, float), np.array(dists, float))


# ---------------------------------------------------------------------------- mic position


def head_frame(top: np.ndarray, front: np.ndarray, side: np.ndarray) -> np.ndarray:
    """(n, 3, 3) a rigid orthonormal frame (rows) on the three head markers (each (n, 3)).

    Row 0 along ``HeadFront − HeadTop``, row 1 ``HeadSide − HeadTop`` made perpendicular
    to it, row 2 their cross product: it nods and turns with the head, so a point fixed
    to the head has fixed coordinates in it.
    """
    top, front, side = (np.atleast_2d(np.asarray(a, float)) for a in (top, front, side))
    e1 = front - top
    e1 = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    s = side - top
    e2 = s - np.sum(s * e1, axis=1, keepdims=True) * e1
    e2 = e2 / np.linalg.norm(e2, axis=1, keepdims=True)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


def head_mic(top: np.ndarray, front: np.ndarray, side: np.ndarray, offset_m=MIC_OFFSET_M, *,
             up=(0.0, 1.0, 0.0), reference: int | str = "median") -> np.ndarray:  # fmt: skip
    """(n, 3) the headset mic on a head's markers: ``HeadFront`` + ``offset_m`` (forward, up, left).

    The directions are those of the head in its ``reference`` pose (a row, or ``"median"``:
    the median of each marker over the frames): ``up`` the world's up (Motive: +Y),
    forward the horizontal part of ``HeadFront − HeadTop``, left = up × forward. The offset
    is carried into :func:`head_frame` there and so follows the head rigidly from frame to
    frame (a nod moves the mic with the mouth).
    """
    top, front, side = (np.atleast_2d(np.asarray(a, float)) for a in (top, front, side))
    if reference == "median":
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = [np.nanmedian(m, axis=0) for m in (top, front, side)]
    else:
        ref = [m[int(reference)] for m in (top, front, side)]
    u = np.asarray(up, float) / np.linalg.norm(up)
    fwd = ref[1] - ref[0]
    fwd = fwd - np.dot(fwd, u) * u
    fwd /= np.linalg.norm(fwd)
    left = np.cross(u, fwd)
    world = np.asarray(offset_m, float) @ np.stack([fwd, u, left])
    local = head_frame(*ref)[0] @ world  # the offset's coordinates in the rigid frame
    return front + np.einsum("i,nij->nj", local, head_frame(top, front, side))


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
        raise ClapCheckError(f"{take_dir}: {who} has no marker(s) {', '.join(missing)}",
                             f"check {who}'s marker set in Motive (the labels), then redo the clap step")  # fmt: skip
    return [names.index(m) for m in wanted]


def _centroid(positions: np.ndarray, cols: list[int]) -> np.ndarray:
    """(n, 3) the centroid of a hand's markers, steady through the loss of some of them.

    Where a marker is missing, the mean of the others is corrected by what the missing
    ones added at the nearest frame that saw them all (a hand is rigid over a few frames),
    so an occluded marker does not make the centroid jump.
    """
    p = positions[:, cols, :]
    seen = np.all(np.isfinite(p), axis=2)  # (n, k)
    full = np.flatnonzero(seen.all(axis=1))
    out = np.full((len(p), 3), np.nan)
    out[full] = p[full].mean(axis=1)
    if not len(full):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmean(p, axis=1)
    masks = seen @ (1 << np.arange(seen.shape[1]))
    for mask in np.unique(masks[seen.any(axis=1) & ~seen.all(axis=1)]):
        rows = np.flatnonzero(masks == mask)
        keep = np.flatnonzero(seen[rows[0]])
        near = full[np.clip(np.searchsorted(full, rows), 0, len(full) - 1)]
        before = full[np.clip(np.searchsorted(full, rows) - 1, 0, len(full) - 1)]
        near = np.where(np.abs(before - rows) < np.abs(near - rows), before, near)
        correction = p[near].mean(axis=1) - p[near][:, keep].mean(axis=1)
        out[rows] = p[rows][:, keep].mean(axis=1) + correction
    return out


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
    :data:`HAND_MARKERS`). The short form ``asset=..., channel=...`` is one participant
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
        from calibration.markers import dense_markers as markers  # written alongside; may not exist yet
    sync = _ClapSync.load(take_dir, sync_tolerance_s)
    dense = _dense_markers(markers, take_dir, cast)
    flags: list[str] = []
    redo: list[str] = []
    motion = _motion_claps(take_dir, cast, dense, sync, expected_claps, min_claps, flags, redo)
    audio, first = _clap_audio(take_dir, motion.samples, sync.rate)
    mics: dict[str, dict] = {}
    per_mic: dict[str, np.ndarray] = {}
    for p, col in cast.mic_channels.items():
        mic_at = _mic_at_impacts(take_dir, p, col, audio, dense[p], motion.frames, mic_positions, head_markers,
                                 mic_offset_m)
        dist = np.linalg.norm(motion.contact - mic_at, axis=1)
        got = clap_offsets(audio[:, int(col)], sync.rate, motion.samples - first, dist, speed_of_sound=speed_of_sound,
                           **(onset_options or {}))
        mics[p] = _mic_summary(got, int(col), first)
        per_mic[p] = got.offsets_s
        want = expected_claps if expected_claps is not None else len(motion.frames)
        if got.found < min_claps:
            flags.append(f"too_few_claps: found {got.found} of {want} claps in {p}'s headset (input {int(col) + 1})")
            redo.append(f"clap louder, hands in view, and check {p}'s headset (input {int(col) + 1}), "
                        f"then redo the clap step")
    all_offsets = np.concatenate([v[np.isfinite(v)] for v in per_mic.values()]) if per_mic else np.zeros(0)
    enough = not any(f.startswith("too_few_claps") for f in flags)
    mean = spread = worst = None
    if enough and len(all_offsets):
        mean, spread, worst = _judge_offsets(all_offsets, per_mic, sync, flags, redo)
    if sync.map.verdict != "locked":
        flags.append(f"not_locked: the sync map's verdict is {sync.map.verdict!r} ({sync.map.method})")
    return ClapReport(
        take=str(take_dir), fps=sync.fps, sample_rate=sync.rate, sync_verdict=sync.map.verdict,
        claps=int(len(motion.frames)), expected=expected_claps, impacts_frame=[float(v) for v in motion.frames],
        impacts_sample=[float(v) if np.isfinite(v) else None for v in motion.samples], mics=mics,
        offsets_ms=[round(float(v) * 1e3, 4) for v in all_offsets], mean_offset_ms=_ms(mean), spread_ms=_ms(spread),
        max_abs_offset_ms=_ms(worst), flags=flags, redo=list(dict.fromkeys(redo)),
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
            raise ClapCheckError(f"{take_dir}: no usable sync map ({exc})",
                                 "finalize the take (rig take finalize), then check again") from None
        fps, rate = float(sm.fps), int(sm.sample_rate)
        tol = 0.25 / fps if sync_tolerance_s is None else float(sync_tolerance_s)
        ok = np.isfinite(sm.audio_sample)
        fn_map, pos_map = sm.frame_number[ok].astype(float), sm.audio_sample[ok].astype(float)
        if len(fn_map) < 2 or np.any(np.diff(fn_map) <= 0):
            problem = "no audio positions" if len(fn_map) < 2 else "several mocap runs"
            raise ClapCheckError(f"{take_dir}: the sync map has {problem}",
                                 "record the clap step again (Motive must not restart during it)")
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
            raise ClapCheckError(f"{take_dir}: no markers of {p} (asset {cast.assets[p]!r}): {exc}",
                                 f"check that {p}'s asset is tracked in Motive, then redo the clap step") from None
    return dense


@dataclass
class _MotionClaps:
    """Every clapper's impacts in time order: frame positions, contact points (k, 3), audio sample positions."""

    frames: np.ndarray
    contact: np.ndarray
    samples: np.ndarray  # NaN: outside the sync map's audio


def _motion_claps(take_dir: Path, cast: _Cast, dense: dict[str, tuple], sync: _ClapSync, expected_claps: int | None,
                  min_claps: int, flags: list[str], redo: list[str]) -> _MotionClaps:
    """The impacts of every clapper's hands, put on the audio axis; a clapper with too few adds a flag."""
    frames_all, points = [], []
    for p in cast.clappers:
        fn, pos, names = dense[p]
        left, right = cast.hands[p]
        L = _centroid(pos, _columns(names, left, p, take_dir))
        R = _centroid(pos, _columns(names, right, p, take_dir))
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


def _mic_at_impacts(take_dir: Path, p: str, col: int, audio: np.ndarray, dense: tuple, impact_frames: np.ndarray,
                    mic_positions, head_markers: Sequence[str], mic_offset_m) -> np.ndarray:
    """(k, 3) where ``p``'s headset mic is at each impact (given, or on the head markers)."""
    if not 0 <= int(col) < audio.shape[1]:
        raise ClapCheckError(f"{take_dir}: {p}'s headset is column {col}, the audio has {audio.shape[1]}",
                             "check the audio channel configuration, then redo the clap step")
    fn, pos, names = dense
    if mic_positions is not None and p in mic_positions:
        given = mic_positions[p]
        mic = np.asarray(given(names, pos) if callable(given) else given, float)
    else:
        cols = _columns(names, head_markers, p, take_dir)
        with np.errstate(invalid="ignore"):
            mic = head_mic(pos[:, cols[0]], pos[:, cols[1]], pos[:, cols[2]], mic_offset_m)
    return _interp_rows(fn.astype(float), mic, impact_frames) if len(impact_frames) else np.zeros((0, 3))


def _mic_summary(got: MicClaps, col: int, first: int) -> dict:
    """One headset's entry of :attr:`ClapReport.mics` (onsets on the take's sample axis)."""
    return {
        "channel": col, "found": got.found, "detected": got.detected,
        "onsets": [None if not np.isfinite(v) else float(v + first) for v in got.onset_samples],
        "travel_ms": [round(float(v) * 1e3, 4) for v in got.travel_s],
        "offsets_ms": [None if not np.isfinite(v) else round(float(v) * 1e3, 4) for v in got.offsets_s],
    }


def _judge_offsets(all_offsets: np.ndarray, per_mic: dict[str, np.ndarray], sync: _ClapSync, flags: list[str],
                   redo: list[str]) -> tuple[float, float, float]:
    """``(mean, spread, worst)`` of the offsets (s), flagging what is beyond a frame or the tolerance."""
    tol = sync.tolerance_s
    mean, spread = float(np.mean(all_offsets)), float(np.std(all_offsets, ddof=1)) if len(all_offsets) > 1 else 0.0
    worst = float(np.max(np.abs(all_offsets)))
    period = 1.0 / sync.fps
    if worst > period:
        flags.append(f"exceeds_frame: an offset of {worst * 1e3:.2f} ms exceeds one frame ({period * 1e3:.2f} ms)")
    if abs(mean) > tol:
        flags.append(f"disagrees_with_sync: the mean offset {mean * 1e3:+.2f} ms is beyond ±{tol * 1e3:.2f} ms: "
                     f"the sync map ({sync.map.method}, {sync.map.verdict}) is wrong or the audio path has an "
                     f"unaccounted latency")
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
                flags.append(f"mics_disagree: the headsets' offsets for one clap differ by up to {gap * 1e3:.2f} ms: "
                             f"a wrong mic position, or swapped channels")
                redo.append("run the audio channel check (swapped headsets?), then redo the clap step")
    return mean, spread, worst
