"""The paper's captured-data analysis (§3.3) over a session: covariance of arm, hand and voice
features within and across the two people, and the temporal cross-correlation of finger motion
with loudness and pitch.

::

    from features.analysis import analyze_session

    report = analyze_session("takes/S01", "takes/S01/analysis")    # the JSON report, also written there
    report["intra"]["P01"]["group_matrix"]      # (LArm, RArm, LHand, RHand, Pitch, Loudness)²
    report["xcorr"]["P01"]["finger_speed~own_loudness"]["peak_r"]
    report["plots"]                             # PNG files: heatmaps and cross-correlation curves

Takes: every take of the session folder that is ``ready`` or ``recovered``, except the
calibration takes (manifest ``protocol_step`` starting with ``calibration``): the
conversations and retellings. Each take's two participants come from its cast.

Features, per person and mocap frame (:mod:`features.motion`, :mod:`features.acoustic`):

=================================  ========  ===================================================
feature (per side S = L, R)        units     definition
=================================  ========  ===================================================
``S.wrist_height``                 m         the hand joint's world height (Y up)
``S.wrist_speed``                  m/s       speed of the wrist in the Hip's frame (body sway removed)
``S.elbow_flexion``                rad       π − the angle at the elbow between upper arm and forearm
``S.shoulder_elevation``           rad       angle of the upper arm from straight down
``S.<Finger>_flexion``             rad       the paper's "average joint angle per finger": the mean
                                             rotation angle of the finger's three joints
``S.finger_speed``                 rad/s     mean angular speed of the five proximal finger joints
``pitch``                          st        F0 in semitones re 27.5 Hz, voiced frames of the person's
                                             own voice only (their headset the louder of the two:
                                             the other voice leaks into every headset)
``loudness``                       (sone)    eGeMAPS loudness of the person's own headset
=================================  ========  ===================================================

Groups (the cells of the paper's Figure 3a/b): ``LArm`` ``RArm`` (the four arm features of a
side), ``LHand`` ``RHand`` (the five finger flexions and the finger speed), ``Pitch``,
``Loudness``. Matrices are **Pearson correlations** (covariance of the standardised features,
so that metres, radians and semitones compare), over the frames where both features are
defined (pairwise), pooled over the takes; a pair with fewer than :data:`MIN_FRAMES` common
frames is NaN. As in the paper, each group cell holds the pair of member features with the
largest absolute correlation (distinct features inside a diagonal cell); the report keeps its
sign and names the pair. **Intra-person**: one person's features against their own;
**inter-person**: one person's (rows) against the other's (columns), frame by frame on the
shared genlock timeline.

Cross-correlation (the paper's footnote 1): ``ρ_XY(τ) = E[(X_t − μ_X)(Y_{t+τ} − μ_Y)] / (σ_X σ_Y)``
for lags ``τ`` in ±:data:`MAX_LAG_S` in frame steps, each lag's Pearson coefficient over the
frame pairs where both are defined, pooled over takes (no pair spans two takes or a gap: the
frames sit on their genlock grid, missing ones are NaN). ``τ > 0``: the voice comes after the
motion. X is a person's finger speed (``finger_speed``: the mean of the two hands'; also per
hand) or wrist speed; Y is loudness or pitch, of the same person (``own``) or the other
(``other``). Curves are named ``"<motion>~<own|other>_<voice>"``.

Plots (PNG, matplotlib's Agg canvas, no display): ``intra_<P>.png`` and ``inter_<A>_<B>.png``
(the group matrix, annotated, beside the full feature matrix), ``xcorr_<P>.png`` (the curves
against lag).
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from rig.devices.skeleton import FINGERS
from rig.store.atomic import write_text_atomic
from rig.store.layout import take_dirs
from rig.take.aligned import READY_STATES, open_aligned
from rig.take import TakeError, read_manifest

from .kinematics import linear_velocity
from .motion import MotionFeatures, motion_features

__all__ = [
    "FEATURES",
    "GROUPS",
    "MAX_LAG_S",
    "MIN_FRAMES",
    "REPORT_FORMAT",
    "analyze_session",
    "correlation_matrix",
    "cross_correlation",
    "person_features",
    "session_takes",
]

log = logging.getLogger(__name__)

REPORT_FORMAT = "talking-hands-analysis/1"
REPORT_FILE = "report.json"
MAX_LAG_S = 2.0
MIN_FRAMES = 90  # one second at 90 fps: fewer common frames give no coefficient


def _features() -> tuple[list[str], dict[str, list[str]]]:
    names: list[str] = []
    groups: dict[str, list[str]] = {}
    for side in "LR":
        arm = [f"{side}.wrist_height", f"{side}.wrist_speed", f"{side}.elbow_flexion", f"{side}.shoulder_elevation"]
        groups[f"{side}Arm"] = arm
    for side in "LR":
        groups[f"{side}Hand"] = [f"{side}.{f}_flexion" for f in FINGERS] + [f"{side}.finger_speed"]
    groups["Pitch"] = ["pitch"]
    groups["Loudness"] = ["loudness"]
    for members in groups.values():
        names += members
    return names, groups


FEATURES, GROUPS = _features()
UNITS = {
    "wrist_height": "m",
    "wrist_speed": "m/s",
    "elbow_flexion": "rad",
    "shoulder_elevation": "rad",
    "flexion": "rad",
    "finger_speed": "rad/s",
    "pitch": "semitones re 27.5 Hz",
    "loudness": "eGeMAPS loudness",
}
#: cross-correlations: motion signal x voice signal x whose voice
XCORR_MOTION = ("finger_speed", "L.finger_speed", "R.finger_speed", "wrist_speed")
XCORR_VOICE = ("loudness", "pitch")


# --------------------------------------------------------------------------- per-person features


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.arccos(np.clip(c, -1.0, 1.0))


def person_features(mf: MotionFeatures, acoustic: Any | None, other: Any | None = None) -> dict[str, np.ndarray]:
    """The analysis features (module docstring) of one person at their frames: ``{name: (n,)}``.

    ``acoustic``: that person's :class:`features.acoustic.AcousticFeatures` (over every sync-map
    row), or None: pitch and loudness are NaN. ``other``: the other person's, if any: pitch is
    then kept only where this headset is the louder one, so that the other voice leaking into
    this microphone (bleed) does not count as this person's pitch.
    """
    out: dict[str, np.ndarray] = {}
    wp = mf.world_positions
    idx = mf.bone
    down = np.array([0.0, -1.0, 0.0])
    for side in "LR":
        shoulder, elbow, wrist = wp[:, idx(f"{side}UArm")], wp[:, idx(f"{side}FArm")], wp[:, idx(f"{side}Hand")]
        out[f"{side}.wrist_height"] = wrist[:, 1]
        w = mf.wrist_names.index(f"{side}Hand")
        v = linear_velocity(mf.wrist_position[:, w], mf.times, mf.contiguous)
        out[f"{side}.wrist_speed"] = np.linalg.norm(v, axis=-1)
        out[f"{side}.elbow_flexion"] = math.pi - _angle(shoulder - elbow, wrist - elbow)
        out[f"{side}.shoulder_elevation"] = _angle(elbow - shoulder, down)
        angle = np.linalg.norm(mf.finger_rotvec, axis=-1)  # (n, 30)
        speed = np.linalg.norm(mf.finger_angvel, axis=-1)
        for f in FINGERS:
            js = [mf.finger_names.index(f"{side}{f}{j}") for j in (1, 2, 3)]
            out[f"{side}.{f}_flexion"] = angle[:, js].mean(axis=1)
        proximal = [mf.finger_names.index(f"{side}{f}1") for f in FINGERS]
        out[f"{side}.finger_speed"] = speed[:, proximal].mean(axis=1)
    out["finger_speed"] = 0.5 * (out["L.finger_speed"] + out["R.finger_speed"])
    out["wrist_speed"] = 0.5 * (out["L.wrist_speed"] + out["R.wrist_speed"])
    n = len(mf)
    pitch = np.full(n, np.nan)
    loud = np.full(n, np.nan)
    if acoustic is not None:
        rows = mf.rows
        ok = rows >= 0
        f0 = np.asarray(acoustic["f0_semitone"], float)
        lo = np.asarray(acoustic["loudness"], float)
        own = f0 > 0  # unvoiced: no pitch, not 0
        if other is not None:
            with np.errstate(invalid="ignore"):
                own &= ~(np.asarray(other["loudness"], float) >= lo)  # the other voice is louder here: bleed
        pitch[ok] = np.where(own[rows[ok]], f0[rows[ok]], np.nan)
        loud[ok] = lo[rows[ok]]
    out["pitch"] = pitch
    out["loudness"] = loud
    return out


# --------------------------------------------------------------------------- statistics


class _Moments:
    """Pooled pairwise sums for Pearson coefficients over several takes."""

    def __init__(self, shape: tuple[int, ...]):
        self.n = np.zeros(shape)
        self.sx = np.zeros(shape)
        self.sy = np.zeros(shape)
        self.sxx = np.zeros(shape)
        self.syy = np.zeros(shape)
        self.sxy = np.zeros(shape)

    def add(self, at, x: np.ndarray, y: np.ndarray) -> None:
        ok = np.isfinite(x) & np.isfinite(y)
        x, y = x[ok], y[ok]
        self.n[at] += len(x)
        self.sx[at] += x.sum()
        self.sy[at] += y.sum()
        self.sxx[at] += (x * x).sum()
        self.syy[at] += (y * y).sum()
        self.sxy[at] += (x * y).sum()

    def r(self, min_n: int = MIN_FRAMES) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            n = self.n
            cov = self.sxy / n - (self.sx / n) * (self.sy / n)
            vx = self.sxx / n - (self.sx / n) ** 2
            vy = self.syy / n - (self.sy / n) ** 2
            r = cov / np.sqrt(vx * vy)
        r[(n < min_n) | ~(vx > 1e-18) | ~(vy > 1e-18)] = np.nan
        return np.clip(r, -1.0, 1.0)


def _standardised(parts: list[np.ndarray]) -> list[np.ndarray]:
    """Centre and scale each column by its pooled mean and std (keeps the pooled sums well conditioned)."""
    allx = np.concatenate(parts) if parts else np.zeros((0, 0))
    with np.errstate(invalid="ignore"):
        mu = np.nanmean(allx, axis=0) if len(allx) else 0.0
        sd = np.nanstd(allx, axis=0) if len(allx) else 1.0
    sd = np.where(np.isfinite(sd) & (sd > 0), sd, 1.0)
    mu = np.where(np.isfinite(mu), mu, 0.0)
    return [(p - mu) / sd for p in parts]


def correlation_matrix(
    rows: list[np.ndarray], cols: list[np.ndarray] | None = None, min_n: int = MIN_FRAMES
) -> np.ndarray:
    """Pairwise-complete Pearson correlations, pooled over takes: ``rows[t]`` (n_t, F), ``cols[t]`` (n_t, G).

    The result is (F, G).
    """
    same = cols is None
    rows = _standardised(rows)
    cols = rows if same else _standardised(cols)
    F, G = rows[0].shape[1], cols[0].shape[1]
    m = _Moments((F, G))
    for X, Y in zip(rows, cols):
        fx, fy = np.isfinite(X), np.isfinite(Y)
        X0, Y0 = np.where(fx, X, 0.0), np.where(fy, Y, 0.0)
        w = fx.astype(float).T @ fy.astype(float)
        m.n += w
        m.sx += X0.T @ fy
        m.sy += fx.T.astype(float) @ Y0
        m.sxx += (X0 * X0).T @ fy
        m.syy += fx.T.astype(float) @ (Y0 * Y0)
        m.sxy += X0.T @ Y0
    r = m.r(min_n)
    if same:
        np.fill_diagonal(r, np.where(np.isfinite(np.diag(r)), 1.0, np.nan))
    return r


def cross_correlation(
    pairs: Iterable[tuple[np.ndarray, np.ndarray]], max_lag: int, min_n: int = MIN_FRAMES
) -> np.ndarray:
    """ρ(τ) for τ = -max_lag..max_lag frames, pooled over ``(x, y)`` pairs (one per take, NaN = no data).

    ``ρ(τ) = corr(x_t, y_{t+τ})`` over the t where both are finite (each lag its own Pearson).
    """
    lags = np.arange(-max_lag, max_lag + 1)
    pairs = list(pairs)
    xs = _standardised([np.asarray(x, float)[:, None] for x, _ in pairs])
    ys = _standardised([np.asarray(y, float)[:, None] for _, y in pairs])
    m = _Moments((len(lags),))
    for x, y in zip(xs, ys):
        x, y = x[:, 0], y[:, 0]
        n = len(x)
        for i, lag in enumerate(lags):
            if abs(lag) >= n:
                continue
            if lag >= 0:
                m.add(i, x[: n - lag], y[lag:])
            else:
                m.add(i, x[-lag:], y[: n + lag])
    return m.r(min_n)


def _group_matrix(r: np.ndarray, row_names: list[str], col_names: list[str], intra: bool) -> tuple[np.ndarray, list]:
    """Per pair of groups the member pair of largest |r| (signed), and which pair it was."""
    gnames = list(GROUPS)
    out = np.full((len(gnames), len(gnames)), np.nan)
    which: list[list] = [[None] * len(gnames) for _ in gnames]
    ri = {n: i for i, n in enumerate(row_names)}
    ci = {n: i for i, n in enumerate(col_names)}
    for a, ga in enumerate(gnames):
        for b, gb in enumerate(gnames):
            best, pair = np.nan, None
            for fa in GROUPS[ga]:
                for fb in GROUPS[gb]:
                    if intra and fa == fb and len(GROUPS[ga]) > 1:
                        continue  # a feature with itself says nothing
                    v = r[ri[fa], ci[fb]]
                    if np.isfinite(v) and not (np.abs(v) <= np.abs(best)):
                        best, pair = v, [fa, fb]
            out[a, b], which[a][b] = best, pair
    return out, which


# --------------------------------------------------------------------------- the session


def session_takes(session_dir: str | os.PathLike[str]) -> tuple[list[dict], list[dict]]:
    """``(takes, skipped)``: the takes to analyse (``{"take", "path", "kind", "step"}``), the others with the reason."""
    session_dir = Path(session_dir)
    takes, skipped = [], []
    for path in take_dirs(session_dir):
        try:
            manifest = read_manifest(path)
        except TakeError as exc:
            skipped.append({"take": path.name, "reason": str(exc)})
            continue
        step = str(manifest.get("protocol_step") or "")
        if step.lower().startswith("calibration"):
            skipped.append({"take": path.name, "reason": "a calibration take"})
            continue
        if manifest.get("state") not in READY_STATES:
            skipped.append({"take": path.name, "reason": f"state {manifest.get('state')!r}, not ready"})
            continue
        kind = step.split(":", 1)[0].strip() if ":" in step else (step or "unknown")
        takes.append({"take": path.name, "path": path, "kind": kind, "step": step})
    return takes, skipped


def _timeline(times: np.ndarray, fps: float, t0: float) -> np.ndarray:
    """Each frame's index on the take's genlock grid (frames at t0 + k/fps), -1 if its time is unknown."""
    k = np.full(len(times), -1, np.int64)
    ok = np.isfinite(times)
    k[ok] = np.round((times[ok] - t0) * fps).astype(np.int64)
    return k


def _nan_json(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _nan_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return _nan_json(x.tolist())
    if isinstance(x, (float, np.floating)):
        return None if not np.isfinite(x) else round(float(x), 6)
    if isinstance(x, np.integer):
        return int(x)
    return x


def analyze_session(
    session_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    max_lag_s: float = MAX_LAG_S,
    backend: str = "auto",
    profiles: bool = True,
    overwrite: bool = False,
    plots: bool = True,
) -> dict:
    """Run the analysis (module docstring) over a session folder; write ``report.json`` and the PNGs into ``out_dir``.

    ``backend``: the acoustic backend (:func:`features.acoustic.acoustic_features`). ``profiles``:
    use the participants' calibrated skeletons (the analysis features here do not depend on
    them, but the FK warnings do). An existing report is not replaced unless ``overwrite``
    (:class:`FileExistsError`). Returns the report (NaN as ``None``).
    """
    session_dir = Path(session_dir)
    out = Path(out_dir)
    if not session_dir.is_dir():
        raise FileNotFoundError(f"{session_dir}: not a session folder")
    if (out / REPORT_FILE).exists() and not overwrite:
        raise FileExistsError(f"{out / REPORT_FILE} exists: choose another --out (reports are not overwritten)")
    takes, skipped = session_takes(session_dir)
    warnings: list[str] = []
    pooled = _Pooled()
    try:
        from .acoustic import acoustic_features
    except ImportError as exc:  # the analysis still runs, without the voice
        acoustic_features = None
        warnings.append(f"features.acoustic is not available ({exc}): no pitch or loudness")
    for entry in takes:
        take, who = _open_take(entry, pooled, skipped)
        if take is None:
            continue
        row_info = {"take": entry["take"], "kind": entry["kind"], "participants": who, "warnings": list(take.warnings)}
        voices = _voices(take, who, acoustic_features, backend, row_info["warnings"])
        on_grid, length = _take_on_grid(take, who, voices, profiles, pooled.participants, row_info["warnings"])
        row_info["frames"] = int(length)
        row_info["seconds"] = round(length / float(take.fps), 3)
        row_info["acoustic"] = bool(np.isfinite(on_grid[who[0]]["loudness"]).any())
        pooled.take_rows.append(row_info)
        pooled.add(who, on_grid)

    fps = pooled.fps or 90.0
    max_lag = int(round(max_lag_s * fps))
    lags_s = np.arange(-max_lag, max_lag + 1) / fps
    report: dict[str, Any] = {
        "format": REPORT_FORMAT,
        "session": session_dir.name,
        "session_dir": str(session_dir),
        "out_dir": str(out),
        "fps": fps,
        "takes": pooled.take_rows,
        "skipped": skipped,
        "participants": pooled.participants,
        "features": {"names": FEATURES, "groups": GROUPS, "units": UNITS, "statistic": "pearson"},
        "intra": _intra_report(pooled.per_person),
        "inter": _inter_report(pooled.inter),
        "xcorr": {},
        "findings": {},
        "plots": [],
        "warnings": warnings,
    }
    report["xcorr_lags_s"] = lags_s
    report["xcorr"] = _xcorr_report(pooled.xpairs, max_lag, lags_s)
    report["findings"] = _findings(report)
    out.mkdir(parents=True, exist_ok=True)
    if plots:
        report["plots"] = _plots(report, out)
    clean = _nan_json(report)
    write_text_atomic(out / REPORT_FILE, json.dumps(clean, indent=1) + "\n")
    clean["report"] = str(out / REPORT_FILE)
    return clean


class _Pooled:
    """What the analysed takes add up to: the participants in order, a row per take, and the frames to correlate."""

    def __init__(self) -> None:
        self.participants: list[str] = []
        self.take_rows: list[dict] = []
        self.fps: float | None = None  # the first analysed take's; takes at another rate are skipped
        self.per_person: dict[str, list[np.ndarray]] = {}  # intra: the person's feature matrix per take
        self.inter: dict[tuple[str, str], tuple[list[np.ndarray], list[np.ndarray]]] = {}
        self.xpairs: dict[str, dict[str, list]] = {}  # person -> curve name -> [(x, y), ...]

    def add(self, who: list[str], on_grid: dict[str, dict[str, np.ndarray]]) -> None:
        """Add one take's features (each person's, on the take's genlock grid)."""
        for p in who:
            self.per_person.setdefault(p, []).append(np.stack([on_grid[p][f] for f in FEATURES], axis=1))
        if len(who) == 2:
            a, b = who
            key = (a, b) if self.participants.index(a) <= self.participants.index(b) else (b, a)
            xa, xb = self.inter.setdefault(key, ([], []))
            xa.append(np.stack([on_grid[key[0]][f] for f in FEATURES], axis=1))
            xb.append(np.stack([on_grid[key[1]][f] for f in FEATURES], axis=1))
        for p in who:
            others = [q for q in who if q != p]
            curves = self.xpairs.setdefault(p, {})
            for motion in XCORR_MOTION:
                for voice in XCORR_VOICE:
                    curves.setdefault(f"{motion}~own_{voice}", []).append((on_grid[p][motion], on_grid[p][voice]))
                    if others:
                        curves.setdefault(f"{motion}~other_{voice}", []).append(
                            (on_grid[p][motion], on_grid[others[0]][voice])
                        )


def _open_take(entry: dict, pooled: _Pooled, skipped: list[dict]) -> tuple[Any, list[str]]:
    """``(take, participants with motion)``, or ``(None, [])`` with the reason added to ``skipped``."""
    name = entry["take"]
    try:
        take = open_aligned(entry["path"])
    except (TakeError, OSError, ValueError) as exc:
        skipped.append({"take": name, "reason": str(exc)})
        return None, []
    who = [p for p in take.cast if take.cast[p].get("asset") in take.performers]
    if not who:
        skipped.append({"take": name, "reason": "no participant's motion in the take"})
        return None, []
    fps = float(take.fps)
    if pooled.fps is None:
        pooled.fps = fps
    elif abs(fps - pooled.fps) > 1e-6:
        skipped.append({"take": name, "reason": f"recorded at {fps:g} fps, the session's first take at {pooled.fps:g}"})
        return None, []
    return take, who


def _voices(take: Any, who: list[str], acoustic_features: Any, backend: str, warnings: list[str]) -> dict[str, Any]:
    """Each person's acoustic features (None where there are none, with a warning why)."""
    voices: dict[str, Any] = {}
    for p in who:
        voices[p] = None
        if acoustic_features is not None and take.has_audio:
            try:
                voices[p] = acoustic_features(take, p, backend=backend)
            except Exception as exc:  # one bad headset must not lose the motion analysis
                warnings.append(f"{p}: no acoustic features: {exc}")
        elif acoustic_features is not None:
            warnings.append(f"{p}: the take has no audio")
    return voices


def _take_on_grid(
    take: Any, who: list[str], voices: dict[str, Any], profiles: bool, participants: list[str], warnings: list[str]
) -> tuple[dict[str, dict[str, np.ndarray]], int]:
    """``(features, frames)``: every person's features on the take's shared genlock grid (NaN where a frame is missing).

    Adds the take's people to ``participants`` (in order of appearance) and the motion's warnings to ``warnings``.
    """
    fps = float(take.fps)
    feats: dict[str, dict[str, np.ndarray]] = {}
    grid: dict[str, np.ndarray] = {}
    times_all = np.concatenate([take.motion(p).times for p in who])
    t0 = float(np.nanmin(times_all)) if np.isfinite(times_all).any() else 0.0
    length = 0
    for p in who:
        mf = motion_features(take, p, profile=None if profiles else False)
        warnings += mf.warnings
        other = next((voices[q] for q in who if q != p), None)
        k = _timeline(mf.times, fps, t0)
        feats[p], grid[p] = person_features(mf, voices[p], other), k
        length = max(length, int(k.max()) + 1 if len(k) and k.max() >= 0 else 0)
        if p not in participants:
            participants.append(p)
    on_grid: dict[str, dict[str, np.ndarray]] = {}
    for p in who:
        k = grid[p]
        ok = k >= 0
        on_grid[p] = {}
        for fname, values in feats[p].items():
            g = np.full(length, np.nan)
            g[k[ok]] = values[ok]
            on_grid[p][fname] = g
    return on_grid, length


def _intra_report(per_person: dict[str, list[np.ndarray]]) -> dict[str, dict]:
    """Per person: the correlations of their own features, and the group matrix."""
    intra = {}
    for p, mats in per_person.items():
        r = correlation_matrix(mats)
        g, which = _group_matrix(r, FEATURES, FEATURES, intra=True)
        intra[p] = {
            "frames": int(sum(np.isfinite(m[:, 0]).sum() for m in mats)),
            "matrix": r,
            "groups": list(GROUPS),
            "group_matrix": g,
            "group_pairs": which,
        }
    return intra


def _inter_report(inter: dict[tuple[str, str], tuple[list[np.ndarray], list[np.ndarray]]]) -> dict[str, dict]:
    """Per pair ``"A|B"``: A's features (rows) against B's (columns), and the group matrix."""
    report = {}
    for (a, b), (xa, xb) in inter.items():
        r = correlation_matrix(xa, xb)
        g, which = _group_matrix(r, FEATURES, FEATURES, intra=False)
        report[f"{a}|{b}"] = {
            "rows": a,
            "cols": b,
            "matrix": r,
            "groups": list(GROUPS),
            "group_matrix": g,
            "group_pairs": which,
        }
    return report


def _xcorr_report(xpairs: dict[str, dict[str, list]], max_lag: int, lags_s: np.ndarray) -> dict[str, dict]:
    """Per person and curve: ρ(τ), ρ(0) and the peak."""
    report: dict[str, dict] = {}
    for p, curves in xpairs.items():
        report[p] = {}
        for cname, pairs in curves.items():
            rho = cross_correlation(pairs, max_lag)
            entry: dict[str, Any] = {"r": rho, "r_at_0": rho[max_lag]}
            if np.isfinite(rho).any():
                i = int(np.nanargmax(rho))
                entry |= {"peak_r": rho[i], "peak_lag_s": lags_s[i]}
            else:
                entry |= {"peak_r": np.nan, "peak_lag_s": np.nan}
            report[p][cname] = entry
    return report


def _findings(report: dict) -> dict:
    """The headline numbers: wrist-finger coupling and speech-gesture cross-correlation per person."""
    out: dict[str, dict] = {}
    names = FEATURES
    for p, intra in report["intra"].items():
        r = intra["matrix"]
        ix = {n: i for i, n in enumerate(names)}
        finding: dict[str, Any] = {"wrist_finger_r": {}, "hands_r": None}
        for side in "LR":
            finding["wrist_finger_r"][side] = r[ix[f"{side}.wrist_speed"], ix[f"{side}.finger_speed"]]
        finding["hands_r"] = r[ix["L.finger_speed"], ix["R.finger_speed"]]
        g = intra["group_matrix"]
        gi = {n: i for i, n in enumerate(intra["groups"])}
        finding["arm_hand_cells"] = {"LArm~LHand": g[gi["LArm"], gi["LHand"]], "RArm~RHand": g[gi["RArm"], gi["RHand"]]}
        xc = report["xcorr"].get(p, {})
        for voice in XCORR_VOICE:
            own, other = xc.get(f"finger_speed~own_{voice}"), xc.get(f"finger_speed~other_{voice}")
            finding[f"finger_speed~{voice}"] = {
                "own_peak_r": own["peak_r"] if own else np.nan,
                "own_peak_lag_s": own["peak_lag_s"] if own else np.nan,
                "own_r_at_0": own["r_at_0"] if own else np.nan,
                "other_peak_r": other["peak_r"] if other else np.nan,
                "other_peak_lag_s": other["peak_lag_s"] if other else np.nan,
                "other_r_at_0": other["r_at_0"] if other else np.nan,
            }
        out[p] = finding
    return out


# --------------------------------------------------------------------------- plots


def _heatmap(ax, matrix: np.ndarray, rows: list[str], cols: list[str], title: str, annotate: bool) -> Any:
    im = ax.imshow(np.asarray(matrix, float), vmin=-1.0, vmax=1.0, cmap="RdBu_r", interpolation="nearest")
    ax.set_xticks(range(len(cols)))
    ax.set_yticks(range(len(rows)))
    small = 6 if len(cols) > 8 else 9
    ax.set_xticklabels(cols, rotation=90, fontsize=small)
    ax.set_yticklabels(rows, fontsize=small)
    ax.set_title(title, fontsize=10)
    if annotate:
        for i in range(len(rows)):
            for j in range(len(cols)):
                v = matrix[i][j]
                if v is not None and np.isfinite(v):
                    colour = "white" if abs(v) > 0.6 else "black"
                    ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=8, color=colour)
    return im


def _plots(report: dict, out: Path) -> list[str]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    written: list[str] = []

    def save(fig: Figure, name: str) -> None:
        FigureCanvasAgg(fig)
        path = out / name
        fig.savefig(path, dpi=110)
        written.append(name)

    groups = list(GROUPS)
    for p, intra in report["intra"].items():
        fig = Figure(figsize=(16, 7), layout="constrained")
        a1, a2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.6]})
        _heatmap(a1, intra["group_matrix"], groups, groups, f"{p}: intra-person (max |r| per cell)", True)
        im = _heatmap(a2, intra["matrix"], FEATURES, FEATURES, f"{p}: feature correlations", False)
        fig.colorbar(im, ax=[a1, a2], shrink=0.8, label="Pearson r")
        save(fig, f"intra_{p}.png")
    for key, inter in report["inter"].items():
        a, b = inter["rows"], inter["cols"]
        fig = Figure(figsize=(16, 7), layout="constrained")
        a1, a2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.6]})
        _heatmap(
            a1,
            inter["group_matrix"],
            [f"{a}.{g}" for g in groups],
            [f"{b}.{g}" for g in groups],
            f"inter-person {a} (rows) × {b} (cols)",
            True,
        )
        im = _heatmap(a2, inter["matrix"], FEATURES, FEATURES, f"{a} × {b}: feature correlations", False)
        a2.set_ylabel(a)
        a2.set_xlabel(b)
        fig.colorbar(im, ax=[a1, a2], shrink=0.8, label="Pearson r")
        save(fig, f"inter_{a}_{b}.png")
    lags = np.asarray(report["xcorr_lags_s"], float)
    for p, curves in report["xcorr"].items():
        fig = Figure(figsize=(12, 4.8), layout="constrained")
        axes = fig.subplots(1, 2, sharey=True)
        for ax, voice in zip(axes, XCORR_VOICE):
            for motion, style in (("finger_speed", "-"), ("wrist_speed", ":")):
                for whose, color in (("own", "tab:red"), ("other", "tab:blue")):
                    c = curves.get(f"{motion}~{whose}_{voice}")
                    if c is None:
                        continue
                    ax.plot(lags, np.asarray(c["r"], float), style, color=color, label=f"{motion} × {whose} {voice}")
            ax.axvline(0.0, color="grey", lw=0.5)
            ax.axhline(0.0, color="grey", lw=0.5)
            ax.set_xlabel("lag τ (s): the voice after the motion for τ > 0")
            ax.set_title(f"{p}: cross-correlation with {voice}", fontsize=10)
            ax.legend(fontsize=7, loc="upper right")
        axes[0].set_ylabel("Pearson ρ(τ)")
        save(fig, f"xcorr_{p}.png")
    return written
