"""The units of a protocol, in the order the session runner runs them: calibrations, then phases."""

from __future__ import annotations

from dataclasses import dataclass

from .protocol import Phase, Protocol, Subsession

__all__ = ["Unit", "units_of"]


@dataclass(frozen=True)
class Unit:
    """One step of the protocol: a participant's calibration or one phase of a subsession."""

    id: str  # "calibration/P01" or "<subsession>/<phase>"
    participant: str | None = None
    subsession: Subsession | None = None
    phase: Phase | None = None

    @property
    def records(self) -> bool:
        return self.phase is None or self.phase.record


def units_of(protocol: Protocol) -> list[Unit]:
    out = []
    if protocol.calibration.steps:
        out += [Unit(f"calibration/{p.id}", participant=p.id) for p in protocol.participants]
    out += [Unit(f"{sub.name}/{phase.name}", subsession=sub, phase=phase) for sub, phase in protocol.steps()]
    return out
