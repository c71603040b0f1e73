"""The rig configuration: one TOML file (``rig.toml``) names the devices, rates, storage and bus.

::

    >>> from rig.coordinator.config import load_config, default_config, ConfigError
    >>> cfg = default_config()                 # no file: the embedded default, the simulated rig
    >>> cfg.uses_sim, sorted(cfg.devices)
    (True, ['audio', 'mocap', 'pulse'])
    >>> cfg.devices["mocap"]
    DeviceConfig(kind='mocap', url='sim://')
    >>> cfg.rates
    Rates(fps=90.0, sample_rate=48000, pulse_divider=1, audio_delay_ms=None, box_delay_ms=None)
    >>> cfg = load_config("rig.toml")          # doctest: +SKIP
    >>> text = cfg.to_toml()                   # reads back (parse_config) to an equal config

The file (and :data:`DEFAULT_TOML`, the embedded default)::

    [storage]
    root = "takes"        # relative to the file's directory; ~ is expanded
    session = "S01"       # default session name, [A-Za-z0-9_-]{1,64}
    umask = "077"         # participants' data: "077" owner only (default), "027" owner and group
    group = "mocap"       # optional, with "027": the group the root folder and all under it gets

    [devices]             # role = URL; the URL's scheme gives the device kind
    mocap = "natnet://10.0.0.5?command_port=1510&multicast=1&local=10.0.0.9"
    audio = "sounddevice://OctaMic?hostapi=JACK&channels=1,2,3&sync=3"
    pulse = "serial:///dev/ttyACM0"

    [devices.left_mic]    # or the table form, for a kind the role name does not tell
    url = "sim://"
    kind = "audio"

    [rates]
    fps = 90              # Motive's frame rate
    sample_rate = 48000
    pulse_divider = 1

    [motive]
    record = false                 # also drive Motive's own recording
    check_recording_flag = true
    take_name_prefix = ""
    simulator = false              # true: the NatNet server is `rig sim` on its own; cue its participants

    [bus]
    control = "tcp://127.0.0.1:5700"
    status = "tcp://127.0.0.1:5701"
    handoff = "tcp://127.0.0.1:5702"
    recorder_base_port = 5710      # optional: fixed recorder ports instead of free ones

    [bus.curve]                    # required as soon as one endpoint is not loopback
    secret_key_file = "keys/coordinator.key_secret"
    authorized_keys_dir = "keys/clients"          # the *.key files of allowed clients
    server_public_key_file = "keys/motive-pc.key" # optional: for connecting to a remote server

    [sim]                          # options of rig.sim.rig.SimConfig, used when a URL is sim://
    natnet_version = "4.1"
    audio = "jack"
    faults = ""
    seed = 0
    ltc = "30"                     # optional: SMPTE LTC ("24", "25", "29.97df", "30") on audio input 4
    ltc_channel = 4                # (3: instead of the pulse, with sync_channel = false)

Device kinds by scheme: ``natnet://`` → mocap (checked with
:func:`rig.recorders.process.parse_natnet_url`), ``sounddevice://`` → audio (checked with
:func:`rig.audio.url.parse_audio_url`), ``serial://`` → pulse (must name a device path;
``?baudrate=N`` is the one option). ``sim://`` takes its kind from the role name
(``mocap``, ``audio``, ``pulse``) or from an explicit ``kind``; the CLI starts
``rig.sim.rig.SimRig(SimConfig(**cfg.sim_options()))`` and substitutes the simulated devices'
real URLs. This module never imports :mod:`rig.sim` (floor rule), so the ``[sim]`` keys and
their types are listed here in :data:`SIM_KEYS`; a test keeps them equal to SimConfig's fields.

Every mistake raises :class:`ConfigError`, which names the file, the line (best effort) and the
key: ``rig.toml:12: devices.audio: bad audio device URL ... (accepted keys: ...)``. Unknown
sections and keys are errors listing the accepted ones, so a typo in a lab's file is never
silently ignored.

Every value is range-checked when the file loads, not when a device opens: rates (fps 1–1000,
sample rate 8–768 kHz, pulse divider 1–1000, delays within ±100 ms), ports, audio channels
(1–:data:`MAX_AUDIO_CHANNEL`), block size, latency and serial baud rate, recorder ports (they must fit
below 65536 and miss the bus's), [osc] senders (IP addresses), and every ``[sim]`` key as the
simulator would judge it (:data:`SIM_NATNET_VERSIONS`, 30–360 fps, 44.1 or 48 kHz, the fault names of
:data:`SIM_FAULTS`, a loopback ``address``: the simulator has no authentication and ``[sim]`` no
opt-in for remote use). With ``sim://`` devices, ``[rates]`` must be rates the simulator has.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import os
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qsl, urlsplit

from rig.audio.url import _JACK_NAME, AudioURLError, parse_audio_url
from rig.bus.endpoints import DEFAULT_CONTROL, DEFAULT_HANDOFF, DEFAULT_STATUS, is_loopback
from rig.natnet.version import Version
from rig.pulse.ltc import LTC_RATES
from rig.pulse.serial_box import device_path
from rig.recorders.process import parse_natnet_url
from rig.store.access import DEFAULT_UMASK, AccessPolicy
from rig.store.names import InvalidNameError, validate_name
from rig.store.textfile import read_text_file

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
    "DEFAULT_TOML",
    "DEFAULT_SOURCE",
    "KINDS",
    "SCHEME_KINDS",
    "SIM_KEYS",
    "SIM_FAULTS",
    "SIM_NATNET_VERSIONS",
    "MAX_AUDIO_CHANNEL",
    "MAX_SEED",
    "load_config",
    "parse_config",
    "default_config",
]

log = logging.getLogger(__name__)

#: ``source`` of the embedded default.
DEFAULT_SOURCE = "<embedded default>"
DEFAULT_SESSION = "S01"
DEFAULT_ROOT = "takes"

KINDS = ("mocap", "audio", "pulse")
#: Device URL scheme -> device kind (``sim`` takes the kind from the role or ``kind``).
SCHEME_KINDS = {"natnet": "mocap", "sounddevice": "audio", "serial": "pulse"}
_SCHEMES = (*SCHEME_KINDS, "sim")
_NATNET_KEYS = ("command_port", "data_port", "multicast", "local")
_SERIAL_KEYS = ("baudrate",)

#: The ``[sim]`` keys: exactly the fields of ``rig.sim.rig.SimConfig``, with their TOML types.
#: (Listed here, not introspected: rig.coordinator must not import rig.sim.)
SIM_KEYS: dict[str, type] = {
    "natnet_version": str,
    "fps": float,
    "multicast": bool,
    "audio": str,
    "sample_rate": int,
    "seed": int,
    "faults": str,
    "truth": str,
    "address": str,
    "command_port": int,
    "data_port": int,
    "multicast_group": str,
    "jack_server": str,
    "jack_period": int,
    "pulse_box": bool,
    "pulse_link": str,
    "pulse_divider": int,
    "sync_channel": bool,
    "ltc": str,
    "ltc_channel": int,
    "extra": dict,
}
_SIM_AUDIO = ("jack", "inproc", "none")  # rig.sim.rig.AUDIO_BACKENDS
#: The ranges a rate may take: Motive's cameras run up to 1,000 fps (Prime 13: 240, Slim 3U 120; the
#: highest any OptiTrack camera streams is near 1,000), audio interfaces 8 to 768 kHz, and one pulse per
#: frame to one per thousand.
MAX_FPS = 1000.0
MIN_SAMPLE_RATE, MAX_SAMPLE_RATE = 8_000, 768_000
MAX_PULSE_DIVIDER = 1000
_SIM_PATHS = ("truth", "pulse_link")  # resolved against the file's directory, like storage.root
# What the simulator accepts, mirrored here (rig.coordinator must not import rig.sim); tests keep
# each equal to its source, so a change there fails a test instead of passing the loader unchecked.
#: rig.sim.motive.STREAMABLE: the NatNet versions the simulated Motive streams (major.minor).
SIM_NATNET_VERSIONS = ("3.0", "3.1", "4.0", "4.1", "4.2")
#: rig.sim.motive.MotiveConfig: the frame rates the simulated Motive streams at.
SIM_MIN_FPS, SIM_MAX_FPS = 30.0, 360.0
#: rig.sim.rig.SimConfig: the sample rates of the simulated audio interface.
SIM_SAMPLE_RATES = (44_100, 48_000)
#: rig.sim.faults.ACCEPTED: the forms of the fault spec's items (``KEY=VALUE``, ``KEY@TIME``, a flag).
SIM_FAULTS = (
    "loss=P", "burst=P:N", "reorder=P", "dup=P", "jitter=Xms", "truncate=P", "restart@T", "models@T",
    "overflow@T[:N]", "xrun@T", "jack-restart@T:D", "drift=Xppm@T", "pulse-miss=P", "pulse-extra=P", "serial-noise=P",
    "stuck@T:D", "disconnect@T:D", "mic-dead=P", "hand-missing=P:L|R", "swap-mics",
)  # fmt: skip
#: JACK periods (frames per callback) a jackd takes: 16 is the smallest any driver runs, 8192 the largest.
SIM_JACK_PERIODS = (16, 8192)

#: Audio interfaces have at most a few hundred inputs (MADI: 64 per link, Dante cards 256); channels are 1-based.
MAX_AUDIO_CHANNEL = 256
#: PortAudio block sizes beyond this are minutes of latency at 8 kHz, not a setting anyone means.
MAX_AUDIO_BLOCKSIZE = 65_536
#: A suggested input latency of more than this many seconds is a typo (JACK's longest periods are ~0.2 s).
MAX_AUDIO_LATENCY_S = 10.0
#: Serial line rates: 50 baud (the lowest POSIX rate) to 4 Mbaud (the fastest USB-serial bridges).
MIN_BAUDRATE, MAX_BAUDRATE = 50, 4_000_000
#: Seeds are non-negative (numpy's generators refuse others) and fit the 64-bit integers TOML promises.
MAX_SEED = 2**63 - 1
#: [osc] lists: a few playback machines and tablets, not a subnet's worth.
MAX_OSC_ENTRIES = 64

DEFAULT_TOML = """\
# talking-hands-rig configuration
[storage]
root = "takes"
session = "S01"

[devices]
mocap = "sim://"         # natnet://HOST?command_port=1510&multicast=1&local=IP
audio = "sim://"         # sounddevice://DEVICE?hostapi=JACK&channels=1,2,3&sync=3
pulse = "sim://"         # serial:///dev/ttyACM0

[rates]
fps = 90
sample_rate = 48000
pulse_divider = 1

[motive]
record = false
check_recording_flag = true

[bus]
control = "tcp://127.0.0.1:5700"
status = "tcp://127.0.0.1:5701"
handoff = "tcp://127.0.0.1:5702"

[sim]
natnet_version = "4.1"
audio = "jack"
faults = ""
seed = 0
"""


class ConfigError(ValueError):
    """A configuration that cannot be used; ``path``, ``line`` (1-based or ``None``) and ``key`` say where.

    ``str()`` reads ``rig.toml:12: devices.audio: <message>``; parts that are unknown are left out.
    """

    def __init__(self, message: str, path: str | None = None, line: int | None = None, key: str | None = None) -> None:
        self.message = message
        self.path = path
        self.line = line
        self.key = key
        where = "" if path is None else (f"{path}:{line}: " if line is not None else f"{path}: ")
        super().__init__(f"{where}{key + ': ' if key else ''}{message}")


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
        out.append(f"root = {_toml_value(str(self.storage.root))}")
        out.append(f"session = {_toml_value(self.storage.session)}")
        out.append(f"umask = {_toml_value(format(self.storage.access.umask, '03o'))}")
        if self.storage.access.group is not None:
            out.append(f"group = {_toml_value(self.storage.access.group)}")
        out += ["", "[devices]"]
        for role, dev in self.devices.items():
            if _implied_kind(role, dev.url) == dev.kind:
                out.append(f"{_toml_key(role)} = {_toml_value(dev.url)}")
            else:
                out.append(f"{_toml_key(role)} = {_toml_value({'url': dev.url, 'kind': dev.kind})}")
        out += ["", "[rates]"]
        if self.rates.fps is not None:
            out.append(f"fps = {_toml_value(float(self.rates.fps))}")
        if self.rates.sample_rate is not None:
            out.append(f"sample_rate = {_toml_value(self.rates.sample_rate)}")
        out.append(f"pulse_divider = {_toml_value(self.rates.pulse_divider)}")
        if self.rates.audio_delay_ms is not None:
            out.append(f"audio_delay_ms = {_toml_value(float(self.rates.audio_delay_ms))}")
        if self.rates.box_delay_ms is not None:
            out.append(f"box_delay_ms = {_toml_value(float(self.rates.box_delay_ms))}")
        out += ["", "[motive]"]
        out.append(f"record = {_toml_value(self.motive.record)}")
        out.append(f"check_recording_flag = {_toml_value(self.motive.check_recording_flag)}")
        out.append(f"take_name_prefix = {_toml_value(self.motive.take_name_prefix)}")
        if self.motive.simulator:
            out.append(f"simulator = {_toml_value(self.motive.simulator)}")
        out += ["", "[bus]"]
        for name in ("control", "status", "handoff"):
            out.append(f"{name} = {_toml_value(getattr(self.bus, name))}")
        if self.bus.recorder_base_port is not None:
            out.append(f"recorder_base_port = {_toml_value(self.bus.recorder_base_port)}")
        if self.bus.curve is not None:
            out += ["", "[bus.curve]"]
            for name in ("secret_key_file", "authorized_keys_dir", "server_public_key_file"):
                value = getattr(self.bus.curve, name)
                if value is not None:
                    out.append(f"{name} = {_toml_value(str(value))}")
        if self.osc != OscConfig():
            out += ["", "[osc]", f"cues = {_toml_value(list(self.osc.cues))}", f"control = {_toml_value(self.osc.control)}",
                    f"allow_remote = {_toml_value(self.osc.allow_remote)}",
                    f"allowed_senders = {_toml_value(list(self.osc.allowed_senders))}"]  # fmt: skip
        if self.sim:
            out += ["", "[sim]"]
            for key, value in self.sim.items():
                out.append(f"{_toml_key(key)} = {_toml_value(value)}")
        return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------- TOML emitter

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ESCAPES = {"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r", '"': '\\"', "\\": "\\\\"}


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _toml_string(s: str) -> str:
    # TOML basic strings forbid raw control characters (U+0000-001F, U+007F).
    chars = []
    for c in s:
        if c in _ESCAPES:
            chars.append(_ESCAPES[c])
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            chars.append(f"\\u{ord(c):04X}")
        else:
            chars.append(c)
    return '"' + "".join(chars) + '"'


def _toml_value(value: Any) -> str:
    import datetime as _dt

    if isinstance(value, bool):  # before int: bool is an int
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # shortest text that reads back to the same float
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (_dt.datetime, _dt.date, _dt.time)):
        return value.isoformat()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        if not value:
            return "{}"
        return "{ " + ", ".join(f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


# ---------------------------------------------------------------------------- line finder

_HEADER = re.compile(r"^\s*\[\[?\s*([^\[\]#]+?)\s*\]\]?\s*(?:#.*)?$")
_KEY_PART = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_KEY_LINE = re.compile(rf"^\s*({_KEY_PART}(?:\s*\.\s*{_KEY_PART})*)\s*=")
_KEY_SPLIT = re.compile(_KEY_PART)


def _dotted(text: str) -> tuple[str, ...]:
    return tuple(p[1:-1] if p[:1] in "\"'" else p for p in _KEY_SPLIT.findall(text))


def _index_lines(text: str) -> dict[tuple[str, ...], int]:
    """First line of every table header and key (as full dotted paths). Best effort: enough for messages."""
    found: dict[tuple[str, ...], int] = {}
    table: tuple[str, ...] = ()
    in_multiline: str | None = None
    for n, line in enumerate(text.splitlines(), start=1):
        if in_multiline is not None:
            if line.count(in_multiline) % 2 == 1:
                in_multiline = None
            continue
        header = _HEADER.match(line)
        if header:
            table = _dotted(header.group(1))
            found.setdefault(table, n)
            continue
        key = _KEY_LINE.match(line)
        if key:
            found.setdefault(table + _dotted(key.group(1)), n)
        for quote in ('"""', "'''"):
            if line.count(quote) % 2 == 1:  # a multi-line string opens here: skip its body
                in_multiline = quote
                break
    return found


# ---------------------------------------------------------------------------- the [sim] values


def _fault_key(item: str) -> tuple[str, str]:
    """``(key, form)`` of one fault item, split as rig.sim.faults.FaultPlan splits it: ``@``, ``=`` or a flag."""
    if "@" in item and "=" not in item.split("@")[0]:
        return item.partition("@")[0], "@"
    if "=" in item:
        return item.partition("=")[0], "="
    return item, ""


_KNOWN_FAULTS = {_fault_key(form) for form in SIM_FAULTS}


#: The limits of a fault's values, as rig.sim.faults checks them (a test keeps both equal; rig.coordinator
#: must not import rig.sim): times and durations within a day, counts up to 100,000, jitter up to 1 s,
#: drift up to 1000 ppm either way.
SIM_FAULT_MAX_TIME_S = 86_400.0
SIM_FAULT_MAX_COUNT = 100_000
SIM_FAULT_MAX_JITTER_MS = 1_000.0
SIM_FAULT_MAX_DRIFT_PPM = 1_000.0
_PERFORMER_FAULTS = ("mic-dead", "hand-missing")  # their P is a performer (1, 2 or a name), not a probability


def _fault_number(text: str, what: str, low: float, high: float, unit: str = "", whole: bool = False) -> str | None:
    text = text.strip().removesuffix(unit) if unit else text.strip()
    try:
        value = float(text)
    except ValueError:
        return f"{what} {text!r} is not a number"
    if not low <= value <= high:
        return f"{what} {text}{unit} is not within {low:g}..{high:g}{unit}"
    if whole and value != int(value):
        return f"{what} {text} is not a whole number"
    return None


def _fault_values(key: str, form: str, item: str) -> str | None:
    """What is wrong with the values of one known fault item (None: nothing), by its form in SIM_FAULTS."""
    if not form:
        return None  # a flag
    value = item.partition(form)[2]
    time_ = ("time", 0.0, SIM_FAULT_MAX_TIME_S)
    if form == "@":
        start, sep, rest = value.partition(":")
        problems = [_fault_number(start, *time_)]
        if key == "overflow" and sep:
            problems.append(_fault_number(rest, "block count", 1, SIM_FAULT_MAX_COUNT, whole=True))
        elif key in ("stuck", "disconnect", "jack-restart"):
            if not sep:
                return "needs a duration: KEY@T:D"
            problems.append(_fault_number(rest, "duration", 0.0, SIM_FAULT_MAX_TIME_S)
                            or (None if float(rest) > 0 else f"duration {rest.strip()} is not above 0"))  # fmt: skip
        return next((p for p in problems if p), None)
    if form != "=" or key in _PERFORMER_FAULTS:
        return None  # a flag, or a performer the simulator resolves by name
    if key == "jitter":
        return _fault_number(value, "jitter", 0.0, SIM_FAULT_MAX_JITTER_MS, "ms")
    if key == "drift":
        rate, sep, onset = value.partition("@")
        return _fault_number(rate, "drift", -SIM_FAULT_MAX_DRIFT_PPM, SIM_FAULT_MAX_DRIFT_PPM, "ppm") or (
            _fault_number(onset, *time_) if sep else None)
    p, sep, length = value.partition(":")
    if key == "burst" and not sep:
        return "needs a length: burst=P:N"
    return _fault_number(p, "probability", 0.0, 1.0) or (
        _fault_number(length, "length", 1, SIM_FAULT_MAX_COUNT, whole=True) if key == "burst" else None)


def _sim_faults(spec: str) -> str | None:
    # Each item's key, form and values at load time, with the simulator's own rules: rig.coordinator
    # must not import rig.sim, so SIM_FAULTS and the SIM_FAULT_* limits restate them (tested equal).
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            continue
        key, form = _fault_key(item)
        if (key, form) not in _KNOWN_FAULTS:
            what = f"unknown fault {key!r}" if form or "@" in item else f"{item!r} is not KEY=VALUE, KEY@TIME or a flag"
            return f"fault {item!r}: {what} (known: {', '.join(SIM_FAULTS)})"
        problem = _fault_values(key, form, item)
        if problem:
            return f"fault {item!r}: {problem}"
    return None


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
    return (f"{host!r} is not a loopback address: the simulator binds it unauthenticated and sim:// devices reach it "
            "on this host; use 127.0.0.1 (or another 127.x.y.z, or localhost)")  # fmt: skip


def _sim_multicast_group(group: str) -> str | None:
    try:
        if ipaddress.IPv4Address(group).is_multicast:
            return None
    except ValueError:
        pass
    return f"{group!r} is not an IPv4 multicast group (224.0.0.0 to 239.255.255.255, e.g. 239.255.42.99)"


def _in_range(low: float, high: float, what: str) -> Callable[[float], str | None]:
    def check(value: float) -> str | None:
        return None if low <= value <= high else f"expected {what} from {_number(low)} to {_number(high)}, got {value!r}"

    return check


def _number(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


#: Per [sim] key: the problem with a value of the right type, or ``None``. Keys without an entry are
#: booleans, paths (``_SIM_PATHS``), ports (checked as ports) and ``extra`` (free-form, unused by the loader).
_SIM_CHECKS: dict[str, Callable[[Any], str | None]] = {
    "natnet_version": _sim_natnet_version,
    "fps": _in_range(SIM_MIN_FPS, SIM_MAX_FPS, "frames per second the simulated Motive streams"),
    "audio": lambda v: None if v in _SIM_AUDIO else f"{v!r} is not one of {', '.join(_SIM_AUDIO)}",
    "sample_rate": lambda v: None if v in SIM_SAMPLE_RATES else
    f"the simulated audio interface runs at {' or '.join(map(str, SIM_SAMPLE_RATES))} Hz, not {v}",
    "seed": _in_range(0, MAX_SEED, "a seed"),
    "faults": _sim_faults,
    "address": _sim_address,
    "multicast_group": _sim_multicast_group,
    "jack_server": lambda v: None if _JACK_NAME.fullmatch(v) else
    f"{v!r} is not a JACK server name (1 to 64 letters, digits, _ . -)",
    "jack_period": _in_range(*SIM_JACK_PERIODS, "a JACK period in frames"),
    "pulse_divider": _in_range(1, MAX_PULSE_DIVIDER, "frames per pulse"),
    "ltc": lambda v: None if v in LTC_RATES else f"{v!r} is not an LTC rate: one of {', '.join(repr(r) for r in LTC_RATES)}",
    "ltc_channel": lambda v: None if v in (3, 4) else f"{v!r}: the LTC goes on audio input 3 (instead of the pulse) or 4",
}  # fmt: skip


# ---------------------------------------------------------------------------- the loader

_TOML_TYPES = {str: "a string", int: "an integer", float: "a number", bool: "a boolean (true or false)",
               dict: "a table", list: "an array"}  # fmt: skip


def _toml_type(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    for t, name in ((str, "string"), (int, "integer"), (float, "float"), (dict, "table"), (list, "array")):
        if isinstance(value, t):
            return name
    return type(value).__name__  # datetime, date, time


_SECTIONS = ("storage", "devices", "rates", "motive", "bus", "sim", "osc")


class _Loader:
    def __init__(self, text: str, source: str, base_dir: Path) -> None:
        self.text = text
        self.source = source
        self.base_dir = base_dir
        self._lines: dict[tuple[str, ...], int] | None = None

    def error(self, key: str | None, message: str) -> ConfigError:
        return ConfigError(message, self.source, self.line_of(key), key)

    def line_of(self, key: str | None) -> int | None:
        if not key:
            return None
        if self._lines is None:
            self._lines = _index_lines(self.text)
        parts = tuple(key.split("."))
        while parts:  # the key itself, else the nearest enclosing table or inline table
            if parts in self._lines:
                return self._lines[parts]
            parts = parts[:-1]
        return None

    # -- typed getters

    def typed(self, key: str, value: Any, want: type) -> Any:
        ok = isinstance(value, want) and not (want is not bool and isinstance(value, bool))
        if want is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if ok and not math.isfinite(value):
                raise self.error(key, f"expected a finite number, got {value!r}")
            value = float(value) if ok else value
        if not ok:
            raise self.error(key, f"expected {_TOML_TYPES[want]}, got {_toml_type(value)} {value!r}")
        return value

    def table(self, key: str, value: Any, accepted: tuple[str, ...], what: str = "key") -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table ([{key}]), got {_toml_type(value)} {value!r}")
        for name in value:
            if name not in accepted:
                raise self.error(f"{key}.{name}" if key else name, f"unknown {what} (accepted: {', '.join(accepted)})")
        return value

    def path(self, key: str, value: Any) -> Path:
        text = self.typed(key, value, str)
        if not text:
            raise self.error(key, "expected a path, got an empty string")
        if "\0" in text:
            raise self.error(key, f"{text!r} has a NUL character: no file system takes it in a path")
        p = Path(text).expanduser()
        long_part = max(p.parts, key=len, default="")
        if len(os.fsencode(text)) >= 4096 or len(os.fsencode(long_part)) > 255:
            raise self.error(key, f"a path of {len(text)} characters{' with a name of ' + str(len(long_part)) if len(long_part) > 255 else ''}: "
                                  "Linux takes at most 4095 bytes, 255 a name")  # fmt: skip
        return (p if p.is_absolute() else self.base_dir / p).resolve()

    def port(self, key: str, value: Any, low: int = 1) -> int:
        port = self.typed(key, value, int)
        if not low <= port <= 65535:
            raise self.error(key, f"expected a port number {low}-65535, got {port}")
        return port

    # -- sections

    def load(self, data: dict[str, Any]) -> RigConfig:
        self.table("", data, _SECTIONS, "section")
        rates = self.rates(data.get("rates", {}))
        devices = self.devices(data.get("devices"), rates)
        return RigConfig(
            devices=devices,
            storage=self.storage(data.get("storage", {})),
            rates=rates,
            motive=self.motive(data.get("motive", {})),
            bus=self.bus(data.get("bus", {}), len(devices)),
            sim=self.sim(data.get("sim", {}), rates, any(d.is_sim for d in devices.values())),
            osc=self.osc(data.get("osc", {})),
            source=self.source,
        )

    def storage(self, value: Any) -> StorageConfig:
        t = self.table("storage", value, ("root", "session", "umask", "group"))
        root = self.path("storage.root", t.get("root", DEFAULT_ROOT))
        session = self.typed("storage.session", t.get("session", DEFAULT_SESSION), str)
        try:
            validate_name("session", session)
        except InvalidNameError as exc:
            raise self.error("storage.session", str(exc)) from None
        return StorageConfig(root=root, session=session, access=self.access(t))

    def access(self, t: dict[str, Any]) -> AccessPolicy:
        """``umask`` and ``group``: one policy for participants' data (see :mod:`rig.store.access`)."""
        umask = t.get("umask", format(DEFAULT_UMASK, "03o"))
        if not isinstance(umask, str):  # an int would be read as decimal: 27 is not 027
            raise self.error("storage.umask", f"write it as a string of three octal digits, e.g. umask = \"027\"; got {_toml_type(umask)} {umask!r}")
        group = t.get("group")
        if group is not None and not self.typed("storage.group", group, str):
            raise self.error("storage.group", "empty: name the group that may read the data, or leave the key out")
        try:
            policy = AccessPolicy.parse(umask, group)
        except ValueError as exc:
            raise self.error("storage.umask", str(exc)) from None
        try:
            policy.gid()
        except LookupError as exc:
            raise self.error("storage.group", str(exc)) from None
        return policy

    def devices(self, value: Any, rates: Rates) -> dict[str, DeviceConfig]:
        if value is None:
            raise self.error("devices", "missing: name at least one device, e.g. [devices] mocap = \"natnet://HOST\"")
        if not isinstance(value, dict):
            raise self.error("devices", f"expected a table ([devices]), got {_toml_type(value)} {value!r}")
        if not value:
            raise self.error("devices", "no devices: name at least one (role = URL)")
        out = {}
        for role, entry in value.items():
            key = f"devices.{role}"
            try:
                validate_name("device role", role)
            except InvalidNameError as exc:
                raise self.error(key, str(exc)) from None
            kind = None
            if isinstance(entry, dict):
                t = self.table(key, entry, ("url", "kind"))
                if "url" not in t:
                    raise self.error(key, "the table form needs url = \"...\" (and optionally kind)")
                url = self.typed(f"{key}.url", t["url"], str)
                if "kind" in t:
                    kind = self.typed(f"{key}.kind", t["kind"], str)
                    if kind not in KINDS:
                        raise self.error(f"{key}.kind", f"unknown device kind {kind!r} (accepted: {', '.join(KINDS)})")
            elif isinstance(entry, str):
                url = entry
            else:
                raise self.error(key, f"expected a device URL string or a table {{url, kind}}, got {_toml_type(entry)} {entry!r}")
            out[role] = DeviceConfig(kind=self.device_kind(key, role, url, kind, rates), url=url)
        return out

    def device_kind(self, key: str, role: str, url: str, kind: str | None, rates: Rates) -> str:
        try:
            parts = urlsplit(url)  # a bracket left open raises here
            if parts.scheme == "natnet":
                parts.port  # noqa: B018 - and a port out of range here (an audio device's "hw:1,0" is no port)
        except ValueError as exc:
            raise self.error(key, f"device URL {url!r}: {exc}") from None
        scheme = urlsplit(url).scheme if "://" in url else ""
        if scheme not in _SCHEMES:
            raise self.error(key, f"device URL {url!r}: scheme {scheme + '://' if scheme else 'missing'} is not one of "
                                  f"{', '.join(s + '://' for s in _SCHEMES)}")  # fmt: skip
        if scheme == "sim":
            parts = urlsplit(url)
            if parts.netloc or parts.path or parts.query or parts.fragment:
                raise self.error(key, f"{url!r}: sim:// takes no host or options; set them in [sim]")
            implied = kind or (role if role in KINDS else None)
            if implied is None:
                raise self.error(key, f"a sim:// device takes its kind from its role ({', '.join(KINDS)}) or from the "
                                      f'table form {{ url = "sim://", kind = "..." }}')  # fmt: skip
            return implied
        if scheme == "natnet":
            self.check_natnet(key, url)
        elif scheme == "sounddevice":
            self.check_audio(key, url, rates)
        else:
            self.check_serial(key, url)
        implied = SCHEME_KINDS[scheme]
        if kind is not None and kind != implied:
            raise self.error(f"{key}.kind", f"kind {kind!r} contradicts the URL: {scheme}:// is a {implied} device")
        return implied

    def check_natnet(self, key: str, url: str) -> None:
        try:
            opts = parse_natnet_url(url)
        except ValueError as exc:
            message = str(exc)
            if "accepted" not in message:
                message += f" (accepted keys: {', '.join(_NATNET_KEYS)})"
            raise self.error(key, f"bad NatNet URL: {message}") from None
        for port in ("command_port", "data_port"):
            if port in opts and not 1 <= opts[port] <= 65535:
                raise self.error(key, f"bad NatNet URL {url!r}: {port}={opts[port]} is not a port number 1-65535")
        local = opts.get("local")
        if local is not None:
            try:
                ipaddress.ip_address(local)
            except ValueError:
                raise self.error(key, f"bad NatNet URL {url!r}: local={local!r} is not an IP address "
                                      "(the address of this host's interface toward Motive)") from None  # fmt: skip
        server = str(opts.get("server") or "")
        if len(server) > 253 or any(len(label) > 63 for label in server.split(".")) or "\0" in server:
            raise self.error(key, f"bad NatNet URL: host {server[:80]!r}{'...' if len(server) > 80 else ''} is not a host name "
                                  "(at most 253 characters, 63 a label) or an IP address")  # fmt: skip

    def check_audio(self, key: str, url: str, rates: Rates) -> None:
        self.check_audio_channels(key, url)
        try:
            spec = parse_audio_url(url)
        except AudioURLError as exc:
            raise self.error(key, str(exc)) from None
        given_rate = any(k == "rate" for k, _ in parse_qsl(urlsplit(url).query))
        if given_rate and not MIN_SAMPLE_RATE <= spec.sample_rate <= MAX_SAMPLE_RATE:
            raise self.error(key, f"{url!r}: rate={spec.sample_rate} is not {MIN_SAMPLE_RATE} to {MAX_SAMPLE_RATE} Hz")
        if spec.blocksize > MAX_AUDIO_BLOCKSIZE:
            raise self.error(key, f"{url!r}: blocksize={spec.blocksize} is more than {MAX_AUDIO_BLOCKSIZE} frames "
                                  "(0 lets PortAudio choose)")  # fmt: skip
        if not isinstance(spec.latency, str) and not spec.latency <= MAX_AUDIO_LATENCY_S:
            raise self.error(key, f"{url!r}: latency={spec.latency!r} is more than {MAX_AUDIO_LATENCY_S:g} s "
                                  "(or not a number; 'high' and 'low' are PortAudio's defaults)")  # fmt: skip
        # The genlock ratio is built from rates.sample_rate: a device opened at another rate breaks it.
        if given_rate and rates.sample_rate is not None and spec.sample_rate != rates.sample_rate:
            raise self.error(key, f"{url!r} opens the device at {spec.sample_rate} Hz but rates.sample_rate is "
                                  f"{rates.sample_rate}")  # fmt: skip

    def check_audio_channels(self, key: str, url: str) -> None:
        # Before parse_audio_url: it expands a range like channels=1-99999999999 into a list, one int per channel.
        try:
            query = parse_qsl(urlsplit(url).query, keep_blank_values=True)
        except ValueError:
            return  # parse_audio_url says what is wrong with the query
        for name, value in query:
            if name not in ("channels", "sync", "ltc"):
                continue
            for number in re.findall(r"\d+", value):
                if len(number) > 3 or not 1 <= int(number) <= MAX_AUDIO_CHANNEL:
                    raise self.error(key, f"{url!r}: {name}: channel {number} is out of range: device inputs are "
                                          f"numbered from 1 to at most {MAX_AUDIO_CHANNEL}")  # fmt: skip

    def check_serial(self, key: str, url: str) -> None:
        if "\0" in url:
            raise self.error(key, f"bad serial URL {url!r}: a NUL character (no device path takes it)")
        try:
            device_path(url)
        except ValueError as exc:
            raise self.error(key, f"bad serial URL: {exc}") from None
        try:
            opts = parse_qsl(urlsplit(url).query, keep_blank_values=True, strict_parsing=bool(urlsplit(url).query))
        except ValueError:
            raise self.error(key, f"bad serial URL {url!r}: cannot parse its query (accepted keys: baudrate)") from None
        for name, value in opts:
            if name not in _SERIAL_KEYS:
                accepted = ", ".join(_SERIAL_KEYS)
                raise self.error(key, f"bad serial URL {url!r}: unknown option {name!r} (accepted keys: {accepted})")
            if not value.isdigit() or int(value) <= 0:
                raise self.error(key, f"bad serial URL {url!r}: baudrate={value!r} is not a positive integer")
            if len(value) > 8 or not MIN_BAUDRATE <= int(value) <= MAX_BAUDRATE:
                raise self.error(key, f"bad serial URL {url!r}: baudrate={value} is not {MIN_BAUDRATE} to {MAX_BAUDRATE} baud")

    def rates(self, value: Any) -> Rates:
        t = self.table("rates", value, ("fps", "sample_rate", "pulse_divider", "audio_delay_ms", "box_delay_ms"))
        fps = None
        if "fps" in t:
            fps = self.typed("rates.fps", t["fps"], float)
            if not 1.0 <= fps <= MAX_FPS:
                raise self.error("rates.fps", f"expected frames per second from 1 to {MAX_FPS:g} (Motive's cameras), got {fps!r}")
        sample_rate = None
        if "sample_rate" in t:
            sample_rate = self.typed("rates.sample_rate", t["sample_rate"], int)
            if not MIN_SAMPLE_RATE <= sample_rate <= MAX_SAMPLE_RATE:
                raise self.error("rates.sample_rate", f"expected {MIN_SAMPLE_RATE} to {MAX_SAMPLE_RATE} Hz, got {sample_rate}")
        divider = self.typed("rates.pulse_divider", t.get("pulse_divider", 1), int)
        if not 1 <= divider <= MAX_PULSE_DIVIDER:
            raise self.error("rates.pulse_divider", f"expected an integer from 1 to {MAX_PULSE_DIVIDER} (frames per pulse), got {divider}")
        delay = None
        if "audio_delay_ms" in t:
            delay = self.typed("rates.audio_delay_ms", t["audio_delay_ms"], float)
            if not 0 <= delay < 100:
                raise self.error("rates.audio_delay_ms", f"expected a delay of 0 to 100 ms, got {delay!r}")
        box = None
        if "box_delay_ms" in t:
            box = self.typed("rates.box_delay_ms", t["box_delay_ms"], float)
            if not -100 < box < 100:
                raise self.error("rates.box_delay_ms", f"expected a delay within ±100 ms, got {box!r}")
        return Rates(fps=fps, sample_rate=sample_rate, pulse_divider=divider, audio_delay_ms=delay, box_delay_ms=box)

    def motive(self, value: Any) -> MotiveConfig:
        t = self.table("motive", value, ("record", "check_recording_flag", "take_name_prefix", "simulator"))
        prefix = self.typed("motive.take_name_prefix", t.get("take_name_prefix", ""), str)
        if prefix:
            try:  # the prefix ends up in a take name, so it must be a name itself (and leave room)
                validate_name("take name prefix", prefix)
            except InvalidNameError as exc:
                raise self.error("motive.take_name_prefix", str(exc)) from None
            if len(prefix) > 63:
                raise self.error("motive.take_name_prefix", "is 64 characters long: no room left for the take name")
        return MotiveConfig(
            record=self.typed("motive.record", t.get("record", False), bool),
            check_recording_flag=self.typed("motive.check_recording_flag", t.get("check_recording_flag", True), bool),
            take_name_prefix=prefix,
            simulator=self.typed("motive.simulator", t.get("simulator", False), bool),
        )

    def bus(self, value: Any, recorders: int) -> BusConfig:
        t = self.table("bus", value, ("control", "status", "handoff", "recorder_base_port", "curve"))
        endpoints = {}
        for name, default in (("control", DEFAULT_CONTROL), ("status", DEFAULT_STATUS), ("handoff", DEFAULT_HANDOFF)):
            url = self.typed(f"bus.{name}", t.get(name, default), str)
            try:
                is_loopback(url)
            except ValueError as exc:
                raise self.error(f"bus.{name}", str(exc)) from None
            port = url.rsplit(":", 1)[-1] if url.startswith("tcp://") else "*"
            if port != "*" and not (port.isdigit() and 0 < int(port) < 65536):
                raise self.error(f"bus.{name}", f"{url}: the port {port!r} is not a TCP port (1 to 65535, or * for any)")
            endpoints[name] = url
        seen: dict[str, str] = {}
        for name, url in endpoints.items():
            if url in seen:
                raise self.error(f"bus.{name}", f"{url} is also bus.{seen[url]}: each endpoint needs its own address")
            seen[url] = name
        base = None
        if "recorder_base_port" in t:
            base = self.recorder_ports(t["recorder_base_port"], recorders, endpoints)
        curve = self.curve(t["curve"]) if "curve" in t else None
        for name, url in endpoints.items():
            if is_loopback(url):
                continue
            if curve is None:
                raise self.error(f"bus.{name}", f"{url} is reachable from other hosts: add a [bus.curve] section "
                                                "(secret_key_file, authorized_keys_dir) to bind it with CURVE keys")  # fmt: skip
            if curve.authorized_keys_dir is None:
                raise self.error("bus.curve", f"bus.{name} = {url} binds beyond loopback: authorized_keys_dir must list "
                                              "the clients it accepts")  # fmt: skip
        return BusConfig(curve=curve, recorder_base_port=base, **endpoints)

    def recorder_ports(self, value: Any, recorders: int, endpoints: dict[str, str]) -> int:
        """``recorder_base_port``: recorder ``i`` takes ports ``base+2i`` and ``base+2i+1`` (the Supervisor's plan)."""
        key = "bus.recorder_base_port"
        base = self.port(key, value)
        last = base + 2 * recorders - 1
        if last > 65535:
            raise self.error(key, f"{recorders} recorder{'s' if recorders != 1 else ''} take ports {base} to {last}, beyond 65535: start at "
                                  f"{65536 - 2 * recorders} or lower")  # fmt: skip
        for name, url in endpoints.items():
            port = url.rsplit(":", 1)[-1]
            if url.startswith("tcp://") and port.isdigit() and base <= int(port) <= last:
                raise self.error(key, f"the recorders' ports {base} to {last} include bus.{name}'s ({url})")
        return base

    def curve(self, value: Any) -> CurveConfig:
        t = self.table("bus.curve", value, ("secret_key_file", "authorized_keys_dir", "server_public_key_file"))
        if "secret_key_file" not in t:
            raise self.error("bus.curve", "missing secret_key_file (this host's .key_secret, from rig.bus.curve.save_keypair)")
        optional = {k: self.path(f"bus.curve.{k}", t[k]) for k in ("authorized_keys_dir", "server_public_key_file") if k in t}
        if not optional:
            raise self.error("bus.curve", "set authorized_keys_dir (to serve) and/or server_public_key_file (to connect)")
        return CurveConfig(secret_key_file=self.path("bus.curve.secret_key_file", t["secret_key_file"]), **optional)

    def osc(self, value: Any) -> OscConfig:
        t = self.table("osc", value, ("cues", "control", "allow_remote", "allowed_senders"))
        cues = self.typed("osc.cues", t.get("cues", []), list)
        senders = self.typed("osc.allowed_senders", t.get("allowed_senders", []), list)
        for key, items in (("osc.cues", cues), ("osc.allowed_senders", senders)):
            if len(items) > MAX_OSC_ENTRIES:
                raise self.error(key, f"{len(items)} entries: at most {MAX_OSC_ENTRIES}")
            for item in items:
                if not isinstance(item, str) or not item:
                    raise self.error(key, f"{item!r} is not a non-empty string")
        for target in cues:
            if self.host_port("osc.cues", target)[1] == 0:
                raise self.error("osc.cues", f"{target!r}: port 0 is no destination (1 to 65535)")
        for sender in senders:  # RemoteControl compares them with datagrams' source addresses
            try:
                ipaddress.ip_address(sender)
            except ValueError:
                raise self.error("osc.allowed_senders", f"{sender!r} is not an IP address (e.g. 10.0.0.42)") from None
        control = self.typed("osc.control", t.get("control", ""), str)
        allow_remote = self.typed("osc.allow_remote", t.get("allow_remote", False), bool)
        if control:
            host, _ = self.host_port("osc.control", control)
            if not allow_remote and not _is_loopback_host(host):
                raise self.error("osc.control", f"{control} listens beyond loopback, and OSC has no authentication: "
                                                "set allow_remote = true (and allowed_senders) to accept a tablet on the network")  # fmt: skip
        return OscConfig(tuple(cues), control, allow_remote, tuple(senders))

    def host_port(self, key: str, text: str) -> tuple[str, int]:
        host, sep, port = text.removeprefix("osc.udp://").rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise self.error(key, f"{text!r} is not host:port (e.g. 127.0.0.1:9000)")
        return host, int(port)

    def sim(self, value: Any, rates: Rates, uses_sim: bool) -> dict[str, Any]:
        t = self.table("sim", value, tuple(SIM_KEYS))
        out: dict[str, Any] = {}
        for name, raw in t.items():
            key = f"sim.{name}"
            v = self.typed(key, raw, SIM_KEYS[name])
            if name in _SIM_PATHS:
                v = str(self.path(key, v))
            elif name in ("command_port", "data_port"):
                self.port(key, v, low=0)  # 0: any free port (tests)
            problem = _SIM_CHECKS[name](v) if name in _SIM_CHECKS else None
            if problem:
                raise self.error(key, problem)
            out[name] = v
        # One rig, one set of rates: the simulated Motive must not stream at another rate than [rates] says.
        for name in ("fps", "sample_rate", "pulse_divider"):
            rig_value = getattr(rates, name)
            if name in out and rig_value is not None and out[name] != rig_value:
                raise self.error(f"sim.{name}", f"{out[name]!r} contradicts rates.{name} = {rig_value!r}; "
                                                f"leave it out (the simulator follows [rates])")  # fmt: skip
        self.sim_combinations(out)
        if uses_sim:
            self.sim_rates(rates)
        return out

    def sim_combinations(self, out: dict[str, Any]) -> None:
        """What rig.sim.rig.SimConfig refuses of two [sim] keys together."""
        ports = [out.get(name, default) for name, default in (("command_port", 1510), ("data_port", 1511))]
        if ports[0] == ports[1] != 0:
            key = "sim.data_port" if "data_port" in out else "sim.command_port"
            raise self.error(key, f"sim.command_port and sim.data_port are both {ports[0]}: the simulated Motive "
                                  "binds one UDP socket to each")  # fmt: skip
        if out.get("ltc") is not None and out.get("ltc_channel", 4) == 3 and out.get("sync_channel", True):
            raise self.error("sim.ltc_channel", "input 3 carries the genlock pulse: set sync_channel = false to put "
                                                "the LTC there, or ltc_channel = 4")  # fmt: skip

    def sim_rates(self, rates: Rates) -> None:
        """sim:// devices stream at [rates] (:meth:`RigConfig.sim_options`): rates the simulator has."""
        for name in ("fps", "sample_rate"):
            value = getattr(rates, name)
            problem = None if value is None else _SIM_CHECKS[name](value)
            if problem:
                raise self.error(f"rates.{name}", f"{problem} (the sim:// devices follow [rates])")


_TOML_POSITION = re.compile(r"\(at line (\d+), column (\d+)\)")



def parse_config(text: str, *, source: str = "<string>", base_dir: str | os.PathLike[str] | None = None) -> RigConfig:
    """Validate TOML ``text`` as a rig configuration; relative paths resolve against ``base_dir`` (default: cwd).

    ``source`` names the text in error messages. Raises :class:`ConfigError`.
    """
    base = Path(base_dir).expanduser().resolve() if base_dir is not None else Path.cwd()
    try:
        data = tomllib.loads(text)
    except RecursionError:  # tomllib recurses once per nesting level
        raise ConfigError("TOML nested too deep (arrays or tables within each other)", source) from None
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        m = _TOML_POSITION.search(message)
        if m:
            line: int | None = int(m.group(1))
            message = message[: m.start()].rstrip()
        elif "end of document" in message:
            line = max(1, len(text.splitlines()))
        else:
            line = None
        raise ConfigError(f"TOML syntax: {message}", source, line) from None
    cfg = _Loader(text, source, base).load(data)
    log.debug("configuration from %s: %d devices, sim=%s", source, len(cfg.devices), cfg.uses_sim)
    return cfg


def load_config(path: str | os.PathLike[str] | None) -> RigConfig:
    """Read and validate ``path`` (``rig.toml``); ``None`` gives :func:`default_config`.

    Relative paths in the file resolve against the file's directory. An unreadable file
    is a :class:`ConfigError` too, so the CLI has one exception to report.
    """
    if path is None:
        return default_config()
    source = os.fspath(path)
    file = Path(source).expanduser()
    try:
        text = read_text_file(file)
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror or exc}", source) from None
    except ValueError as exc:
        raise ConfigError(f"cannot read: {exc}", source) from None
    return parse_config(text, source=source, base_dir=file.resolve().parent)


def default_config() -> RigConfig:
    """The embedded default (:data:`DEFAULT_TOML`): the simulated rig, takes under ``./takes``."""
    return parse_config(DEFAULT_TOML, source=DEFAULT_SOURCE)


def _implied_kind(role: str, url: str) -> str | None:
    scheme = urlsplit(url).scheme
    if scheme == "sim":
        return role if role in KINDS else None
    return SCHEME_KINDS.get(scheme)


def _is_loopback_host(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
