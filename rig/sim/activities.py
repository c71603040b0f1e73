"""What each simulated performer is doing: the calibration routine's activities, switched at run time.

The calibration routine (the paper's §3.1; issue 6) cues each participant through
a T-pose, a range-of-motion video, five claps and an audio-level check (silence,
then reading aloud). The simulated performers follow the same cues::

    >>> from rig.sim.conversation import Conversation
    >>> from rig.sim.performers import Performers
    >>> perf = Performers(Conversation(seed=3), seed=3)
    >>> perf.set_activity("Performer1", "claps", at=10.0)
    ActivityChange(T=10.0, performer=0, activity='claps')
    >>> perf.activity(0, 9.0), perf.activity(0, 12.0)
    ('conversation', 'claps')
    >>> [round(c.T, 2) for c in perf.claps_between(0.0, 100.0)][:2]   # contacts, genlock s
    [11.5, 12.49]

Activities (:data:`ACTIVITIES`):

``conversation``
    The scripted conversation (:mod:`rig.sim.conversation`): the default, and
    the state of every performer until told otherwise.
``tpose``
    The rest pose of the skeleton (arms along ±X, palms down, every bone
    frame parallel to the skeleton's), held, with a quarter of the idle sway
    and breathing. Silent.
``rom``
    A scripted range-of-motion routine of :data:`ROM_DURATION_S` (see
    :data:`ROM_SEGMENTS`): spine and neck; shoulders in all three axes with the
    clavicles; elbows, forearm pronation and wrists; every finger joint through
    0–83° flexion with the knuckles spreading and the thumb circling; each hip
    in three axes with its knee and ankle. Every joint leaves its rest pose by a
    large angle, in at least two axes where it has them (the skeleton
    calibration fits joint centres from this). Then the T-pose again, held.
    Silent.
``rom-quick``
    The same routine at :data:`ROM_QUICK_PACE` times the pace
    (:data:`ROM_QUICK_DURATION_S`): the same poses, faster, for a short demo; the
    calibration's fit uses a few hundred frames of the routine, so it needs the
    poses, not the time.
``claps``
    Arms forward, elbows bent, palms facing: :data:`CLAP_COUNT` claps about
    1 s apart (the first :data:`FIRST_CLAP_S` after the start). The hands close
    fast (~0.7 m/s each) and stop dead at contact, where the palms' surfaces
    touch in the performer's mid-plane; the contact is a ground-truth event
    (:class:`ClapEvent`) and a sound in both headsets. Then the arms come down.
    Silent otherwise.
``silent``
    Stands (idle sway), mouth closed: the headset carries its noise floor and
    the other's bleed only.
``speak``
    Stands and reads aloud: continuous speech (:class:`Monologue`) in the
    performer's own voice, whatever the conversation's turns say.
``absent``
    Out of the capture volume: none of the performer's markers is seen and the
    skeleton's bones are flagged not tracked. Silent.

Switching: :meth:`Activities.set` schedules a change at genlock time ``T``. The
pose blends from the old activity's to the new one's over :data:`BLEND_S`
(a C²-smooth weight), the voice fades the same way; marker visibility
(``absent``) switches at ``T``. A new change drops the performer's changes
scheduled at or after its time (the last cue wins). Everything is a pure
function of the schedule and the time, so frames and audio blocks may be made
in any order; a change must only be scheduled ahead of the frames and blocks
already made, which the simulated Motive's ``SimActivity`` command ensures by
switching :data:`COMMAND_LEAD_S` after it arrives.

Indices: in Python a performer is ``0`` or ``1`` (the rows of every array) or
its asset name; in text (the ``SimActivity`` command, the fault spec, the truth
files) performers are 1-based or named.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from rig.devices.acoustics import SPEED_OF_SOUND

from .conversation import Conversation, Turn, Voiced

__all__ = [
    "ACTIVITIES",
    "BLEND_S",
    "COMMAND_LEAD_S",
    "ROM_DURATION_S",
    "ROM_QUICK_PACE",
    "ROM_QUICK_DURATION_S",
    "ROM_SEGMENTS",
    "CLAP_COUNT",
    "FIRST_CLAP_S",
    "Activities",
    "ActivityChange",
    "ClapEvent",
    "Monologue",
    "rom_terms",
    "clap_profile",
]

ACTIVITIES = ("conversation", "tpose", "rom", "rom-quick", "claps", "silent", "speak", "absent")
#: Pose and voice cross-fade between two activities (s).
BLEND_S = 0.3
#: A ``SimActivity`` command takes effect this long after it arrives (s): later than any
#: mocap frame already built and any audio block already played (one JACK period is 43 ms).
COMMAND_LEAD_S = 0.1

# --------------------------------------------------------------------------- schedule


class ActivityChange(NamedTuple):
    """Performer ``performer`` (0-based) switches to ``activity`` at genlock time ``T`` (s)."""

    T: float
    performer: int
    activity: str


@dataclass(frozen=True)
class ClapEvent:
    """One clap: the palms of performer ``performer`` (0-based) touch at genlock time ``T``.

    ``index`` counts the claps of one ``claps`` activity from 1; ``point`` is the
    contact point (world, m: the midpoint of the two palms' surface centres);
    ``mic_distance`` (m) and ``travel_s`` (s, at 343 m/s) are from the point to
    each headset's microphone (performer 0's first), taken at ``T``.
    """

    performer: int
    index: int
    T: float
    point: tuple[float, float, float]
    mic_distance: tuple[float, float]
    travel_s: tuple[float, float]


def smootherstep(x):
    """0 for x ≤ 0, 1 for x ≥ 1, C² in between (6x⁵ − 15x⁴ + 10x³)."""
    x = np.minimum(np.maximum(x, 0.0), 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


class Activities:
    """The activity schedule of two performers, and the claps it implies.

    Thread-safe: writers (a command thread) take a lock and publish immutable
    tuples, readers (the frame and audio threads) read one snapshot without one.
    ``listeners`` are called with every :class:`ActivityChange` (the ground truth
    hooks in there). ``geometry(performer, T) -> (contact point (3,), mic positions
    (2, 3))`` is set by :class:`rig.sim.performers.Performers`, which owns the bodies.
    """

    def __init__(self, names: tuple[str, str] = ("Performer1", "Performer2"), seed: int = 0):
        self.names = tuple(names)
        self.seed = int(seed)
        self._lock = threading.Lock()
        self._changes: tuple[tuple[tuple[float, str], ...], tuple[tuple[float, str], ...]] = ((), ())
        self.listeners: list[Callable[[ActivityChange], None]] = []
        self.geometry: Callable[[int, float], tuple[np.ndarray, np.ndarray]] | None = None
        self._clap_cache: dict[tuple[int, float, int], ClapEvent] = {}
        rng = np.random.default_rng([self.seed, 0xC1A9])
        # the claps' rhythm, per performer: about 1 s apart, a little uneven as people clap
        self._clap_offsets = tuple(
            tuple(FIRST_CLAP_S + np.concatenate([[0.0], np.cumsum(1.0 + rng.uniform(-0.04, 0.04, CLAP_COUNT - 1))]))
            for _ in (0, 1)
        )

    # ------------------------------------------------------------------ who

    def index(self, performer: int | str) -> int:
        """0-based row of ``performer`` (0, 1, or an asset name)."""
        if isinstance(performer, (int, np.integer)) and not isinstance(performer, bool):
            if performer in (0, 1):
                return int(performer)
            raise ValueError(f"performer {performer} is not 0 or 1 (Python indices are 0-based)")
        if isinstance(performer, str) and performer in self.names:
            return self.names.index(performer)
        raise ValueError(f"no performer {performer!r}; the performers are 0, 1 or {', '.join(self.names)}")

    # ------------------------------------------------------------------ the schedule

    @property
    def any(self) -> bool:
        """Whether any change was ever scheduled (else everything is the plain conversation)."""
        c = self._changes
        return bool(c[0] or c[1])

    def set(self, performer: int | str, activity: str, at: float) -> ActivityChange:
        """Schedule ``performer`` to switch to ``activity`` at genlock time ``at`` (s)."""
        p = self.index(performer)
        if activity not in ACTIVITIES:
            raise ValueError(f"unknown activity {activity!r}; the activities are {', '.join(ACTIVITIES)}")
        at = float(at)
        if not math.isfinite(at):
            raise ValueError(f"the time of a change must be finite, not {at}")
        with self._lock:
            mine = tuple(c for c in self._changes[p] if c[0] < at) + ((at, activity),)
            changes = list(self._changes)
            changes[p] = mine
            self._changes = (changes[0], changes[1])
        change = ActivityChange(at, p, activity)
        for listener in list(self.listeners):
            listener(change)
        return change

    def changes(self, performer: int | str) -> tuple[tuple[float, str], ...]:
        """``((T, activity), …)`` scheduled for ``performer``, in time order."""
        return self._changes[self.index(performer)]

    def activity_at(self, performer: int, T: float) -> str:
        """The activity ``performer`` (0-based) is in at ``T`` (changes take effect at their time)."""
        current = "conversation"
        for t, activity in self._changes[performer]:
            if t > T:
                break
            current = activity
        return current

    def latest(self, performer: int) -> str:
        """The last activity scheduled for ``performer``: the one it is in or switching to."""
        changes = self._changes[performer]
        return changes[-1][1] if changes else "conversation"

    def _segments(self, performer: int):
        """``[(activity, start, end), …]``: the initial conversation from -inf, then each change."""
        changes = self._changes[performer]
        starts = [-math.inf] + [c[0] for c in changes]
        acts = ["conversation"] + [c[1] for c in changes]
        return [(a, s, e) for a, s, e in zip(acts, starts, starts[1:] + [math.inf])]

    def weights(self, performer: int, t: np.ndarray) -> list[tuple[str, float, np.ndarray]]:
        """``[(activity, start, weight (n,)), …]`` of the activities that shape ``performer`` at sorted times ``t``.

        Activity i's weight is ``s_i(t) − s_{i+1}(t)`` with ``s_i`` a smootherstep from
        its start over :data:`BLEND_S`; the weights are ≥ 0 and sum to 1. Empty when
        the performer never changed activity (the caller then leaves the conversation).
        """
        if not self._changes[performer]:
            return []
        t0, t1 = float(t[0]), float(t[-1])
        out = []
        for activity, start, end in self._segments(performer):
            if start > t1 or end + BLEND_S < t0:
                continue
            rise = 1.0 if start == -math.inf else smootherstep((t - start) * (1.0 / BLEND_S))
            fall = 0.0 if end == math.inf else smootherstep((t - end) * (1.0 / BLEND_S))
            w = np.broadcast_to(np.asarray(rise - fall, dtype=float), t.shape)
            if w.any():
                out.append((activity, start, w))
        return out

    def voice_gates(self, performer: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(conversation gain, reading gain), each (n,) in 0..1, of ``performer``'s voice at times ``t``.

        ``None`` when the performer never changed activity (the conversation, untouched).
        Only ``conversation`` lets the script's voice through and only ``speak`` reads.
        """
        changes = self._changes[performer]
        if not changes:
            return None
        conv = np.ones(t.shape)
        read = np.zeros(t.shape)
        previous = "conversation"
        for T, activity in changes:
            dc = float(activity == "conversation") - float(previous == "conversation")
            dr = float(activity == "speak") - float(previous == "speak")
            if dc or dr:
                s = smootherstep((t - T) * (1.0 / BLEND_S))
                if dc:
                    conv = conv + dc * s
                if dr:
                    read = read + dr * s
            previous = activity
        return np.clip(conv, 0.0, 1.0), np.clip(read, 0.0, 1.0)

    def absent(self, T: float) -> tuple[bool, bool]:
        """Per performer, whether it is out of view at ``T``."""
        if not self.any:
            return (False, False)
        return (self.activity_at(0, T) == "absent", self.activity_at(1, T) == "absent")

    # ------------------------------------------------------------------ claps

    def clap_offsets(self, performer: int) -> tuple[float, ...]:
        """Times of the contacts after the start of a ``claps`` activity (s)."""
        return self._clap_offsets[performer]

    def clap_times(self, performer: int) -> list[tuple[float, int, float]]:
        """``[(contact T, index 1.., activity start), …]`` of every clap the schedule lets happen.

        A clap happens if its contact comes before the performer's next change.
        """
        out = []
        for activity, start, end in self._segments(performer):
            if activity != "claps":
                continue
            for i, offset in enumerate(self._clap_offsets[performer]):
                if start + offset < end:
                    out.append((float(start + offset), i + 1, start))
        return out

    def claps_between(self, t0: float, t1: float) -> list[ClapEvent]:
        """The claps with contact time in ``[t0, t1)``, by time (both performers)."""
        if not self.any:
            return []
        found = []
        for p in (0, 1):
            for T, index, start in self.clap_times(p):
                if t0 <= T < t1:
                    found.append(self._event(p, T, index, start))
        found.sort(key=lambda e: e.T)
        return found

    def _event(self, performer: int, T: float, index: int, start: float) -> ClapEvent:
        key = (performer, start, index)
        cached = self._clap_cache.get(key)
        if cached is not None:
            return cached
        if self.geometry is None:
            raise RuntimeError("clap geometry needs the performers (Activities.geometry is not set)")
        point, mics = self.geometry(performer, T)
        distance = np.linalg.norm(np.asarray(mics) - np.asarray(point)[None, :], axis=1)

        event = ClapEvent(
            performer,
            index,
            T,
            tuple(float(x) for x in point),
            tuple(float(d) for d in distance),
            tuple(float(d / SPEED_OF_SOUND) for d in distance),
        )
        with self._lock:
            self._clap_cache[key] = event
        return event


# --------------------------------------------------------------------------- the claps' motion

CLAP_COUNT = 5
#: The first contact comes this long after the ``claps`` cue (s): the arms rise first.
FIRST_CLAP_S = 1.5
_APPROACH_S = 0.35  # hands close over this long, fastest at contact
_DEPART_S = 0.45  # and open again, slowly at first (the palms stay together a moment)
_RAISE = (0.1, 0.9)  # the arms rise into the clapping pose between these (s after the start)
_LOWER_S = (0.5, 1.3)  # and come down between these after the last contact


def clap_profile(t_rel: np.ndarray, offsets: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(arm envelope e, opening c), each (n,), at times ``t_rel`` after a ``claps`` cue.

    ``e`` lifts the arms from the idle pose (0) into the clapping pose (1); ``c`` is
    how far the hands are apart, 1 open, 0 touching: it falls as ``sin(π/2·τ/0.35 s)``
    into each contact (so the hands arrive at full speed and stop dead) and rises
    as ``sin²`` after it.
    """
    t_rel = np.asarray(t_rel, dtype=float)
    last = offsets[-1]
    e = smootherstep((t_rel - _RAISE[0]) / (_RAISE[1] - _RAISE[0])) - smootherstep(
        (t_rel - last - _LOWER_S[0]) / (_LOWER_S[1] - _LOWER_S[0])
    )
    c = np.ones(t_rel.shape)
    for offset in offsets:
        u = t_rel - offset
        before = (u > -_APPROACH_S) & (u <= 0.0)
        after = (u > 0.0) & (u < _DEPART_S)
        if before.any():
            c = np.where(before, np.minimum(c, np.sin(0.5 * np.pi * (-u) / _APPROACH_S)), c)
        if after.any():
            c = np.where(after, np.minimum(c, np.sin(0.5 * np.pi * u / _DEPART_S) ** 2), c)
    return e, c


# --------------------------------------------------------------------------- the range-of-motion routine

#: The routine: ``(name, start s, duration s, terms)``; each term ``(dof, kind, amplitude, cycles, phase, offset)``
#: on an anatomical degree of freedom of :mod:`rig.sim.performers` (both sides mirrored unless
#: the dof names its side, e.g. ``"Lknee.flex"``). Kinds: ``"hold"`` = amplitude × window;
#: ``"swing"`` = amplitude × window × (offset + sin(2π·cycles·u + phase)); ``"flex"`` =
#: amplitude × ½(1 − cos 2π·cycles·u), from 0 to the amplitude and back (integer cycles);
#: ``u`` runs 0..1 over the term and the window rises and falls in 1 s (C²).
ROM_SEGMENTS: tuple = (
    # the trunk bends forward/back, side to side and twists, the lumbar (Ab) and thoracic (Chest)
    # parts each at their own pace; the head nods, tilts and turns while the neck tucks and juts
    # the chin: every spine joint's motion is its own (frequencies and phases differ), so the
    # calibration can tell where each of the four joints is
    (
        "spine and neck",
        0.5,
        11.0,
        (
            ("ab.yaw", "swing", 0.30, 2.0, 0.0, 0.0),
            ("chest.yaw", "swing", 0.40, 3.0, 1.2, 0.0),
            ("ab.pitch", "swing", 0.30, 1.5, 0.0, 0.0),
            ("chest.pitch", "swing", 0.35, 2.5, 2.0, 0.0),
            ("ab.roll", "swing", 0.25, 2.5, 1.0, 0.0),
            ("chest.roll", "swing", 0.30, 3.5, 0.3, 0.0),
            ("neck.yaw", "swing", 0.50, 3.0, 0.5, 0.0),
            ("head.yaw", "swing", 0.60, 4.5, 2.5, 0.0),
            ("neck.pitch", "swing", 0.40, 3.5, 0.0, 0.0),
            ("head.pitch", "swing", 0.45, 5.0, 1.8, 0.0),
            ("neck.roll", "swing", 0.35, 2.0, 2.0, 0.0),
            ("head.roll", "swing", 0.35, 4.0, 0.4, 0.0),
        ),
    ),
    (
        "shoulders",
        11.5,
        10.0,
        (
            ("uarm.down", "swing", 0.70, 2.0, 0.0, 0.9),
            ("uarm.flex", "swing", 0.90, 2.5, 0.7, 0.0),
            ("uarm.lat", "swing", 0.80, 1.5, 1.5, -0.4),
            ("uarm.twist", "swing", 1.00, 3.5, 0.3, 0.0),
            ("clav.elev", "swing", 0.40, 3.0, 0.0, 0.0),
            ("clav.prot", "swing", 0.35, 2.0, 1.0, 0.0),
            ("elbow.flex", "flex", 0.80, 2.0, 0.0, 0.0),
        ),
    ),
    (
        "elbows, forearms and wrists",
        21.5,
        9.0,
        (
            ("uarm.down", "hold", 0.90, 0.0, 0.0, 0.0),
            ("uarm.lat", "hold", -0.50, 0.0, 0.0, 0.0),
            ("uarm.twist", "swing", 0.40, 2.0, 0.0, 0.0),
            ("elbow.flex", "flex", 2.10, 3.0, 0.0, 0.0),
            ("elbow.pron", "swing", 1.10, 3.5, 0.0, 0.0),
            ("wrist.flex", "swing", 0.85, 4.5, 0.0, 0.0),
            ("wrist.dev", "swing", 0.40, 3.0, 1.0, 0.1),
        ),
    ),
    (
        "fingers",
        30.5,
        16.0,
        (
            ("uarm.down", "hold", 0.60, 0.0, 0.0, 0.0),
            ("uarm.lat", "hold", -0.80, 0.0, 0.0, 0.0),
            ("elbow.flex", "hold", 0.60, 0.0, 0.0, 0.0),
            ("Index1.spread", "swing", 0.30, 3.5, 0.0, 0.0),
            ("Middle1.spread", "swing", 0.15, 3.5, 0.0, 0.0),
            ("Ring1.spread", "swing", -0.25, 3.5, 0.0, 0.0),
            ("Pinky1.spread", "swing", -0.35, 3.5, 0.0, 0.0),
            ("Thumb1.spread", "swing", 0.45, 3.5, 1.0, 0.0),
        ),
    ),
    ("hips, knees and ankles", 46.5, 12.0, ()),
)
ROM_DURATION_S = 59.0
#: ``rom-quick``: the routine this many times faster (about 20 s).
ROM_QUICK_PACE = 3.0
ROM_QUICK_DURATION_S = ROM_DURATION_S / ROM_QUICK_PACE

_THUMB_FLEX = (1.25, 1.25, 1.30)
#: The long fingers' exercises, in order: ``(what, start s after the segment's, duration s, cycles,
#: (MCP, PIP, DIP) flexion rad, (MCP, PIP, DIP) lag s)``. The knuckles alone (a "tabletop"), the two
#: finger joints alone (a hook: the end joint follows the middle one by about 2/3, a little behind it,
#: as tendons couple them), then fists, the fingers one after the other (a wave, the knuckles last).
_FINGER_EXERCISES = (
    ("tabletop", 0.3, 3.4, 2.0, (1.40, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ("hook", 3.9, 3.8, 2.0, (0.0, 1.55, 1.10), (0.0, 0.0, 0.40)),
    ("fist", 7.9, 4.0, 2.0, (1.30, 1.50, 1.05), (0.45, 0.0, -0.30)),
    ("end joints", 12.1, 3.4, 2.0, (0.0, 0.45, 1.20), (0.0, 0.0, 0.25)),
)
#: the thumb's end joint alone (the other thumb joints straight), during the fingers' "end joints"
_THUMB_IP = (12.1, 3.4, 2.0, 1.15)


def rom_terms() -> list[tuple[str, str, float, float, float, float, float, float]]:
    """Every term of the routine as ``(dof, kind, start, duration, amplitude, cycles, phase, offset)``."""
    terms = []
    for name, start, duration, items in ROM_SEGMENTS:
        for dof, kind, amp, cycles, phase, offset in items:
            terms.append((dof, kind, start, duration, amp, cycles, phase, offset))
        if name == "fingers":
            # the thumb flexes three times and circles (its spread) all along
            for j, amp in enumerate(_THUMB_FLEX, start=1):
                terms.append((f"Thumb{j}.flex", "flex", start + 0.3 + 0.05 * j, 11.4, amp, 3.0, 0.0, 0.0))
            t0, length, cycles, amp = _THUMB_IP
            terms.append(("Thumb3.flex", "flex", start + t0, length - 0.6, amp, cycles, 0.0, 0.0))
            for _, t0, length, cycles, amps, lags in _FINGER_EXERCISES:
                for f, finger in enumerate(("Index", "Middle", "Ring", "Pinky")):
                    for j, (amp, lag) in enumerate(zip(amps, lags), start=1):
                        if amp:
                            terms.append(
                                (
                                    f"{finger}{j}.flex",
                                    "flex",
                                    start + t0 + 0.12 * f + lag,
                                    length - 0.6,
                                    amp,
                                    cycles,
                                    0.0,
                                    0.0,
                                )
                            )
        if name == "hips, knees and ankles":
            half = duration / 2
            for k, side in enumerate("LR"):
                s = start + k * half
                terms += [
                    (f"{side}hipj.flex", "flex", s, half, 1.10, 2.0, 0.0, 0.0),
                    (f"{side}knee.flex", "flex", s + 0.4, half - 0.6, 1.50, 2.0, 0.0, 0.0),
                    (f"{side}hipj.abd", "swing", s, half, 0.30, 1.5, 0.0, 0.6),
                    (f"{side}hipj.rot", "swing", s, half, 0.45, 2.5, 1.0, 0.0),
                    (f"{side}ankle.dorsi", "swing", s, half, 0.45, 3.0, 0.0, 0.0),
                    (f"{side}ankle.inv", "swing", s, half, 0.35, 2.0, 0.5, 0.0),
                ]
    return terms


class RomTimeline:
    """The routine's term activations at times after the cue: ``activations(t_rel) @ patterns`` is the pose offset."""

    _KINDS = {"hold": 0, "swing": 1, "flex": 2}

    def __init__(self, terms):
        self.dofs = [t[0] for t in terms]
        cols = np.array([[self._KINDS[t[1]], *t[2:]] for t in terms], dtype=float).T
        self.kind, self.start, self.duration, self.amp, self.cycles, self.phase, self.offset = cols
        self.ramp = np.minimum(1.0, self.duration / 4)

    def activations(self, t_rel: np.ndarray) -> np.ndarray:
        """(n, terms) values of every term."""
        tt = np.asarray(t_rel, dtype=float)[:, None]
        u = np.clip((tt - self.start) / self.duration, 0.0, 1.0)
        window = smootherstep((tt - self.start) / self.ramp) - smootherstep(
            (tt - self.start - self.duration + self.ramp) / self.ramp
        )
        swing = window * (self.offset + np.sin(2 * np.pi * self.cycles * u + self.phase))
        flex = 0.5 * (1.0 - np.cos(2 * np.pi * self.cycles * u))
        value = np.where(self.kind == 0, window, np.where(self.kind == 1, swing, flex))
        return self.amp * value


# --------------------------------------------------------------------------- reading aloud


class Monologue(Conversation):
    """One person reading aloud: sentences of phrases of syllables, only speaker 0, no listener.

    A :class:`~rig.sim.conversation.Conversation` whose script has one speaker
    talking continuously (short pauses between phrases and sentences, no
    backchannels, gestures or nods), at pitch ``f0``; the headsets render it in
    the reading performer's voice.
    """

    def __init__(self, seed: int = 0, f0: float = 115.0):
        super().__init__(seed=seed, f0=(f0, f0), overlap_probability=0.0, mean_turn_s=5.0)

    def _add_turn(self) -> None:
        rng = self._rng
        start = self.turns[-1].end + rng.uniform(0.35, 0.6) if self.turns else 0.0
        length = float(np.clip(rng.lognormal(np.log(self.mean_turn_s), 0.3), 2.0, 12.0))
        end = start + length
        self.turns.append(Turn(0, start, end))
        t = start
        f0 = self.mean_f0[0] * rng.uniform(1.1, 1.2)
        while t < end:
            for _ in range(int(rng.integers(4, 12))):
                duration = rng.uniform(0.12, 0.30)
                if t + duration > end:
                    break
                level = float(np.clip(rng.normal(0.75, 0.12), 0.35, 1.0))
                f0_next = f0 * rng.uniform(0.95, 1.0)
                self.voiced.append(Voiced(0, t, t + duration, level, f0, f0_next))
                f0 = f0_next
                t += duration + rng.uniform(0.02, 0.07)
            t += rng.uniform(0.15, 0.4)
            f0 = self.mean_f0[0] * rng.uniform(1.0, 1.15)
        self._until = max(self._until, end)
