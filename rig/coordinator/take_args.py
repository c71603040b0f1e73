"""The limits a take's arguments and its marks are held to before they reach a manifest or a journal."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .errors import CoordinatorError

__all__ = ["MAX_MARK_FIELDS", "MAX_MARK_TEXT", "MAX_PARTICIPANTS", "MAX_PROTOCOL_STEP", "check_mark", "check_take_args"]


#: A mark's label and each of its text fields, at most (characters); and how many extra fields.
MAX_MARK_TEXT = 500
MAX_MARK_FIELDS = 16


def check_mark(label: Any, fields: Mapping[str, Any] | None = None) -> None:
    """Raise :class:`CoordinatorError` for a mark the journal should not hold (see :meth:`Coordinator.mark`)."""
    fields = fields or {}
    if not isinstance(label, str) or len(label) > MAX_MARK_TEXT:
        raise CoordinatorError(
            f"a mark's label is text of at most {MAX_MARK_TEXT} characters"
            + (f", not {len(label)}" if isinstance(label, str) else f", not {type(label).__name__}")
        )
    if len(fields) > MAX_MARK_FIELDS:
        raise CoordinatorError(f"a mark takes at most {MAX_MARK_FIELDS} fields besides its label, not {len(fields)}")
    for key, value in fields.items():
        if key in ("kind", "utc", "host_ns"):
            raise CoordinatorError(f"a mark cannot set {key!r}: the journal writes it")
        if not (
            value is None
            or isinstance(value, (bool, int, float))
            or (isinstance(value, str) and len(value) <= MAX_MARK_TEXT)
        ):
            raise CoordinatorError(
                f"mark field {key!r}: a number, a boolean or text of at most {MAX_MARK_TEXT} characters"
            )


#: Participants of one take, at most (a pair records; a calibration take has one).
MAX_PARTICIPANTS = 16
#: A take's protocol step (the runner's "conversation: conversation1 talk (topics: ...)"), at most (characters).
MAX_PROTOCOL_STEP = 4000


def check_take_args(participants: Any, protocol_step: Any) -> None:
    """Raise :class:`CoordinatorError` for ``start_take`` arguments a take's manifest should not hold.

    ``participants`` is a list of names (not one string, which would become one participant per
    letter), at most :data:`MAX_PARTICIPANTS`; ``protocol_step`` is ``None`` or text of at most
    :data:`MAX_PROTOCOL_STEP` characters. The names themselves are checked where the take is created.
    """
    if isinstance(participants, (str, bytes)) or not isinstance(participants, (list, tuple)):
        raise CoordinatorError(
            f"participants: a list of participant names, not {type(participants).__name__}"
            + (f" {participants!r}" if isinstance(participants, str) and len(participants) <= 64 else "")
        )
    if len(participants) > MAX_PARTICIPANTS:
        raise CoordinatorError(f"participants: at most {MAX_PARTICIPANTS} in one take, not {len(participants)}")
    for i, p in enumerate(participants):
        if not isinstance(p, str):
            raise CoordinatorError(f"participants[{i}]: a participant name, not {type(p).__name__}")
    if protocol_step is not None and not (isinstance(protocol_step, str) and len(protocol_step) <= MAX_PROTOCOL_STEP):
        raise CoordinatorError(
            f"protocol_step: text of at most {MAX_PROTOCOL_STEP} characters, not "
            + (f"{len(protocol_step)} characters" if isinstance(protocol_step, str) else type(protocol_step).__name__)
        )
