"""A JACK server with the dummy driver, run by the simulator: :class:`JackServer`.

::

    >>> with JackServer(sample_rate=48_000, period=256) as server:          # doctest: +SKIP
    ...     print(server.name, server.running)

:class:`JackServer` runs ``jackd -n NAME -d dummy -r RATE -p PERIOD -C 8 -P 2``:
no audio hardware, the period paced by the host's clock. The dummy driver's
capture ports ``system:capture_1..C`` carry silence; PortAudio's JACK host API
shows them as one device ``system`` with ``C`` input channels. The client that
plays the simulated headsets into it is :class:`rig.sim.jack_backend.JackHeadsets`.
"""

from __future__ import annotations

import itertools
import logging
import os
import shutil
import subprocess
import tempfile
import time

import jack

__all__ = ["JackServer", "JackServerError", "quiet_jack_errors", "client_or_none"]

log = logging.getLogger("rig.sim.jack_backend")  # one logger for the sim's JACK side, server and client

_names = itertools.count()


class JackServerError(RuntimeError):
    """jackd could not be started (the message carries its output) or the server is not there."""


def quiet_jack_errors() -> None:
    """Route libjack's stderr chatter (e.g. "Cannot connect to server socket" while polling) to the log."""
    jack.set_error_function(lambda msg: log.debug("libjack: %s", msg))
    jack.set_info_function(lambda msg: log.debug("libjack: %s", msg))


def client_or_none(server: str, name: str = "rig-probe") -> jack.Client | None:
    """A JACK client on ``server`` if that server is running, else ``None`` (never starts one)."""
    try:
        return jack.Client(name, servername=server, no_start_server=True)
    except jack.JackOpenError:
        return None


class JackServer:
    """A JACK server with the dummy driver, started (and stopped) by the sim; a context manager.

    ``name`` defaults to a fresh ``rig-sim-<pid>-<n>``. ``realtime=None`` tries
    ``jackd -R`` first and falls back to ``--no-realtime`` if that server does not
    come up; ``True``/``False`` forces one. ``capture_channels`` is how many inputs
    the PortAudio device ``system`` will offer. :meth:`attach` uses a server that is
    already running (and never stops it).
    """

    def __init__(
        self,
        name: str | None = None,
        sample_rate: int = 48_000,
        period: int = 256,
        *,
        capture_channels: int = 8,
        playback_channels: int = 2,
        realtime: bool | None = None,
        jackd: str = "jackd",
        start_timeout: float = 10.0,
    ):
        self.name = name or f"rig-sim-{os.getpid()}-{next(_names)}"
        self.sample_rate = int(sample_rate)
        self.period = int(period)
        self.capture_channels = int(capture_channels)
        self.playback_channels = int(playback_channels)
        self.realtime = realtime
        self.jackd = jackd
        self.start_timeout = float(start_timeout)
        self.owned = True
        self.command: list[str] | None = None
        self.output = ""  # what jackd printed (after stop, or after a failed start)
        self._proc: subprocess.Popen | None = None
        self._log = None

    @classmethod
    def attach(cls, name: str, timeout: float = 5.0) -> JackServer:
        """A handle on the running server ``name``; :meth:`stop` leaves it running."""
        server = cls(name)
        server.owned = False
        quiet_jack_errors()
        deadline = time.monotonic() + timeout
        while (client := client_or_none(name)) is None:
            if time.monotonic() > deadline:
                raise JackServerError(f"no JACK server named {name!r} is running")
            time.sleep(0.05)
        server.sample_rate, server.period = client.samplerate, client.blocksize
        server.capture_channels = len(client.get_ports(is_physical=True, is_output=True, is_audio=True))
        server.playback_channels = len(client.get_ports(is_physical=True, is_input=True, is_audio=True))
        client.close()
        return server

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def running(self) -> bool:
        if not self.owned:
            return True
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> JackServer:
        if not self.owned or self.running:
            return self
        if shutil.which(self.jackd) is None:
            raise JackServerError(f"{self.jackd!r} is not installed (apt-get install jackd2)")
        attempts = [True, False] if self.realtime is None else [bool(self.realtime)]
        outputs = []
        for rt in attempts:
            if self._launch(rt):
                return self
            outputs.append(self.output)
        raise JackServerError(f"jackd -n {self.name} did not start:\n" + "\n---\n".join(outputs))

    def _launch(self, realtime: bool) -> bool:
        self.command = [
            self.jackd,
            "-n",
            self.name,
            "-R" if realtime else "-r",
            "-d",
            "dummy",
            "-r",
            str(self.sample_rate),
            "-p",
            str(self.period),
            "-C",
            str(self.capture_channels),
            "-P",
            str(self.playback_channels),
        ]
        self._log = tempfile.TemporaryFile("w+")
        env = dict(os.environ, JACK_NO_AUDIO_RESERVATION="1")
        self._proc = subprocess.Popen(
            self.command, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env
        )
        quiet_jack_errors()
        deadline = time.monotonic() + self.start_timeout
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                break
            client = client_or_none(self.name)
            if client is not None:
                client.close()
                log.info("JACK server %r up (pid %d): %s", self.name, self._proc.pid, " ".join(self.command))
                return True
            time.sleep(0.02)
        self._terminate()
        return False

    def output_so_far(self) -> str:
        """What jackd has printed up to now (its xrun reports name the client that was late)."""
        if self._log is None:
            return self.output
        return os.pread(self._log.fileno(), 1 << 24, 0).decode("utf-8", "replace")

    def stop(self, timeout: float = 5.0) -> None:
        if self.owned:
            self._terminate(timeout)

    def _terminate(self, timeout: float = 5.0) -> None:
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.warning("jackd %r ignored SIGTERM; killing it", self.name)
                proc.kill()
                proc.wait()
        if self._log is not None:
            self._log.seek(0)
            self.output = self._log.read()
            self._log.close()
            self._log = None

    def __enter__(self) -> JackServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def __repr__(self) -> str:
        return (
            f"JackServer(name={self.name!r}, sample_rate={self.sample_rate}, period={self.period}, "
            f"running={self.running})"
        )
