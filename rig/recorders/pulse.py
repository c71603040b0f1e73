"""The pulse recorder: every pulse the serial box reports, to ``pulse/events.rec`` inside a take.

::

    from rig.pulse import PulseBoxReader
    from rig.recorders.pulse import PulseRecorder

    with PulseBoxReader("serial:///dev/ttyACM0") as reader:
        recorder = PulseRecorder(reader).start()     # counts pulses while idle (live status)
        recorder.start_take(take / "pulse")           # now it writes
        ...
        summary = recorder.stop_take()                # {"written": ..., "error": None, ...}
        recorder.close()

The pulses belong to the take by their arrival time (``host_ns``), not by when this thread
got to them, as for the mocap recorder. The box's own events (stuck, disconnects,
restarts, bad lines) go to ``box_events.jsonl`` next to the pulses. The record layout is
:mod:`rig.pulse.log`'s.

A write error (a full disk, an I/O error) is handled as in :mod:`rig.recorders.mocap`: the
take stops writing, both files are closed (everything written reads back; a torn tail is what
:func:`rig.store.records.recover` trims), pulses are still counted, :meth:`PulseRecorder.status`
says ``state: "failed"`` and ``error: "<file>: [Errno 28] No space left on device"``, and
:meth:`PulseRecorder.stop_take` returns the summary with that ``error`` instead of raising.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any, TextIO

from rig.pulse.log import KIND, encode_pulse
from rig.store.layout import BOX_EVENTS, PULSE_LOG
from rig.pulse.serial_box import PulseBoxReader
from rig.store.records import RecordWriter

log = logging.getLogger(__name__)

RATE_WINDOW = 256  # pulses: ~3 s at 90 Hz; the rate is measured on the box's µs clock

__all__ = ["PulseRecorder"]


def _named(exc: OSError, path: str | os.PathLike[str]) -> OSError:
    """``exc`` naming ``path`` (a buffered write's OSError carries no file name)."""
    if exc.filename is not None:
        return exc
    if exc.errno is None:
        return OSError(f"{path}: {exc}")
    return OSError(exc.errno, exc.strerror, str(path))


def _describe(exc: BaseException) -> str:
    # Same text as rig.recorders.mocap.describe_write_error (not imported: that pulls in NatNet).
    if isinstance(exc, OSError) and exc.errno is not None and exc.filename is not None:
        return f"{exc.filename}: [Errno {exc.errno}] {exc.strerror}"
    return str(exc) if isinstance(exc, OSError) else f"{type(exc).__name__}: {exc}"


class PulseRecorder:
    """Drains a :class:`PulseBoxReader`; writes only between :meth:`start_take` and :meth:`stop_take`.

    While recording, the thread flushes ``events.rec`` every ``flush_interval`` s itself, so a
    failing disk shows within that time (the record writer's own flusher can only log it, and
    at ~4 kB/s of pulses its 1 MiB buffer would hide a full disk for minutes).
    """

    def __init__(self, reader: PulseBoxReader, *, flush_interval: float = 0.5):
        self.reader = reader
        self.flush_interval = flush_interval
        self.pulses_seen = 0
        self.written = 0
        self.last_pulse = None
        self._recent: collections.deque = collections.deque(maxlen=RATE_WINDOW)  # (index, box_us)
        self._lock = threading.Lock()
        self._writer: RecordWriter | None = None
        self._events_file: TextIO | None = None
        self._events_path: Path | None = None
        self._events_done = 0
        self._take_start_ns: int | None = None
        self._failure: str | None = None
        self._last_flush_at = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "PulseRecorder":
        self._thread = threading.Thread(target=self._run, name="pulse-recorder", daemon=True)
        self._thread.start()
        return self

    @property
    def recording(self) -> bool:
        """A take is open (also when its writing failed)."""
        return self._writer is not None

    def start_take(self, directory: str | Path) -> Path:
        """Create ``directory/events.rec`` and ``box_events.jsonl`` (exclusively) and write pulses there.

        Raises (and stays idle, nothing left open) if the directory or the files cannot be made:
        :class:`OSError` naming the path, :class:`FileExistsError` for an existing take.
        """
        directory = Path(directory)
        with self._lock:
            if self._writer is not None:
                raise RuntimeError(f"the pulse recorder is already recording a take into {self._writer.path.parent}")
            directory.mkdir(parents=True, exist_ok=True)
            writer = RecordWriter(directory / PULSE_LOG, KIND, flush_interval=self.flush_interval)
            events_path = directory / BOX_EVENTS
            try:
                events_file = open(events_path, "x", encoding="utf-8")
            except BaseException:
                self._close_quietly(writer, None)
                raise
            self._writer, self._events_file, self._events_path = writer, events_file, events_path
            self._events_done = len(self.reader.box_events)
            self._take_start_ns = time.perf_counter_ns()
            self._last_flush_at = time.monotonic()
            self._failure = None
            self.written = 0
        log.info("pulse take started in %s", directory)
        return directory

    def stop_take(self) -> dict:
        """Stop writing; every pulse that arrived before now is on disk when this returns.

        Returns ``written``, ``start_ns``/``stop_ns`` (host monotonic), ``box_events`` and
        ``error`` (``None``, or why writing stopped early: ``"<file>: [Errno 28] ..."``).
        """
        stop_ns = time.perf_counter_ns()
        deadline = time.monotonic() + 0.25
        while time.monotonic() < deadline and (self.last_pulse is None or self.last_pulse.host_ns < stop_ns):
            time.sleep(0.005)  # pulses that arrived before the stop may still be in the reader's queue
        with self._lock:
            writer = self._writer
            if writer is None:
                raise RuntimeError("the pulse recorder is not recording")
            if self._failure is None:
                try:
                    self._write_box_events()
                    self._events_file.close()
                    writer.close()
                except OSError as exc:
                    self._fail(exc)
            self._close_quietly(writer, self._events_file)  # no-op unless something above failed
            summary = {
                "directory": str(writer.path.parent),
                "written": self.written,
                "start_ns": self._take_start_ns,
                "stop_ns": stop_ns,
                "box_events": self._events_done,
                "error": self._failure,
            }
            self._writer = self._events_file = self._events_path = None
            self._take_start_ns = None
            self._failure = None
        log.info("pulse take stopped: %s", summary)
        return summary

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._writer is not None:
            self.stop_take()

    def status(self) -> dict:
        """``state`` (``idle``/``recording``/``failed``), ``error``, counters, the newest pulse index."""
        stats = self.reader.stats
        last = self.last_pulse
        failure = self._failure
        state = "failed" if failure is not None else ("recording" if self._writer is not None else "idle")
        return {
            "state": state,
            "error": failure,
            "pulses": self.pulses_seen,
            "written": self.written,
            "recording": self._writer is not None,
            "last_index": None if last is None else last.index,
            "bad_lines": stats.bad_lines,
            "disconnects": stats.disconnects,
            "connected": self.reader.connected,
            "rate_hz": self.rate_hz(),
            "last_pulse_age_s": None if last is None else (time.perf_counter_ns() - last.host_ns) / 1e9,
        }

    def rate_hz(self) -> float | None:
        """The pulse rate over the last :data:`RATE_WINDOW` pulses, by the box's own clock (None: too few)."""
        recent = list(self._recent)
        if len(recent) < 2:
            return None
        (i0, us0), (i1, us1) = recent[0], recent[-1]
        if us1 <= us0 or i1 <= i0:
            return None  # the box restarted inside the window
        return (i1 - i0) * 1e6 / (us1 - us0)

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        while not self._stop.is_set():
            event = self.reader.get(timeout=0.1)
            try:
                if event is None:
                    with self._lock:
                        if self._writer is not None and self._failure is None:
                            self._write_box_events()
                else:
                    self.pulses_seen += 1
                    self.last_pulse = event
                    self._recent.append((event.index, event.box_us))
                    with self._lock:
                        if self._writer is not None and self._failure is None and self._take_start_ns <= event.host_ns:
                            payload = encode_pulse(event.index, event.box_us, event.boot)
                            try:
                                self._writer.append(payload, event.host_ns, event.wall_ns)
                            except OSError as exc:
                                raise _named(exc, self._writer.path) from exc
                            self.written += 1
                self._flush_check()
            except OSError as exc:
                with self._lock:
                    if self._writer is not None:
                        self._fail(exc)
            except Exception as exc:  # a bug here must not end the counting: fail the take, go on
                log.exception("pulse recorder: handling %r failed", event)
                with self._lock:
                    if self._writer is not None:
                        self._fail(exc)

    def _flush_check(self) -> None:
        now = time.monotonic()
        if self._writer is None or self._failure is not None or now - self._last_flush_at < self.flush_interval:
            return
        self._last_flush_at = now
        with self._lock:
            writer = self._writer
            if writer is not None and self._failure is None:
                try:
                    writer.flush()
                except OSError as exc:
                    raise _named(exc, writer.path) from exc

    def _fail(self, exc: BaseException) -> None:
        """Stop writing the open take (under the lock): close both files, keep counting."""
        if self._failure is not None:
            return
        self._failure = _describe(exc)
        log.error(
            "pulse take in %s: writing failed: %s; the take stops writing here (after %d pulses), counting goes on",
            self._writer.path.parent,
            self._failure,
            self.written,
        )
        self._close_quietly(self._writer, self._events_file)

    @staticmethod
    def _close_quietly(writer: RecordWriter | None, events_file: Any) -> None:
        for f in (writer, events_file):
            if f is None:
                continue
            try:
                f.close()
            except OSError as exc:
                log.debug("closing %s: %s", getattr(f, "path", getattr(f, "name", f)), exc)

    def _write_box_events(self) -> None:
        events = self.reader.box_events
        try:
            for e in events[self._events_done :]:
                line = json.dumps({"kind": e.kind, "host_ns": e.host_ns, "wall_ns": e.wall_ns, "detail": e.detail})
                self._events_file.write(line + "\n")
            self._events_done = len(events)
            self._events_file.flush()
        except OSError as exc:
            raise _named(exc, self._events_path) from exc
