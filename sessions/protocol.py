"""The session protocol: who takes part, how they are calibrated, and the subsessions in order.

A capture session (paper §3.2) is about an hour of 4–6 subsessions: free *conversations*
on 2–3 topics drawn from a casual-conversation list (the pair may drift freely; the talk
goes on until it ends naturally, 7–20 minutes), and *video retellings*: one participant
watches a ~5-minute video while the other waits outside, then tells the story (the listener
may interrupt to ask), then the listener retells it (the teller may correct).

::

    >>> from sessions.protocol import load_protocol, DEMO_PROTOCOL
    >>> p = load_protocol()                                   # the shipped default.toml
    >>> [s.name for s in p.subsessions]
    ['conversation1', 'conversation2', 'conversation3', 'retelling1', 'retelling2']
    >>> p = load_protocol(session="S07", participants={"A": "P13", "B": "P14"}, seed=3)
    >>> sub, phase = p.steps()[0]
    >>> p.take_name(sub, phase)
    'conversation1-talk-pair'
    >>> [p.take_name(*step) for step in p.steps() if step[0].kind == "retelling"][:3]
    ['retelling1-watch', 'retelling1-tell-P13', 'retelling1-retell-P14']
    >>> p.participant("B").channel, p.participant("P13").asset
    (2, 'Performer1')
    >>> load_protocol(DEMO_PROTOCOL).calibration.steps, load_protocol(DEMO_PROTOCOL).calibration.rom
    (('rom', 'audio', 'claps'), 'quick')

The file (TOML)::

    [session]
    name = "S01"              # [A-Za-z0-9_-]{1,64}; optional when load_protocol(session=...) gives it
    seed = 7                  # optional: the topic draw's seed (default: zlib.crc32 of the session name)
    topics = "topics.txt"     # optional, a file under this file's folder; default: the shipped list

    [[participants]]          # exactly two, roles A and B
    id = "P01"                # [A-Za-z0-9_-]{1,64}
    role = "A"
    asset = "Performer1"      # optional: the Motive skeleton asset, a name (default Performer1 / Performer2)
    channel = 1               # optional: 1-based headset input, 1-256 (default 1 for A, 2 for B)

    [[participants]]
    id = "P02"
    role = "B"

    [calibration]             # optional; default: all steps, reuse_profiles = true
    steps = ["rom", "audio", "claps"]   # a subset, in this order; [] = no calibration
    reuse_profiles = true     # a participant with a stored profile is not calibrated again
    rom = "full"              # the range-of-motion video: "full" (59 s) or "quick" (the same, 3x the pace)

    [[subsessions]]           # 1 to 8 of them, run in file order
    name = "conversation1"
    kind = "conversation"
    topics = 3                # how many to draw, 2 or 3; or a list of 1-3 explicit topic strings
    target_min = 10           # default 10 min; target_s = 600 says the same
    max_min = 20              # optional hard stop (max_s likewise); default: none

    [[subsessions]]
    name = "retelling1"
    kind = "retelling"
    watcher = "A"             # a role, or a participant id as written in this file
    video = "story-1"         # the cue sent to the playback machine: a name, not a path
    watch_s = 300             # default 300
    tell_target_s = 240       # default 240
    retell_target_s = 240     # default 240
    # optional hard stops: watch_max_s, tell_max_s, retell_max_s (none by default)

Every duration key ``X_s`` may be given as ``X_min`` instead (not both); a duration is finite, positive
and at most :data:`MAX_DURATION_S` (4 hours), and a hard stop is not before its target. A conversation has
one recorded phase, ``talk``; a retelling has ``watch`` (not recorded: no take), ``tell`` and
``retell``, always in that order. Explicit topics need not come from the list; drawn topics
never repeat an explicit one or each other. The shipped default has the paper's five
subsessions; a shortened protocol (a test, the simulated rig's 3-minute demo) may have as
few as one, and the limit of 8 catches a file that repeats blocks by mistake.

Overrides (:func:`load_protocol` / :func:`parse_protocol` keywords) reuse one file for many
sessions: ``session`` replaces ``session.name``, ``participants={"A": "P07", "B": "P08"}``
replaces the ids by role (``watcher`` keeps referring to the same role), ``seed`` replaces
the draw's seed. :class:`Participant` channels are 1-based (input 1 is the interface's first
channel); :mod:`calibration` indexes signal columns from 0, so pass ``channel - 1`` there.

Names (session, participant ids, subsessions, assets, video cues) follow :func:`rig.store.names.validate_name`.
The topic list ``session.topics`` must resolve, after symlinks, under the protocol file's own folder
(``base_dir`` for :func:`parse_protocol`), and is read as a regular file of at most
:data:`sessions.topics.TOPICS_LIMIT` bytes when the protocol loads. Seeds are 0 to 2**63 - 1.

Every mistake raises :class:`ProtocolError` naming the file, line and key, like
``S01.toml:31: subsessions[3].watcher: 'P09' is neither a role (A, B) nor a participant id
(P01, P02)``. Array entries are indexed from 0 as in the loaded data (``subsessions[3]`` is
the fourth ``[[subsessions]]``). Unknown sections and keys are errors listing the accepted ones.

The pieces: :mod:`~sessions.protocol_model` (the dataclasses and :class:`ProtocolError`),
:mod:`~sessions.protocol_loader` (the sections, the topic draw), :mod:`~sessions.instructions`
(what the operator reads aloud), :mod:`~sessions.topics` (the topic lists). This module is their
face: it reads the file (:mod:`rig.store.tomlfile`).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rig.store.tomlfile import TomlDocument, parse_toml, read_toml

from .protocol_loader import build_protocol
from .protocol_model import (
    CALIBRATION_STEPS,
    KINDS,
    MAX_DURATION_S,
    MAX_SUBSESSIONS,
    PHASES,
    ROLES,
    ROM_VIDEOS,
    CalibrationPlan,
    Participant,
    Phase,
    Protocol,
    ProtocolError,
    Subsession,
)

__all__ = [
    "ProtocolError",
    "Participant",
    "Phase",
    "Subsession",
    "CalibrationPlan",
    "Protocol",
    "parse_protocol",
    "load_protocol",
    "DEFAULT_PROTOCOL",
    "DEMO_PROTOCOL",
    "ROLES",
    "KINDS",
    "CALIBRATION_STEPS",
    "ROM_VIDEOS",
    "PHASES",
    "MAX_SUBSESSIONS",
    "MAX_DURATION_S",
]

log = logging.getLogger(__name__)

_DATA = Path(__file__).resolve().parent / "data"
#: The paper's session: three conversations and two retellings.
DEFAULT_PROTOCOL = _DATA / "default.toml"
#: The shortened session of the simulated rig's 3-minute demo.
DEMO_PROTOCOL = _DATA / "demo.toml"


def parse_protocol(
    text: str,
    *,
    source: str = "<string>",
    base_dir: str | os.PathLike[str] | None = None,
    session: str | None = None,
    participants: Mapping[str, str] | None = None,
    seed: int | None = None,
) -> Protocol:
    """Validate TOML ``text`` as a protocol and draw its topics; raises :class:`ProtocolError`.

    ``source`` names the text in errors; ``session.topics`` resolves against ``base_dir``
    (default: the current directory). ``session``, ``participants`` (role -> id) and ``seed``
    override the file (see the module docstring).
    """
    doc = parse_toml(text, source=source, error=ProtocolError)
    base = Path(base_dir if base_dir is not None else Path.cwd()).expanduser().resolve()
    return _build(doc, base, session=session, participants=participants, seed=seed)


def load_protocol(path: str | os.PathLike[str] | None = None, **overrides: Any) -> Protocol:
    """Read and validate ``path`` (default :data:`DEFAULT_PROTOCOL`); ``overrides`` as :func:`parse_protocol`'s.

    An unreadable file is a :class:`ProtocolError` too, so callers have one exception to report.
    """
    doc = read_toml(path if path is not None else DEFAULT_PROTOCOL, error=ProtocolError)
    return _build(doc, Path(doc.source).expanduser().resolve().parent, **overrides)


def _build(doc: TomlDocument, base_dir: Path, **overrides: Any) -> Protocol:
    protocol = build_protocol(doc, base_dir, **overrides)
    log.debug(
        "protocol %s from %s: %d subsessions, seed %d",
        protocol.session,
        doc.source,
        len(protocol.subsessions),
        protocol.seed,
    )
    return protocol
