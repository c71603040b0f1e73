"""Two simulated people talking face to face, as Motive would track and stream them.

:class:`Performers` turns the shared conversation script
(:class:`rig.sim.conversation.Conversation`) into full-body-with-fingers motion
and into what Motive streams for it: one skeleton per performer (51 bones,
:mod:`rig.sim.skeleton`), labeled suit and glove markers, and marker sets::

    >>> from rig.sim.conversation import Conversation
    >>> from rig.natnet import ModelDefinitions
    >>> perf = Performers(Conversation(seed=3), seed=3)
    >>> defs = ModelDefinitions(perf.model_definitions())
    >>> [d.name for d in defs.skeletons], defs.skeletons[0].bones[0].name
    (['Performer1', 'Performer2'], 'Performer1_Hip')
    >>> f = perf.frame(900, 10.0)                   # frame k at genlock time T (s)
    >>> len(f.skeletons[0].bones), f.joints.shape
    (51, (2, 51, 3))

Scene layout (Motive's world: metres, Y up): performer 1 stands at
``z = -distance/2`` facing +Z, performer 2 at ``z = +distance/2`` facing -Z,
both on the floor (y = 0) at x = 0. A skeleton's own frame faces +Z with its
left at +X (see :mod:`rig.sim.skeleton`).

What is streamed, following Motive:

* **Skeletons** (``SkeletonData``; bone ids ``skeleton_id << 16 | bone_id``; the
  bones in description order): the root ``Hip`` in world coordinates, every
  other bone relative to its parent, its position being its (constant)
  offset in the parent's frame and its orientation the local rotation
  (qx, qy, qz, qw). This is Motive's default ("local" bones), checked against
  ``mocapframe_packet_v2.bin``. The skeleton is the solver's output, so it is
  the ground truth exactly (to float32).
* **Labeled markers**: ``id = make_id(skeleton_id, marker index)`` (1-based, in
  the marker set's order), position = true position + 0.15 mm white noise,
  ``size`` the measured diameter (14 mm suit, 9.5 mm glove, ±3 %),
  ``params = POINT_CLOUD_SOLVED | HAS_MODEL`` and a residual of ~0.2-0.4 mm.
* **Occluded markers**: Motive 2.0 and later leave an occluded marker out of
  the labeled-marker list altogether (observed by ``mje-nz/python_natnet``,
  whose client rebuilds them from the marker sets); that is the default here
  (``occluded="omit"``). ``occluded="flag"`` instead keeps them in the list with
  ``OCCLUDED | MODEL_SOLVED | HAS_MODEL``, size 0 and the solved position (the
  way Motive 1.10 reported its filled toe markers, with size 0). The marker
  sets carry, for an occluded marker, the position solved from the skeleton
  when ``solver_replaces_occlusion`` (Motive's "Solver Replaces Occlusion"
  streaming option) is on, else zeros.
* **Marker sets**: one per performer named like the skeleton, marker names
  without a prefix (as Motive 2.x sends them); and ``"all"``, both
  performers' markers with ``<asset>_`` prefixed names (as Motive 1.10 named
  them in "all"), so that the names stay unique with two people.

Motion, all from the script: the speaker raises the hands into gesture space
for their turn; each scripted gesture is a beat (a lift and a quick stroke on a
stressed syllable) or a pointing stroke (arm forward in ``direction``, index
extended, the other fingers curled) on its hand, with a weaker sympathetic
movement of the other hand; every voiced syllable adds a small beat in
proportion to its loudness, so hand motion follows speech energy. Fingers
move with their own wrist (their flexion is part of every hand pattern) plus
small independent drift per finger. The listener nods at the scripted nods.
Both breathe and sway (sums of slow sinusoids drawn from the seed). Joint
angles are soft-limited to human ranges and every term is a C¹-smooth
function of time, so nothing jumps between frames.

Calibration activities (:mod:`rig.sim.activities`): :meth:`Performers.set_activity`
switches a performer at a genlock time to a T-pose, a range-of-motion routine,
claps, standing silent or reading aloud, or out of view, with a 0.3 s blend;
the schedule (:attr:`Performers.activities`) is shared with the headsets, which
follow it. ``hand_missing=[(performer, "L"|"R"), …]`` hides that glove's markers
for good (a fault). With no activity scheduled every frame is bit-identical to
the plain conversation.

Determinism: ``frame(k, T)`` depends only on ``(seed, k, T)``, the script and the activity schedule;
per-frame noise is a counter-based hash of ``(seed, k)`` and occlusion bursts
a hash of ``(seed, performer, marker, time slot)``, so frames can be asked for
in any order. The only state is caches of pure functions (the script as
sorted arrays, the hashed occlusion events of recent slots, the occlusion
calibration), guarded by locks, so a streaming thread and a test may share a
:class:`Performers`. :meth:`Performers.motion` evaluates the ground truth for
a whole array of times at once, for analyses and tests.

Speed: one ``frame()`` for both performers (forward kinematics of 2 × 51
bones, 138 markers, occlusions, the NatNet sections) takes about 0.3 ms on
the project's 2-core machine; every 8 s of script time one call also reads
the next stretch of the script (about 0.5 ms more).
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from rig.natnet import (
    LabeledMarkers,
    MarkerParams,
    MarkerSetData,
    MarkerSetDescription,
    RigidBodies,
    SkeletonData,
)

from .activities import ACTIVITIES, ROM_QUICK_PACE, Activities, ActivityChange, ClapEvent, RomTimeline, clap_profile, rom_terms
from .conversation import Conversation
from rig.devices.skeleton import (
    BONE_IDS,
    BONE_NAMES,
    FINGER_DIRECTIONS,
    FINGERS,
    GLOVE_MARKER_SIZE,
    GLOVE_MARKERS,
    HAND_SUIT_MARKERS,
    LEVELS,
    MARKER_NAMES,
    N_BONES,
    N_MARKERS,
    PARENTS,
    SKELETON,
    SUIT_MARKER_SIZE,
    bone_index,
)
from .skeleton import Body, marker_set_description, skeleton_description

# --------------------------------------------------------------------------- joint parametrisation

N_SLOTS = 4  # every bone's local rotation is R(slot0) R(slot1) R(slot2) R(slot3), each about a fixed axis
D = N_BONES * N_SLOTS + 3  # the pose vector: slot angles, then the root translation (performer frame)
_ROOT_T = N_BONES * N_SLOTS
_X, _Y, _Z = np.eye(3)
_PALM = -_Y
_THUMB_DIR = FINGER_DIRECTIONS["Thumb"]
_THUMB_FLEX = np.cross(_THUMB_DIR, _PALM) / np.linalg.norm(np.cross(_THUMB_DIR, _PALM))  # curls the thumb into the palm

_SLOT_AXES = {  # left-side / central bones; right bones use the mirror image
    "spine": (_Y, _X, _Z, _X),  # yaw, pitch (forward +), roll
    "Shoulder": (_Z, _Y, _X, _X),
    "UArm": (_Y, _X, _Z, _X),  # R_y(lateral) R_x(-flexion) R_z(-down) R_x(twist)
    "FArm": (_Y, _X, _Z, _X),  # elbow flexion, pronation (about the forearm)
    "Hand": (_Z, _Y, _X, _X),
    "finger": (_Z, _Y, _X, _X),
    "Thumb": (_THUMB_FLEX, _PALM, _X, _X),
    "Thigh": (_X, _Z, _Y, _X),
    "Shin": (_X, _Y, _Z, _X),
    "Foot": (_X, _Z, _Y, _X),
    "Toe": (_X, _Z, _Y, _X),
}


def _axis_kind(name: str) -> str:
    if name in ("Hip", "Ab", "Chest", "Neck", "Head"):
        return "spine"
    core = name[1:]
    if core.startswith("Thumb"):
        return "Thumb"
    if any(core.startswith(f) for f in FINGERS):
        return "finger"
    return core


_RIGHT = np.array([b.side == "R" for b in SKELETON])
_AXES = np.empty((N_BONES, N_SLOTS, 3))
for _i, _b in enumerate(SKELETON):
    _AXES[_i] = np.array(_SLOT_AXES[_axis_kind(_b.name)]) * (np.array([-1.0, 1.0, 1.0]) if _RIGHT[_i] else 1.0)
#: Slot angles are written in the left side's anatomical sense; a right bone mirrors
#: its axis in X and negates its angle, which is the mirror image of the same motion.
_SIGN = np.where(_RIGHT, -1.0, 1.0)[:, None].repeat(N_SLOTS, 1)
_HALF_SIGN = 0.5 * _SIGN



def _slot_product_coefficients() -> np.ndarray:
    """(51, 16, 4): the local quaternion as a multilinear form of the slots' (sin, cos) of half angles.

    Slot k's quaternion is ``sin(a_k/2)·(u_k, 0) + cos(a_k/2)·(0, 0, 0, 1)``, so the
    product of the four is a sum of 16 products of one sin-or-cos per slot, each
    times a fixed quaternion per bone; evaluating that sum is one small matmul.
    """
    coef = np.zeros((N_BONES, 16, 4))
    for b in range(N_BONES):
        for combo in range(16):
            q = np.array([0.0, 0.0, 0.0, 1.0])
            for k in range(N_SLOTS):
                use_sin = not (combo >> (N_SLOTS - 1 - k)) & 1  # bit 0 = sin, 1 = cos (matches the outer products)
                e = np.append(_AXES[b, k], 0.0) if use_sin else np.array([0.0, 0.0, 0.0, 1.0])
                q = _qmul(q, e)
            coef[b, combo] = q
    return coef


# anatomical degrees of freedom: name -> (bone template, slot, sign); {s} is the side
_DOF = {
    "hip.yaw": ("Hip", 0, 1), "hip.pitch": ("Hip", 1, 1), "hip.roll": ("Hip", 2, 1),
    "ab.yaw": ("Ab", 0, 1), "ab.pitch": ("Ab", 1, 1), "ab.roll": ("Ab", 2, 1),
    "chest.yaw": ("Chest", 0, 1), "chest.pitch": ("Chest", 1, 1), "chest.roll": ("Chest", 2, 1),
    "neck.yaw": ("Neck", 0, 1), "neck.pitch": ("Neck", 1, 1), "neck.roll": ("Neck", 2, 1),
    "head.yaw": ("Head", 0, 1), "head.pitch": ("Head", 1, 1), "head.roll": ("Head", 2, 1),
    "clav.elev": ("{s}Shoulder", 0, 1), "clav.prot": ("{s}Shoulder", 1, -1),
    "uarm.lat": ("{s}UArm", 0, 1), "uarm.flex": ("{s}UArm", 1, -1),
    "uarm.down": ("{s}UArm", 2, -1), "uarm.twist": ("{s}UArm", 3, 1),
    "elbow.flex": ("{s}FArm", 0, -1), "elbow.pron": ("{s}FArm", 1, 1),
    "wrist.flex": ("{s}Hand", 0, -1), "wrist.dev": ("{s}Hand", 1, 1),
    "hipj.flex": ("{s}Thigh", 0, -1), "hipj.abd": ("{s}Thigh", 1, 1), "hipj.rot": ("{s}Thigh", 2, 1),
    "knee.flex": ("{s}Shin", 0, 1),
    "ankle.dorsi": ("{s}Foot", 0, -1), "ankle.inv": ("{s}Foot", 1, 1),
}  # fmt: skip
for _f in FINGERS:
    for _j in (1, 2, 3):
        _DOF[f"{_f}{_j}.flex"] = (f"{{s}}{_f}{_j}", 0, 1 if _f == "Thumb" else -1)
        _DOF[f"{_f}{_j}.spread"] = (f"{{s}}{_f}{_j}", 1, 1)

#: Human ranges (anatomical sense, radians) that the pose is softly limited to.
_LIMITS = {
    "elbow.flex": (0.03, 2.3), "uarm.down": (-0.3, 1.62), "uarm.flex": (-0.6, 2.2), "wrist.flex": (-0.9, 1.1),
    "wrist.dev": (-0.4, 0.5), "elbow.pron": (-0.8, 1.4), "neck.pitch": (-0.5, 0.6), "head.pitch": (-0.5, 0.6),
    "knee.flex": (0.0, 0.5), "Thumb1.flex": (-0.3, 1.0), "Thumb2.flex": (-0.3, 1.0), "Thumb3.flex": (-0.2, 1.2),
}  # fmt: skip
for _f in FINGERS[1:]:
    _LIMITS |= {f"{_f}1.flex": (-0.2, 1.5), f"{_f}2.flex": (-0.05, 1.75), f"{_f}3.flex": (-0.05, 1.25)}


def _dof_index(dof: str, side: str = "") -> int:
    bone, slot, _ = _DOF[dof]
    return bone_index(bone.format(s=side)) * N_SLOTS + slot


def _pose_vector(values: dict[str, float], sides: str = "LR") -> np.ndarray:
    """A (D,) pose vector from anatomical values; side-less DOFs are set on every side in ``sides``."""
    out = np.zeros(D)
    for key, value in values.items():
        if key.startswith("root."):
            out[_ROOT_T + "xyz".index(key[-1])] += value
            continue
        side, dof = (key[0], key[1:]) if key[:1] in "LR" and key[1:] in _DOF else ("", key)
        bone, slot, sign = _DOF[dof]
        targets = [side] if side or "{s}" not in bone else list(sides)
        for s in targets:
            out[_dof_index(dof, s)] += sign * value
    return out


def _limit_arrays() -> tuple[np.ndarray, np.ndarray]:
    lo = np.full((N_BONES, N_SLOTS), -10.0)
    hi = np.full((N_BONES, N_SLOTS), 10.0)
    for dof, (a, b) in _LIMITS.items():
        _, _, sign = _DOF[dof]
        for side in ("L", "R") if "{s}" in _DOF[dof][0] else ("",):
            i = _dof_index(dof, side)
            lo.flat[i], hi.flat[i] = (a, b) if sign > 0 else (-b, -a)
    return lo, hi


_LO, _HI = _limit_arrays()
_LIMITED = np.flatnonzero((_LO > -10) | (_HI < 10))
_LIMIT_LO, _LIMIT_HI = _LO.flat[_LIMITED], _HI.flat[_LIMITED]
_SOFT = 30.0  # sharpness of the soft limits (1/rad)


def _soft_limit(flat: np.ndarray) -> None:
    """Softly limit the slot angles ``flat`` (…, 51·4) to human ranges, in place."""
    x = flat[..., _LIMITED]
    below, above = np.logaddexp(0.0, _SOFT * (_LIMIT_LO - x)), np.logaddexp(0.0, _SOFT * (x - _LIMIT_HI))
    flat[..., _LIMITED] = x + (below - above) / _SOFT

# --------------------------------------------------------------------------- quaternions


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (…, 4) quaternions stored (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    )


def _quaternion_to_matrix_table() -> np.ndarray:
    """(16, 9): a rotation matrix is linear in the outer product of its unit quaternion with itself."""
    table = np.zeros((4, 4, 3, 3))
    x, y, z, w = range(4)

    def put(i, j, terms):
        for (a, b), c in terms:
            table[a, b, i, j] += c

    put(0, 0, [((w, w), 1), ((x, x), 1), ((y, y), -1), ((z, z), -1)])
    put(1, 1, [((w, w), 1), ((x, x), -1), ((y, y), 1), ((z, z), -1)])
    put(2, 2, [((w, w), 1), ((x, x), -1), ((y, y), -1), ((z, z), 1)])
    put(0, 1, [((x, y), 2), ((w, z), -2)])
    put(1, 0, [((x, y), 2), ((w, z), 2)])
    put(0, 2, [((x, z), 2), ((w, y), 2)])
    put(2, 0, [((x, z), 2), ((w, y), -2)])
    put(1, 2, [((y, z), 2), ((w, x), -2)])
    put(2, 1, [((y, z), 2), ((w, x), 2)])
    return table.reshape(16, 9)


_Q2M = _quaternion_to_matrix_table()


def _qmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (…, 3, 3) of unit quaternions (…, 4) (x, y, z, w)."""
    outer = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
    return (outer @ _Q2M).reshape(q.shape[:-1] + (3, 3))


_COEF = _slot_product_coefficients()

# --------------------------------------------------------------------------- envelopes


def _smootherstep(x: np.ndarray) -> np.ndarray:
    x = np.minimum(np.maximum(x, 0.0), 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _envelopes(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """(n, m): 0 before t0, smooth rise to 1 at t1, 1 until t2, smooth fall to 0 at t3 (C² everywhere)."""
    tt = t[:, None]
    rise = _smootherstep((tt - knots[:, 0]) / (knots[:, 1] - knots[:, 0]))
    fall = _smootherstep((tt - knots[:, 2]) / (knots[:, 3] - knots[:, 2]))
    return rise - fall


def _saturate(x: np.ndarray, limit: float) -> np.ndarray:
    """≈ x for small |x|, smoothly bounded by ±limit."""
    return x / np.sqrt(np.sqrt(1.0 + (x / limit) ** 4))


# --------------------------------------------------------------------------- counter-based noise

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijective, well-mixed hash of uint64s."""
    x = x ^ (x >> np.uint64(30))
    x = x * np.uint64(0xBF58476D1CE4E5B9)
    x = x ^ (x >> np.uint64(27))
    x = x * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _uniform(key: np.ndarray) -> np.ndarray:
    """Uniform [0, 1) doubles from uint64 keys."""
    return (_mix64(key) >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


#: Standard normal draws, picked by hashed counters (a lookup is much cheaper than Box-Muller per frame).
_NORMALS = np.random.default_rng(0x4E4F524D).standard_normal(1 << 16)
_LOW16 = np.uint64(0xFFFF)


def _key(*parts: int) -> np.uint64:
    h = np.array([0x9E3779B97F4A7C15], dtype=np.uint64)
    for p in parts:
        h = _mix64(h ^ np.array([p & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))
    return h[0]


# --------------------------------------------------------------------------- the script as arrays

_SCRIPT_CHUNK_S = 8.0
_SCRIPT_LOOKAHEAD_S = 2.0
# channels driven by the script, per side: gesture space, beat, point, pointing direction, syllable beats
_SCRIPT_CHANNELS = ("space", "beat", "point", "pdir", "micro")


#: where the summed event channels saturate: beats, points, pointing directions (rad), syllable beats, nods (rad)
_EVENT_LIMITS = np.array(([1.2] * 2 + [1.5] * 2 + [1.2] * 2 + [1.0] * 2) * 2 + [1.2] * 4 + [0.35] * 2)


class _Script:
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
        turns = [(self._turn_knots(u), np.eye(2)[u.speaker]) for u in self._take("turns", conv.turns, new, self._turn_knots)]
        syllables = self._take("voiced", conv.voiced, new, self._voiced_knots)
        voiced = [(self._voiced_knots(v), self._voiced_weights(v)) for v in syllables if not v.backchannel]
        gestures = [(k, self._gesture_weights(g)) for s in (0, 1) for g in conv.gestures_between(s, lo, new + 1.0)
                    if lo <= (k := self._gesture_knots(g))[0] < new]  # fmt: skip
        nods = [(k, self._nod_weights(n)) for s in (0, 1) for n in conv.nods_between(s, lo, new + 1.0)
                if lo <= (k := self._nod_knots(n))[0] < new]  # fmt: skip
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


# --------------------------------------------------------------------------- frames


@dataclass(eq=False)
class PerformerFrame:
    """What Motive streams for frame ``k`` (the NatNet sections), plus the ground truth.

    ``joints`` (2, 51, 3) are the true world joint positions and ``world_rotations``
    (2, 51, 3, 3) the bones' world orientations, per performer, rows in skeleton
    order; ``bone_lengths`` (2, 51) the true ``|offset|`` of every bone;
    ``markers`` (2, M, 3) the true marker positions and ``occluded`` (2, M) which
    markers the cameras did not see in this frame.
    """

    k: int
    T: float
    marker_sets: list[MarkerSetData]
    skeletons: list[SkeletonData]
    labeled_markers: LabeledMarkers
    joints: np.ndarray
    world_rotations: np.ndarray
    bone_lengths: np.ndarray
    markers: np.ndarray
    occluded: np.ndarray
    rigid_bodies: RigidBodies = field(default_factory=RigidBodies)


@dataclass(eq=False)
class Motion:
    """Ground-truth motion at an array of times: per time, per performer."""

    t: np.ndarray  # (n,)
    joints: np.ndarray  # (n, 2, 51, 3) world joint positions
    world_rotations: np.ndarray  # (n, 2, 51, 3, 3)
    local_quaternions: np.ndarray  # (n, 2, 51, 4) (qx, qy, qz, qw): root in world, others relative to the parent
    markers: np.ndarray  # (n, 2, M, 3) true marker positions


_VISIBLE = int(MarkerParams.POINT_CLOUD_SOLVED | MarkerParams.HAS_MODEL)
_FILLED = int(MarkerParams.OCCLUDED | MarkerParams.MODEL_SOLVED | MarkerParams.HAS_MODEL)
_GLOVE = np.array([n in GLOVE_MARKERS for n in MARKER_NAMES])
_HANDISH = np.array([n in GLOVE_MARKERS or n in HAND_SUIT_MARKERS for n in MARKER_NAMES])
_MARKER_HAND = np.array([0 if n.startswith("L") else 1 for n in MARKER_NAMES])  # for hand-ish markers
_OCC_SLOT_S = 0.2  # occlusion events start at random times in slots of this length
_OCC_MIN_S, _OCC_MAX_S = 0.03, 1.0  # burst durations are log-uniform between these
_OCC_MEAN_S = (_OCC_MAX_S - _OCC_MIN_S) / math.log(_OCC_MAX_S / _OCC_MIN_S)
_OCC_SLOTS = int(math.ceil(_OCC_MAX_S / _OCC_SLOT_S)) + 1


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
_NOISE_COUNTER = np.arange(2 * N_MARKERS * 5, dtype=np.uint64)  # 3 normals + 2 uniforms per marker
_HIP, _NECK, _HEAD = bone_index("Hip"), bone_index("Neck"), bone_index("Head")
_WRISTS = [bone_index("LHand"), bone_index("RHand")]


#: Two different participants (bone lengths are per participant; the calibration measures them back).
DEFAULT_BODIES = (Body(height=1.78, scale={"FArm": 1.02}), Body(height=1.64, hand_scale=0.96, scale={"Shin": 0.98}))


class Performers:
    """Two conversing performers driven by ``conversation``; see the module docstring.

    ``bodies`` are the participants' bodies (bone lengths), ``names`` their
    Motive asset names and ``ids`` the skeletons' streaming ids, ``distance``
    (m) how far apart they stand. ``occlusion_rate`` is the expected fraction of
    labeled-marker observations lost to occlusion (0 disables occlusion),
    ``occluded`` how occluded markers are reported (``"omit"`` or ``"flag"``),
    ``solver_replaces_occlusion`` whether the marker sets carry the solved
    position of an occluded marker (else zeros). ``marker_noise`` is the
    per-axis standard deviation (m) of the measured marker positions.
    ``activities`` is the schedule to follow (a new one by default; see
    :mod:`rig.sim.activities`), ``hand_missing`` the gloves never seen, as
    ``(performer (0-based or name), "L" | "R")`` pairs.
    """

    def __init__(
        self,
        conversation: Conversation,
        seed: int = 0,
        bodies: tuple[Body, Body] = DEFAULT_BODIES,
        names: tuple[str, str] = ("Performer1", "Performer2"),
        distance: float = 1.5,
        occlusion_rate: float = 0.02,
        ids: tuple[int, int] = (1, 2),
        occluded: str = "omit",
        solver_replaces_occlusion: bool = True,
        marker_noise: float = 0.00015,
        activities: Activities | None = None,
        hand_missing: tuple = (),
    ):
        if len(bodies) != 2 or len(names) != 2 or len(ids) != 2:
            raise ValueError("two performers: give two bodies, two names and two ids")
        if len(set(names)) != 2 or len(set(ids)) != 2:
            raise ValueError(f"performer names and ids must differ, got {names} and {ids}")
        if occluded not in ("omit", "flag"):
            raise ValueError(f"occluded must be 'omit' (Motive 2.0+) or 'flag', not {occluded!r}")
        if not 0.0 <= occlusion_rate < 0.5:
            raise ValueError(f"occlusion_rate {occlusion_rate} is outside 0 <= rate < 0.5")
        if not 0.5 <= distance <= 4.0:
            raise ValueError(f"distance {distance} m is outside 0.5..4 m")
        self.conversation = conversation
        self.seed = int(seed)
        self.bodies = tuple(bodies)
        self.names = tuple(names)
        self.ids = tuple(int(i) for i in ids)
        self.distance = float(distance)
        self.occlusion_rate = float(occlusion_rate)
        self.occluded_mode = occluded
        self.solver_replaces_occlusion = solver_replaces_occlusion
        self.marker_noise = float(marker_noise)

        self.offsets = np.stack([b.offsets() for b in self.bodies])  # (2, 51, 3)
        self.bone_lengths = np.linalg.norm(self.offsets, axis=2)  # (2, 51)
        mo = [b.marker_offsets() for b in self.bodies]
        self.marker_bones = mo[0][0]
        self.marker_offsets = np.stack([m[1] for m in mo])  # (2, M, 3)
        self._marker_h = np.concatenate([self.marker_offsets, np.ones((2, N_MARKERS, 1))], axis=-1)
        self._stream_positions = self.offsets.astype("<f4")
        self._bone_ids = [((sid << 16) | BONE_IDS).astype("<i4") for sid in self.ids]
        self._all_marker_ids = np.concatenate([LabeledMarkers.make_id(sid, np.arange(1, N_MARKERS + 1)) for sid in self.ids])
        self._marker_size = np.where(_GLOVE, GLOVE_MARKER_SIZE, SUIT_MARKER_SIZE)

        facing = np.array([0.0, math.pi])
        self._facing = facing
        self._root_base = np.array([[0.0, self.offsets[p, 0, 1], (-0.5 if p == 0 else 0.5) * self.distance] for p in (0, 1)])
        c, s = np.cos(facing), np.sin(facing)
        self._facing_rot = np.stack([np.array([[ci, 0, si], [0, 1, 0], [-si, 0, ci]]) for ci, si in zip(c, s)])
        self._half_facing = 0.5 * facing
        self._local_template = np.zeros((1, 2, N_BONES, 4, 4))  # the constant parts of the bones' local transforms
        self._local_template[..., :3, 3] = self.offsets
        self._local_template[..., 3, 3] = 1.0
        self._script = _Script(conversation, dominant=(1, 1))
        self._build_patterns()
        self._occ_keys = np.array([_key(self.seed, 0x0CC1, p) for p in (0, 1)], dtype=np.uint64)
        self._occ_cache: dict[int, tuple] = {}  # a pure function of the slot: caching keeps frames order-independent
        self._occ_lock = threading.Lock()
        self._noise_key = np.uint64(_key(self.seed, 0x401CE))
        self._gate_mean: np.ndarray | None = None
        self._occ_p: np.ndarray | None = None

        self.activities = activities if activities is not None else Activities(self.names, self.seed)
        self.activities.geometry = self._clap_geometry
        self._activity_model_cache = None
        self._activity_lock = threading.Lock()
        self._last_T = 0.0
        self.hand_missing = tuple((self.activities.index(who), side) for who, side in hand_missing)
        self._hand_hidden: np.ndarray | None = None
        for who, side in self.hand_missing:
            if side not in ("L", "R"):
                raise ValueError(f"hand_missing: the hand is 'L' or 'R', not {side!r}")
            if self._hand_hidden is None:
                self._hand_hidden = np.zeros((2, N_MARKERS), dtype=bool)
            self._hand_hidden[who] |= np.array([n in GLOVE_MARKERS and n.startswith(side) for n in MARKER_NAMES])
        self._palm_local = np.array([[b.palm_point(side) for side in "LR"] for b in self.bodies])  # (2, 2, 3)
        self._mic_local = np.array([b.mic_offset() for b in self.bodies])  # (2, 3)

    # ------------------------------------------------------------------ model definitions

    def model_definitions(self) -> list:
        """Per performer the skeleton and its marker set, then the ``"all"`` marker set (Motive's order)."""
        out: list = []
        for name, sid, body in zip(self.names, self.ids, self.bodies):
            out.append(skeleton_description(name, sid, body))
            out.append(marker_set_description(name))
        out.append(MarkerSetDescription("all", tuple(f"{name}_{m}" for name in self.names for m in MARKER_NAMES)))
        return out

    # ------------------------------------------------------------------ the pose model

    def _build_patterns(self) -> None:
        rng = np.random.default_rng([self.seed, 0xB0D1])
        rest = {
            "ab.pitch": 0.02, "chest.pitch": 0.01, "neck.pitch": -0.04, "head.pitch": 0.03,
            "uarm.down": 1.45, "uarm.flex": 0.08, "uarm.lat": -0.05,
            "elbow.flex": 0.25, "elbow.pron": 0.15, "wrist.flex": 0.08,
            "Index1.flex": 0.30, "Index2.flex": 0.40, "Index3.flex": 0.25,
            "Middle1.flex": 0.35, "Middle2.flex": 0.45, "Middle3.flex": 0.30,
            "Ring1.flex": 0.40, "Ring2.flex": 0.50, "Ring3.flex": 0.30,
            "Pinky1.flex": 0.45, "Pinky2.flex": 0.55, "Pinky3.flex": 0.35,
            "Thumb1.flex": 0.20, "Thumb2.flex": 0.20, "Thumb3.flex": 0.15,
            "hipj.flex": 0.03, "hipj.abd": 0.04, "hipj.rot": 0.10, "knee.flex": 0.06, "ankle.dorsi": 0.03,
        }  # fmt: skip
        rest_vec = _pose_vector(rest)
        rest_vec[_dof_index("ankle.inv", "L")] -= 0.04  # feet flat despite the hip abduction
        rest_vec[_dof_index("ankle.inv", "R")] -= 0.04
        self._base = np.stack([rest_vec, rest_vec])  # (2, D)

        # ---- sinusoid channels: breathing, idle sway, independent finger drift
        idle_rms = {
            "root.x": 0.010, "root.z": 0.008, "hip.yaw": 0.03, "hip.pitch": 0.008, "hip.roll": 0.008,
            "ab.pitch": 0.012, "ab.roll": 0.008, "ab.yaw": 0.012, "chest.pitch": 0.012, "chest.roll": 0.008, "chest.yaw": 0.012,
            "neck.yaw": 0.04, "neck.pitch": 0.014, "neck.roll": 0.012, "head.yaw": 0.05, "head.pitch": 0.018, "head.roll": 0.015,
            "clav.elev": 0.01, "uarm.down": 0.03, "uarm.flex": 0.03, "uarm.lat": 0.02, "uarm.twist": 0.03,
            "elbow.flex": 0.05, "elbow.pron": 0.05, "wrist.flex": 0.05, "wrist.dev": 0.03,
        }  # fmt: skip
        n_idle, n_finger = 16, 20
        leg = self.offsets[:, bone_index("LShin"), 1] + self.offsets[:, bone_index("LFoot"), 1]  # negative
        freqs, phases, patterns = [], [], []
        for p in (0, 1):
            f = [rng.uniform(0.21, 0.28)]  # breathing
            pat = [_pose_vector({"chest.pitch": -0.012, "ab.pitch": -0.004, "clav.elev": 0.012})]
            for c in range(n_idle):
                f.append(float(np.exp(rng.uniform(np.log(0.04), np.log(0.5)))))
                values = {}
                for dof, rms in idle_rms.items():
                    values[dof] = rms * rng.normal() * math.sqrt(2.0 / n_idle)
                for side in "LR":  # the two arms drift independently
                    for dof in ("uarm.down", "uarm.flex", "elbow.flex", "wrist.flex"):
                        values[side + dof] = idle_rms[dof] * rng.normal() * math.sqrt(2.0 / n_idle)
                vec = _pose_vector({k: v for k, v in values.items() if k[0] not in "LR" or k[1:] not in _DOF})
                vec += _pose_vector({k: v for k, v in values.items() if k[0] in "LR" and k[1:] in _DOF})
                # the feet stay put while the pelvis sways: the legs lean, the ankles compensate
                dx, dz = vec[_ROOT_T], vec[_ROOT_T + 2]
                lean_x, lean_z = dx / -leg[p], dz / -leg[p]
                vec += _pose_vector({"Lhipj.abd": -lean_x, "Rhipj.abd": lean_x, "Lankle.inv": lean_x, "Rankle.inv": -lean_x,
                                     "hipj.flex": -lean_z, "ankle.dorsi": lean_z})  # fmt: skip
                pat.append(vec)
            for side in "LR":
                for finger in FINGERS:
                    for _ in range(n_finger // 10):
                        f.append(float(np.exp(rng.uniform(np.log(0.15), np.log(0.9)))))
                        a = rng.normal(0.0, 0.045)
                        drift = {f"{side}{finger}{j}.flex": gain * a for j, gain in ((1, 1.0), (2, 1.2), (3, 0.8))}
                        pat.append(_pose_vector(drift))
            pat = np.array(pat)
            # tenodesis: as the wrist extends the fingers flex, so even idle fingers follow their own wrist
            for side in "LR":
                wrist = pat[:, _dof_index("wrist.flex", side)] * _DOF["wrist.flex"][2]  # anatomical
                for finger in FINGERS[1:]:
                    for j, gain in ((1, 0.45), (2, 0.35), (3, 0.2)):
                        pat[:, _dof_index(f"{finger}{j}.flex", side)] += _DOF[f"{finger}{j}.flex"][2] * -gain * wrist
            freqs.append(f)
            phases.append(rng.uniform(0, 2 * np.pi, len(f)))
            patterns.append(pat)
        self._omega = 2 * np.pi * np.array(freqs)  # (2, NS)
        self._phase = np.array(phases)
        sin_patterns = np.array(patterns)  # (2, NS, D)

        # ---- script channels, per side: gesture space, beat, point, pointing direction, syllable beats; then the nod
        style = rng.uniform(0.85, 1.15, size=2)  # how expansive each performer gestures
        hand_patterns = {
            "space": {"uarm.down": -0.15, "uarm.flex": 0.32, "uarm.lat": -0.05, "uarm.twist": 0.3, "clav.elev": 0.02,
                      "elbow.flex": 1.05, "elbow.pron": 0.35, "wrist.flex": -0.15,
                      **{f"{f}{j}.flex": v for f in FINGERS[1:] for j, v in ((1, -0.2), (2, -0.2), (3, -0.1))},
                      "Thumb2.flex": -0.1, "chest.pitch": 0.01},
            "beat": {"elbow.flex": 0.35, "uarm.flex": 0.10, "uarm.down": -0.05, "wrist.flex": -0.35,
                     **{f"{f}{j}.flex": v for f in FINGERS[1:] for j, v in ((1, -0.25), (2, -0.2), (3, -0.1))},
                     **{f"{f}1.spread": v for f, v in (("Index", 0.06), ("Ring", -0.04), ("Pinky", -0.08))},
                     "Thumb1.flex": -0.15, "Thumb2.flex": -0.1},
            "point": {"uarm.down": -0.15, "uarm.flex": 1.0, "uarm.lat": -0.1, "uarm.twist": -0.3,
                      "elbow.flex": -0.9, "elbow.pron": 0.3,
                      "wrist.flex": -0.1, "Index1.flex": -0.15, "Index2.flex": -0.25, "Index3.flex": -0.2,
                      **{f"{f}{j}.flex": v for f in ("Middle", "Ring", "Pinky") for j, v in ((1, 1.0), (2, 1.2), (3, 0.7))},
                      "Thumb1.flex": 0.3, "Thumb2.flex": 0.4, "Thumb3.flex": 0.3},
            "pdir": {"uarm.lat": 1.0},
            "micro": {"elbow.flex": 0.12, "uarm.flex": 0.03, "wrist.flex": -0.10,
                      **{f"{f}{j}.flex": v for f in FINGERS[1:] for j, v in ((1, -0.08), (2, -0.06))}},
        }  # fmt: skip
        script_patterns = np.zeros((2, 2 * len(_SCRIPT_CHANNELS) + 1, D))
        for p in (0, 1):
            for h, side in enumerate("LR"):
                for c, name in enumerate(_SCRIPT_CHANNELS):
                    values = hand_patterns[name]
                    scale = 1.0 if name in ("pdir",) else style[p]
                    vec = _pose_vector({k: v * scale for k, v in values.items() if "{s}" in _DOF[k][0]}, sides=side)
                    vec += 0.5 * _pose_vector({k: v for k, v in values.items() if "{s}" not in _DOF[k][0]})
                    script_patterns[p, h * len(_SCRIPT_CHANNELS) + c] = vec
            script_patterns[p, -1] = _pose_vector({"neck.pitch": 0.35, "head.pitch": 0.65})  # × the nod amplitude
        # pointing turns the chest a little towards the target (direction + = the performer's left)
        for p in (0, 1):
            for h in (0, 1):
                script_patterns[p, h * len(_SCRIPT_CHANNELS) + 3, _dof_index("chest.yaw")] = 0.25 if h == 0 else -0.25
        self._n_sin = sin_patterns.shape[1]
        self._patterns = np.concatenate([sin_patterns, script_patterns], axis=1)  # (2, C, D)
        self._n_channels = self._patterns.shape[1]

    def _activations(self, t: np.ndarray) -> np.ndarray:
        """(n, 2, C) channel activations at sorted times ``t``."""
        n = len(t)
        S = np.empty((n, 2, self._n_channels))
        S[:, :, : self._n_sin] = np.sin(t[:, None, None] * self._omega + self._phase)
        sc = self._script
        sc.ensure(float(t[-1]))
        ns = len(_SCRIPT_CHANNELS)
        out = S[:, :, self._n_sin :]
        # gesture space: the union of the speaker's turn envelopes
        env, w = sc.evaluate("turn", t)
        space = 1.0 - np.exp(np.log1p(-np.minimum(env, 0.999999)) @ w)  # (n, 2)
        env, w = sc.evaluate("event", t)
        e = _saturate(env @ w, _EVENT_LIMITS)  # (n, 22)
        g = e[:, :16].reshape(n, 2, 8)
        micro = e[:, 16:20].reshape(n, 2, 2)
        out[:, :, 0] = 0.85 * space  # the non-dominant (left) hand a little less
        out[:, :, ns] = space
        out[:, :, [1, ns + 1]] = g[:, :, 0:2]
        out[:, :, [2, ns + 2]] = g[:, :, 2:4]
        out[:, :, [3, ns + 3]] = g[:, :, 4:6]
        out[:, :, [4, ns + 4]] = micro
        out[:, :, 2 * ns] = e[:, 20:22]
        return S

    def motion(self, t) -> Motion:
        """The ground-truth motion at genlock times ``t`` (s, any shape of array → flattened, sorted)."""
        t = np.sort(np.atleast_1d(np.asarray(t, dtype=float)).ravel())
        parts = [self._motion(t[i : i + 600]) for i in range(0, len(t), 600)]
        if len(parts) == 1:
            return parts[0]
        names = ("joints", "world_rotations", "local_quaternions", "markers")
        return Motion(t, *(np.concatenate([getattr(p, name) for p in parts]) for name in names))

    def _motion(self, t: np.ndarray, activities: bool = True) -> Motion:
        S = self._activations(t)
        pose = (S[:, :, None, :] @ self._patterns)[:, :, 0, :]  # (n, 2, D): rest pose + Σ activation × pattern
        pose += self._base
        _soft_limit(pose[..., :_ROOT_T])  # soft joint limits
        if activities and self.activities.any:
            self._apply_activities(t, S, pose)
        return self._kinematics(t, pose)

    def _kinematics(self, t: np.ndarray, pose: np.ndarray) -> Motion:
        """The motion of pose vectors ``pose`` (n, 2, D) (slot angles after the limits, root offset)."""
        n = len(pose)
        flat = pose[..., :_ROOT_T]
        half = flat.reshape(n, 2, N_BONES, N_SLOTS) * _HALF_SIGN
        half[..., 0, 0] += self._half_facing  # the root faces the other performer
        sc = np.empty(half.shape + (2,))  # (n, 2, 51, 4 slots, sin|cos)
        np.sin(half, out=sc[..., 0])
        np.cos(half, out=sc[..., 1])
        prod = (sc[..., 0, :, None] * sc[..., 1, None, :]).reshape(n, 2, N_BONES, 4)
        prod = (prod[..., :, None] * sc[..., 2, None, :]).reshape(n, 2, N_BONES, 8)
        prod = (prod[..., :, None] * sc[..., 3, None, :]).reshape(n, 2, N_BONES, 1, 16)
        q = (prod @ _COEF)[..., 0, :]  # (n, 2, 51, 4)
        local = np.repeat(self._local_template, n, axis=0) if n > 1 else self._local_template.copy()
        local[..., :3, :3] = _qmat(q)
        local[..., 0, :3, 3] = self._root_base + (self._facing_rot @ pose[..., _ROOT_T:, None])[..., 0]
        world = _fk(local)
        markers = (world[..., self.marker_bones, :3, :] @ self._marker_h[..., None])[..., 0]
        return Motion(t, world[..., :3, 3], world[..., :3, :3], q, markers)

    # ------------------------------------------------------------------ activities (the calibration routine)

    def set_activity(self, performer: int | str, activity: str, at: float | None = None) -> ActivityChange:
        """Switch ``performer`` (0, 1 or its asset name) to ``activity`` at genlock time ``at`` (s).

        ``at=None`` is now: the time of the latest frame made. The pose blends over
        :data:`rig.sim.activities.BLEND_S`; see :mod:`rig.sim.activities` for the activities.
        """
        return self.activities.set(performer, activity, self._last_T if at is None else at)

    def activity(self, performer: int | str, T: float | None = None) -> str:
        """The activity of ``performer`` at ``T`` (``None``: the last one scheduled, in effect or coming)."""
        p = self.activities.index(performer)
        return self.activities.latest(p) if T is None else self.activities.activity_at(p, float(T))

    def performer_index(self, performer: int | str) -> int:
        """0-based row of ``performer`` (0, 1 or an asset name)."""
        return self.activities.index(performer)

    def claps_between(self, t0: float, t1: float) -> list[ClapEvent]:
        """The claps whose contact time is in ``[t0, t1)`` (genlock s), by time."""
        return self.activities.claps_between(t0, t1)

    def mic_positions(self, T: float) -> np.ndarray:
        """(2, 3): each performer's headset microphone in the world at ``T`` (m)."""
        m = self._motion(np.array([float(T)]))
        return self._mics(m.joints[0], m.world_rotations[0])

    def _mics(self, joints: np.ndarray, world_r: np.ndarray) -> np.ndarray:
        return joints[:, _HEAD] + (world_r[:, _HEAD] @ self._mic_local[..., None])[..., 0]

    def _palms(self, joints: np.ndarray, world_r: np.ndarray, p: int) -> np.ndarray:
        """(…, 2, 3): performer ``p``'s palm surface centres (left, right) from joints (…, 2, 51, 3)."""
        hands = joints[..., p, _WRISTS, :]
        return hands + (world_r[..., p, _WRISTS, :, :] @ self._palm_local[p][..., None])[..., 0]

    def _clap_geometry(self, p: int, T: float) -> tuple[np.ndarray, np.ndarray]:
        m = self._motion(np.array([float(T)]))
        palms = self._palms(m.joints[0], m.world_rotations[0], p)
        return palms.mean(axis=0), self._mics(m.joints[0], m.world_rotations[0])

    def _apply_activities(self, t: np.ndarray, S: np.ndarray, pose: np.ndarray) -> None:
        """Blend every performer's pose (n, 2, D), in place, from its scheduled activities."""
        for p in (0, 1):
            parts = self.activities.weights(p, t)
            if not parts or (len(parts) == 1 and parts[0][0] == "conversation"):
                continue
            conversation = pose[:, p].copy()
            total = np.zeros_like(conversation)
            for activity, start, w in parts:
                value = conversation if activity == "conversation" else self._activity_pose(p, activity, start, t, S)
                total += w[:, None] * value
            pose[:, p] = total

    def _activity_pose(self, p: int, activity: str, start: float, t: np.ndarray, S: np.ndarray) -> np.ndarray:
        """(n, D): performer ``p``'s pose in ``activity`` (begun at ``start``) at times ``t``.

        T-pose and range of motion are exact rest-pose angles plus a quarter of the idle
        sway (the fingers a twelfth), not soft-limited (the routine goes to the edges of the ranges on purpose);
        standing (silent, speak, absent) is the conversation's idle pose without the
        script; the claps lift the arms of that idle pose into the solved clapping pose.
        """
        model = self._activity_model()
        ns = self._n_sin
        sway = S[:, p, :ns] @ self._patterns[p, :ns]  # breathing, idle sway, finger drift: (n, D)
        if activity == "tpose":
            return model["still"] * sway
        if activity in ("rom", "rom-quick"):
            pace = ROM_QUICK_PACE if activity == "rom-quick" else 1.0
            return model["still"] * sway + model["rom"].activations((t - start) * pace) @ model["rom_patterns"]
        idle = self._base[p] + sway
        _soft_limit(idle[:, :_ROOT_T])
        if activity in ("silent", "speak", "absent"):
            return idle
        if activity != "claps":
            raise ValueError(f"unknown activity {activity!r}; the activities are {', '.join(ACTIVITIES)}")
        e, c = clap_profile(t - start, self.activities.clap_offsets(p))
        mask = model["arm_mask"]
        arms = model["clap_arms"][p][mask] + c[:, None] * model["clap_open"][mask]
        out = idle.copy()
        out[:, mask] = (1.0 - e)[:, None] * idle[:, mask] + e[:, None] * arms
        return out

    def _activity_model(self) -> dict:
        """The routine's patterns and the clapping pose (solved once per set of bodies), built on first use."""
        if self._activity_model_cache is not None:
            return self._activity_model_cache
        with self._activity_lock:
            if self._activity_model_cache is None:
                rom = RomTimeline(rom_terms())
                arm_bones = [i for i, b in enumerate(SKELETON) if b.side and not any(k in b.name for k in ("Thigh", "Shin", "Foot", "Toe"))]
                mask = np.zeros(D, dtype=bool)
                for i in arm_bones:
                    mask[i * N_SLOTS : (i + 1) * N_SLOTS] = True
                still = np.full(D, 0.25)  # a quarter of the idle sway; the fingers held straighter still
                for i, b in enumerate(SKELETON):
                    if any(f in b.name for f in FINGERS):
                        still[i * N_SLOTS : (i + 1) * N_SLOTS] = 0.08
                self._activity_model_cache = {
                    "still": still,
                    "rom": rom,
                    "rom_patterns": np.array([_pose_vector({dof: 1.0}) for dof in rom.dofs]),
                    "arm_mask": mask,
                    "clap_arms": np.stack([self._solve_clap_arms(p) for p in (0, 1)]),
                    "clap_open": _pose_vector({"uarm.lat": 0.45}),  # how far the hands open between claps
                }
        return self._activity_model_cache

    def _solve_clap_arms(self, p: int) -> np.ndarray:
        """(D,): performer ``p``'s arm angles at a clap's contact.

        Upper arms forward (30°), elbows bent 92°, palms facing, fingers
        straight. Per side, Newton (least squares, finite differences) on the upper
        arm's horizontal adduction and twist and the wrist's flexion puts the palm's
        surface centre in the chest's mid-plane with the fingers parallel to it and
        the palm facing straight across: so the two palms meet flat there.
        """
        base = _pose_vector({
            "uarm.down": math.pi / 2, "uarm.flex": 0.55, "uarm.lat": -0.35, "elbow.flex": 1.6, "elbow.pron": 0.0,
            **{f"{f}{j}.flex": 0.05 for f in FINGERS[1:] for j in (1, 2, 3)}, "Thumb1.flex": -0.15, "Thumb2.flex": -0.1,
        })  # fmt: skip
        x = base.copy()
        chest = bone_index("Chest")
        for h, side in enumerate("LR"):
            unknowns = [_dof_index(d, side) for d in ("uarm.lat", "uarm.twist", "wrist.flex")]
            finger_dir = np.array([1.0 if side == "L" else -1.0, 0.0, 0.0])
            palm_normal = np.array([0.0, -1.0, 0.0])

            def residuals(vectors: np.ndarray) -> np.ndarray:
                pose = np.repeat(vectors[:, None, :], 2, axis=1)
                m = self._kinematics(np.zeros(len(vectors)), pose)
                rc, pc = m.world_rotations[:, p, chest], m.joints[:, p, chest]
                rh = m.world_rotations[:, p, _WRISTS[h]]
                palm = self._palms(m.joints, m.world_rotations, p)[:, h]
                rct = np.swapaxes(rc, -1, -2)
                palm_c = (rct @ (palm - pc)[..., None])[..., 0]
                f = (rct @ rh @ finger_dir)
                n = (rct @ rh @ palm_normal)
                return np.stack([palm_c[:, 0], f[:, 0], n[:, 1]], axis=1)

            eps = 1e-6
            for _ in range(30):
                trial = np.repeat(x[None, :], len(unknowns) + 1, axis=0)
                for k, i in enumerate(unknowns):
                    trial[k + 1, i] += eps
                r = residuals(trial)
                if np.abs(r[0]).max() < 1e-9:
                    break
                jac = (r[1:] - r[0]).T / eps
                step = np.linalg.lstsq(jac, -r[0], rcond=None)[0]
                x[unknowns] += np.clip(step, -0.3, 0.3)
            else:
                raise RuntimeError(f"the clapping pose of performer {p + 1} ({side}) did not converge: residuals {r[0]}")
        return x

    # ------------------------------------------------------------------ occlusion

    def _hand_proximity(self, joints: np.ndarray) -> np.ndarray:
        """(…, 2 performers, 2 hands) in 0..1: how close each wrist is to its own torso or to the other wrist."""
        hip = joints[..., _HIP, :][..., None, :]
        axis = joints[..., _NECK, :][..., None, :] - hip
        wrists = joints[..., _WRISTS, :]  # (…, 2, 2, 3)
        rel = wrists - hip
        u = np.clip((rel * axis).sum(-1) / (axis * axis).sum(-1), 0.0, 1.0)
        d_body = np.sqrt(((rel - u[..., None] * axis) ** 2).sum(-1))
        d_hands = np.sqrt(((wrists[..., 0, :] - wrists[..., 1, :]) ** 2).sum(-1))[..., None]
        return np.maximum(np.clip((0.30 - d_body) * (1 / 0.15), 0, 1), np.clip((0.25 - d_hands) * (1 / 0.15), 0, 1))

    def _gates(self, joints: np.ndarray) -> np.ndarray:
        """(…, 2, M): the chance that an occlusion event of each marker is in effect now.

        Hand and glove markers are hidden mostly when the hand is near the body or
        the other hand (0.25 + 0.75 × proximity); the others whenever an event says so.
        """
        gate_hand = 0.25 + 0.75 * self._hand_proximity(joints)  # (…, 2, 2)
        gates = np.ones(gate_hand.shape[:-1] + (N_MARKERS,))
        gates[..., _HANDISH] = gate_hand[..., _MARKER_HAND[_HANDISH]]
        return gates

    def _occlusion_probabilities(self) -> np.ndarray:
        """Per performer and marker, the chance that an event starts in a slot, calibrated to the rate.

        The expected gate of each marker is measured once on a fixed stretch of
        the motion (0-120 s at 4 Hz), so the calibration is deterministic.
        """
        if self._occ_p is None:
            sample = self._motion(np.arange(0.0, 120.0, 0.25), activities=False)  # the plain conversation: fixed
            gates = self._gates(sample.joints)  # (n, 2, M)
            target = np.minimum(self.occlusion_rate * _OCC_WEIGHTS * N_MARKERS / _OCC_WEIGHTS.sum(), 0.9 * gates.mean(axis=0))
            # events covering a moment are Poisson with mean x = rate · mean duration, and each is in effect
            # with the chance g: P(hidden) = E[1 - exp(-x g)]; solve that for x (Newton, from below)
            x = target / gates.mean(axis=0)
            for _ in range(20):
                e = np.exp(-x * gates)
                x = x + (target - (1.0 - e).mean(axis=0)) / (gates * e).mean(axis=0)
            self._gate_mean = gates.mean(axis=0)
            self._occ_p = np.minimum(x / _OCC_MEAN_S * _OCC_SLOT_S, 1.0)  # one event at most per slot, with this chance
        return self._occ_p

    def _occlusion_events(self, j0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(start, end, gate draw), each (2, M, S): the events of the slots that can cover slot ``j0``.

        Hashed from (seed, performer, marker, slot): a pure function of ``j0``, cached.
        """
        cached = self._occ_cache.get(j0)
        if cached is not None:
            return cached
        p = self._occlusion_probabilities()
        slot_numbers = np.arange(j0 - _OCC_SLOTS + 1, j0 + 1, dtype=np.int64)  # (S,)
        slots = slot_numbers.astype(np.uint64)  # negative slots wrap: only a key
        markers = np.arange(N_MARKERS, dtype=np.uint64)
        keys = self._occ_keys[:, None, None] ^ ((markers[None, :, None] << np.uint64(40)) + slots[None, None, :] * _GOLDEN)
        u = _uniform(_mix64(keys)[..., None] + np.arange(1, 5, dtype=np.uint64) * np.uint64(0xD1B54A32D192ED03))  # (2, M, S, 4)
        start = (slot_numbers.astype(np.float64) + u[..., 1]) * _OCC_SLOT_S
        start = np.where(u[..., 0] < p[..., None], start, np.inf)
        end = start + _OCC_MIN_S * np.exp(u[..., 2] * math.log(_OCC_MAX_S / _OCC_MIN_S))
        cached = (start, end, u[..., 3])
        with self._occ_lock:
            if len(self._occ_cache) >= 64:
                self._occ_cache.pop(next(iter(self._occ_cache)))
            self._occ_cache[j0] = cached
        return cached

    def _occluded(self, T: float, joints: np.ndarray) -> np.ndarray:
        """(2, M) bool: markers hidden from the cameras at time ``T`` (stateless: hashed events)."""
        if self.occlusion_rate <= 0.0:
            return np.zeros((2, N_MARKERS), dtype=bool)
        start, end, draw = self._occlusion_events(math.floor(T / _OCC_SLOT_S))
        candidates = (start <= T) & (T < end)
        if not candidates.any():
            return np.zeros((2, N_MARKERS), dtype=bool)
        gates = np.ones((2, N_MARKERS))
        gates[:, _HANDISH] = (0.25 + 0.75 * _proximity_one(joints))[:, _MARKER_HAND[_HANDISH]]
        return (candidates & (draw < gates[..., None])).any(axis=-1)

    # ------------------------------------------------------------------ frames

    def frame(self, k: int, T: float) -> PerformerFrame:
        """Everything Motive streams for frame ``k`` exposed at genlock time ``T`` (s), plus the truth."""
        self._last_T = float(T)
        m = self._motion(np.array([float(T)]))
        joints, world_r, q, markers = m.joints[0], m.world_rotations[0], m.local_quaternions[0], m.markers[0]
        occluded = self._occluded(float(T), joints)
        if self._hand_hidden is not None:  # a glove's markers never seen (the hand-missing fault)
            occluded = occluded | self._hand_hidden
        absent = self.activities.absent(float(T))
        gone = absent[0] or absent[1]
        if gone:  # out of the volume: nothing seen, nothing solved
            occluded = occluded.copy()
            occluded[[p for p in (0, 1) if absent[p]]] = True

        # per-frame noise: a hash of (seed, k), so that frames are independent of the order they are made in
        h = _mix64(self._noise_key ^ ((_NOISE_COUNTER + np.uint64((int(k) & 0xFFFFFFFFFFFF) << 16)) * _GOLDEN))
        gauss = _NORMALS[(h[: 6 * N_MARKERS] & _LOW16).astype(np.intp)].reshape(2, N_MARKERS, 3)
        u = ((h[6 * N_MARKERS :] >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)).reshape(2, 2, N_MARKERS)
        measured = markers + self.marker_noise * gauss

        skeletons = []
        for p in (0, 1):
            positions = self._stream_positions[p].copy()
            positions[0] = joints[p, 0]
            tracked = 0 if gone and absent[p] else 1
            skeletons.append(SkeletonData(self.ids[p], RigidBodies.from_columns(self._bone_ids[p], positions, q[p], 0.0, tracked)))

        visible = ~occluded
        size = self._marker_size * (1.0 + 0.03 * (2.0 * u[0] - 1.0))
        residual = 0.0002 + 0.0002 * u[1]
        if self.occluded_mode == "omit":  # Motive 2.0+: an occluded marker is not in the list at all
            keep = visible.ravel()
            labeled = LabeledMarkers.from_columns(self._all_marker_ids[keep], measured.reshape(-1, 3)[keep],
                                                  size.ravel()[keep], _VISIBLE, residual.ravel()[keep])  # fmt: skip
        elif not gone:
            labeled = LabeledMarkers.from_columns(
                self._all_marker_ids, np.where(visible[..., None], measured, markers), np.where(visible, size, 0.0).ravel(),
                np.where(visible, _VISIBLE, _FILLED).ravel(), np.where(visible, residual, 0.0).ravel(),
            )  # fmt: skip
        else:  # an absent performer's markers are not listed at all, not even as occluded
            listed = np.repeat(~np.array(absent), N_MARKERS)
            labeled = LabeledMarkers.from_columns(
                self._all_marker_ids[listed], np.where(visible[..., None], measured, markers).reshape(-1, 3)[listed],
                np.where(visible, size, 0.0).ravel()[listed], np.where(visible, _VISIBLE, _FILLED).ravel()[listed],
                np.where(visible, residual, 0.0).ravel()[listed],
            )  # fmt: skip

        filled = markers if self.solver_replaces_occlusion else np.zeros_like(markers)
        if gone:
            filled = filled.copy()
            filled[[p for p in (0, 1) if absent[p]]] = 0.0
        set_positions = np.where(visible[..., None], measured, filled).astype("<f4")
        marker_sets = [MarkerSetData(self.names[p], set_positions[p]) for p in (0, 1)]
        marker_sets.append(MarkerSetData("all", set_positions.reshape(-1, 3)))
        return PerformerFrame(
            k=int(k), T=float(T), marker_sets=marker_sets, skeletons=skeletons, labeled_markers=labeled,
            joints=joints, world_rotations=world_r, bone_lengths=self.bone_lengths, markers=markers, occluded=occluded,
        )  # fmt: skip


def _proximity_one(joints: np.ndarray) -> np.ndarray:
    """:meth:`Performers._hand_proximity` of one frame (2, 51, 3), in plain floats: faster for so few numbers."""
    out = np.empty((2, 2))
    for p, (hip, neck, left, right) in enumerate(joints[:, [_HIP, _NECK, *_WRISTS]].tolist()):
        ax, ay, az = neck[0] - hip[0], neck[1] - hip[1], neck[2] - hip[2]
        aa = ax * ax + ay * ay + az * az
        hands = math.dist(left, right)
        for h, w in enumerate((left, right)):
            rx, ry, rz = w[0] - hip[0], w[1] - hip[1], w[2] - hip[2]
            u = min(max((rx * ax + ry * ay + rz * az) / aa, 0.0), 1.0)
            body = math.sqrt((rx - u * ax) ** 2 + (ry - u * ay) ** 2 + (rz - u * az) ** 2)
            out[p, h] = max(min(max((0.30 - body) * (1 / 0.15), 0.0), 1.0), min(max((0.25 - hands) * (1 / 0.15), 0.0), 1.0))
    return out


def _as_index(rows: np.ndarray):
    """A slice for evenly spaced rows (a view, no gather), else the rows themselves."""
    if len(rows) == 1 or (len(rows) > 1 and len(set(np.diff(rows).tolist())) == 1 and rows[1] > rows[0]):
        step = int(rows[1] - rows[0]) if len(rows) > 1 else 1
        return slice(int(rows[0]), int(rows[-1]) + 1, step)
    return rows


_FK_LEVELS = [(_as_index(level), _as_index(PARENTS[level])) for level in LEVELS]


def _fk(local: np.ndarray) -> np.ndarray:
    """World transforms (…, 51, 4, 4) from local ones (the root's is already in world), level by level."""
    world = np.empty_like(local)
    world[..., 0, :, :] = local[..., 0, :, :]
    for level, parents in _FK_LEVELS:
        world[..., level, :, :] = np.matmul(world[..., parents, :, :], local[..., level, :, :])
    return world


__all__ = ["Performers", "PerformerFrame", "Motion", "Body", "BONE_NAMES", "MARKER_NAMES"]
