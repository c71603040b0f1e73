"""The sync map of a take: every mocap frame on the genlock timeline and in the audio file.

The map is what a consumer of a take needs to line audio up with motion::

    >>> sm = SyncMap.load(take_dir)                                   # doctest: +SKIP
    >>> first, stop = sm.audio_range(frame_a, frame_b)                # samples of frames a..b
    >>> row = sm.frame_at_sample(96_000)                              # the frame exposed then
    >>> sm.verdict, sm.method
    ('locked', 'sync_channel')

It is computed by :func:`rig.take.sync.compute_sync_map` from what the
recorders wrote (re-runnable at any time) and stored as ``sync.npz`` (the
per-frame arrays) and ``sync.json`` (the fitted models, residual statistics,
gaps, warnings and the quality verdict).

Per mocap frame (one row per distinct frame received, in take order):

``frame_number``
    as Motive numbered it (numbers start again after a server restart; the
    ``mocap_segment`` column tells the runs apart);
``genlock_time``
    seconds on the reference, origin at the take's first pulse (NaN if unknown);
``audio_sample``
    the fractional sample position of the frame's mid-exposure in the audio
    as recorded: in the **concatenation** of the take's audio files in order,
    ``audio/input.rf64`` then ``audio/segment-1/input.rf64`` ... when the audio
    recorder was restarted (the manifest's ``audio_summary.files`` gives each
    file's ``first_position``; :func:`rig.take.audio_files.read_audio` reads a
    range across them). Samples lost to an overflow or a restart are in no
    file, so positions after one are shifted accordingly (``gaps`` says by how
    many, as measured);
``audio_segment``
    which audio segment the position comes from (-1 when outside the audio).

Verdict and bound: ``verdict`` is ``locked``, ``degraded`` or ``unlocked`` and
``bound_s`` the largest error any mapped frame's ``audio_sample`` may have for the
method that made the map; both are defined in one place, :mod:`rig.take.verdict`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from rig.store.atomic import atomic_file, write_json_atomic
from rig.store.layout import SYNC_ARRAYS, SYNC_MODEL

from .verdict import VERDICTS, bound_s as _bound_s

METHODS = ("sync_channel", "ltc", "pulse_box", "host_clock")
ARRAYS = ("frame_number", "mocap_segment", "genlock_time", "audio_sample", "audio_segment")


@dataclass
class Segment:
    """A stretch of one stream with one clock model.

    ``kind`` is ``"mocap"``, ``"audio"`` or ``"stretch"``; ``first``/``last`` are frame
    rows (mocap) or recorded samples (audio, stretch); ``mode`` is ``"locked"`` (exact
    nominal ratio, phase fitted), ``"unlocked"`` (following the measured edges) or
    ``"host"`` (a fit against host time only). A ``"stretch"`` (mode ``"placed"``) is audio
    with no sample lost, placed on the take's frame grid: ``phase`` is the frame-grid index
    of its first edge; a ``"mocap"`` segment's ``phase`` is frame-grid index − frame number. ``slope_ppm`` is
    the fitted slope against the
    nominal one; ``residual_rms_s``/``residual_max_s`` describe the fit.
    """

    kind: str
    first: int
    last: int
    mode: str
    phase: float | None = None
    slope: float | None = None
    slope_ppm: float | None = None
    residual_rms_s: float | None = None
    residual_max_s: float | None = None
    points: int = 0
    note: str = ""


@dataclass
class SyncMap:
    frame_number: np.ndarray
    mocap_segment: np.ndarray
    genlock_time: np.ndarray
    audio_sample: np.ndarray
    audio_segment: np.ndarray
    fps: float
    sample_rate: int
    method: str
    verdict: str
    segments: list[Segment] = field(default_factory=list)
    gaps: list[dict] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    unobservable_bias_s: float | None = None
    stats: dict = field(default_factory=dict)
    bound_s: float | None = None

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"sync map method {self.method!r} is not one of {METHODS}")
        if self.verdict not in VERDICTS:
            raise ValueError(f"sync map verdict {self.verdict!r} is not one of {VERDICTS}")
        if self.bound_s is None:  # maps written before bounds were stated: the method's
            self.bound_s = _bound_s(self.method, self.sample_rate)
        n = len(self.frame_number)
        for name in ARRAYS:
            if len(getattr(self, name)) != n:
                raise ValueError(f"sync map column {name} has {len(getattr(self, name))} rows, frame_number has {n}")

    # ------------------------------------------------------------------ consumers

    @property
    def samples_per_frame(self) -> float:
        return self.sample_rate / self.fps

    def row_of(self, frame_number: int, mocap_segment: int | None = None) -> int:
        """The row of a frame number (in ``mocap_segment``, or the only run that has it)."""
        rows = np.flatnonzero(self.frame_number == frame_number)
        if mocap_segment is not None:
            rows = rows[self.mocap_segment[rows] == mocap_segment]
        if len(rows) != 1:
            where = "" if mocap_segment is None else f" in mocap segment {mocap_segment}"
            raise KeyError(
                f"frame {frame_number}{where}: "
                f"{'not in the take' if not len(rows) else 'in several runs; give the segment'}"
            )
        return int(rows[0])

    def audio_range(self, first_row: int, last_row: int) -> tuple[int, int]:
        """``(start, stop)`` sample indices (stop exclusive) of the audio that belongs to rows first..last.

        A frame owns the samples from half a frame before its mid-exposure to
        half a frame after, so consecutive frames tile the audio.
        """
        if not 0 <= first_row <= last_row < len(self.frame_number):
            raise IndexError(f"rows {first_row}..{last_row} outside 0..{len(self.frame_number) - 1}")
        a, b = self.audio_sample[first_row], self.audio_sample[last_row]
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ValueError(f"rows {first_row}..{last_row} have no audio position (outside the recording)")
        half = self.samples_per_frame / 2
        return int(np.ceil(a - half)), int(np.ceil(b + half))

    def frame_at_sample(self, sample: float) -> int:
        """The row of the frame whose half-frame window holds ``sample`` (raises if none does)."""
        valid = np.flatnonzero(np.isfinite(self.audio_sample))
        positions = self.audio_sample[valid]
        order = np.argsort(positions, kind="stable")
        i = np.searchsorted(positions[order], sample)
        candidates = [c for c in (i - 1, i) if 0 <= c < len(order)]
        if not candidates:
            raise KeyError(f"sample {sample}: the take has no frames with audio positions")
        best = min(candidates, key=lambda c: abs(positions[order[c]] - sample))
        if abs(positions[order[best]] - sample) > self.samples_per_frame / 2 + 1e-9:
            raise KeyError(f"sample {sample}: no mocap frame within half a frame (a gap in the mocap there)")
        return int(valid[order[best]])

    # ------------------------------------------------------------------ storage

    def save(self, directory: str | Path) -> tuple[Path, Path]:
        """Write ``sync.npz`` and ``sync.json`` into ``directory`` (replacing an older map: it is derived data)."""
        directory = Path(directory)
        npz, js = directory / SYNC_ARRAYS, directory / SYNC_MODEL
        with atomic_file(npz) as f:
            np.savez(f, **{name: getattr(self, name) for name in ARRAYS})
        write_json_atomic(js, self._json())
        return npz, js

    def _json(self) -> dict:
        def clean(value):
            if isinstance(value, float) and not np.isfinite(value):
                return None
            if isinstance(value, dict):
                return {k: clean(v) for k, v in value.items()}
            if isinstance(value, list):
                return [clean(v) for v in value]
            if isinstance(value, (np.floating, np.integer)):
                return clean(value.item())
            return value

        return clean(
            {
                "fps": self.fps,
                "sample_rate": self.sample_rate,
                "method": self.method,
                "verdict": self.verdict,
                "frames": int(len(self.frame_number)),
                "segments": [asdict(s) for s in self.segments],
                "gaps": self.gaps,
                "warnings": self.warnings,
                "unobservable_bias_s": self.unobservable_bias_s,
                "stats": self.stats,
                "bound_s": self.bound_s,
            }
        )

    @classmethod
    def load(cls, directory: str | Path) -> "SyncMap":
        directory = Path(directory)
        meta = json.loads((directory / SYNC_MODEL).read_text())
        with np.load(directory / SYNC_ARRAYS) as arrays:
            columns = {name: arrays[name] for name in ARRAYS}
        return cls(
            **columns,
            fps=meta["fps"],
            sample_rate=meta["sample_rate"],
            method=meta["method"],
            verdict=meta["verdict"],
            segments=[Segment(**s) for s in meta["segments"]],
            gaps=meta["gaps"],
            warnings=meta["warnings"],
            unobservable_bias_s=meta["unobservable_bias_s"],
            stats=meta["stats"],
            bound_s=meta.get("bound_s"),
        )
