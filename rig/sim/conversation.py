"""Who speaks when: the deterministic script of a simulated two-person conversation.

Motion (:mod:`rig.sim.performers`) and audio (:mod:`rig.sim.headsets`) both read
this one script, so that gestures follow speech the way the paper's analyses
(§3.3) expect: the speaker's hands move with their voice, the listener nods and
backchannels, turns alternate with short gaps and occasional overlaps::

    >>> conv = Conversation(seed=7)
    >>> import numpy as np
    >>> t = np.arange(0.0, 60.0, 0.01)
    >>> e0, e1 = conv.energy(0, t), conv.energy(1, t)
    >>> bool(e0.max() > 0.5 and e1.max() > 0.5)
    True
    >>> float(np.mean((e0 > 0.05) & (e1 > 0.05))) < 0.15      # mostly one voice at a time
    True

The script is generated lazily and in order from one seed, so any time range
can be asked for, in any order, and the answer never depends on what was asked
before. Times are genlock seconds from the start of the simulation.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

SPEAKERS = (0, 1)
EDGE_S = 0.025  # attack/decay of a voiced segment: a raised cosine this long


@dataclass(frozen=True)
class Turn:
    speaker: int
    start: float
    end: float


@dataclass(frozen=True)
class Voiced:
    """A voiced stretch (a syllable or a few): the unit of loudness and pitch."""

    speaker: int
    start: float
    end: float
    level: float  # peak loudness 0..1
    f0_start: float  # Hz; pitch falls (declination) or rises linearly across the segment
    f0_end: float
    backchannel: bool = False


@dataclass(frozen=True)
class Gesture:
    """A hand gesture of the speaker: a beat on a stressed syllable, or a pointing stroke."""

    speaker: int
    hand: str  # "left" or "right"
    kind: str  # "beat" or "point"
    start: float
    apex: float
    end: float
    amplitude: float  # 0..1
    direction: float  # radians about the vertical, 0 = towards the other person (pointing)


@dataclass(frozen=True)
class Nod:
    speaker: int
    time: float  # apex
    amplitude: float  # radians of head pitch


class Conversation:
    """A two-person conversation drawn from ``seed``.

    ``f0`` are the speakers' mean pitches (Hz): the defaults are a lower and a
    higher voice. ``overlap_probability`` is the chance that the next speaker
    starts before the current one has finished.
    """

    def __init__(
        self,
        seed: int = 0,
        f0: tuple[float, float] = (115.0, 205.0),
        overlap_probability: float = 0.2,
        mean_turn_s: float = 4.5,
    ):
        self.seed = seed
        self.mean_f0 = f0
        self.overlap_probability = overlap_probability
        self.mean_turn_s = mean_turn_s
        self._rng = np.random.default_rng(seed)
        self.turns: list[Turn] = []
        self.voiced: list[Voiced] = []
        self.gestures: list[Gesture] = []
        self.nods: list[Nod] = []
        self._until = 0.0
        self._next_speaker = int(self._rng.integers(2))
        self._index: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        # The motion (Motive's thread) and the audio (JACK's thread) extend the one
        # script: the draws must happen in one order for the run to be reproducible.
        self._lock = threading.RLock()

    # ------------------------------------------------------------------ generation

    def extend(self, until: float) -> None:
        """Generate the script at least up to ``until`` seconds."""
        if until <= self._until:
            return
        with self._lock:
            while self._until < until + 10.0:  # a margin so that edge queries see whole segments
                self._add_turn()
            self._index.clear()

    def _add_turn(self) -> None:
        rng = self._rng
        speaker = self._next_speaker
        listener = 1 - speaker
        previous_end = self.turns[-1].end if self.turns else 0.5
        if self.turns and rng.random() < self.overlap_probability:
            start = previous_end - rng.uniform(0.1, 0.6)
        else:
            start = previous_end + rng.uniform(0.1, 0.7)
        length = float(np.clip(rng.lognormal(np.log(self.mean_turn_s), 0.5), 0.8, 20.0))
        end = start + length
        self.turns.append(Turn(speaker, start, end))
        t = start
        phrase_f0 = self.mean_f0[speaker] * rng.uniform(1.05, 1.2)
        while t < end:
            # an inter-pausal unit: a run of syllables, then a pause
            n_syllables = int(rng.integers(3, 12))
            f0 = phrase_f0
            for _ in range(n_syllables):
                duration = rng.uniform(0.12, 0.32)
                if t + duration > end:
                    break
                level = float(np.clip(rng.normal(0.7, 0.15), 0.25, 1.0))
                stressed = rng.random() < 0.3
                if stressed:
                    level = min(1.0, level * 1.3)
                f0_next = f0 * rng.uniform(0.93, 1.0) * (1.15 if stressed else 1.0)
                self.voiced.append(Voiced(speaker, t, t + duration, level, f0, f0_next))
                if stressed and rng.random() < 0.7:
                    self._add_gesture(speaker, t, t + duration, level)
                f0 = f0_next / (1.15 if stressed else 1.0)
                t += duration + rng.uniform(0.03, 0.09)
            pause = rng.uniform(0.25, 0.8)
            if rng.random() < 0.5:  # the listener fills some pauses: "mm-hm", with a nod
                b_start = t + rng.uniform(0.0, 0.1)
                b_len = rng.uniform(0.18, 0.35)
                level = float(rng.uniform(0.25, 0.45))
                f0b = self.mean_f0[listener]
                self.voiced.append(Voiced(listener, b_start, b_start + b_len, level, f0b * 1.05, f0b * 0.95, True))
                self.nods.append(Nod(listener, b_start + 0.1, float(rng.uniform(0.08, 0.2))))
            elif rng.random() < 0.3:
                self.nods.append(Nod(listener, t + rng.uniform(0.0, 0.3), float(rng.uniform(0.05, 0.12))))
            t += pause
            phrase_f0 = self.mean_f0[speaker] * rng.uniform(1.0, 1.2)
        self._until = max(self._until, end)
        self._next_speaker = listener if rng.random() < 0.9 else speaker

    def _add_gesture(self, speaker: int, start: float, end: float, level: float) -> None:
        rng = self._rng
        hand = "right" if rng.random() < 0.6 else "left"
        if rng.random() < 0.15:
            kind, lead, hold = "point", 0.35, 0.6
            direction = float(rng.normal(0.0, 0.5))
        else:
            kind, lead, hold = "beat", 0.15, 0.2
            direction = 0.0
        apex = 0.5 * (start + end)
        self.gestures.append(
            Gesture(
                speaker,
                hand,
                kind,
                apex - lead,
                apex,
                apex + hold,
                float(np.clip(level * rng.uniform(0.6, 1.2), 0, 1)),
                direction,
            )
        )

    # ------------------------------------------------------------------ queries

    def _arrays(self, speaker: int):
        cached = self._index.get(speaker)
        if cached is not None:
            return cached
        with self._lock:
            segments = [v for v in self.voiced if v.speaker == speaker]
            segments.sort(key=lambda v: v.start)
            cached = tuple(
                np.array([getattr(v, name) for v in segments], dtype=float)
                for name in ("start", "end", "level", "f0_start", "f0_end")
            )
            self._index[speaker] = cached
            return cached

    def _segment_of(self, speaker: int, t: np.ndarray):
        t = np.asarray(t, dtype=float)
        self.extend(float(np.max(t)) if t.size else 0.0)
        starts, ends, levels, f0a, f0b = self._arrays(speaker)
        i = np.searchsorted(starts, t, side="right") - 1
        valid = i >= 0
        i = np.clip(i, 0, max(len(starts) - 1, 0))
        inside = valid & (t < ends[i]) if len(starts) else np.zeros(t.shape, bool)
        return t, i, inside, starts, ends, levels, f0a, f0b

    def energy(self, speaker: int, t) -> np.ndarray:
        """Loudness 0..1 of ``speaker``'s voice at genlock times ``t`` (s)."""
        t, i, inside, starts, ends, levels, _, _ = self._segment_of(speaker, t)
        if not len(starts):
            return np.zeros(t.shape)
        into = t - starts[i]
        left = ends[i] - t
        edge = np.clip(np.minimum(into, left) / EDGE_S, 0.0, 1.0)
        return np.where(inside, levels[i] * 0.5 * (1 - np.cos(np.pi * edge)), 0.0)

    def f0(self, speaker: int, t) -> np.ndarray:
        """Pitch (Hz) of ``speaker`` at ``t``; 0 where unvoiced."""
        t, i, inside, starts, ends, _, f0a, f0b = self._segment_of(speaker, t)
        if not len(starts):
            return np.zeros(t.shape)
        frac = np.clip((t - starts[i]) / np.maximum(ends[i] - starts[i], 1e-9), 0.0, 1.0)
        return np.where(inside, f0a[i] + (f0b[i] - f0a[i]) * frac, 0.0)

    def speaking(self, speaker: int, t) -> np.ndarray:
        """True where ``speaker`` holds the turn (pauses within a turn included)."""
        t = np.asarray(t, dtype=float)
        self.extend(float(np.max(t)) if t.size else 0.0)
        own = [turn for turn in self.turns if turn.speaker == speaker]  # one speaker's turns never overlap
        if not own:
            return np.zeros(t.shape, bool)
        starts = np.array([turn.start for turn in own])
        ends = np.array([turn.end for turn in own])
        i = np.searchsorted(starts, t, side="right") - 1
        return (i >= 0) & (t < ends[np.clip(i, 0, None)])

    def gestures_between(self, speaker: int, start: float, end: float) -> list[Gesture]:
        self.extend(end)
        return [g for g in self.gestures if g.speaker == speaker and g.end > start and g.start < end]

    def nods_between(self, speaker: int, start: float, end: float) -> list[Nod]:
        self.extend(end)
        return [n for n in self.nods if n.speaker == speaker and start - 0.5 < n.time < end + 0.5]
