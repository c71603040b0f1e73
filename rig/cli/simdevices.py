"""``sim://`` device URLs: start the simulated rig and name its real endpoints.

The only place production code starts the simulator (ARCHITECTURE: "nothing in production
imports it except the CLI when a URL says sim://")::

    sim, devices = start_simulated_devices(config)   # devices: {role: (kind, real URL)}
    ...                                              # the coordinator records from them
    sim.stop()

By default the simulator runs as its own process (``rig sim --json --exit-with-parent``),
like the devices it stands for: its real-time threads (the NatNet sender, the JACK
callback that plays the headsets) then never wait for the coordinator's Python threads,
and a crash on either side stays on its side. ``in_process=True`` gives the
:class:`rig.sim.rig.SimRig` itself, for tests that look inside it.

The simulated devices speak the real protocols over real transports, so the recorders get
ordinary URLs: ``natnet://127.0.0.1?...`` for Motive, ``sounddevice://system?hostapi=JACK``
for the headsets (PortAudio's JACK host API on the simulator's JACK server, which the
recorder processes find through ``JACK_DEFAULT_SERVER``), ``serial:///dev/pts/N`` for the
pulse box.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["start_simulated_devices", "SimProcess", "SIM_AUDIO_URL", "sim_audio_url"]

#: The simulated headsets: left, right, genlock pulse, on JACK capture ports 1-3.
SIM_AUDIO_URL = "sounddevice://system?hostapi=JACK&channels=1,2,3&sync=3&rate={rate}"


def sim_audio_url(jack: dict, ltc: dict | None = None) -> str:
    """The audio URL of the simulator's JACK inputs: every one it plays, with ``sync=`` and ``ltc=`` where they are.

    ``jack`` is the ready line's ``jack`` entry (``channels``: what inputs 1, 2, ... carry),
    ``ltc`` its ``ltc`` entry (the rate goes into the URL as ``ltc_rate``).
    """
    kinds = jack.get("channels") or ["headset1", "headset2", "sync"]
    url = "sounddevice://system?hostapi=JACK&channels=" + ",".join(str(i) for i in range(1, len(kinds) + 1))
    if "sync" in kinds:
        url += f"&sync={kinds.index('sync') + 1}"
    if "ltc" in kinds:
        url += f"&ltc={kinds.index('ltc') + 1}" + (f"&ltc_rate={ltc['rate']}" if ltc else "")
    return url + f"&rate={jack['sample_rate']}"


class SimProcess:
    """``rig sim`` in a child process; :meth:`stop` ends it (SIGTERM, then SIGKILL)."""

    def __init__(self, options: dict, ready_timeout: float = 30.0) -> None:
        cmd = [sys.executable, "-m", "rig.cli", "sim", "--json", "--exit-with-parent", "--options", json.dumps(options)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        self.endpoints = self._ready(ready_timeout)

    def _ready(self, timeout: float) -> dict:
        assert self.proc.stdout is not None
        ready: list[str] = []
        reader = threading.Thread(target=lambda: ready.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout)
        line = ready[0] if ready else ""
        if not line.startswith("ready "):
            self.stop()
            if line == "":
                raise RuntimeError(
                    f"the simulated rig did not start (exit code {self.proc.returncode}; its error is above)"
                )
            raise RuntimeError(f"the simulated rig said {line.strip()!r} instead of its ready line")
        return json.loads(line[len("ready ") :])

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.warning("the simulated rig (pid %d) did not stop; killing it", self.proc.pid)
                self.proc.kill()
                self.proc.wait(5.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def start_simulated_devices(
    config: Any, *, in_process: bool = False, **overrides: Any
) -> tuple[Any, dict[str, tuple[str, str]]]:
    """Start the simulated rig for the ``sim://`` devices of ``config``.

    Returns the running rig (a :class:`SimProcess`, or with ``in_process`` a
    :class:`rig.sim.rig.SimRig`; both have ``stop()``) and every device as ``(kind, url)``
    with ``sim://`` replaced by the simulator's endpoint. ``config.sim_options()`` (the
    ``[sim]`` section with the ``[rates]``) and ``overrides`` configure the simulator.
    """
    options = config.sim_options()
    kinds = {d.kind for d in config.devices.values() if d.url.startswith("sim:")}
    if "audio" not in kinds:
        options["audio"] = "none"
    if "pulse" not in kinds:
        options["pulse_box"] = False
    options.update(overrides)
    if in_process:
        from rig.sim.rig import SimConfig, SimRig

        rig = SimRig(SimConfig(**options)).start()
        endpoints = rig.endpoints()
    else:
        rig = SimProcess(options)
        endpoints = rig.endpoints
    try:
        devices: dict[str, tuple[str, str]] = {}
        for role, device in config.devices.items():
            url = device.url
            if url.startswith("sim:"):
                url = _resolve(device.kind, endpoints)
            devices[role] = (device.kind, url)
        if "jack" in endpoints:  # the recorder processes inherit this: PortAudio joins the sim's server
            os.environ["JACK_DEFAULT_SERVER"] = endpoints["jack"]["server"]
    except BaseException:
        rig.stop()
        raise
    log.info("simulated devices: %s", devices)
    return rig, devices


def _resolve(kind: str, endpoints: dict) -> str:
    if kind == "mocap":
        n = endpoints["natnet"]
        multicast = 1 if n["multicast"] else 0
        return f"natnet://127.0.0.1?command_port={n['command_port']}&multicast={multicast}&local=127.0.0.1"
    if kind == "audio":
        if "jack" not in endpoints:
            raise ValueError('a sim:// audio device needs the simulator\'s JACK audio ([sim] audio = "jack")')
        return sim_audio_url(endpoints["jack"], endpoints.get("ltc"))
    if kind == "pulse":
        return f"serial://{endpoints['pulse_box']['path']}"
    raise ValueError(f"the simulator has no {kind!r} device")
