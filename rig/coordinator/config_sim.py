"""The ``[sim]`` table of ``rig.toml``: every value judged when the file loads, as the simulator would.

The keys, ranges and the fault grammar are :mod:`rig.devices.simconfig`'s, the module the
simulator checks its own options with; :data:`SIM_CHECKS` turns them into one check per key.
The loader (:mod:`rig.coordinator.config_loader`) types each value first, then asks::

    >>> from rig.coordinator.config_sim import SIM_CHECKS
    >>> SIM_CHECKS["sample_rate"](96000)
    'the simulated audio interface runs at 44100 or 48000 Hz, not 96000'
"""

from __future__ import annotations

import ipaddress
from collections.abc import Callable
from typing import Any

from rig.devices.limits import MAX_PULSE_DIVIDER
from rig.devices.simconfig import (
    SIM_AUDIO_BACKENDS,
    SIM_JACK_PERIODS,
    SIM_MAX_FPS,
    SIM_MIN_FPS,
    SIM_NATNET_VERSIONS,
    SIM_SAMPLE_RATES,
    fault_spec_problem,
)
from rig.devices.url import JACK_SERVER_NAME, LTC_RATES
from rig.natnet.version import Version

from .config_model import MAX_SEED

__all__ = ["SIM_PATHS", "SIM_CHECKS"]

#: The [sim] keys that are paths, resolved against the file's directory like storage.root.
SIM_PATHS = ("truth", "pulse_link")


def _sim_natnet_version(text: str) -> str | None:
    try:
        version = Version.parse(text)  # as rig.sim.rig.SimConfig parses it
    except ValueError as exc:
        return f"{exc}; the simulated Motive streams {', '.join(SIM_NATNET_VERSIONS)}"
    if f"{version.major}.{version.minor}" not in SIM_NATNET_VERSIONS:
        return f"NatNet {text!r} is not a version the simulated Motive streams: one of {', '.join(SIM_NATNET_VERSIONS)}"
    return None


def _sim_address(host: str) -> str | None:
    # The simulated Motive answers commands from anyone who reaches it, and [sim] has no opt-in for
    # remote use (the bus needs CURVE keys for that): it stays on loopback, where sim:// devices find it.
    try:
        loopback = host == "localhost" or ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        loopback = False
    if loopback:
        return None
    return (
        f"{host!r} is not a loopback address: the simulator binds it unauthenticated and sim:// devices reach it "
        "on this host; use 127.0.0.1 (or another 127.x.y.z, or localhost)"
    )


def _sim_multicast_group(group: str) -> str | None:
    try:
        if ipaddress.IPv4Address(group).is_multicast:
            return None
    except ValueError:
        pass
    return f"{group!r} is not an IPv4 multicast group (224.0.0.0 to 239.255.255.255, e.g. 239.255.42.99)"


def _in_range(low: float, high: float, what: str) -> Callable[[float], str | None]:
    def check(value: float) -> str | None:
        if low <= value <= high:
            return None
        return f"expected {what} from {_number(low)} to {_number(high)}, got {value!r}"

    return check


def _number(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _sim_audio(backend: str) -> str | None:
    return None if backend in SIM_AUDIO_BACKENDS else f"{backend!r} is not one of {', '.join(SIM_AUDIO_BACKENDS)}"


def _sim_sample_rate(rate: int) -> str | None:
    if rate in SIM_SAMPLE_RATES:
        return None
    return f"the simulated audio interface runs at {' or '.join(map(str, SIM_SAMPLE_RATES))} Hz, not {rate}"


def _sim_jack_server(name: str) -> str | None:
    if JACK_SERVER_NAME.fullmatch(name):
        return None
    return f"{name!r} is not a JACK server name (1 to 64 letters, digits, _ . -)"


def _sim_ltc(rate: str) -> str | None:
    return None if rate in LTC_RATES else f"{rate!r} is not an LTC rate: one of {', '.join(repr(r) for r in LTC_RATES)}"


def _sim_ltc_channel(channel: int) -> str | None:
    return None if channel in (3, 4) else f"{channel!r}: the LTC goes on audio input 3 (instead of the pulse) or 4"


#: Per [sim] key: the problem with a value of the right type, or ``None``. Keys without an entry are
#: booleans, paths (``SIM_PATHS``), ports (checked as ports) and ``extra`` (free-form, unused by the loader).
SIM_CHECKS: dict[str, Callable[[Any], str | None]] = {
    "natnet_version": _sim_natnet_version,
    "fps": _in_range(SIM_MIN_FPS, SIM_MAX_FPS, "frames per second the simulated Motive streams"),
    "audio": _sim_audio,
    "sample_rate": _sim_sample_rate,
    "seed": _in_range(0, MAX_SEED, "a seed"),
    "faults": fault_spec_problem,
    "address": _sim_address,
    "multicast_group": _sim_multicast_group,
    "jack_server": _sim_jack_server,
    "jack_period": _in_range(*SIM_JACK_PERIODS, "a JACK period in frames"),
    "pulse_divider": _in_range(1, MAX_PULSE_DIVIDER, "frames per pulse"),
    "ltc": _sim_ltc,
    "ltc_channel": _sim_ltc_channel,
}
