"""The errors of rig.pulse: one base, :class:`PulseError`, each error also the builtin callers catch."""

from __future__ import annotations

__all__ = ["PulseError"]


class PulseError(Exception):
    """Base of the errors of the pulse sources (the pulse log, LTC, timecode)."""
