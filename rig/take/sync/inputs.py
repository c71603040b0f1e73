"""What the recorders logged, as the sync map reads it, and the latencies it assumes.

::

    >>> from rig.take.sync import SyncInputs, MocapLog, AudioLog   # doctest: +SKIP
    >>> inputs = SyncInputs(mocap=MocapLog(frame_number, recv_ns, fps=90.0),
    ...                     audio=AudioLog(48_000, first, frames, host_ns, overflow, sync_edges=edges))

The constants here are the ones more than one method of :mod:`rig.take.sync` relies on.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

REORDER_WINDOW = 16  # frames or pulses a counter may arrive out of order before it counts as a restart
MIN_EDGES = 10  # fewer edges than this on a sync channel means it is not connected


# Host-time pairing compares when two paths saw the same pulse; what their stamps do not take
# out is a constant each, and the pairing is centred on their expected difference so that
# ±0.4 period around it pairs and the rest is refused (never guessed):
#   * the audio path's delivery delay: from a block's last sample to its callback, beyond what
#     PortAudio's times say (a driver's safety buffer, USB frames; under JACK the graph runs
#     the simulated headsets' client before the recorder's: 0.25 ms measured). It is measured in
#     every take with a sync channel (``stats["audio_delay_s"]``) and can be configured
#     (``SyncInputs.audio_delay_s``); it is a time, so at 360 fps it is half a period;
#   * the network: a frame reaches the recorder ~0.1 ms after Motive sent it (its ticks take
#     Motive's own pipeline out); NatNet 2.x frames carry no ticks: Motive's pipeline,
#     ~5.5 ms from mid-exposure to transmit, is then assumed.
# So frames look early against the audio by the delivery delay less the network. The window is
# half a period either side: an unexplained latency further off than that cannot be seen from
# host times at all (only LTC on the audio tells), which is why the delay is measured.
AUDIO_DELAY_S = 0.3e-3
# The pulse box's lines are fitted under their arrivals like the audio callbacks; what separates
# the two floors (the box's line latency against the audio's delivery delay) is measured in every
# take with a sync channel (``stats["box_delay_s"]``: how much later the audio sees a pulse than
# the box's lines) and configured as ``SyncInputs.box_delay_s`` for takes with the box alone.
BOX_DELAY_S = 0.0


# Where the word clock lets go, the free slope of the positions through the pulse box departs from the exact ratio
# by more than this, or the span of their smoothed phase (and the audio callbacks' floor) walks off by more than that.
BOX_UNLOCKED_PPM = 2.0
BOX_UNLOCKED_S = 0.1e-3
NETWORK_S = 0.1e-3  # a NatNet frame's way from Motive to the recorder
MOTIVE_PIPELINE_S = 5.5e-3  # mid-exposure to transmit, assumed when a frame carries no ticks


@dataclass
class MocapLog:
    """Per received frame datagram, in arrival order (duplicates and resets included).

    ``timecode``/``timecode_subframe`` are NatNet's packed SMPTE timecode and subframe per
    datagram (``None`` when the take has none), with ``timecode_rate`` (LTC frames per
    second, a Fraction; drop-frame for 30000/1001).
    """

    frame_number: np.ndarray
    recv_ns: np.ndarray
    fps: float
    mid_exposure_ticks: np.ndarray | None = None
    transmit_ticks: np.ndarray | None = None
    clock_frequency: int | None = None
    timecode: np.ndarray | None = None
    timecode_subframe: np.ndarray | None = None
    timecode_rate: Fraction | None = None


@dataclass
class AudioLog:
    """The audio recorder's block log, and the sync channel's edges (recorded sample positions).

    ``block_overflow`` marks a discontinuity before a block: samples lost there (an input
    overflow, or a recorder restart between segment files), their number unknown to the
    recorder and measured from the pulses. ``block_delay_ns`` is, per block, how long
    after its last sample was captured the callback ran, as PortAudio tells it
    (``currentTime − inputBufferAdcTime − frames/rate``, both on the stream's own clock):
    taken off the callback's host time, it leaves the host time of the block's end with the
    scheduling jitter of one clock reading instead of the callback's (PortAudio may hand a
    device buffer over in several callbacks at once). ``ltc`` holds the LTC frames decoded from an LTC
    channel (:class:`rig.pulse.ltc.LtcFrames`: ``start`` positions, absolute ``count``,
    ``rate``), or ``None``. ``streams``: how many audio streams the log joins (one per recorder
    process; a restarted recorder opens a new one).
    """

    sample_rate: int
    block_first_sample: np.ndarray
    block_frames: np.ndarray
    block_host_ns: np.ndarray
    block_overflow: np.ndarray
    sync_edges: np.ndarray | None = None
    ltc: object | None = None
    block_delay_ns: np.ndarray | None = None
    streams: int = 1

    def block_end_host_ns(self, origin_ns: int) -> np.ndarray:
        """Host time (ns from ``origin_ns``) at which each block's last sample was captured, as well as the log
        tells."""
        host = (np.asarray(self.block_host_ns, np.int64) - origin_ns).astype(np.float64)
        if self.block_delay_ns is not None:
            host = host - np.asarray(self.block_delay_ns, np.float64)
        return host


@dataclass
class PulseLog:
    """The serial pulse box: its pulse counter, its µs clock at each edge, the line's host arrival time."""

    index: np.ndarray
    box_us: np.ndarray
    host_ns: np.ndarray


@dataclass
class SyncInputs:
    """What the recorders logged; ``audio_delay_s`` (the audio path's delivery delay, :data:`AUDIO_DELAY_S`) and
    ``box_delay_s`` (the audio against the box's lines, :data:`BOX_DELAY_S`) as measured, or None for the defaults."""

    mocap: MocapLog
    audio: AudioLog
    pulses: PulseLog | None = None
    pulse_divider: int = 1
    audio_delay_s: float | None = None
    box_delay_s: float | None = None

    @property
    def delay_s(self) -> float:
        return AUDIO_DELAY_S if self.audio_delay_s is None else float(self.audio_delay_s)

    @property
    def box_lead_s(self) -> float:
        return BOX_DELAY_S if self.box_delay_s is None else float(self.box_delay_s)
