"""The errors of rig.take: one base, :class:`TakeError`, for every problem with a take on disk."""

from __future__ import annotations

__all__ = ["TakeError"]


class TakeError(Exception):
    """The path is not a take (no readable take.json), or the manifest is not valid."""
