"""Pulse sources: where the genlock reference pulses are seen, as counters the timebase can fit.

Four sources, one module each (floor 2: uses numpy, pyserial and the standard library;
never ``rig.sim``):

* :mod:`rig.pulse.edges` — leading edges of the reference pulse on a spare audio channel,
  to ~0.01 sample, batch or streaming, robust to AC coupling, noise, gain and DC changes;
  and :mod:`rig.pulse.train`: :func:`check_pulse_train` for missing, extra and shifted edges,
  or no pulses at all::

      >>> import numpy as np
      >>> from rig.pulse import find_edges, check_pulse_train
      >>> x = np.zeros(4800); x[1000:1048] = x[1533:1581] = 0.5
      >>> find_edges(x, sample_rate=48_000)
      array([ 999.5, 1532.5])

* :mod:`rig.pulse.serial_box` — the serial pulse box: :class:`PulseBoxReader`, a thread that
  stamps every pulse line on arrival, queues :class:`PulseEvent` s, and records gaps, noise,
  a stuck box, disconnects and box restarts as :class:`BoxEvent` s (:mod:`rig.pulse.box_sequence`
  tells a restart from a stray line); its NMEA-style lines are parsed by :func:`parse_line`
  of :mod:`rig.devices.pulsebox`, the protocol's home, shown here too::

      >>> from rig.pulse import parse_line
      >>> parse_line(b"$PLS,0,5011111*4B\\r\\n")
      Pulse(index=0, box_us=5011111)

* :mod:`rig.pulse.timecode` — NatNet's packed SMPTE timecode + subframe: decoding,
  validation, drop-frame arithmetic, seconds, and :func:`mocap_frame_index`::

      >>> from rig.pulse import mocap_frame_index
      >>> mocap_frame_index(0x0A000102, 2, fps=90, tc_rate=30, drop_frame=False)
      3240098

* :mod:`rig.pulse.ltc` — SMPTE LTC recorded on an audio channel, decoded by libltc (Debian
  ``libltc11``, through ctypes): :class:`LtcDecoder` (streaming, like :class:`EdgeDetector`)
  gives :class:`LtcFrames`, every frame's label as a count and its start to ~0.003 sample.
"""

from rig.devices.pulsebox import (
    PROTOCOL_VERSION,
    Heartbeat,
    Message,
    Pulse,
    PulseLineError,
    Unknown,
    VersionInfo,
    parse_line,
)
from rig.devices.url import device_path
from rig.pulse.edges import EdgeDetector, EdgeStats, find_edges
from rig.pulse.ltc import LTC_RATES, LtcDecoder, LtcFrames, LtcLibraryError, LtcStats, decode_ltc
from rig.pulse.serial_box import BoxEvent, PulseBoxReader, PulseEvent, ReaderStats
from rig.pulse.timecode import (
    Timecode,
    TimecodeError,
    decode_timecode,
    encode_timecode,
    frames_per_day,
    frames_to_timecode,
    mocap_frame_index,
    subframes_per_frame,
    timecode_rate,
    timecode_to_frames,
    timecode_to_seconds,
    unwrap_counter,
    validate_timecode,
)
from rig.pulse.train import MissingEdges, PhaseJump, TrainReport, check_pulse_train

__all__ = [
    # edges
    "EdgeDetector",
    "EdgeStats",
    "MissingEdges",
    "PhaseJump",
    "TrainReport",
    "check_pulse_train",
    "find_edges",
    # LTC on audio
    "LTC_RATES",
    "LtcDecoder",
    "LtcFrames",
    "LtcLibraryError",
    "LtcStats",
    "decode_ltc",
    # serial box
    "PROTOCOL_VERSION",
    "BoxEvent",
    "Heartbeat",
    "Message",
    "Pulse",
    "PulseBoxReader",
    "PulseEvent",
    "PulseLineError",
    "ReaderStats",
    "Unknown",
    "VersionInfo",
    "device_path",
    "parse_line",
    # timecode
    "Timecode",
    "TimecodeError",
    "decode_timecode",
    "encode_timecode",
    "frames_per_day",
    "frames_to_timecode",
    "mocap_frame_index",
    "subframes_per_frame",
    "timecode_rate",
    "timecode_to_frames",
    "timecode_to_seconds",
    "unwrap_counter",
    "validate_timecode",
]
