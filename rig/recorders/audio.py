"""The audio recorder: an :class:`rig.audio.AudioCapture` with the recorders' take interface.

::

    from rig.audio import AudioCapture, parse_audio_url
    from rig.recorders.audio import AudioRecorder

    spec = parse_audio_url("sounddevice://system?hostapi=JACK&channels=1,2,3&sync=3")
    with AudioRecorder(AudioCapture(spec)) as recorder:   # opens the stream: live levels
        recorder.status()["peak_dbfs"]                   # [-12.3, -40.1, -6.0]
        recorder.start_take(take / "audio")              # input.rf64 + blocks.rec
        ...
        summary = recorder.stop_take()                   # {"frames": ..., "error": None, ...}

Same contract as :class:`rig.recorders.mocap.MocapRecorder` and
:class:`rig.recorders.pulse.PulseRecorder`: streams while idle, writes only inside a take,
``status()`` has ``state`` ``idle``/``recording``/``failed`` and ``error``, and a write error
(a full disk) stops the take's writing but not the stream; ``stop_take`` then returns the
summary with ``error`` instead of raising.

A stream that delivers nothing for :data:`STALL_S` (the interface unplugged, its JACK server
gone: PortAudio may still call such a stream active) has a ``device_error`` saying so, until
blocks arrive again; after :data:`DEVICE_LOST_S` (or a stream that stopped) ``device_lost`` is
set, and the recorder process (:mod:`rig.recorders.process`) ends its take segment and exits
so that a fresh process reopens the device. A device error is not a failed take: the other
recorders go on and the take records the gap.

Levels are dBFS over the capture's monitoring window (~0.25 s), one entry per recorded
channel in file order. JSON has no ``-inf``, so digital silence (and anything below it)
reads :data:`SILENCE_DBFS`.
"""

from __future__ import annotations

import logging
import math
import os
import time
from pathlib import Path
from typing import Any

from rig.audio import AudioCapture, AudioCaptureError, RecordingSummary

log = logging.getLogger(__name__)

__all__ = ["AudioRecorder", "DEVICE_LOST_S", "SILENCE_DBFS", "STALL_S", "input_devices_listing"]

#: What a silent channel reads (below a 24-bit LSB, -138.5 dBFS, so never a real level).
SILENCE_DBFS = -150.0
#: No block for this long means the stream has stopped delivering (blocks come every <= 0.1 s).
STALL_S = 2.0
#: ... and this long that the device is gone: the recorder process ends its take segment cleanly and
#: exits, so that its supervisor starts a fresh one (a new PortAudio, which finds the device again
#: when it is back) into the next segment of the take, as after a crash.
DEVICE_LOST_S = 3.0


def _dbfs(values: tuple[float, ...]) -> list[float]:
    return [round(max(SILENCE_DBFS, 20.0 * math.log10(v)), 2) if v > 0 else SILENCE_DBFS for v in values]


def input_devices_listing() -> str:
    """The PortAudio input devices, one per line (``[index] 'name' (host API, N in)``), for error messages."""
    import sounddevice as sd

    try:
        apis = sd.query_hostapis()
        rows = [
            f"  [{d['index']}] {d['name']!r} ({apis[d['hostapi']]['name']}, {d['max_input_channels']} in)"
            for d in sd.query_devices()
            if d["max_input_channels"] > 0
        ]
    except Exception as exc:  # PortAudio itself is broken: say so rather than hide the first error
        return f"  (cannot list PortAudio devices: {exc})"
    return "\n".join(rows) or "  (no input devices)"


class AudioRecorder:
    """Takes on an :class:`AudioCapture`; :meth:`start` opens the stream (if it is not open yet)."""

    def __init__(self, capture: AudioCapture) -> None:
        self.capture = capture
        self.takes = 0
        self._directory: Path | None = None
        self._blocks_seen = -1
        self._last_block_at = time.monotonic()

    def start(self) -> AudioRecorder:
        if self.capture.stream is None:
            self._last_block_at = time.monotonic()  # the stall clock starts with the stream
        self.capture.open()
        return self

    def close(self) -> None:
        """Stop a take still running (cleanly), then the stream."""
        if self._directory is not None:
            try:
                self.stop_take()
            except Exception:
                log.exception("could not stop the audio take in %s on close", self._directory)
        self.capture.close()

    def __enter__(self) -> AudioRecorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def recording(self) -> bool:
        return self._directory is not None

    def start_take(self, directory: str | os.PathLike[str]) -> Path:
        """Record into ``directory`` (created if needed): ``input.rf64`` and ``blocks.rec``, exclusively.

        Raises (and stays idle) if the directory or the files cannot be made: :class:`OSError`
        naming the path, :class:`FileExistsError` for an existing recording.
        """
        if self._directory is not None:
            raise AudioCaptureError(f"the audio recorder is already recording into {self._directory}")
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.capture.start_recording(directory)
        self._directory = directory
        self.takes += 1
        return directory

    def stop_take(self) -> dict[str, Any]:
        """Stop writing (every block captured before now is written) and summarise.

        ``directory``, ``frames``, ``blocks``, ``first_sample`` (stream sample index of the
        file's frame 0), ``overflows``, ``sample_rate``, ``channels``, ``timing`` (the callback's, see
        :class:`rig.audio.ring.CallbackTimes`) and ``error``: ``None``,
        or why writing stopped early (``"<file>: [Errno 28] ..."``; the files hold everything
        before it).
        """
        if self._directory is None:
            raise AudioCaptureError("the audio recorder is not recording")
        try:
            summary: RecordingSummary = self.capture.stop_recording()
        except AudioCaptureError as exc:
            if exc.summary is None:  # not a write failure (e.g. the writer hung): report, stay open
                raise
            summary = exc.summary
        self._directory = None
        spec = self.capture.spec
        return {
            "directory": str(summary.directory),
            "frames": summary.frames,
            "blocks": summary.blocks,
            "first_sample": summary.first_sample,
            "overflows": summary.overflows,
            "sample_rate": spec.sample_rate,
            "channels": list(spec.channels),
            "error": summary.error,
            "timing": summary.timing,
        }

    def status(self) -> dict[str, Any]:
        """Levels and counters for monitoring (see the module docstring)."""
        spec = self.capture.spec
        st = self.capture.status()
        now = time.monotonic()
        if st.blocks != self._blocks_seen:
            self._blocks_seen, self._last_block_at = st.blocks, now
        error = st.recording_error
        device_error = None
        silent = now - self._last_block_at
        if self.capture.stream is not None:
            if not st.running:
                device_error = f"{spec.url or spec}: the input stream stopped"
            elif silent > STALL_S:
                device_error = (
                    f"{spec.url or spec}: no audio for {silent:.1f} s "
                    f"(the interface unplugged, or its JACK server gone?)"
                )
        if error is not None:  # a write error fails the take; a device that went quiet is the device's
            state = "failed"
        else:
            state = "recording" if self._directory is not None else "idle"
        return {
            "state": state,
            "error": error if error is not None else (device_error or st.error),
            "device_error": device_error,
            "device_lost": device_error is not None and (not st.running or silent > DEVICE_LOST_S),
            "running": st.running,
            "sample_rate": spec.sample_rate,
            "channels": list(spec.channels),
            "sync_channel": spec.sync_channel,
            "peak_dbfs": _dbfs(st.peak),
            "rms_dbfs": _dbfs(st.rms),
            "overflows": st.overflows,
            "blocks": st.blocks,
            "frames": st.frames,
            "recorded_frames": st.recorded_frames,
            "first_recorded_sample": st.first_recorded_sample,
            "queue_depth": st.queue_depth,
            "ring_overruns": st.ring_overruns,
            "timing": st.timing,
            "device_index": self.capture.device_index,
        }
