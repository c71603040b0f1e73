"""The conversation script as sorted arrays of envelopes: what drives the simulated performers' gestures.

:class:`ScriptArrays` reads the shared :class:`rig.sim.conversation.Conversation` (turns,
syllables, gestures, nods) in time order and keeps every item as the four knots of a smooth
envelope with weights onto the script's channels (:data:`SCRIPT_CHANNELS` per hand, then the
nods)::

    script = ScriptArrays(conversation, dominant=(1, 1))
    script.ensure(t[-1])
    envelopes, weights = script.evaluate("event", t)      # (n, m), (m, 22)
    channels = saturate(envelopes @ weights, EVENT_LIMITS)
"""

from __future__ import annotations

import bisect
import math
import threading

import numpy as np

from .conversation import Conversation

__all__ = ["EVENT_LIMITS", "SCRIPT_CHANNELS", "ScriptArrays", "saturate"]


def _smootherstep(x: np.ndarray) -> np.ndarray:
    x = np.minimum(np.maximum(x, 0.0), 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _envelopes(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """(n, m): 0 before t0, smooth rise to 1 at t1, 1 until t2, smooth fall to 0 at t3 (C² everywhere)."""
    tt = t[:, None]
    rise = _smootherstep((tt - knots[:, 0]) / (knots[:, 1] - knots[:, 0]))
    fall = _smootherstep((tt - knots[:, 2]) / (knots[:, 3] - knots[:, 2]))
    return rise - fall


def saturate(x: np.ndarray, limit: float) -> np.ndarray:
    """≈ x for small |x|, smoothly bounded by ±limit."""
    return x / np.sqrt(np.sqrt(1.0 + (x / limit) ** 4))


_SCRIPT_CHUNK_S = 8.0
_SCRIPT_LOOKAHEAD_S = 2.0
# channels driven by the script, per side: gesture space, beat, point, pointing direction, syllable beats
SCRIPT_CHANNELS = ("space", "beat", "point", "pdir", "micro")


#: where the summed event channels saturate: beats, points, pointing directions (rad), syllable beats, nods (rad)
EVENT_LIMITS = np.array(([1.2] * 2 + [1.5] * 2 + [1.2] * 2 + [1.0] * 2) * 2 + [1.2] * 4 + [0.35] * 2)


class ScriptArrays:
    """The conversation's turns, syllables, gestures and nods as sorted arrays of envelope knots.

    Filled in chunks, in time order, from the conversation (which generates its
    script lazily and deterministically): an item enters the arrays once its
    envelope start is before the horizon, and everything before the horizon is
    final, so the arrays are a pure function of the script, whatever the order
    of the queries. Two kinds: the turns (whose envelopes are united per
    speaker: the hands stay in gesture space over a whole turn) and the events
    (gestures, syllables, nods: summed), each with knots (N, 4) sorted by
    envelope start and weights (N, k) onto the script channels.
    """

    #: event weight columns: per performer 8 gesture columns (beat L/R, point L/R, pointing direction L/R, 2 unused),
    #: then per performer the syllable beats L/R, then per performer the nod
    EVENT_COLUMNS = 16 + 4 + 2

    def __init__(self, conversation: Conversation, dominant: tuple[int, int]):
        self.conv = conversation
        self.dominant = dominant  # per performer: 0 left, 1 right
        self.horizon = -math.inf
        self._scan = {"turns": 0, "voiced": 0}
        self._pending: dict[str, list] = {"turns": [], "voiced": []}
        self._pending_keys: dict[str, list[float]] = {"turns": [], "voiced": []}
        self._lock = threading.Lock()  # frames may be made on a streaming thread while tests ask for motion
        self.kinds = {
            "turn": [np.zeros((0, 4)), np.zeros((0, 2)), 0.0],
            "event": [np.zeros((0, 4)), np.zeros((0, self.EVENT_COLUMNS)), 0.0],
        }

    def ensure(self, t_max: float) -> None:
        if t_max + _SCRIPT_LOOKAHEAD_S < self.horizon:
            return
        with self._lock:
            while t_max + _SCRIPT_LOOKAHEAD_S >= self.horizon:
                self._extend(t_max)

    def _extend(self, t_max: float) -> None:
        old = self.horizon
        new = max(t_max + _SCRIPT_LOOKAHEAD_S, (old if math.isfinite(old) else 0.0)) + _SCRIPT_CHUNK_S
        conv = self.conv
        conv.extend(new + 2.0)  # envelopes start before their items: ask a little further
        lo = old if math.isfinite(old) else -1e12
        due_turns = self._take("turns", conv.turns, new, self._turn_knots)
        turns = [(self._turn_knots(u), np.eye(2)[u.speaker]) for u in due_turns]
        syllables = self._take("voiced", conv.voiced, new, self._voiced_knots)
        voiced = [(self._voiced_knots(v), self._voiced_weights(v)) for v in syllables if not v.backchannel]
        gestures = [
            (k, self._gesture_weights(g))
            for s in (0, 1)
            for g in conv.gestures_between(s, lo, new + 1.0)
            if lo <= (k := self._gesture_knots(g))[0] < new
        ]
        nods = [
            (k, self._nod_weights(n))
            for s in (0, 1)
            for n in conv.nods_between(s, lo, new + 1.0)
            if lo <= (k := self._nod_knots(n))[0] < new
        ]
        self._add("turn", turns)
        self._add("event", gestures + voiced + nods)
        self.horizon = new

    def _take(self, name: str, items: list, horizon: float, knots) -> list:
        """Items of an append-only list whose envelope starts before ``horizon`` and that were not taken yet.

        The conversation may have been generated far ahead (the headsets read it
        too): what is not due yet waits, sorted, so each call costs what it takes.
        """
        fresh = items[self._scan[name] :]
        self._scan[name] = len(items)
        pending = self._pending[name]
        if fresh:
            pending.extend(fresh)
            pending.sort(key=lambda x: knots(x)[0])  # nearly sorted already: linear
            self._pending_keys[name] = [knots(x)[0] for x in pending]
        keys = self._pending_keys[name]
        due = bisect.bisect_left(keys, horizon)
        ready = pending[:due]
        del pending[:due], keys[:due]
        return ready

    def _add(self, kind: str, items: list) -> None:
        if not items:
            return
        k = np.array([i[0] for i in items], dtype=float)
        w = np.array([i[1] for i in items], dtype=float)
        order = np.argsort(k[:, 0], kind="stable")
        entry = self.kinds[kind]
        entry[0] = np.concatenate([entry[0], k[order]])
        entry[1] = np.concatenate([entry[1], w[order]])
        entry[2] = max(entry[2], float(np.max(k[:, 3] - k[:, 0])))

    @staticmethod
    def _turn_knots(u) -> tuple[float, float, float, float]:
        return (u.start - 0.4, u.start + 0.5, u.end, u.end + 0.9)

    @staticmethod
    def _voiced_knots(v) -> tuple[float, float, float, float]:
        middle = 0.5 * (v.start + v.end)
        return (v.start - 0.05, middle, middle, v.end + 0.12)

    @staticmethod
    def _nod_knots(n) -> tuple[float, float, float, float]:
        return (n.time - 0.22, n.time, n.time, n.time + 0.3)

    @staticmethod
    def _gesture_knots(g) -> tuple[float, float, float, float]:
        if g.kind == "point":
            return (g.start - 0.1, g.apex, g.end, g.end + 0.45)
        return (g.start - 0.1, g.apex - 0.03, g.apex, g.end + 0.05)  # a beat: lift, then the stroke

    def _voiced_weights(self, v) -> np.ndarray:
        w = np.zeros(self.EVENT_COLUMNS)
        dom = self.dominant[v.speaker]
        w[16 + 2 * v.speaker + dom] = v.level
        w[16 + 2 * v.speaker + 1 - dom] = 0.6 * v.level
        return w

    def _nod_weights(self, n) -> np.ndarray:
        w = np.zeros(self.EVENT_COLUMNS)
        w[20 + n.speaker] = n.amplitude
        return w

    def _gesture_weights(self, g) -> np.ndarray:
        w = np.zeros(self.EVENT_COLUMNS)
        base = 8 * g.speaker
        hand = 1 if g.hand == "right" else 0
        if g.kind == "point":
            w[base + 2 + hand] = 1.0
            # direction is about the vertical, + towards the performer's left; "lateral" is mirrored on the right arm
            w[base + 4 + hand] = g.direction if hand == 0 else -g.direction
            w[base + 1 - hand] = 0.15
        else:
            w[base + hand] = g.amplitude
            w[base + 1 - hand] = 0.3 * g.amplitude
        return w

    def evaluate(self, kind: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(envelopes (n, m), weights (m, k)) of the items of ``kind`` that can touch the sorted times ``t``."""
        knots, weights, longest = self.kinds[kind]
        lo = np.searchsorted(knots[:, 0], t[0] - longest, "left")
        hi = np.searchsorted(knots[:, 0], t[-1], "right")
        return _envelopes(t, knots[lo:hi]), weights[lo:hi]
