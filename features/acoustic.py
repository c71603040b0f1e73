"""eGeMAPS low-level descriptors of each headset, at the mocap frames of a take's sync map.

::

    from rig.take.aligned import open_aligned
    from features.acoustic import acoustic_features

    take = open_aligned("takes/S01/conversation1-talk-pair")
    voice = acoustic_features(take, "P01")            # backend="auto": openSMILE if installed
    voice.names                                       # LLD_NAMES
    voice["loudness"], voice["f0_semitone"]           # (n_rows,) float64, one per sync-map row
    voice.rows                                        # the sync-map rows (all of them, in order)
    alice = take.motion("P01")
    voice.values[alice.rows]                          # the features of alice's own frames

    # any signal, any frame centres (fractional sample positions; NaN: no audio there)
    from features.acoustic import frame_features
    f = frame_features(x, 48_000, 123.4 + np.arange(900) * 1600 / 3, backend="numpy")

Columns (:data:`LLD_NAMES`) and the eGeMAPSv02 LLDs they are (openSMILE column in brackets):

``loudness`` [``Loudness_sma3``]
    26 mel bands (20–8000 Hz, power spectrum of a 20 ms Hamming frame, FFT zero-padded to the
    next power of two), times Hermansky's equal-loudness curve at each band centre, to the
    power 0.33, mean over the bands.
``alpha_ratio`` [``alphaRatio_sma3``]
    ``10·log10(ΣP[1–5 kHz] / ΣP[0–1 kHz])`` on the same spectrum; the DC bin is in the low band
    (0 for an all-zero frame, as openSMILE).
``hammarberg`` [``hammarbergIndex_sma3``]
    ``10·log10(max P[0–2 kHz) / max P[2–5 kHz])``.
``f0_semitone`` [``F0semitoneFrom27.5Hz_sma3nz``]
    ``12·log2(F0/27.5 Hz)``; **0 where unvoiced** (openSMILE's convention).
``voiced``
    1.0 where ``f0_semitone > 0``, else 0.0 (no openSMILE column: derived from F0).
``hnr_db`` [``HNRdBACF_sma3nz``], ``jitter`` [``jitterLocal_sma3nz``], ``shimmer_db`` [``shimmerLocaldB_sma3nz``]
    from openSMILE only: **NaN columns from the numpy backend**. 0 where openSMILE calls the
    frame unvoiced.

A row is NaN throughout where its frame has no audio (``audio_sample`` NaN, or outside the signal).

Timing: every value describes the instant of its frame's ``audio_sample``, the sync map's
fractional sample position of that frame's mid-exposure — counted, not a rounded hop (at
48 kHz / 90 fps a frame is 533.33 samples; rounding that hop drifts 0.38 s in 10 minutes).

Backends:

``numpy`` (:data:`NUMPY_LLDS`)
    Written to openSMILE's definitions (``shared/reference/dataset-format.md`` §3): a 20 ms
    frame *centred* on each position for the spectral LLDs; F0 from the normalised
    autocorrelation of a 60 ms Gaussian (σ = 0.4) frame, corrected by the window's own
    autocorrelation, 55–1000 Hz, parabolic peak interpolation, an octave cost of
    :data:`OCTAVE_COST` per octave of lag (which stops the window correction from
    preferring 2·T), voiced when the peak is ≥ :data:`VOICING_THRESHOLD` and the frame's rms
    ≥ 0.001 (openSMILE's energy gate). The pitch runs on the signal decimated to ~8 kHz
    (the F0 range needs no more, and it is what makes the path fast); the energy gate
    therefore sees the signal below ~3 kHz only. This is a stand-in for openSMILE's
    subharmonic summation + Viterbi smoothing: expect F0 within a few hundredths of a
    semitone where both call a frame voiced, and ~95–99 % voicing agreement on clean speech.
    Vectorised (strided frames, batched ``scipy.fft``), ≥ 500× real time per headset on one
    core at 48 kHz / 90 fps (``bench/features.py``).
``opensmile``
    ``opensmile.Smile(eGeMAPSv02, LowLevelDescriptors)`` on the whole headset signal at its
    own rate (openSMILE handles 48 kHz: 10 ms = 480 samples, no rounding), then each LLD
    resampled to the frame positions. openSMILE frames are LEFT-aligned: row ``k`` of the
    20 ms group (loudness, alpha ratio, Hammarberg) spans ``[k·10 ms, k·10 ms + 20 ms)`` and so
    describes ``k·10 ms + 10 ms``; the 60 ms group (F0, HNR, jitter, shimmer) describes
    ``k·10 ms + 30 ms``. Each group is shifted by its own half frame (exactly
    ``(frame_samples − 1)/2``: the centre of the frame's samples) before interpolating;
    without the shift, loudness r against the numpy path drops from 0.998 to 0.97 and voicing
    agreement from 96 % to 85 % (simulated speech, ``bench/features.py``). The ``*_sma3nz``
    (voiced-only) columns are interpolated only between two voiced rows, else take the
    nearer row (0 if that one is unvoiced), so no value is ever averaged with an unvoiced 0.
    openSMILE's rows stop where its 60 ms frame no longer fits, so the last ~40 ms of a signal
    have no 20 ms-group row: frames there are NaN in that group (about 3 frames at a take's end).
    At openSMILE's own frame centres the numpy path reproduces its loudness, alpha ratio and
    Hammarberg with r > 0.99999; at 90 fps the two agree to r ≈ 0.998, the rest being the
    interpolation of openSMILE's 10 ms rows. Roughly 50× slower than the numpy path.
``auto``
    ``opensmile`` if it can be imported, else ``numpy`` (logged at INFO).

Smoothing (``sma3``): eGeMAPS averages each LLD over three 10 ms-spaced frames. The numpy path
does the same around each position (``p − 10 ms``, ``p``, ``p + 10 ms``); the outer two are
interpolated between neighbouring frames when those are at most 15 ms apart (mocap at ≥ 67 fps,
no gap), else computed at exactly ``p ± 10 ms``. For ``f0_semitone`` (``sma3nz``) unvoiced
values take no part, and an unvoiced frame stays 0. Neighbours outside the signal are left
out (openSMILE's edge behaviour).

A take's audio is read as the sync map counts it: the concatenation of its audio files
(:meth:`rig.take.aligned.AlignedTake.audio`), so a frame next to an audio restart has a
window across the join, as openSMILE would have.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import scipy.fft as sfft
import scipy.signal as ssig
from numpy.lib.stride_tricks import sliding_window_view

from .errors import FeaturesError

if TYPE_CHECKING:  # only for annotations: features reads takes through rig.take
    from rig.take.aligned import AlignedTake

__all__ = [
    "LLD_NAMES",
    "NUMPY_LLDS",
    "OPENSMILE_COLUMNS",
    "BACKENDS",
    "AcousticFeatures",
    "FeatureError",
    "frame_features",
    "acoustic_features",
    "opensmile_available",
]

log = logging.getLogger(__name__)

LLD_NAMES = ("loudness", "alpha_ratio", "hammarberg", "f0_semitone", "voiced", "hnr_db", "jitter", "shimmer_db")
NUMPY_LLDS = ("loudness", "alpha_ratio", "hammarberg", "f0_semitone", "voiced")
BACKENDS = ("numpy", "opensmile", "auto")

#: Our name -> the eGeMAPSv02 LLD column (``voiced`` is derived: ``F0semitoneFrom27.5Hz_sma3nz > 0``).
OPENSMILE_COLUMNS = {
    "loudness": "Loudness_sma3",
    "alpha_ratio": "alphaRatio_sma3",
    "hammarberg": "hammarbergIndex_sma3",
    "f0_semitone": "F0semitoneFrom27.5Hz_sma3nz",
    "hnr_db": "HNRdBACF_sma3nz",
    "jitter": "jitterLocal_sma3nz",
    "shimmer_db": "shimmerLocaldB_sma3nz",
}

#: Frame length (s) of each openSMILE LLD group: the rows' left-alignment shift is half of it.
FRAME_S = {
    "loudness": 0.020,
    "alpha_ratio": 0.020,
    "hammarberg": 0.020,
    "f0_semitone": 0.060,
    "hnr_db": 0.060,
    "jitter": 0.060,
    "shimmer_db": 0.060,
}
HOP_S = 0.010  # openSMILE's frame step, and the spacing of the sma3 neighbours
VOICED_ONLY = frozenset(("f0_semitone", "hnr_db", "jitter", "shimmer_db"))  # the *_sma3nz columns

F0_MIN_HZ, F0_MAX_HZ = 55.0, 1000.0
VOICING_THRESHOLD = 0.5
OCTAVE_COST = 0.04
ENERGY_GATE_RMS = 0.001  # openSMILE's gemapsv01b_volmerge threshold on the 60 ms rms
PITCH_RATE_HZ = 8000.0  # the numpy path's pitch analysis rate (decimated)
_MEL_FLOOR = 9.3e-10  # cPlp's melfloor
_SPEC_FLOOR = 1e-10
_CHUNK = 512  # frames per batch: the working set stays in cache (512 × 1024 float32 = 2 MB): 1.6× faster than 4096
_NEIGHBOUR_GAP = 1.5  # sma3 neighbours are interpolated across at most this many hops


class FeatureError(FeaturesError, ValueError):
    """Features cannot be computed (no audio in the take, no such participant, a bad backend)."""


@dataclass
class AcousticFeatures:
    """Per-frame LLDs: ``values[i, j]`` is LLD ``names[j]`` at sync-map row ``rows[i]``.

    ``positions`` are the fractional audio sample positions the values describe (the sync
    map's ``audio_sample`` of each row). ``fps`` is NaN for :func:`frame_features` results
    (they know positions, not frames).
    """

    names: tuple[str, ...]
    values: np.ndarray  # (n_rows, k) float64, NaN where a frame has no audio
    rows: np.ndarray  # (n_rows,) int64 sync-map rows
    backend: str
    sample_rate: int
    fps: float
    positions: np.ndarray | None = None  # (n_rows,) float64 audio sample positions
    who: str | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"no LLD {name!r}; the columns are {', '.join(self.names)}") from None

    def __len__(self) -> int:
        return len(self.rows)


# ---------------------------------------------------------------------------------------- public API


def opensmile_available() -> bool:
    """Whether the ``opensmile`` package can be imported."""
    return importlib.util.find_spec("opensmile") is not None


def backend_version(backend: str) -> str | None:
    """The version of what computes ``backend``'s features: the opensmile package's, or numpy's for the numpy path.

    ::

        >>> backend_version("numpy") == np.__version__
        True
    """
    from importlib.metadata import PackageNotFoundError, version

    package = {"opensmile": "opensmile", "numpy": "numpy"}.get(backend)
    if package is None:
        return None
    try:
        return version(package)
    except PackageNotFoundError:
        return None


def frame_features(
    signal: np.ndarray, sample_rate: int, positions: np.ndarray, *, backend: str = "numpy"
) -> AcousticFeatures:
    """The LLDs of ``signal`` (mono) at ``positions``: fractional sample centres, NaN → NaN row.

    ``rows`` of the result are ``0..len(positions)-1`` and ``fps`` is NaN.
    """
    backend = _resolve_backend(backend)
    x = np.ascontiguousarray(np.asarray(signal, dtype=np.float32).reshape(-1))
    sample_rate = int(sample_rate)
    if sample_rate < 8000:
        raise FeatureError(f"sample rate {sample_rate} Hz is too low for eGeMAPS (it needs 8 kHz or more)")
    pos = np.asarray(positions, dtype=np.float64).reshape(-1)
    values = np.full((len(pos), len(LLD_NAMES)), np.nan)
    ok = np.isfinite(pos) & (pos >= 0) & (pos <= len(x) - 1)
    started = time.perf_counter()
    if ok.any():
        compute = _numpy_llds if backend == "numpy" else _opensmile_llds
        values[ok] = compute(x, sample_rate, pos[ok])
    log.debug(
        "%s LLDs of %.1f s of audio at %d positions in %.2f s",
        backend,
        len(x) / sample_rate,
        int(ok.sum()),
        time.perf_counter() - started,
    )
    rows = np.arange(len(pos), dtype=np.int64)
    return AcousticFeatures(LLD_NAMES, values, rows, backend, sample_rate, float("nan"), pos.copy())


def acoustic_features(take: "AlignedTake", who: str, *, backend: str = "auto") -> AcousticFeatures:
    """The LLDs of ``who``'s headset at every sync-map row of ``take`` (see the module docstring)."""
    name = _take_name(take)
    if not take.has_audio:
        raise FeatureError(f"take {name} ({take.path}) has no audio: no acoustic features for {who!r}")
    try:
        signal = take.audio(who)
    except KeyError as exc:
        raise FeatureError(
            f"take {name}: no headset for participant {who!r}: {exc.args[0] if exc.args else exc}"
        ) from None
    positions = np.asarray(take.sync.audio_sample, dtype=np.float64)
    if not np.isfinite(positions).any():
        raise FeatureError(
            f"take {name}: no mocap frame has an audio position, so {who!r} has no features at the frames"
        )
    features = frame_features(signal, take.sample_rate, positions, backend=backend)
    log.info(
        "take %s, %s: %s LLDs at %d frames (%d without audio)",
        name,
        who,
        features.backend,
        len(positions),
        int(np.isnan(features["loudness"]).sum()),
    )
    return replace(features, rows=np.arange(len(positions), dtype=np.int64), fps=float(take.fps), who=who)


def _take_name(take: "AlignedTake") -> str:
    m = take.manifest or {}
    if m.get("session") and m.get("take"):
        return f"{m['session']}/{m['take']}"
    return str(take.path)


def _resolve_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise FeatureError(f"backend {backend!r} is not one of {', '.join(BACKENDS)}")
    if backend == "auto":
        if opensmile_available():
            return "opensmile"
        log.info("opensmile is not installed: using the numpy backend (HNR, jitter and shimmer will be NaN)")
        return "numpy"
    if backend == "opensmile" and not opensmile_available():
        raise FeatureError("backend 'opensmile' needs the opensmile package (pip install opensmile)")
    return backend


# ---------------------------------------------------------------------------------------- numpy path


def _numpy_llds(x: np.ndarray, sr: int, pos: np.ndarray) -> np.ndarray:
    """(n, len(LLD_NAMES)) for positions all inside the signal."""
    analyser = _Analyser(x, sr)
    raw = analyser.raw(pos)
    hop = float(_samples(HOP_S, sr))  # the neighbours' spacing, as openSMILE's whole-sample step
    smooth = _sma3(pos, raw, hop, analyser.raw, voiced_only=(False, False, False, True), limits=(0.0, len(x) - 1.0))
    out = np.full((len(pos), len(LLD_NAMES)), np.nan)
    out[:, :4] = smooth
    out[:, 4] = smooth[:, 3] > 0
    return out


@functools.lru_cache(maxsize=8)
def _spectral_plan(sr: int) -> dict[str, Any]:
    n = _samples(0.020, sr)
    nfft = 1 << (n - 1).bit_length()  # openSMILE zero-pads to the next power of two
    df = sr / nfft
    k5000 = min(int(np.floor(5000.0 / df + 1e-9)), nfft // 2)  # last bin at or below 5 kHz
    n_lo, n_hi = int(round(20.0 / df)), int(round(_mel_top(sr) / df))
    kmax = min(max(k5000, n_hi) + 1, nfft // 2 + 1)
    freqs = np.arange(kmax) * df
    return {
        "n": n,
        "nfft": nfft,
        "kmax": kmax,
        "window": (0.54 - 0.46 * np.cos(2 * np.pi * np.arange(n) / (n - 1))).astype(np.float32),
        "mel": _mel_filters(freqs, n_lo, n_hi, _mel_top(sr)).astype(np.float32),
        "alpha_low": int(np.sum(freqs < 1000.0)),
        "k5000": k5000,
        "ham_split": int(np.sum(freqs < 2000.0)),
    }


def _hz_to_mel(f):
    return 1127.0 * np.log(1.0 + np.asarray(f, dtype=np.float64) / 700.0)


def _mel_top(sr: int) -> float:
    """cMelspec's upper edge: 8 kHz, or Nyquist below 16 kHz."""
    return min(8000.0, sr / 2)


def _mel_filters(freqs: np.ndarray, n_lo: int, n_hi: int, top_hz: float, bands: int = 26) -> np.ndarray:
    """cMelspec's triangular filters (peak 1, unnormalised) on bins ``n_lo+1 .. n_hi-1``."""
    lo, hi = _hz_to_mel(20.0), _hz_to_mel(top_hz)
    centres = lo + np.arange(bands + 2) * (hi - lo) / (bands + 1)
    weights = np.zeros((len(freqs), bands))
    for b in range(n_lo + 1, min(n_hi, len(freqs))):
        m = _hz_to_mel(freqs[b])
        j = int(np.searchsorted(centres, m))  # centres[j-1] < m <= centres[j]
        a = (centres[j] - m) / (centres[j] - centres[j - 1])
        if j >= 2:
            weights[b, j - 2] += a  # falling slope of the band centred at centres[j-1]
        if j - 1 < bands:
            weights[b, j - 1] += 1.0 - a  # rising slope of the band centred at centres[j]
    return weights


def _equal_loudness(f: np.ndarray) -> np.ndarray:
    """openSMILE's ``smileDsp_equalLoudnessWeight`` (Hermansky 1990, scaled to a maximum of 1)."""
    w = 2.0 * np.pi * np.asarray(f, dtype=np.float64)
    w2 = w * w
    c = w2 + 6.3e6
    return 1e32 * ((w2 + 56.8e6) * w2 * w2) / (c * c * (w2 + 0.38e9) * (w2 * w2 * w2 * w + 1.7e31))


@functools.lru_cache(maxsize=8)
def _band_loudness_weights(sr: int) -> np.ndarray:
    """cPlp's equal-loudness weight at each mel band's centre."""
    lo, hi = _hz_to_mel(20.0), _hz_to_mel(_mel_top(sr))
    centres_mel = lo + np.arange(1, 27) * (hi - lo) / 27
    return _equal_loudness(700.0 * (np.exp(centres_mel / 1127.0) - 1.0))


@functools.lru_cache(maxsize=8)
def _pitch_plan(sr: int) -> dict[str, Any]:
    q = max(1, int(round(sr / PITCH_RATE_HZ)))
    rate = sr / q
    n = int(round(0.060 * rate))
    lag_min, lag_max = int(np.floor(rate / F0_MAX_HZ)), int(np.ceil(rate / F0_MIN_HZ))
    nfft = sfft.next_fast_len(n + lag_max + 2, real=True)
    idx = np.arange(n)
    window = np.exp(-0.5 * ((idx - (n - 1) / 2) / (0.4 * (n - 1) / 2)) ** 2)  # openSMILE's gauss, sigma 0.4
    wacf = sfft.irfft(np.abs(sfft.rfft(window, nfft)) ** 2, nfft)[: lag_max + 2]
    lags = np.arange(lag_min, lag_max + 1)
    return {
        "q": q,
        "rate": rate,
        "n": n,
        "nfft": nfft,
        "lag_min": lag_min,
        "lag_max": lag_max,
        "window": window.astype(np.float32),
        "wacf": (wacf / wacf[0]).astype(np.float32),
        "cost": (OCTAVE_COST * np.log2(lags / lag_min)).astype(np.float32),
        "fir": ssig.firwin(6 * q, 0.8 / q).astype(np.float32) if q > 1 else None,
    }


class _Analyser:
    """One signal, ready for LLDs at any positions (the decimated copy for pitch is made once)."""

    def __init__(self, x: np.ndarray, sr: int) -> None:
        self.x, self.sr = x, sr
        self.spec = _spectral_plan(sr)
        self.pitch = _pitch_plan(sr)
        self.loud_w = _band_loudness_weights(sr)
        q = self.pitch["q"]
        self.low = x if q == 1 else ssig.resample_poly(x, 1, q, window=self.pitch["fir"]).astype(np.float32)

    def raw(self, pos: np.ndarray) -> np.ndarray:
        """(n, 4): loudness, alpha ratio, Hammarberg, F0 semitones (0 unvoiced), unsmoothed, at ``pos``."""
        out = np.empty((len(pos), 4))
        for a in range(0, len(pos), _CHUNK):
            p = pos[a : a + _CHUNK]
            out[a : a + len(p), :3] = self._spectral(p)
            out[a : a + len(p), 3] = self._f0(p)
        return out

    def _spectral(self, pos: np.ndarray) -> np.ndarray:
        s = self.spec
        frames = _windowed_frames(self.x, _starts(pos, s["n"]), s["window"], s["nfft"])
        spectrum = sfft.rfft(frames, axis=1, overwrite_x=True)[:, : s["kmax"]]
        power = spectrum.real**2 + spectrum.imag**2
        bands = np.maximum((power @ s["mel"]).astype(np.float64), _MEL_FLOOR) * self.loud_w
        loudness = np.mean(bands**0.33, axis=1)
        k1, k5, k2 = s["alpha_low"], s["k5000"], s["ham_split"]
        low = power[:, :k1].sum(axis=1, dtype=np.float64)
        high = power[:, k1 : k5 + 1].sum(axis=1, dtype=np.float64)
        peak_low = power[:, :k2].max(axis=1).astype(np.float64)
        peak_high = power[:, k2 : k5 + 1].max(axis=1).astype(np.float64)
        return np.column_stack([loudness, _db_ratio(high, low), _db_ratio(peak_low, peak_high)])

    def _f0(self, pos: np.ndarray) -> np.ndarray:
        p = self.pitch
        frames = _windowed_frames(self.low, _starts(pos / p["q"], p["n"]), p["window"], p["nfft"])
        spectrum = sfft.rfft(frames, axis=1, overwrite_x=True)
        acf = sfft.irfft(spectrum.real**2 + spectrum.imag**2, p["nfft"], axis=1)[:, : p["lag_max"] + 2]
        energy = acf[:, 0].astype(np.float64)
        r = acf / np.maximum(acf[:, :1], 1e-30) / p["wacf"]
        lo, hi = p["lag_min"], p["lag_max"]
        best = np.argmax(r[:, lo : hi + 1] - p["cost"], axis=1) + lo
        rows = np.arange(len(best))
        ym, y0, yp = (r[rows, best + d].astype(np.float64) for d in (-1, 0, 1))
        curvature = ym - 2.0 * y0 + yp
        shift = np.where(curvature < 0, 0.5 * (ym - yp) / np.where(curvature < 0, curvature, -1.0), 0.0)
        peak = y0 - 0.25 * (ym - yp) * shift
        local_max = (best > lo) & (best < hi) & (y0 >= ym) & (y0 >= yp)
        rms = np.sqrt(energy / p["n"])
        voiced = local_max & (peak >= VOICING_THRESHOLD) & (rms >= ENERGY_GATE_RMS)
        f0 = p["rate"] / (best + shift)
        return np.where(voiced, 12.0 * np.log2(np.maximum(f0, 29.136) / 27.5), 0.0)


def _db_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """openSMILE's 10·log10(num/den) with its guards: 0 when den is 0, the spectral floor for num."""
    with np.errstate(divide="ignore", invalid="ignore"):
        value = 10.0 * np.log10(np.maximum(num, _SPEC_FLOOR) / den)
    return np.where(den > 0, value, 0.0)


def _starts(pos: np.ndarray, n: int) -> np.ndarray:
    """First sample of an ``n``-sample frame whose centre ``start + (n-1)/2`` is nearest ``pos``."""
    return np.floor(pos - (n - 1) / 2 + 0.5).astype(np.int64)


def _windowed_frames(x: np.ndarray, starts: np.ndarray, window: np.ndarray, width: int) -> np.ndarray:
    """``x[s : s + n] · window`` per start (zeros beyond the signal), padded to ``width``: (starts, width) float32.

    Built in the FFT's own buffer, so the FFT needs no padding copy.
    """
    n = len(window)
    out = np.zeros((len(starts), width), dtype=np.float32)
    inside = (starts >= 0) & (starts <= len(x) - n)
    if inside.all():
        np.multiply(sliding_window_view(x, n)[starts], window, out=out[:, :n])
    elif inside.any():
        out[inside, :n] = sliding_window_view(x, n)[starts[inside]] * window
    for i in np.flatnonzero(~inside):
        a, b = max(starts[i], 0), min(starts[i] + n, len(x))
        if b > a:
            out[i, a - starts[i] : b - starts[i]] = x[a:b] * window[a - starts[i] : b - starts[i]]
    return out


# ---------------------------------------------------------------------------------------- smoothing & resampling


def _interpolate(
    src_pos: np.ndarray, src: np.ndarray, dst_pos: np.ndarray, *, voiced_only: bool, max_gap: float, reach: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of ``src`` (at increasing ``src_pos``) at ``dst_pos``, and where it was possible.

    Possible: two source points bracket the position at most ``max_gap`` apart, or one lies within
    ``reach``. ``voiced_only``: 0 means "unvoiced" and is never averaged: between a voiced and an
    unvoiced point the nearer one is taken (so a position nearest an unvoiced point is 0).
    """
    n = len(src_pos)
    right = np.searchsorted(src_pos, dst_pos, side="right")
    left = right - 1
    lc, rc = np.clip(left, 0, n - 1), np.clip(right, 0, n - 1)
    pl, pr = src_pos[lc], src_pos[rc]
    vl, vr = src[lc], src[rc]
    exact = (left >= 0) & (pl == dst_pos)
    bracket = (left >= 0) & (right < n) & (pr - pl <= max_gap)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(bracket, (dst_pos - pl) / (pr - pl), 0.0)
    value = vl + w * (vr - vl)
    if voiced_only:
        near = np.where(w <= 0.5, vl, vr)
        value = np.where((vl != 0) & (vr != 0), value, near)
    # past either end, or across a gap: the nearest point if within reach
    dl = np.where(left >= 0, dst_pos - pl, np.inf)
    dr = np.where(right < n, pr - dst_pos, np.inf)
    nearest = np.where(dl <= dr, vl, vr)
    close = np.minimum(dl, dr) <= reach
    value = np.where(bracket | exact, value, nearest)
    value = np.where(exact, vl, value)
    return value, bracket | exact | close


def _sma3(
    pos: np.ndarray,
    raw: np.ndarray,
    hop: float,
    evaluate: Callable[[np.ndarray], np.ndarray],
    *,
    voiced_only: tuple[bool, ...],
    limits: tuple[float, float],
) -> np.ndarray:
    """eGeMAPS' 3-frame moving average around each position: at ``p - hop``, ``p``, ``p + hop``.

    The outer values are interpolated between the frames themselves where they are dense
    enough, else computed by ``evaluate`` at exactly ``p ± hop``. Columns flagged
    ``voiced_only`` average their non-zero values only and stay 0 where the centre is 0.
    """
    order = np.argsort(pos, kind="stable")
    p, r = pos[order], raw[order]
    nz = np.asarray(voiced_only, dtype=bool)
    counts_centre = np.where(nz, r != 0, True)
    total, count = np.where(counts_centre, r, 0.0), counts_centre.astype(np.float64)
    for side in (-hop, hop):
        target = p + side
        inside = (target >= limits[0]) & (target <= limits[1])
        values = np.empty_like(r)
        possible = np.ones(len(p), dtype=bool)
        for j in range(r.shape[1]):
            values[:, j], ok = _interpolate(p, r[:, j], target, voiced_only=bool(nz[j]), max_gap=_NEIGHBOUR_GAP * hop)
            possible &= ok
        need = inside & ~possible
        if need.any():
            values[need] = evaluate(target[need])
        use = inside[:, None] & np.where(nz, values != 0, True)
        total += np.where(use, values, 0.0)
        count += use
    out = total / np.maximum(count, 1.0)
    out[:, nz] = np.where(r[:, nz] != 0, out[:, nz], 0.0)
    smoothed = np.empty_like(out)
    smoothed[order] = out
    return smoothed


# ---------------------------------------------------------------------------------------- openSMILE path


@functools.lru_cache(maxsize=1)
def _smile():
    import opensmile

    return opensmile.Smile(
        feature_set=opensmile.FeatureSet.eGeMAPSv02, feature_level=opensmile.FeatureLevel.LowLevelDescriptors
    )


def opensmile_lld_table(x: np.ndarray, sr: int):
    """openSMILE's eGeMAPSv02 LLD table (a pandas DataFrame indexed by (start, end)) of ``x`` at ``sr``."""
    table = _smile().process_signal(np.asarray(x, dtype=np.float32), sr)
    expected = len(x) // _samples(HOP_S, sr)  # openSMILE rounds its step to whole samples (221 at 22.05 kHz)
    if abs(len(table) - expected) > 8:  # openSMILE ran at another rate than the signal's
        raise FeatureError(f"openSMILE gave {len(table)} rows for {len(x) / sr:.2f} s at {sr} Hz, expected ~{expected}")
    return table


def _samples(seconds: float, sr: int) -> int:
    """A duration in whole samples, rounded as openSMILE's framer does (half away from zero)."""
    return int(np.floor(seconds * sr + 0.5))


def _opensmile_llds(x: np.ndarray, sr: int, pos: np.ndarray, *, align: bool = True) -> np.ndarray:
    started = time.perf_counter()
    table = opensmile_lld_table(x, sr)
    log.debug("openSMILE: %d rows in %.2f s", len(table), time.perf_counter() - started)
    return opensmile_at(table, sr, pos, align=align)


def opensmile_at(table, sr: int, pos: np.ndarray, *, align: bool = True) -> np.ndarray:
    """openSMILE's LLD ``table`` resampled to ``pos`` (sample positions): (n, len(LLD_NAMES)).

    ``align=False`` takes each row as describing its *start* — openSMILE's left-aligned trap,
    kept only to show what the shift is worth.
    """
    # the index is openSMILE's real frame starts (k·221 samples at 22.05 kHz, not k·10 ms): trust it
    starts = np.round(table.index.get_level_values("start").total_seconds().to_numpy() * sr)
    out = np.full((len(pos), len(LLD_NAMES)), np.nan)
    for j, name in enumerate(LLD_NAMES):
        if name == "voiced":
            continue
        frame = _samples(FRAME_S[name], sr)
        src_pos = starts + ((frame - 1) / 2 if align else 0.0)
        src = table[OPENSMILE_COLUMNS[name]].to_numpy(dtype=np.float64)
        values, ok = _interpolate(src_pos, src, pos, voiced_only=name in VOICED_ONLY, max_gap=np.inf, reach=frame / 2)
        out[:, j] = np.where(ok, values, np.nan)
    f0 = out[:, LLD_NAMES.index("f0_semitone")]
    out[:, LLD_NAMES.index("voiced")] = np.where(np.isfinite(f0), f0 > 0, np.nan)
    return out
