"""Which of the simulated performers' markers the cameras lose, frame by frame.

Occlusions come in bursts: in every 0.2 s slot each marker may start one (a hash of
``(seed, performer, marker, slot)``, :mod:`rig.sim.counter_noise`), lasting 30 ms to 1 s
(log-uniform). Fingertips are the most occlusion-prone, the torso the least; hand and glove
markers are hidden mostly while the hand is near the body or the other hand. The chance of a
burst is calibrated once so that ``rate`` of all observations is lost::

    occlusion = MarkerOcclusion(seed, rate=0.02, sample_joints=lambda: motion(t).joints)
    hidden = occlusion.occluded(T, joints)     # (2, M) bool at genlock time T, for joints (2, 51, 3)

Stateless in time: the bursts of a slot are a pure function of it (cached), so frames can be
asked for in any order.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from rig.devices.skeleton import GLOVE_MARKERS, HAND_SUIT_MARKERS, MARKER_NAMES, N_MARKERS, bone_index

from .counter_noise import GOLDEN, hash_key, mix64, uniform

__all__ = ["MarkerOcclusion", "hand_proximity", "occlusion_gates"]

_HANDISH = np.array([n in GLOVE_MARKERS or n in HAND_SUIT_MARKERS for n in MARKER_NAMES])
_MARKER_HAND = np.array([0 if n.startswith("L") else 1 for n in MARKER_NAMES])  # for hand-ish markers
_OCC_SLOT_S = 0.2  # occlusion events start at random times in slots of this length
_OCC_MIN_S, _OCC_MAX_S = 0.03, 1.0  # burst durations are log-uniform between these
_OCC_MEAN_S = (_OCC_MAX_S - _OCC_MIN_S) / math.log(_OCC_MAX_S / _OCC_MIN_S)
_OCC_SLOTS = int(math.ceil(_OCC_MAX_S / _OCC_SLOT_S)) + 1
_HIP, _NECK = bone_index("Hip"), bone_index("Neck")
_WRISTS = [bone_index("LHand"), bone_index("RHand")]


def _occlusion_weights() -> np.ndarray:
    """How occlusion-prone each marker is: fingertips most, the torso least."""
    w = np.full(N_MARKERS, 0.25)
    for i, name in enumerate(MARKER_NAMES):
        if name in GLOVE_MARKERS:
            w[i] = 4.0 if name.endswith("Tip") else 3.0 if name.endswith(("Mid", "Knuckle")) else 2.5
        elif name in HAND_SUIT_MARKERS:
            w[i] = 2.0
        elif "Toe" in name:
            w[i] = 0.6
    return w


_OCC_WEIGHTS = _occlusion_weights()


def hand_proximity(joints: np.ndarray) -> np.ndarray:
    """(…, 2 performers, 2 hands) in 0..1: how close each wrist is to its own torso or to the other wrist."""
    hip = joints[..., _HIP, :][..., None, :]
    axis = joints[..., _NECK, :][..., None, :] - hip
    wrists = joints[..., _WRISTS, :]  # (…, 2, 2, 3)
    rel = wrists - hip
    u = np.clip((rel * axis).sum(-1) / (axis * axis).sum(-1), 0.0, 1.0)
    d_body = np.sqrt(((rel - u[..., None] * axis) ** 2).sum(-1))
    d_hands = np.sqrt(((wrists[..., 0, :] - wrists[..., 1, :]) ** 2).sum(-1))[..., None]
    return np.maximum(np.clip((0.30 - d_body) * (1 / 0.15), 0, 1), np.clip((0.25 - d_hands) * (1 / 0.15), 0, 1))


def occlusion_gates(joints: np.ndarray) -> np.ndarray:
    """(…, 2, M): the chance that an occlusion event of each marker is in effect now.

    Hand and glove markers are hidden mostly when the hand is near the body or
    the other hand (0.25 + 0.75 × proximity); the others whenever an event says so.
    """
    gate_hand = 0.25 + 0.75 * hand_proximity(joints)  # (…, 2, 2)
    gates = np.ones(gate_hand.shape[:-1] + (N_MARKERS,))
    gates[..., _HANDISH] = gate_hand[..., _MARKER_HAND[_HANDISH]]
    return gates


def _proximity_one(joints: np.ndarray) -> np.ndarray:
    """:func:`hand_proximity` of one frame (2, 51, 3), in plain floats: faster for so few numbers."""
    out = np.empty((2, 2))
    for p, (hip, neck, left, right) in enumerate(joints[:, [_HIP, _NECK, *_WRISTS]].tolist()):
        ax, ay, az = neck[0] - hip[0], neck[1] - hip[1], neck[2] - hip[2]
        aa = ax * ax + ay * ay + az * az
        hands = math.dist(left, right)
        for h, w in enumerate((left, right)):
            rx, ry, rz = w[0] - hip[0], w[1] - hip[1], w[2] - hip[2]
            u = min(max((rx * ax + ry * ay + rz * az) / aa, 0.0), 1.0)
            body = math.sqrt((rx - u * ax) ** 2 + (ry - u * ay) ** 2 + (rz - u * az) ** 2)
            near_body = min(max((0.30 - body) * (1 / 0.15), 0.0), 1.0)
            out[p, h] = max(near_body, min(max((0.25 - hands) * (1 / 0.15), 0.0), 1.0))
    return out


class MarkerOcclusion:
    """The occlusion bursts of two performers' markers (see the module docstring).

    ``rate`` is the expected fraction of labeled-marker observations lost (0 disables
    occlusion); ``sample_joints`` gives the joints (n, 2, 51, 3) of a fixed stretch of the
    plain conversation, called once to calibrate the bursts' chance to the rate.
    """

    def __init__(self, seed: int, rate: float, sample_joints: Callable[[], np.ndarray]):
        self.rate = float(rate)
        self._sample_joints = sample_joints
        self._keys = np.array([hash_key(seed, 0x0CC1, p) for p in (0, 1)], dtype=np.uint64)
        self._cache: dict[int, tuple] = {}  # a pure function of the slot: caching keeps frames order-independent
        self._lock = threading.Lock()
        #: the mean gate of each marker over the calibration stretch, once calibrated
        self.gate_mean: np.ndarray | None = None
        self._p: np.ndarray | None = None

    def probabilities(self) -> np.ndarray:
        """Per performer and marker, the chance that an event starts in a slot, calibrated to the rate.

        The expected gate of each marker is measured once on a fixed stretch of
        the motion (0-120 s at 4 Hz), so the calibration is deterministic.
        """
        if self._p is None:
            gates = occlusion_gates(self._sample_joints())  # (n, 2, M)
            share = self.rate * _OCC_WEIGHTS * N_MARKERS / _OCC_WEIGHTS.sum()
            target = np.minimum(share, 0.9 * gates.mean(axis=0))
            # events covering a moment are Poisson with mean x = rate · mean duration, and each is in effect
            # with the chance g: P(hidden) = E[1 - exp(-x g)]; solve that for x (Newton, from below)
            x = target / gates.mean(axis=0)
            for _ in range(20):
                e = np.exp(-x * gates)
                x = x + (target - (1.0 - e).mean(axis=0)) / (gates * e).mean(axis=0)
            self.gate_mean = gates.mean(axis=0)
            self._p = np.minimum(x / _OCC_MEAN_S * _OCC_SLOT_S, 1.0)  # one event at most per slot, with this chance
        return self._p

    def events(self, j0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(start, end, gate draw), each (2, M, S): the events of the slots that can cover slot ``j0``.

        Hashed from (seed, performer, marker, slot): a pure function of ``j0``, cached.
        """
        cached = self._cache.get(j0)
        if cached is not None:
            return cached
        p = self.probabilities()
        slot_numbers = np.arange(j0 - _OCC_SLOTS + 1, j0 + 1, dtype=np.int64)  # (S,)
        slots = slot_numbers.astype(np.uint64)  # negative slots wrap: only a key
        markers = np.arange(N_MARKERS, dtype=np.uint64)
        keys = self._keys[:, None, None] ^ ((markers[None, :, None] << np.uint64(40)) + slots[None, None, :] * GOLDEN)
        draws = np.arange(1, 5, dtype=np.uint64) * np.uint64(0xD1B54A32D192ED03)
        u = uniform(mix64(keys)[..., None] + draws)  # (2, M, S, 4)
        start = (slot_numbers.astype(np.float64) + u[..., 1]) * _OCC_SLOT_S
        start = np.where(u[..., 0] < p[..., None], start, np.inf)
        end = start + _OCC_MIN_S * np.exp(u[..., 2] * math.log(_OCC_MAX_S / _OCC_MIN_S))
        cached = (start, end, u[..., 3])
        with self._lock:
            if len(self._cache) >= 64:
                self._cache.pop(next(iter(self._cache)))
            self._cache[j0] = cached
        return cached

    def occluded(self, T: float, joints: np.ndarray) -> np.ndarray:
        """(2, M) bool: markers hidden from the cameras at time ``T`` (stateless: hashed events)."""
        if self.rate <= 0.0:
            return np.zeros((2, N_MARKERS), dtype=bool)
        start, end, draw = self.events(math.floor(T / _OCC_SLOT_S))
        candidates = (start <= T) & (T < end)
        if not candidates.any():
            return np.zeros((2, N_MARKERS), dtype=bool)
        gates = np.ones((2, N_MARKERS))
        gates[:, _HANDISH] = (0.25 + 0.75 * _proximity_one(joints))[:, _MARKER_HAND[_HANDISH]]
        return (candidates & (draw < gates[..., None])).any(axis=-1)
