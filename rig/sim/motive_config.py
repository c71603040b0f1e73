"""The simulated Motive's configuration, what it tracks, and its counters.

:class:`MotiveConfig` is checked when made (a NatNet version the sim streams, a frame rate
Motive allows, an LTC rate and start label that exist), so a :class:`rig.sim.motive.SimMotive`
never starts from a configuration it cannot serve. :data:`STREAMABLE` lists the bitstreams
the sim encodes; :data:`MOTIVE_FOR_NATNET` the Motive version SERVERINFO announces for each.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from rig.devices.simconfig import SIM_MAX_FPS, SIM_MIN_FPS, SIM_NATNET_VERSIONS
from rig.natnet import Version
from rig.natnet.layout import as_version

from .ltc import LtcRate

__all__ = ["MOTIVE_FOR_NATNET", "STREAMABLE", "MotiveConfig", "MotiveStats", "Scene"]

STREAMABLE = tuple(Version.parse(v) for v in SIM_NATNET_VERSIONS)
MOTIVE_FOR_NATNET = {
    (3, 0): Version(2, 0),
    (3, 1): Version(2, 1),
    (4, 0): Version(3, 0),
    (4, 1): Version(3, 1),
    (4, 2): Version(3, 2),
}


class Scene(Protocol):
    """What Motive tracks: :class:`rig.sim.performers.Performers` is one."""

    def model_definitions(self) -> list: ...

    def frame(self, k: int, T: float): ...


@dataclass
class MotiveConfig:
    """How the simulated Motive streams: NatNet version, rate, sockets, timing and timecode."""

    natnet_version: "Version | str" = Version(4, 1)
    fps: float = 90.0
    multicast: bool = True
    address: str = "127.0.0.1"  # loopback unless told otherwise
    command_port: int = 1510
    data_port: int = 1511
    multicast_group: str = "239.255.42.99"
    multicast_interface: str = "127.0.0.1"
    multicast_ttl: int = 1
    also_to_data_port: bool = False  # unicast: also send to client_ip:data_port
    keepalive_timeout_s: float = 5.0
    clock_frequency: int = 10_000_000
    exposure_to_receive_s: float = 0.0046
    receive_to_transmit_s: float = 0.0009
    first_frame_number: int = 120_000
    timecode_start: str = "10:00:00:00"
    ltc_rate: str | None = None  # the LTC on the timecode input (rig.sim.ltc.LTC_RATES); None: Motive's own choice
    quirks: bool = True
    seed: int = 0

    def __post_init__(self):
        version = as_version(self.natnet_version)
        if tuple(version[:2]) not in {tuple(v[:2]) for v in STREAMABLE}:
            raise ValueError(
                f"NatNet version {version} is not one the simulated Motive streams; choose one of "
                + ", ".join(str(v) for v in STREAMABLE)
            )
        self.natnet_version = version
        if not SIM_MIN_FPS <= self.fps <= SIM_MAX_FPS:
            raise ValueError(f"frame rate {self.fps} is outside Motive's {SIM_MIN_FPS:g}..{SIM_MAX_FPS:g} fps")
        if self.ltc_rate is not None:
            LtcRate.parse(self.ltc_rate).count_of(self.timecode_start)  # a rate and a start label that exist


@dataclass
class MotiveStats:
    """What the simulated Motive has done so far: frames and datagrams sent, requests, restarts, model changes."""

    frames: int = 0
    datagrams_out: int = 0
    requests: int = 0
    bad_requests: int = 0
    restarts: int = 0
    model_changes: int = 0
    commands: list[str] = field(default_factory=list)
