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

    [lsl]                          # live Lab Streaming Layer outlets (rig.lsl; pip install '.[lsl]')
    enabled = false                # on: the mocap skeletons, the audio and the markers, live
    mocap = true
    audio = "level"                # "full" (every sample), "level" (each channel's dBFS), "off"
    level_hz = 100.0
    markers = true
    name_prefix = "rig"            # streams "rig Performer1", "rig audio level", "rig markers"

Device kinds by scheme (:data:`SCHEME_KINDS`): ``natnet://`` → mocap, ``sounddevice://`` → audio,
``serial://`` → pulse (a device path; ``?baudrate=N`` is the one option), each URL checked by
:func:`rig.devices.url.device_kind` (one spec class per scheme). ``sim://`` takes its kind from the role name
(``mocap``, ``audio``, ``pulse``) or from an explicit ``kind``; the CLI starts
``rig.sim.rig.SimRig(SimConfig(**cfg.sim_options()))`` and substitutes the simulated devices'
real URLs. This module never imports :mod:`rig.sim` (floor rule): the ``[sim]`` keys, their
types and the values the simulator takes are :mod:`rig.devices.simconfig`'s, which the
simulator checks its own options with.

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

The pieces: :mod:`~rig.coordinator.config_model` (the dataclasses and :class:`ConfigError`; the
TOML text of :meth:`RigConfig.to_toml`), :mod:`~rig.coordinator.config_loader` (the sections),
:mod:`~rig.coordinator.config_sim` (the ``[sim]`` values); the device URLs are :mod:`rig.devices.url`'s.
This module is their face: it reads the file (:mod:`rig.store.tomlfile`).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from rig.devices.limits import MAX_AUDIO_CHANNEL
from rig.devices.simconfig import SIM_FAULTS, SIM_KEYS, SIM_NATNET_VERSIONS
from rig.devices.url import KINDS, SCHEME_KINDS
from rig.store.tomlfile import TomlDocument, parse_toml, read_toml

from .config_loader import ConfigLoader
from .config_model import (
    DEFAULT_SOURCE,
    MAX_SEED,
    BusConfig,
    ConfigError,
    CurveConfig,
    DeviceConfig,
    LslConfig,
    MotiveConfig,
    OscConfig,
    Rates,
    RigConfig,
    StorageConfig,
)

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


def parse_config(text: str, *, source: str = "<string>", base_dir: str | os.PathLike[str] | None = None) -> RigConfig:
    """Validate TOML ``text`` as a rig configuration; relative paths resolve against ``base_dir`` (default: cwd).

    ``source`` names the text in error messages. Raises :class:`ConfigError`.
    """
    base = Path(base_dir).expanduser().resolve() if base_dir is not None else Path.cwd()
    return _load(parse_toml(text, source=source, error=ConfigError), base)


def load_config(path: str | os.PathLike[str] | None) -> RigConfig:
    """Read and validate ``path`` (``rig.toml``); ``None`` gives :func:`default_config`.

    Relative paths in the file resolve against the file's directory. An unreadable file
    is a :class:`ConfigError` too, so the CLI has one exception to report.
    """
    if path is None:
        return default_config()
    doc = read_toml(path, error=ConfigError)
    return _load(doc, Path(doc.source).expanduser().resolve().parent)


def default_config() -> RigConfig:
    """The embedded default (:data:`DEFAULT_TOML`): the simulated rig, takes under ``./takes``."""
    return parse_config(DEFAULT_TOML, source=DEFAULT_SOURCE)


def _load(doc: TomlDocument, base_dir: Path) -> RigConfig:
    cfg = ConfigLoader(doc, base_dir).load(doc.data)
    log.debug("configuration from %s: %d devices, sim=%s", doc.source, len(cfg.devices), cfg.uses_sim)
    return cfg
