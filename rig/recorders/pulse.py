"""The pulse recorder: every pulse the serial box reports, to ``pulse/events.rec`` inside a take.

::

    from rig.pulse import PulseBoxReader
    from rig.recorders.pulse import PulseRecorder

    with PulseBoxReader("serial:///dev/ttyACM0") as reader:
        recorder = PulseRecorder(reader).start()     # counts pulses while idle (live status)
        recorder.start_take(take / "pulse")           # now it writes
        ...
        summary = recorder.stop_take()
        recorder.close()

The pulses belong to the take by their arrival time (``host_ns``), not by when this thread
got to them, as for the mocap recorder. The box's own events (stuck, disconnects,
restarts, bad lines) go to ``box_events.jsonl`` next to the pulses. The record layout is
:mod:`rig.pulse.log`'s.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

from rig.pulse.log import BOX_EVENTS, EVENTS, KIND, encode_pulse
from rig.pulse.serial_box import PulseBoxReader
from rig.store.records import RecordWriter

log = logging.getLogger(__name__)


class PulseRecorder:
    """Drains a :class:`PulseBoxReader`; writes only between :meth:`start_take` and :meth:`stop_take`."""

    def __init__(self, reader: PulseBoxReader, *, flush_interval: float = 0.5):
        self.reader = reader
        self.flush_interval = flush_interval
        self.pulses_seen = 0
        self.written = 0
        self.last_pulse = None
        self._lock = threading.Lock()
        self._writer: RecordWriter | None = None
        self._events_file = None
        self._events_done = 0
        self._take_start_ns: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "PulseRecorder":
        self._thread = threading.Thread(target=self._run, name="pulse-recorder", daemon=True)
        self._thread.start()
        return self

    def start_take(self, directory: str | Path) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        with self._lock:
            if self._writer is not None:
                raise RuntimeError("the pulse recorder is already recording a take")
            self._writer = RecordWriter(directory / EVENTS, KIND, flush_interval=self.flush_interval)
            self._events_file = open(directory / BOX_EVENTS, "x", encoding="utf-8")
            self._events_done = len(self.reader.box_events)
            self._take_start_ns = time.perf_counter_ns()
            self.written = 0

    def stop_take(self) -> dict:
        stop_ns = time.perf_counter_ns()
        deadline = time.monotonic() + 0.25
        while time.monotonic() < deadline and (self.last_pulse is None or self.last_pulse.host_ns < stop_ns):
            time.sleep(0.005)  # pulses that arrived before the stop may still be in the reader's queue
        with self._lock:
            writer, self._writer = self._writer, None
            if writer is None:
                raise RuntimeError("the pulse recorder is not recording")
            self._write_box_events()
            self._events_file.close()
            writer.close()
            summary = {"written": self.written, "start_ns": self._take_start_ns, "stop_ns": stop_ns,
                       "box_events": self._events_done}  # fmt: skip
            self._take_start_ns = None
        return summary

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._writer is not None:
            self.stop_take()

    def status(self) -> dict:
        stats = self.reader.stats
        last = self.last_pulse
        return {"pulses": self.pulses_seen, "written": self.written, "recording": self._writer is not None,
                "last_index": None if last is None else last.index, "bad_lines": stats.bad_lines,
                "connected": self.reader.connected}  # fmt: skip

    def _run(self) -> None:
        while not self._stop.is_set():
            event = self.reader.get(timeout=0.1)
            if event is None:
                with self._lock:
                    if self._writer is not None:
                        self._write_box_events()
                continue
            self.pulses_seen += 1
            self.last_pulse = event
            with self._lock:
                if self._writer is not None and self._take_start_ns <= event.host_ns:
                    self._writer.append(encode_pulse(event.index, event.box_us, event.boot), event.host_ns, event.wall_ns)
                    self.written += 1

    def _write_box_events(self) -> None:
        events = self.reader.box_events
        for e in events[self._events_done :]:
            self._events_file.write(json.dumps({"kind": e.kind, "host_ns": e.host_ns, "wall_ns": e.wall_ns, "detail": e.detail}) + "\n")
        self._events_done = len(events)
        self._events_file.flush()
