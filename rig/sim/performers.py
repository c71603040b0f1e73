"""Two simulated people talking face to face, as Motive would track and stream them.

:class:`Performers` turns the shared conversation script
(:class:`rig.sim.conversation.Conversation`) into full-body-with-fingers motion
and into what Motive streams for it: one skeleton per performer (51 bones,
:mod:`rig.devices.skeleton`, scaled to each body by :mod:`rig.sim.skeleton`), labeled suit
and glove markers, and marker sets::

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
left at +X (see :mod:`rig.devices.skeleton`).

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

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from rig.devices.skeleton import (
    BONE_IDS,
    FINGERS,
    GLOVE_MARKER_SIZE,
    GLOVE_MARKERS,
    MARKER_NAMES,
    N_BONES,
    N_MARKERS,
    SKELETON,
    SUIT_MARKER_SIZE,
    bone_index,
)
from rig.natnet import (
    LabeledMarkers,
    MarkerParams,
    MarkerSetData,
    MarkerSetDescription,
    RigidBodies,
    SkeletonData,
)

from .activities import (
    ACTIVITIES,
    ROM_QUICK_PACE,
    Activities,
    ActivityChange,
    ClapEvent,
    RomTimeline,
    clap_profile,
    rom_terms,
)
from .conversation import Conversation
from .counter_noise import GOLDEN, LOW16, NORMALS, hash_key, mix64
from .occlusion import MarkerOcclusion
from .pose import (
    HALF_SIGN,
    N_SLOTS,
    POSE_SIZE,
    ROOT_T,
    dof_index,
    forward_transforms,
    pose_vector,
    quaternion_matrices,
    slot_quaternions,
    soft_limit,
)
from .pose_patterns import build_patterns
from .script_arrays import EVENT_LIMITS, SCRIPT_CHANNELS, ScriptArrays, saturate
from .skeleton import Body, marker_set_description, skeleton_description

__all__ = ["DEFAULT_BODIES", "Motion", "PerformerFrame", "Performers"]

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
_NOISE_COUNTER = np.arange(2 * N_MARKERS * 5, dtype=np.uint64)  # 3 normals + 2 uniforms per marker
_HEAD = bone_index("Head")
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
        marker_numbers = np.arange(1, N_MARKERS + 1)
        self._all_marker_ids = np.concatenate([LabeledMarkers.make_id(sid, marker_numbers) for sid in self.ids])
        self._marker_size = np.where(_GLOVE, GLOVE_MARKER_SIZE, SUIT_MARKER_SIZE)

        facing = np.array([0.0, math.pi])
        self._facing = facing
        self._root_base = np.array(
            [[0.0, self.offsets[p, 0, 1], (-0.5 if p == 0 else 0.5) * self.distance] for p in (0, 1)]
        )
        c, s = np.cos(facing), np.sin(facing)
        self._facing_rot = np.stack([np.array([[ci, 0, si], [0, 1, 0], [-si, 0, ci]]) for ci, si in zip(c, s)])
        self._half_facing = 0.5 * facing
        self._local_template = np.zeros((1, 2, N_BONES, 4, 4))  # the constant parts of the bones' local transforms
        self._local_template[..., :3, 3] = self.offsets
        self._local_template[..., 3, 3] = 1.0
        self._script = ScriptArrays(conversation, dominant=(1, 1))
        patterns = build_patterns(self.seed, self.offsets)
        self._base, self._omega, self._phase, self._patterns = (
            patterns.base,
            patterns.omega,
            patterns.phase,
            patterns.patterns,
        )
        self._n_sin = patterns.n_sin
        self._n_channels = self._patterns.shape[1]
        self._occlusion = MarkerOcclusion(self.seed, self.occlusion_rate, self._occlusion_sample)
        self._noise_key = np.uint64(hash_key(self.seed, 0x401CE))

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

    def _activations(self, t: np.ndarray) -> np.ndarray:
        """(n, 2, C) channel activations at sorted times ``t``."""
        n = len(t)
        S = np.empty((n, 2, self._n_channels))
        S[:, :, : self._n_sin] = np.sin(t[:, None, None] * self._omega + self._phase)
        sc = self._script
        sc.ensure(float(t[-1]))
        ns = len(SCRIPT_CHANNELS)
        out = S[:, :, self._n_sin :]
        # gesture space: the union of the speaker's turn envelopes
        env, w = sc.evaluate("turn", t)
        space = 1.0 - np.exp(np.log1p(-np.minimum(env, 0.999999)) @ w)  # (n, 2)
        env, w = sc.evaluate("event", t)
        e = saturate(env @ w, EVENT_LIMITS)  # (n, 22)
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
        # (n, 2, POSE_SIZE): rest pose + Σ activation × pattern
        pose = (S[:, :, None, :] @ self._patterns)[:, :, 0, :]
        pose += self._base
        soft_limit(pose[..., :ROOT_T])  # soft joint limits
        if activities and self.activities.any:
            self._apply_activities(t, S, pose)
        return self._kinematics(t, pose)

    def _kinematics(self, t: np.ndarray, pose: np.ndarray) -> Motion:
        """The motion of pose vectors ``pose`` (n, 2, POSE_SIZE) (slot angles after the limits, root offset)."""
        n = len(pose)
        flat = pose[..., :ROOT_T]
        half = flat.reshape(n, 2, N_BONES, N_SLOTS) * HALF_SIGN
        half[..., 0, 0] += self._half_facing  # the root faces the other performer
        q = slot_quaternions(half)  # (n, 2, 51, 4)
        local = np.repeat(self._local_template, n, axis=0) if n > 1 else self._local_template.copy()
        local[..., :3, :3] = quaternion_matrices(q)
        local[..., 0, :3, 3] = self._root_base + (self._facing_rot @ pose[..., ROOT_T:, None])[..., 0]
        world = forward_transforms(local)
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
        """Blend every performer's pose (n, 2, POSE_SIZE), in place, from its scheduled activities."""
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
        """(n, POSE_SIZE): performer ``p``'s pose in ``activity`` (begun at ``start``) at times ``t``.

        T-pose and range of motion are exact rest-pose angles plus a quarter of the idle
        sway (the fingers a twelfth), not soft-limited (the routine goes to the edges of the ranges on purpose);
        standing (silent, speak, absent) is the conversation's idle pose without the
        script; the claps lift the arms of that idle pose into the solved clapping pose.
        """
        model = self._activity_model()
        ns = self._n_sin
        sway = S[:, p, :ns] @ self._patterns[p, :ns]  # breathing, idle sway, finger drift: (n, POSE_SIZE)
        if activity == "tpose":
            return model["still"] * sway
        if activity in ("rom", "rom-quick"):
            pace = ROM_QUICK_PACE if activity == "rom-quick" else 1.0
            return model["still"] * sway + model["rom"].activations((t - start) * pace) @ model["rom_patterns"]
        idle = self._base[p] + sway
        soft_limit(idle[:, :ROOT_T])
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
                legs = ("Thigh", "Shin", "Foot", "Toe")
                arm_bones = [i for i, b in enumerate(SKELETON) if b.side and not any(k in b.name for k in legs)]
                mask = np.zeros(POSE_SIZE, dtype=bool)
                for i in arm_bones:
                    mask[i * N_SLOTS : (i + 1) * N_SLOTS] = True
                still = np.full(POSE_SIZE, 0.25)  # a quarter of the idle sway; the fingers held straighter still
                for i, b in enumerate(SKELETON):
                    if any(f in b.name for f in FINGERS):
                        still[i * N_SLOTS : (i + 1) * N_SLOTS] = 0.08
                self._activity_model_cache = {
                    "still": still,
                    "rom": rom,
                    "rom_patterns": np.array([pose_vector({dof: 1.0}) for dof in rom.dofs]),
                    "arm_mask": mask,
                    "clap_arms": np.stack([self._solve_clap_arms(p) for p in (0, 1)]),
                    "clap_open": pose_vector({"uarm.lat": 0.45}),  # how far the hands open between claps
                }
        return self._activity_model_cache

    def _solve_clap_arms(self, p: int) -> np.ndarray:
        """(POSE_SIZE,): performer ``p``'s arm angles at a clap's contact.

        Upper arms forward (30°), elbows bent 92°, palms facing, fingers
        straight. Per side, Newton (least squares, finite differences) on the upper
        arm's horizontal adduction and twist and the wrist's flexion puts the palm's
        surface centre in the chest's mid-plane with the fingers parallel to it and
        the palm facing straight across: so the two palms meet flat there.
        """
        base = pose_vector(
            {
                "uarm.down": math.pi / 2,
                "uarm.flex": 0.55,
                "uarm.lat": -0.35,
                "elbow.flex": 1.6,
                "elbow.pron": 0.0,
                **{f"{f}{j}.flex": 0.05 for f in FINGERS[1:] for j in (1, 2, 3)},
                "Thumb1.flex": -0.15,
                "Thumb2.flex": -0.1,
            }
        )
        x = base.copy()
        chest = bone_index("Chest")
        for h, side in enumerate("LR"):
            unknowns = [dof_index(d, side) for d in ("uarm.lat", "uarm.twist", "wrist.flex")]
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
                f = rct @ rh @ finger_dir
                n = rct @ rh @ palm_normal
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
                raise RuntimeError(
                    f"the clapping pose of performer {p + 1} ({side}) did not converge: residuals {r[0]}"
                )
        return x

    # ------------------------------------------------------------------ occlusion

    def _occlusion_sample(self) -> np.ndarray:
        """The joints of the plain conversation over 0-120 s at 4 Hz: what the occlusion rate is calibrated on."""
        return self._motion(np.arange(0.0, 120.0, 0.25), activities=False).joints

    def _occlusion_probabilities(self) -> np.ndarray:
        """Per performer and marker, the chance that an occlusion burst starts in a slot (:mod:`rig.sim.occlusion`)."""
        return self._occlusion.probabilities()

    # ------------------------------------------------------------------ frames

    def frame(self, k: int, T: float) -> PerformerFrame:
        """Everything Motive streams for frame ``k`` exposed at genlock time ``T`` (s), plus the truth."""
        self._last_T = float(T)
        m = self._motion(np.array([float(T)]))
        joints, world_r, q, markers = m.joints[0], m.world_rotations[0], m.local_quaternions[0], m.markers[0]
        occluded = self._occlusion.occluded(float(T), joints)
        if self._hand_hidden is not None:  # a glove's markers never seen (the hand-missing fault)
            occluded = occluded | self._hand_hidden
        absent = self.activities.absent(float(T))
        gone = absent[0] or absent[1]
        if gone:  # out of the volume: nothing seen, nothing solved
            occluded = occluded.copy()
            occluded[[p for p in (0, 1) if absent[p]]] = True

        # per-frame noise: a hash of (seed, k), so that frames are independent of the order they are made in
        h = mix64(self._noise_key ^ ((_NOISE_COUNTER + np.uint64((int(k) & 0xFFFFFFFFFFFF) << 16)) * GOLDEN))
        gauss = NORMALS[(h[: 6 * N_MARKERS] & LOW16).astype(np.intp)].reshape(2, N_MARKERS, 3)
        u = ((h[6 * N_MARKERS :] >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)).reshape(
            2, 2, N_MARKERS
        )
        measured = markers + self.marker_noise * gauss

        skeletons = []
        for p in (0, 1):
            positions = self._stream_positions[p].copy()
            positions[0] = joints[p, 0]
            tracked = 0 if gone and absent[p] else 1
            bones = RigidBodies.from_columns(self._bone_ids[p], positions, q[p], 0.0, tracked)
            skeletons.append(SkeletonData(self.ids[p], bones))

        visible = ~occluded
        labeled = self._labeled_markers(measured, markers, visible, u, absent if gone else None)

        filled = markers if self.solver_replaces_occlusion else np.zeros_like(markers)
        if gone:
            filled = filled.copy()
            filled[[p for p in (0, 1) if absent[p]]] = 0.0
        set_positions = np.where(visible[..., None], measured, filled).astype("<f4")
        marker_sets = [MarkerSetData(self.names[p], set_positions[p]) for p in (0, 1)]
        marker_sets.append(MarkerSetData("all", set_positions.reshape(-1, 3)))
        return PerformerFrame(
            k=int(k),
            T=float(T),
            marker_sets=marker_sets,
            skeletons=skeletons,
            labeled_markers=labeled,
            joints=joints,
            world_rotations=world_r,
            bone_lengths=self.bone_lengths,
            markers=markers,
            occluded=occluded,
        )

    def _labeled_markers(self, measured, markers, visible, u, absent) -> LabeledMarkers:
        """The labeled-marker section: measured positions (2, M, 3) where ``visible``, the occluded ones as Motive
        reports them (:attr:`occluded_mode`); ``u`` (2, 2, M) uniform draws for the sizes and residuals; ``absent``
        (per performer, or None) leaves an out-of-view performer's markers out of the list."""
        size = self._marker_size * (1.0 + 0.03 * (2.0 * u[0] - 1.0))
        residual = 0.0002 + 0.0002 * u[1]
        if self.occluded_mode == "omit":  # Motive 2.0+: an occluded marker is not in the list at all
            keep = visible.ravel()
            positions = measured.reshape(-1, 3)[keep]
            return LabeledMarkers.from_columns(
                self._all_marker_ids[keep], positions, size.ravel()[keep], _VISIBLE, residual.ravel()[keep]
            )
        positions = np.where(visible[..., None], measured, markers)
        sizes = np.where(visible, size, 0.0).ravel()
        params = np.where(visible, _VISIBLE, _FILLED).ravel()
        residuals = np.where(visible, residual, 0.0).ravel()
        if absent is None:
            return LabeledMarkers.from_columns(self._all_marker_ids, positions, sizes, params, residuals)
        # an absent performer's markers are not listed at all, not even as occluded
        listed = np.repeat(~np.array(absent), N_MARKERS)
        return LabeledMarkers.from_columns(
            self._all_marker_ids[listed],
            positions.reshape(-1, 3)[listed],
            sizes[listed],
            params[listed],
            residuals[listed],
        )
