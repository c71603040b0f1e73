"""What the operator reads aloud in each phase of a subsession: who talks, about what, for how long.

::

    >>> from sessions.instructions import limits_text, talk_text
    >>> limits_text(600.0, 1200.0), limits_text(90.0, None)
    ('target 10 min, at most 20', 'target 90 s')
    >>> talk_text(("P01", "P02"), ("Holidays",), 600.0, None)
    'P01 and P02: talk about: Holidays. Drift freely; the conversation ends when it ends naturally (target 10 min).'
"""

from __future__ import annotations

from .protocol_model import Phase

__all__ = ["limits_text", "talk_text", "retelling_phases"]

#: A retelling's phase times by name (``watch``, ``tell``, ``retell``): ``(target_s, max_s or None)``.
Times = dict[str, tuple[float, float | None]]


def _duration(seconds: float) -> tuple[str, str]:
    if seconds >= 60 and seconds % 60 == 0:
        return f"{seconds / 60:g}", "min"
    return f"{seconds:g}", "s"


def limits_text(target_s: float, max_s: float | None) -> str:
    """``target 10 min, at most 20``: whole minutes in minutes, other times in seconds."""
    target, unit = _duration(target_s)
    if max_s is None:
        return f"target {target} {unit}"
    most, most_unit = _duration(max_s)
    return f"target {target} {unit}, at most {most}" + ("" if most_unit == unit else f" {most_unit}")


def talk_text(pair: tuple[str, str], topics: tuple[str, ...], target_s: float, max_s: float | None) -> str:
    """The instructions of a conversation's ``talk`` phase: the pair, its topics and its time."""
    listed = "; ".join(t.rstrip(".") for t in topics)
    end = "" if listed[-1:] in "?!" else "."
    return (
        f"{pair[0]} and {pair[1]}: talk about: {listed}{end} Drift freely; the conversation ends when it ends "
        f"naturally ({limits_text(target_s, max_s)})."
    )


def retelling_phases(watcher: str, other: str, video: str, times: Times) -> tuple[Phase, ...]:
    """A retelling's ``watch``, ``tell`` and ``retell`` phases: ``watcher`` sees ``video``, then tells ``other``."""
    watch, tell, retell = times["watch"], times["tell"], times["retell"]
    watch_len = " ".join(_duration(watch[0]))
    watching = f"{other} waits outside the room. {watcher} watches the video '{video}' ({watch_len})."
    telling = (
        f"{other} comes back in. {watcher} tells {other} the story; {other} may interrupt to ask "
        f"({limits_text(*tell)})."
    )
    retelling = f"{other} retells the story to {watcher}; {watcher} may correct ({limits_text(*retell)})."
    return (
        Phase("watch", False, watch[0], watch[1], None, None, other, watching, video, ""),
        Phase("tell", True, tell[0], tell[1], watcher, other, None, telling, None, watcher),
        Phase("retell", True, retell[0], retell[1], other, watcher, None, retelling, None, other),
    )
