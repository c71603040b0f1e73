"""The rig configuration's model: the validated ``rig.toml`` as frozen dataclasses, and its limits.

:func:`rig.coordinator.config.load_config` builds a :class:`RigConfig`; constructing one directly
skips validation. :meth:`RigConfig.to_toml` writes it back as TOML text that loads to an equal
config. The ranges of rates and channels are :mod:`rig.devices.limits`'s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from rig.bus.endpoints import DEFAULT_CONTROL, DEFAULT_HANDOFF, DEFAULT_STATUS, is_loopback
from rig.devices.url import implied_kind
from rig.lsl import LslSettings as LslConfig  # ``[lsl]``: what the live outlets publish (rig.lsl)
from rig.store.access import AccessPolicy
from rig.store.tomlfile import TomlFileError
from rig.store.tomlwriter import toml_key, toml_value

if TYPE_CHECKING:
    from rig.bus.curve import ClientCurve, ServerCurve

__all__ = [
    "ConfigError",
    "RigConfig",
    "DeviceConfig",
    "StorageConfig",
    "Rates",
    "MotiveConfig",
    "BusConfig",
    "CurveConfig",
    "OscConfig",
    "LslConfig",
    "DEFAULT_SOURCE",
    "DEFAULT_SESSION",
    "DEFAULT_ROOT",
    "MAX_SEED",
    "MAX_OSC_ENTRIES",
]

#: ``source`` of the embedded default.
DEFAULT_SOURCE = "<embedded default>"
DEFAULT_SESSION = "S01"
DEFAULT_ROOT = "takes"

#: Seeds are non-negative (numpy's generators refuse others) and fit the 64-bit integers TOML promises.
MAX_SEED = 2**63 - 1
#: [osc] lists: a few playback machines and tablets, not a subnet's worth.
MAX_OSC_ENTRIES = 64


class ConfigError(TomlFileError):
    """A configuration that cannot be used; ``path``, ``line`` (1-based or ``None``) and ``key`` say where.

    ``str()`` reads ``rig.toml:12: devices.audio: <message>``; parts that are unknown are left out.
    """


# ---------------------------------------------------------------------------- the schema


@dataclass(frozen=True)
class DeviceConfig:
    """One device: its kind (``mocap``, ``audio``, ``pulse``) and its URL."""

    kind: str
    url: str

    @property
    def is_sim(self) -> bool:
        """Whether the device is simulated (``sim://``)."""
        return urlsplit(self.url).scheme == "sim"


@dataclass(frozen=True)
class StorageConfig:
    """Where takes go: ``root/<session>/<take>/``. ``root`` is absolute once loaded."""

    root: Path
    session: str = DEFAULT_SESSION
    access: AccessPolicy = field(default_factory=AccessPolicy)  # who may read participants' data (rig.store.access)


@dataclass(frozen=True)
class Rates:
    """Nominal rates of the genlocked rig; ``None`` when the file leaves them to the devices."""

    fps: float | None = None
    sample_rate: int | None = None
    pulse_divider: int = 1
    #: The audio path's delivery delay (ms from a sample's capture to its callback, beyond what
    #: PortAudio's times say), as a sync-channel take measures it (``rig take info``:
    #: ``audio_delay``); used where host time places the audio (pulse box only, host clocks).
    audio_delay_ms: float | None = None
    #: How much later the audio sees a pulse than the pulse box's lines do (ms), as a take with a
    #: sync channel measures it (``box_delay``): what places the audio when the box is the only clock.
    box_delay_ms: float | None = None


@dataclass(frozen=True)
class MotiveConfig:
    """Whether the coordinator also drives Motive's own recording (and how it names those takes)."""

    record: bool = False
    check_recording_flag: bool = True
    take_name_prefix: str = ""
    #: The NatNet server is ``rig sim`` started on its own (``natnet://`` to it): its simulated
    #: participants take cues (``SimActivity`` commands), as with ``sim://`` devices.
    simulator: bool = False


@dataclass(frozen=True)
class CurveConfig:
    """CURVE key files for a bus that is reachable from other hosts (see :mod:`rig.bus.curve`).

    ``secret_key_file``: this host's ``.key_secret`` (written by
    :func:`rig.bus.curve.save_keypair`); ``authorized_keys_dir``: a directory of the
    ``*.key`` public keys of the clients a server here accepts; ``server_public_key_file``:
    the public key of a remote server this host connects to. Files are read when used.
    """

    secret_key_file: Path
    authorized_keys_dir: Path | None = None
    server_public_key_file: Path | None = None

    def server_curve(self) -> ServerCurve:
        """A :class:`rig.bus.curve.ServerCurve` from the key files (raises ``CurveKeyError``)."""
        from rig.bus.curve import ServerCurve, load_keypair, load_public_key

        clients = sorted(self.authorized_keys_dir.glob("*.key")) if self.authorized_keys_dir else []
        return ServerCurve(load_keypair(self.secret_key_file), [load_public_key(p) for p in clients])

    def client_curve(self) -> ClientCurve:
        """A :class:`rig.bus.curve.ClientCurve` for the server of ``server_public_key_file``."""
        from rig.bus.curve import ClientCurve, load_keypair, load_public_key

        if self.server_public_key_file is None:
            raise ValueError("bus.curve.server_public_key_file is not set: no server key to connect with")
        return ClientCurve(load_keypair(self.secret_key_file), load_public_key(self.server_public_key_file))


@dataclass(frozen=True)
class BusConfig:
    """The coordinator's bus endpoints (loopback by default) and recorder port plan.

    ``recorder_base_port``: recorders get control ``base+2i`` and status ``base+2i+1``
    (:class:`~rig.coordinator.supervisor.Supervisor`); ``None`` picks free ports.
    """

    control: str = DEFAULT_CONTROL
    status: str = DEFAULT_STATUS
    handoff: str = DEFAULT_HANDOFF
    recorder_base_port: int | None = None
    curve: CurveConfig | None = None

    @property
    def is_loopback(self) -> bool:
        """Whether every endpoint is local to this host."""
        return all(is_loopback(url) for url in (self.control, self.status, self.handoff))


@dataclass(frozen=True)
class OscConfig:
    """``[osc]``: OSC cues out (``cues``: ``host:port`` targets, e.g. the video playback machine) and the
    operator's remote control in (``control``: ``host:port`` to listen on; empty = off). Listening
    beyond loopback needs ``allow_remote = true`` (OSC has no authentication) and then accepts only
    ``allowed_senders`` (IP addresses) when it lists any."""

    cues: tuple[str, ...] = ()
    control: str = ""
    allow_remote: bool = False
    allowed_senders: tuple[str, ...] = ()


@dataclass(frozen=True)
class RigConfig:
    """A whole validated configuration. Build one with :func:`load_config` / :func:`parse_config`
    (constructing it directly skips validation); ``source`` is left out of ``==``.

    ``sim`` holds only the ``[sim]`` keys the file gives (SimConfig supplies the rest);
    :meth:`sim_options` adds the rates.
    """

    devices: dict[str, DeviceConfig]
    storage: StorageConfig
    rates: Rates = Rates()
    motive: MotiveConfig = MotiveConfig()
    bus: BusConfig = BusConfig()
    sim: dict[str, Any] = field(default_factory=dict)
    osc: OscConfig = OscConfig()
    lsl: LslConfig = LslConfig()
    source: str = field(default=DEFAULT_SOURCE, compare=False)

    @property
    def uses_sim(self) -> bool:
        """Whether any device is ``sim://`` (then the CLI starts the simulated rig)."""
        return any(d.is_sim for d in self.devices.values())

    @property
    def cues_simulator(self) -> bool:
        """Whether calibration and sessions cue simulated participants: ``sim://``, or ``[motive] simulator``."""
        return self.uses_sim or self.motive.simulator

    def devices_of(self, kind: str) -> dict[str, DeviceConfig]:
        """The devices of one kind, by role."""
        return {role: d for role, d in self.devices.items() if d.kind == kind}

    def sim_options(self) -> dict[str, Any]:
        """Keywords for ``rig.sim.rig.SimConfig``: ``[sim]`` plus ``[rates]`` where ``[sim]`` is silent.

        The simulated Motive must stream at the rig's rates, so fps, sample_rate and
        pulse_divider come from ``[rates]`` (the loader refuses a ``[sim]`` that contradicts them).
        """
        out = dict(self.sim)
        if self.rates.fps is not None:
            out.setdefault("fps", self.rates.fps)
        if self.rates.sample_rate is not None:
            out.setdefault("sample_rate", self.rates.sample_rate)
        out.setdefault("pulse_divider", self.rates.pulse_divider)
        return out

    def to_toml(self) -> str:
        """This configuration as TOML text that :func:`parse_config` reads back to an equal config.

        Paths are written absolute, so the text means the same wherever it is saved.
        """
        out = ["# talking-hands-rig configuration", "[storage]"]
        out.append(f"root = {toml_value(str(self.storage.root))}")
        out.append(f"session = {toml_value(self.storage.session)}")
        out.append(f"umask = {toml_value(format(self.storage.access.umask, '03o'))}")
        if self.storage.access.group is not None:
            out.append(f"group = {toml_value(self.storage.access.group)}")
        out += ["", "[devices]"]
        for role, dev in self.devices.items():
            if implied_kind(role, dev.url) == dev.kind:
                out.append(f"{toml_key(role)} = {toml_value(dev.url)}")
            else:
                out.append(f"{toml_key(role)} = {toml_value({'url': dev.url, 'kind': dev.kind})}")
        out += ["", "[rates]"]
        if self.rates.fps is not None:
            out.append(f"fps = {toml_value(float(self.rates.fps))}")
        if self.rates.sample_rate is not None:
            out.append(f"sample_rate = {toml_value(self.rates.sample_rate)}")
        out.append(f"pulse_divider = {toml_value(self.rates.pulse_divider)}")
        if self.rates.audio_delay_ms is not None:
            out.append(f"audio_delay_ms = {toml_value(float(self.rates.audio_delay_ms))}")
        if self.rates.box_delay_ms is not None:
            out.append(f"box_delay_ms = {toml_value(float(self.rates.box_delay_ms))}")
        out += ["", "[motive]"]
        out.append(f"record = {toml_value(self.motive.record)}")
        out.append(f"check_recording_flag = {toml_value(self.motive.check_recording_flag)}")
        out.append(f"take_name_prefix = {toml_value(self.motive.take_name_prefix)}")
        if self.motive.simulator:
            out.append(f"simulator = {toml_value(self.motive.simulator)}")
        out += ["", "[bus]"]
        for name in ("control", "status", "handoff"):
            out.append(f"{name} = {toml_value(getattr(self.bus, name))}")
        if self.bus.recorder_base_port is not None:
            out.append(f"recorder_base_port = {toml_value(self.bus.recorder_base_port)}")
        if self.bus.curve is not None:
            out += ["", "[bus.curve]"]
            for name in ("secret_key_file", "authorized_keys_dir", "server_public_key_file"):
                value = getattr(self.bus.curve, name)
                if value is not None:
                    out.append(f"{name} = {toml_value(str(value))}")
        if self.osc != OscConfig():
            out += [
                "",
                "[osc]",
                f"cues = {toml_value(list(self.osc.cues))}",
                f"control = {toml_value(self.osc.control)}",
                f"allow_remote = {toml_value(self.osc.allow_remote)}",
                f"allowed_senders = {toml_value(list(self.osc.allowed_senders))}",
            ]
        if self.lsl != LslConfig():
            out += ["", "[lsl]"]
            for name in LslConfig.__dataclass_fields__:
                out.append(f"{name} = {toml_value(getattr(self.lsl, name))}")
        if self.sim:
            out += ["", "[sim]"]
            for key, value in self.sim.items():
                out.append(f"{toml_key(key)} = {toml_value(value)}")
        return "\n".join(out) + "\n"
