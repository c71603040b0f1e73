"""Topic lists for the free conversations, and the session's reproducible draw.

The paper's free conversations start from topics of a casual-conversation list, chosen so
that nobody needs background knowledge; the pair may drift freely from them. A list is a
UTF-8 text file, one topic per line; blank lines and lines starting with ``#`` are ignored.
:data:`DEFAULT_TOPICS` (``sessions/data/topics.txt``) is the shipped list.

::

    >>> from sessions.topics import load_topics, draw_topics
    >>> topics = load_topics()                       # the shipped list
    >>> drawn = draw_topics(topics, [3, 2], seed=7)  # two conversations: 3 topics, then 2
    >>> [len(t) for t in drawn]
    [3, 2]
    >>> drawn == draw_topics(topics, [3, 2], seed=7)  # the same seed draws the same topics
    True

Two lines with the same topic (compared case- and space-insensitively) are an error naming
both lines; so is a list with no topics at all. No topic is drawn twice in one session.
"""

from __future__ import annotations

import os
import random
from collections.abc import Sequence
from pathlib import Path

from rig.store.textfile import read_text_file

from .protocol_model import ProtocolError

__all__ = ["DEFAULT_TOPICS", "MAX_TOPIC_CHARS", "load_topics", "draw_topics", "topic_key"]

#: A topic list is a few kB; a larger "list" is the wrong file.
TOPICS_LIMIT = 256 * 1024
#: A topic is a line the operator reads out (the shipped ones are under 90 characters).
MAX_TOPIC_CHARS = 200
#: The shipped casual-conversation list.
DEFAULT_TOPICS = Path(__file__).resolve().parent / "data" / "topics.txt"


def topic_key(topic: str) -> str:
    """The form two topics are compared in: case-folded, runs of white space made one space."""
    return " ".join(topic.split()).casefold()


def load_topics(path: str | os.PathLike[str] | None = None) -> list[str]:
    """The topics of ``path`` (default :data:`DEFAULT_TOPICS`) in file order.

    Raises :class:`~sessions.protocol.ProtocolError` (``file:line: problem``) for a duplicate,
    and for a file that cannot be read or holds no topic.
    """
    source = os.fspath(path if path is not None else DEFAULT_TOPICS)
    try:
        text = read_text_file(source, limit=TOPICS_LIMIT)
    except OSError as exc:
        raise ProtocolError(f"cannot read the topic list: {exc.strerror or exc}", source) from None
    except ValueError as exc:
        raise ProtocolError(f"cannot read the topic list: {exc}", source) from None
    topics: list[str] = []
    first_line: dict[str, int] = {}
    for n, line in enumerate(text.splitlines(), start=1):
        topic = " ".join(line.split())
        if not topic or topic.startswith("#"):
            continue
        if len(topic) > MAX_TOPIC_CHARS:
            too_long = f"a topic of {len(topic)} characters: at most {MAX_TOPIC_CHARS}, one topic a line"
            raise ProtocolError(too_long, source, n)
        key = topic_key(topic)
        if key in first_line:
            raise ProtocolError(f"duplicate topic {topic!r} (first on line {first_line[key]})", source, n)
        first_line[key] = n
        topics.append(topic)
    if not topics:
        raise ProtocolError("no topics (only blank lines and # comments)", source)
    return topics


def draw_topics(topics: Sequence[str], counts: Sequence[int], seed: int) -> list[tuple[str, ...]]:
    """Draw ``counts[i]`` topics for conversation ``i``; no topic twice in the whole draw.

    The draw is a function of ``(topics, counts, seed)`` only (:class:`random.Random` with
    ``seed``), so a session's topics can be drawn again from its protocol. Raises
    :class:`~sessions.protocol.ProtocolError` when the list is too short for the counts.
    """
    if any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in counts):
        raise ProtocolError(f"topic counts must be integers >= 0, got {list(counts)}")
    pool: list[str] = []
    seen: set[str] = set()
    for topic in topics:  # a list given directly may repeat a topic: keep its first spelling
        if topic_key(topic) not in seen:
            seen.add(topic_key(topic))
            pool.append(topic)
    need = sum(counts)
    if need > len(pool):
        raise ProtocolError(f"the topic list has {len(pool)} distinct topics; the session needs {need}")
    picked = random.Random(seed).sample(pool, need)
    out: list[tuple[str, ...]] = []
    for count in counts:
        out.append(tuple(picked[:count]))
        picked = picked[count:]
    return out
