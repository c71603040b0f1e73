"""Which frame numbers continue a NatNet stream: :class:`FrameSequence`.

Frame numbers are the stream's own counter. A frame whose number contradicts the stream
(back by more than :data:`REORDER_WINDOW`, or further ahead than :data:`MAX_FRAME_RATE`
frames a second could have made) is either the first of a restarted server or a lone
outlier (a forged or corrupted datagram); only the frames that follow can tell. The
client (:mod:`rig.natnet.client`) and finalize (:mod:`rig.take.motion`) apply this one
rule, so a take says what the live stream said.
"""

from __future__ import annotations

__all__ = [
    "FrameSequence",
    "IN",
    "HELD",
    "CONTINUES",
    "CONFIRMED",
    "REORDER_WINDOW",
    "CONFIRM_FRAMES",
    "MAX_FRAME_RATE",
    "JUMP_SLACK_S",
]

# Frame numbers that go back by more than this contradict the stream (a server restart, or
# a forged frame); fewer are late datagrams that the network reordered.
REORDER_WINDOW = 16
# A frame number that contradicts the stream (back by more than REORDER_WINDOW, or ahead by
# more than MAX_FRAME_RATE frames a second could have made since the last frame, plus
# JUMP_SLACK_S of them) is held: it starts a new sequence (a restart, a real jump) only once
# CONFIRM_FRAMES more frames continue it; a frame that continues the old sequence first makes
# it an out-of-sequence frame, counted and otherwise ignored.
CONFIRM_FRAMES = 2
MAX_FRAME_RATE = 1000.0  # Hz: faster than any Motive stream
JUMP_SLACK_S = 2.0
#: What :meth:`FrameSequence.step` says of a frame.
IN, HELD, CONTINUES, CONFIRMED = 0, 1, 2, 3


class FrameSequence:
    """Which frame numbers continue the stream: lone outliers are held until later frames say.

    ::

        >>> seq = FrameSequence()
        >>> [seq.step(n, 0) for n in (100, 101, -2**31, 102)] == [IN, IN, HELD, CONTINUES]
        True
        >>> seq.rejected                     # -2**31 was out of sequence
        1
        >>> [seq.step(n, 0) for n in (3, 4, 5)] == [HELD, HELD, CONFIRMED]   # a restart
        True
        >>> seq.confirmed
        [3, 4, 5]

    :meth:`step` takes a frame number and its receive time (ns, any monotonic clock) and
    says :data:`IN` (it continues the stream), :data:`HELD` (it contradicts the stream:
    the candidate start of a new sequence), :data:`CONTINUES` (in sequence, after held
    frames it proved out of sequence) or :data:`CONFIRMED` (it is the
    :data:`CONFIRM_FRAMES`-th frame continuing the held candidate: ``confirmed`` lists the
    new sequence's frame numbers so far, the held ones first). ``rejected`` is how many
    held frames the last non-IN step found out of sequence. The rule of
    ``../shared/reference/natnet-protocol.md``'s frame numbers, shared by the client and
    by finalize (:mod:`rig.take.motion`); the pulse box's reader does the same for its lines.
    Held frames are always the most recent frames, consecutive in arrival order.
    """

    __slots__ = ("last", "last_ns", "held", "held_last", "held_ns", "held_steps", "rejected", "confirmed")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.last: int | None = None  # the highest frame number of the stream
        self.last_ns = 0  # when its newest in-sequence frame arrived
        self.held: list[int] = []
        self.held_last = 0
        self.held_ns = 0
        self.held_steps = 0  # frames that advanced the candidate sequence after its first
        self.rejected = 0
        self.confirmed: list[int] = []

    @staticmethod
    def _follows(ref: int, ref_ns: int, number: int, ns: int) -> bool:
        d = number - ref
        if d <= 0:
            return d > -REORDER_WINDOW
        return d <= 4 * REORDER_WINDOW or d <= MAX_FRAME_RATE * ((ns - ref_ns) * 1e-9 + JUMP_SLACK_S)

    def step(self, number: int, ns: int) -> int:
        last = self.last
        if last is None:
            self.last, self.last_ns = number, ns
            return IN
        d = number - last
        if not self.held and -REORDER_WINDOW < d <= 4 * REORDER_WINDOW:  # the hot path
            if d > 0:
                self.last = number
            self.last_ns = ns
            return IN
        return self._slow(number, ns)

    def _slow(self, number: int, ns: int) -> int:
        held = self.held
        self.rejected = 0
        if self._follows(self.last, self.last_ns, number, ns):
            self.rejected = len(held)
            held.clear()
            if number > self.last:
                self.last = number
            self.last_ns = ns
            return CONTINUES if self.rejected else IN
        if held and self._follows(self.held_last, self.held_ns, number, ns):
            held.append(number)  # a duplicate or late one of the candidate's is kept with it, confirms nothing
            if number > self.held_last:
                self.held_last, self.held_ns = number, ns
                self.held_steps += 1
            if self.held_steps < CONFIRM_FRAMES:
                return HELD
            self.confirmed = held
            self.held = []
            self.last, self.last_ns = self.held_last, ns
            return CONFIRMED
        self.rejected = len(held)
        held.clear()
        held.append(number)
        self.held_last, self.held_ns, self.held_steps = number, ns, 0
        return HELD
