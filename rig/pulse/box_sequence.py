"""Where a pulse box's sequence stands, and the candidate restarts a reader holds against it.

:class:`rig.pulse.serial_box.PulseBoxReader` keeps one :class:`BoxSequence` for the box's
established sequence (this boot's last pulse and heartbeat) and a :class:`RestartCandidate`
for each line that contradicted it, with the :class:`HeldLine` s that continue it; this module
says when a message fits a sequence (:meth:`BoxSequence.conflict`) and what a candidate holds.

Restarts are confirmed by what follows
======================================

One line never makes a restart: a stray or forged line (checksum-valid lines written onto the
port by something else, a line from another device) would otherwise start a new segment.
A pulse, heartbeat or ``$VER`` that contradicts the established sequence (index or clock back,
a heartbeat count not above the last index, ``$VER`` after other traffic) is *held* as a
candidate restart, with the lines that continue it (a pulse a few indices on, its clock about
that many periods on; a heartbeat whose count and clock follow). Then, whichever comes first:

* a pulse or heartbeat that continues the **old** sequence: the box never restarted; the
  candidate and its lines are out-of-sequence lines (``bad_line``, reason ``sequence``, counted
  in :attr:`ReaderStats.out_of_sequence` too) and are otherwise ignored: no pulse, no state change;
* ``restart_confirm`` (2) more **pulses** continue the candidate: a ``restart`` (``version``
  first if it began with ``$VER``), then the held lines as the new boot, in order, with the
  host stamps of their arrival. A power-up (``$VER``, ``$HBT``, ``$PLS,0``, ``$PLS,1``) is
  confirmed at ``$PLS,1``; a restart without ``$VER``, at the third pulse;
* ``restart_timeout`` (1.5 s, more than the 1 s heartbeat period: a live old sequence would
  have said so), silence (``silent``), or the reader stopping: a candidate of at least two
  agreeing lines is taken as a restart (its pulses are not lost); a lone line is out of
  sequence. (So a real restart's first pulse is lost if the box says nothing after it, and a
  forged pair of agreeing lines just before the reader stops becomes a restart: there is no
  evidence either way left to wait for.)

A line that contradicts both the old sequence and every pending candidate starts a candidate of
its own (up to 4; then the weakest, fewest lines, is dropped). A line that fits several goes to
the one with the most pulses. The first candidate confirmed wins; the others are out of sequence.

Not covered: forward jumps are not held (a gap is accepted at once, as the box's own gaps after
lost lines, a stuck input or a link drop must be), so a forged pulse *ahead* of the sequence
(index and clock both forward) is taken as a gap, and the real pulses after it then contradict
it and, agreeing with each other, make one false restart. Nor is a forger who writes a whole
consistent sequence (three agreeing pulses) before the box's next pulse told from a restart.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rig.devices.pulsebox import Heartbeat, Message, Pulse, VersionInfo

__all__ = [
    "MAX_STEP",
    "MAX_CANDIDATES",
    "MAX_HELD",
    "PERIOD_WINDOW",
    "describe",
    "HeldLine",
    "BoxSequence",
    "RestartCandidate",
]

MAX_STEP = 4  # a candidate restart's next pulse: at most this many indices on (3 lines lost)
MAX_CANDIDATES = 4  # candidate restarts pending at once
MAX_HELD = 64  # lines held per candidate (a flood of agreeing lines cannot grow it without bound)
PERIOD_WINDOW = 16  # steps between consecutive indices the period is the median of


def describe(msg: Message) -> str:
    """A message in a few words, for the log and the events."""
    if isinstance(msg, Pulse):
        return f"pulse {msg.index} at {msg.box_us} µs"
    if isinstance(msg, Heartbeat):
        return f"heartbeat count {msg.count} at {msg.box_us} µs"
    return type(msg).__name__


@dataclass(slots=True)
class HeldLine:
    """A valid line as it arrived, kept until it is known to belong to the box's sequence."""

    msg: Pulse | Heartbeat | VersionInfo
    line: bytes
    host_ns: int
    wall_ns: int


class BoxSequence:
    """Where one boot's messages stand: its last pulse, its last heartbeat, which came last."""

    __slots__ = ("hbt", "hbt_last", "index", "us")

    def __init__(self) -> None:
        self.index: int | None = None  # the last pulse
        self.us: int = 0
        self.hbt: Heartbeat | None = None
        self.hbt_last = False  # the heartbeat came after the last pulse

    def advance(self, msg: Pulse | Heartbeat | VersionInfo) -> None:
        if isinstance(msg, Pulse):
            self.index, self.us, self.hbt_last = msg.index, msg.box_us, False
        elif isinstance(msg, Heartbeat):
            self.hbt, self.hbt_last = msg, True
        # a $VER starts a sequence: nothing to remember

    def conflict(self, msg: Pulse | Heartbeat, period: float | None, *, strict: bool) -> str | None:
        """Why ``msg`` cannot come next in this sequence (``None``: it can).

        Loose (the established sequence): index and clock forward, any jump allowed, since the
        box's own gaps (lost lines, a link drop while it counts on, a stuck input) jump too.
        A pulse is checked against the last pulse only, not the heartbeat, and a heartbeat
        against whichever came last, so that one forged line ahead cannot make every real line
        after it look out of sequence for long. Strict (a candidate restart's next line):
        also close: a pulse at most ``MAX_STEP`` indices on and its clock no more than two
        periods beyond those steps (extra and missed edges), a heartbeat count likewise.
        """
        h = self.hbt if (self.hbt_last or self.index is None) else None
        if isinstance(msg, Pulse):
            if self.index is not None:
                if msg.index <= self.index:
                    return f"the pulse index went back from {self.index} to {msg.index}"
                if msg.box_us <= self.us:
                    return f"the box clock went back from {self.us} to {msg.box_us} µs"
            if not strict:
                return None
            if h is not None:
                if msg.index < h.count or msg.box_us < h.box_us:
                    return "the pulse does not follow the heartbeat"
                step, ref_us = msg.index - h.count + 1, h.box_us
            elif self.index is not None:
                step, ref_us = msg.index - self.index, self.us
            else:  # only a $VER so far: a box just powered up numbers its pulses from 0
                return None if msg.index < MAX_STEP else f"pulse {msg.index} right after a power-up"
            if step > MAX_STEP:
                return f"the pulse index jumped by {step}"
            if period is not None and msg.box_us - ref_us > (step + 2) * period:
                return f"the box clock jumped by {msg.box_us - ref_us} µs"
            return None
        if self.index is not None:
            if msg.count <= self.index:
                return f"the heartbeat's count {msg.count} is not above the last pulse index {self.index}"
            if msg.box_us < self.us:
                return f"the heartbeat's clock went back from {self.us} to {msg.box_us} µs"
        if h is not None:
            if msg.count < h.count:
                return f"the heartbeat's pulse count went back from {h.count} to {msg.count}"
            if msg.box_us <= h.box_us:
                return f"the heartbeat's clock went back from {h.box_us} to {msg.box_us} µs"
        if strict:
            expected = h.count if h is not None else (self.index + 1 if self.index is not None else 0)
            if msg.count - expected > MAX_STEP:
                return f"the heartbeat's count jumped to {msg.count}"
        return None


@dataclass(slots=True)
class RestartCandidate:
    """A possible restart: the line that contradicted the sequence, and the lines that continued it."""

    why: str
    seq: BoxSequence = field(default_factory=BoxSequence)
    held: list[HeldLine] = field(default_factory=list)
    pulses: int = 0

    def add(self, h: HeldLine) -> None:
        self.held.append(h)
        self.seq.advance(h.msg)
        if isinstance(h.msg, Pulse):
            self.pulses += 1

    @property
    def host_ns(self) -> int:
        return self.held[0].host_ns

    @property
    def followers(self) -> int:
        """Pulses that came after the first line (the evidence a restart needs)."""
        return self.pulses - isinstance(self.held[0].msg, Pulse)
