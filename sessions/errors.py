"""The errors of :mod:`sessions`.

Every error a session raises is a :class:`SessionsError`, and also the built-in exception its
kind matches, so callers may catch either::

    >>> from sessions.errors import SessionsError
    >>> from sessions.journal import JournalError
    >>> issubclass(JournalError, SessionsError), issubclass(JournalError, ValueError)
    (True, True)

The classes live beside the code that raises them: :class:`sessions.runner.SessionError` (the
session cannot go on) and :class:`sessions.runner.SessionAborted` (the operator aborted), both
``RuntimeError``; :class:`sessions.journal.JournalError` (``ValueError``) and
:class:`sessions.journal.SessionExistsError` (``FileExistsError``); :class:`sessions.osc.OscError`
(``ValueError``).
"""

from __future__ import annotations

__all__ = ["SessionsError"]


class SessionsError(Exception):
    """Base class of every error raised by :mod:`sessions`."""
