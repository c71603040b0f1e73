"""The session protocol's model: the participants, the subsessions and their phases, as frozen dataclasses.

:func:`sessions.protocol.load_protocol` builds a :class:`Protocol` from a file; every mistake is a
:class:`ProtocolError` naming the file, line and key (the shape of a ``rig.toml`` error).
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.coordinator.config import ConfigError
from rig.store import InvalidNameError, validate_name

from sessions.errors import SessionsError

__all__ = [
    "ProtocolError",
    "Participant",
    "Phase",
    "Subsession",
    "CalibrationPlan",
    "Protocol",
    "ROLES",
    "KINDS",
    "CALIBRATION_STEPS",
    "ROM_VIDEOS",
    "PHASES",
    "MAX_SUBSESSIONS",
    "MAX_DURATION_S",
    "phase_take_name",
]

ROLES = ("A", "B")
KINDS = ("conversation", "retelling")
CALIBRATION_STEPS = ("rom", "audio", "claps")
ROM_VIDEOS = ("full", "quick")  # calibration.routine.ROM_VIDEOS
PHASES = {"conversation": ("talk",), "retelling": ("watch", "tell", "retell")}
MAX_SUBSESSIONS = 8
#: The longest phase a protocol may give: the whole session is about an hour, so hours mean a typo.
MAX_DURATION_S = 4 * 3600.0


class ProtocolError(ConfigError, SessionsError):
    """A protocol that cannot be run; ``path``, ``line`` (1-based) and ``key`` say where, ``None`` when unknown.

    ``str()`` reads ``default.toml:12: subsessions[1].kind: <message>``; unknown parts are left out.
    The same shape as a ``rig.toml`` error (:class:`rig.coordinator.config.ConfigError`).
    """


# ---------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class Participant:
    """One of the pair: ``id`` (a name), ``role`` ``A``/``B``, Motive ``asset``, 1-based audio ``channel``."""

    id: str
    role: str
    asset: str
    channel: int


@dataclass(frozen=True)
class Phase:
    """One step of a subsession; ``record`` phases are one take each (see :meth:`Protocol.take_name`).

    ``target_s`` is what the operator's elapsed time is shown against; ``max_s`` (or ``None``)
    a hard stop. ``speaker``/``listener`` (tell, retell) and ``outside`` (watch) are participant
    ids. ``instructions`` is the text the operator reads aloud.
    """

    name: str
    record: bool
    target_s: float
    max_s: float | None
    speaker: str | None
    listener: str | None
    outside: str | None
    instructions: str
    video: str | None
    take_role: str


@dataclass(frozen=True)
class Subsession:
    """A conversation (``phases == (talk,)``, 1-3 ``topics``) or a retelling (watch, tell, retell; a ``watcher``)."""

    name: str
    kind: str
    topics: tuple[str, ...]
    phases: tuple[Phase, ...]
    watcher: str | None

    def __post_init__(self) -> None:
        if self.kind not in PHASES:
            raise ProtocolError(f"unknown kind {self.kind!r} (accepted: {', '.join(KINDS)})", key=self.name)
        names = tuple(p.name for p in self.phases)
        if names != PHASES[self.kind]:
            expected = f"a {self.kind} has the phases {', '.join(PHASES[self.kind])} in this order"
            raise ProtocolError(f"{expected}, not {', '.join(names) or 'none'}", key=self.name)


@dataclass(frozen=True)
class CalibrationPlan:
    """The calibration steps (an ordered subset of :data:`CALIBRATION_STEPS`) and whether stored profiles count."""

    steps: tuple[str, ...] = CALIBRATION_STEPS
    reuse_profiles: bool = True
    rom: str = "full"  # the range-of-motion video: "full" (59 s) or "quick" (the same at three times the pace)


@dataclass(frozen=True)
class Protocol:
    """A validated session protocol; build it with :func:`load_protocol` or :func:`parse_protocol`."""

    session: str
    participants: tuple[Participant, ...]
    calibration: CalibrationPlan
    subsessions: tuple[Subsession, ...]
    source: str
    seed: int

    def participant(self, key: str) -> Participant:
        """The participant with id ``key``, else with role ``key``; :class:`KeyError` if neither."""
        for p in self.participants:
            if p.id == key:
                return p
        for p in self.participants:
            if p.role == key:
                return p
        ids = ", ".join(p.id for p in self.participants)
        raise KeyError(f"no participant {key!r} in session {self.session} (ids: {ids}; roles: {', '.join(ROLES)})")

    def take_name(self, subsession: Subsession, phase: Phase) -> str:
        """``<subsession>-<phase>[-<take_role>]``, e.g. ``retelling1-tell-P01``; a valid take name."""
        try:
            return validate_name("take", phase_take_name(subsession.name, phase))
        except InvalidNameError as exc:
            raise ProtocolError(str(exc), self.source, key=subsession.name) from None

    def steps(self) -> list[tuple[Subsession, Phase]]:
        """Every phase of every subsession, in the order they run."""
        return [(sub, phase) for sub in self.subsessions for phase in sub.phases]


def phase_take_name(subsession: str, phase: Phase) -> str:
    """``<subsession>-<phase>[-<take_role>]``, unchecked (:meth:`Protocol.take_name` checks it)."""
    return f"{subsession}-{phase.name}" + (f"-{phase.take_role}" if phase.take_role else "")
