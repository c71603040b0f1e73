"""``sim://`` device URLs: start the simulated rig and name its real endpoints.

The only place production code starts the simulator (ARCHITECTURE: "nothing in production
imports it except the CLI when a URL says sim://")::

    sim, devices = start_simulated_devices(config)   # devices: {role: (kind, real URL)}
    ...                                              # the coordinator records from them
    sim.stop()

The simulated devices speak the real protocols over real transports, so the recorders get
ordinary URLs: ``natnet://127.0.0.1?...`` for Motive, ``sounddevice://system?hostapi=JACK``
for the headsets (PortAudio's JACK host API on the simulator's JACK server, which the
recorder processes find through ``JACK_DEFAULT_SERVER``), ``serial:///dev/pts/N`` for the
pulse box.
"""

from __future__ import annotations

import logging
import os
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["start_simulated_devices", "SIM_AUDIO_URL"]

#: The simulated headsets: left, right, genlock pulse, on JACK capture ports 1-3.
SIM_AUDIO_URL = "sounddevice://system?hostapi=JACK&channels=1,2,3&sync=3&rate={rate}"


def start_simulated_devices(config: Any, **overrides: Any) -> tuple[Any, dict[str, tuple[str, str]]]:
    """Start a :class:`rig.sim.rig.SimRig` for the ``sim://`` devices of ``config``.

    Returns the running rig and every device as ``(kind, url)`` with ``sim://`` replaced by
    the simulator's endpoint. ``config.sim`` (plain options of ``SimConfig``) and
    ``overrides`` configure the simulator; the frame and sample rates come from
    ``config.rates`` unless the sim section sets them.
    """
    from rig.sim.rig import SimConfig, SimRig

    options = config.sim_options()
    kinds = {d.kind for d in config.devices.values() if d.url.startswith("sim:")}
    if "audio" not in kinds:
        options["audio"] = "none"
    if "pulse" not in kinds:
        options["pulse_box"] = False
    options.update(overrides)
    rig = SimRig(SimConfig(**options)).start()
    try:
        endpoints = rig.endpoints()
        devices: dict[str, tuple[str, str]] = {}
        for role, device in config.devices.items():
            url = device.url
            if url.startswith("sim:"):
                url = _resolve(device.kind, rig, endpoints)
            devices[role] = (device.kind, url)
        if "jack" in endpoints:  # the recorder processes inherit this: PortAudio joins the sim's server
            os.environ["JACK_DEFAULT_SERVER"] = endpoints["jack"]["server"]
    except BaseException:
        rig.stop()
        raise
    log.info("simulated devices: %s", devices)
    return rig, devices


def _resolve(kind: str, rig: Any, endpoints: dict) -> str:
    if kind == "mocap":
        n = endpoints["natnet"]
        multicast = 1 if n["multicast"] else 0
        return f"natnet://127.0.0.1?command_port={n['command_port']}&multicast={multicast}&local=127.0.0.1"
    if kind == "audio":
        if "jack" not in endpoints:
            raise ValueError("a sim:// audio device needs the simulator's JACK audio ([sim] audio = \"jack\")")
        return SIM_AUDIO_URL.format(rate=endpoints["jack"]["sample_rate"])
    if kind == "pulse":
        return f"serial://{endpoints['pulse_box']['path']}"
    raise ValueError(f"the simulator has no {kind!r} device")
