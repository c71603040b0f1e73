"""The errors of rig.audio: one base, :class:`AudioError`, each error also the builtin callers catch."""

from __future__ import annotations

__all__ = ["AudioError"]


class AudioError(Exception):
    """Base of the errors of audio capture and its block log."""
