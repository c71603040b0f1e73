"""What an :class:`rig.audio.capture.AudioCapture` reports: its live status and each recording's summary."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["AudioStatus", "RecordingSummary"]


@dataclass(frozen=True)
class AudioStatus:
    """A snapshot for monitoring (ZMQ status at 2–5 Hz); levels are linear full-scale units."""

    running: bool
    recording: bool
    blocks: int  # callbacks seen since open
    frames: int  # frames delivered since open
    overflows: int  # callbacks with the input-overflow flag since open
    peak: tuple[float, ...]  # per recorded channel, over the last ~MONITOR_WINDOW_S
    rms: tuple[float, ...]
    recorded_frames: int
    first_recorded_sample: int | None
    queue_depth: int  # blocks in the ring, not yet handled by the consumer
    error: str | None  # the consumer thread's last unexpected exception (repr), if any
    #: Why the open recording stopped writing (``"<file>: [Errno 28] No space left on device"``), else None.
    recording_error: str | None = None
    ring_overruns: int = 0  # blocks lost because the consumer was RING_SECONDS behind
    #: The callback's timing since the stream opened (:meth:`rig.audio.ring.CallbackTimes.summary`).
    timing: dict | None = None

    @property
    def peak_dbfs(self) -> tuple[float, ...]:
        return tuple(20 * np.log10(p) if p > 0 else -np.inf for p in self.peak)


@dataclass(frozen=True)
class RecordingSummary:
    """What one recording wrote."""

    directory: Path
    frames: int
    blocks: int
    first_sample: int | None
    overflows: int
    error: str | None = None  # why writing stopped early (the files hold everything before it)
    #: The callback's timing over the recording (:meth:`rig.audio.ring.CallbackTimes.summary`).
    timing: dict | None = None
