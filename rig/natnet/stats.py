"""What a NatNet client counts: :class:`ClientStats`, kept up to date from frame numbers by :class:`FrameTracker`."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from .sequence import CONTINUES, HELD, IN, REORDER_WINDOW, FrameSequence

__all__ = ["ClientStats", "FrameTracker"]

log = logging.getLogger("rig.natnet.client")  # what the tracker finds, the client reports


@dataclass
class ClientStats:
    """Counters of what the client received; read them any time."""

    datagrams: int = 0
    frames: int = 0
    dropped_frames: int = 0  # frame numbers that never arrived
    late_frames: int = 0  # arrived out of order (and so are not dropped)
    duplicate_frames: int = 0
    malformed: int = 0
    foreign: int = 0  # datagrams from anyone but the server (another host, or another port of it): dropped
    queue_overflows: int = 0  # datagrams the lossless queue had to refuse
    restarts: int = 0  # server restarts detected (confirmed by the frames that followed)
    out_of_sequence: int = 0  # frames whose number contradicted the stream and that nothing confirmed: ignored
    reconnects: int = 0  # connect requests re-sent after silence
    model_changes: int = 0
    first_frame_number: int | None = None
    last_frame_number: int | None = None
    fps: float = 0.0
    errors: list[str] = field(default_factory=list)  # the last few malformed-datagram messages


class FrameTracker:
    """Counts dropped, late, duplicate and out-of-sequence frames from frame numbers; spots restarts."""

    def __init__(self, stats: ClientStats):
        self.stats = stats
        self.missing: set[int] = set()  # recent gaps, to tell late frames from duplicates
        self.sequence = FrameSequence()
        self.restarted = False  # set by add(): the frames it accepted are a restarted server's

    def reset(self) -> None:
        self.stats.last_frame_number = None
        self.missing.clear()
        self.sequence.reset()

    def add(self, number: int, recv_ns: int) -> int:
        """Account for one frame: how many frames it makes part of the stream.

        1 for a frame in sequence; 0 for one held (its number contradicts the stream); more
        when it confirms held frames as a new sequence (``restarted`` says whether the numbers
        went back: the server restarted).
        """
        verdict = self.sequence.step(number, recv_ns)
        if verdict == IN:
            self._count(number)
            return 1
        seq, s = self.sequence, self.stats
        if seq.rejected:
            s.out_of_sequence += seq.rejected
            log.debug("%d frame(s) out of sequence (the stream is at %s): ignored", seq.rejected, seq.last)
        if verdict == HELD:
            log.debug(
                "frame %d contradicts the stream at %s: held until the next frames say", number, s.last_frame_number
            )
            return 0
        if verdict == CONTINUES:
            self._count(number)
            return 1
        numbers = seq.confirmed
        last = s.last_frame_number
        if last is not None and numbers[0] < last:
            self.restarted = True
            s.last_frame_number = None
            self.missing.clear()
        elif last is not None:
            log.warning(
                "frame numbers jumped from %d to %d (confirmed by %d frames)", last, numbers[0], len(numbers) - 1
            )
        for n in numbers:
            self._count(n)
        return len(numbers)

    def _count(self, number: int) -> None:
        s = self.stats
        last = s.last_frame_number
        if last is None:
            s.first_frame_number = s.last_frame_number = number
            return
        if number > last:
            gap = number - last - 1
            if gap:
                s.dropped_frames += gap
                if gap <= 4 * REORDER_WINDOW:
                    self.missing.update(range(last + 1, number))
            s.last_frame_number = number
            if len(self.missing) > 8 * REORDER_WINDOW:
                self.missing = {n for n in self.missing if n > number - REORDER_WINDOW}
            return
        if number in self.missing:
            self.missing.discard(number)
            s.dropped_frames -= 1
            s.late_frames += 1
        else:
            s.duplicate_frames += 1
