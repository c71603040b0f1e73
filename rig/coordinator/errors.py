"""The coordinator's errors: a take that cannot start or stop, a storage root another coordinator holds."""

from __future__ import annotations

__all__ = ["CoordinatorError", "RootLockedError"]


class CoordinatorError(RuntimeError):
    """A take cannot start or stop; the message says why and where."""


class RootLockedError(CoordinatorError):
    """Another coordinator holds the storage root."""
