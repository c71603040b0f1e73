"""The loader of ``rig.toml``: every section read and range-checked, every mistake a :class:`ConfigError`
naming the file, the line and the key (``rig.toml:12: devices.audio: ...``).

:func:`rig.coordinator.config.parse_config` parses the text (:func:`rig.store.tomlfile.parse_toml`)
and hands it to :class:`ConfigLoader`, which builds the :class:`~rig.coordinator.config_model.RigConfig`.
Unknown sections and keys are errors listing the accepted ones. The device URLs are checked by
:func:`rig.devices.url.device_kind`, the ``[sim]`` values by :data:`~rig.coordinator.config_sim.SIM_CHECKS`.
"""

from __future__ import annotations

import importlib.util
import ipaddress
import math
import os
from pathlib import Path
from typing import Any

from rig.bus.endpoints import DEFAULT_CONTROL, DEFAULT_HANDOFF, DEFAULT_STATUS, is_loopback
from rig.devices.limits import MAX_FPS, MAX_PULSE_DIVIDER, MAX_SAMPLE_RATE, MIN_SAMPLE_RATE
from rig.devices.simconfig import SIM_KEYS
from rig.devices.url import KINDS, DeviceKindError, DeviceURLError, device_kind, is_loopback_host
from rig.store.access import DEFAULT_UMASK, AccessPolicy
from rig.store.names import InvalidNameError, validate_name
from rig.store.tomlfile import TomlDocument, toml_type

from .config_model import (
    DEFAULT_ROOT,
    DEFAULT_SESSION,
    MAX_OSC_ENTRIES,
    BusConfig,
    ConfigError,
    CurveConfig,
    DeviceConfig,
    MotiveConfig,
    LslConfig,
    OscConfig,
    Rates,
    RigConfig,
    StorageConfig,
)
from .config_sim import SIM_CHECKS, SIM_PATHS

__all__ = ["ConfigLoader", "SECTIONS"]

#: The sections of rig.toml.
SECTIONS = ("storage", "devices", "rates", "motive", "bus", "sim", "osc", "lsl")
_TOML_TYPES = {
    str: "a string",
    int: "an integer",
    float: "a number",
    bool: "a boolean (true or false)",
    dict: "a table",
    list: "an array",
}


class ConfigLoader:
    """Reads one parsed ``rig.toml`` (relative paths against ``base_dir``); :meth:`load` gives the config."""

    def __init__(self, doc: TomlDocument, base_dir: Path) -> None:
        self.doc = doc
        self.source = doc.source
        self.base_dir = base_dir

    def error(self, key: str | None, message: str) -> ConfigError:
        """A :class:`ConfigError` about ``key`` (dotted, e.g. ``devices.audio``), at the line it was written."""
        return ConfigError(message, self.source, self.line_of(key), key)

    def line_of(self, key: str | None) -> int | None:
        """The line of ``key``, else of the nearest enclosing table or inline table."""
        return self.doc.line_of(tuple(key.split("."))) if key else None

    # -- typed getters

    def typed(self, key: str, value: Any, want: type) -> Any:
        ok = isinstance(value, want) and not (want is not bool and isinstance(value, bool))
        if want is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if ok and not math.isfinite(value):
                raise self.error(key, f"expected a finite number, got {value!r}")
            value = float(value) if ok else value
        if not ok:
            raise self.error(key, f"expected {_TOML_TYPES[want]}, got {toml_type(value)} {value!r}")
        return value

    def table(self, key: str, value: Any, accepted: tuple[str, ...], what: str = "key") -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table ([{key}]), got {toml_type(value)} {value!r}")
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
            name = f" with a name of {len(long_part)}" if len(long_part) > 255 else ""
            raise self.error(key, f"a path of {len(text)} characters{name}: Linux takes at most 4095 bytes, 255 a name")
        return (p if p.is_absolute() else self.base_dir / p).resolve()

    def port(self, key: str, value: Any, low: int = 1) -> int:
        port = self.typed(key, value, int)
        if not low <= port <= 65535:
            raise self.error(key, f"expected a port number {low}-65535, got {port}")
        return port

    # -- sections

    def load(self, data: dict[str, Any]) -> RigConfig:
        self.table("", data, SECTIONS, "section")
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
            lsl=self.lsl(data.get("lsl", {})),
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
            got = f"{toml_type(umask)} {umask!r}"
            raise self.error(
                "storage.umask", f'write it as a string of three octal digits, e.g. umask = "027"; got {got}'
            )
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
            raise self.error("devices", 'missing: name at least one device, e.g. [devices] mocap = "natnet://HOST"')
        if not isinstance(value, dict):
            raise self.error("devices", f"expected a table ([devices]), got {toml_type(value)} {value!r}")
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
                    raise self.error(key, 'the table form needs url = "..." (and optionally kind)')
                url = self.typed(f"{key}.url", t["url"], str)
                if "kind" in t:
                    kind = self.typed(f"{key}.kind", t["kind"], str)
                    if kind not in KINDS:
                        raise self.error(f"{key}.kind", f"unknown device kind {kind!r} (accepted: {', '.join(KINDS)})")
            elif isinstance(entry, str):
                url = entry
            else:
                got = f"{toml_type(entry)} {entry!r}"
                raise self.error(key, f"expected a device URL string or a table {{url, kind}}, got {got}")
            out[role] = DeviceConfig(kind=self.device_kind(key, role, url, kind, rates), url=url)
        return out

    def device_kind(self, key: str, role: str, url: str, kind: str | None, rates: Rates) -> str:
        """The kind of device ``key`` (``role = url``), its URL held to :func:`rig.devices.url.device_kind`'s rules."""
        try:
            return device_kind(role, url, kind, sample_rate=rates.sample_rate)
        except DeviceKindError as exc:
            raise self.error(f"{key}.kind", str(exc)) from None
        except DeviceURLError as exc:
            raise self.error(key, str(exc)) from None

    def rates(self, value: Any) -> Rates:
        t = self.table("rates", value, ("fps", "sample_rate", "pulse_divider", "audio_delay_ms", "box_delay_ms"))
        fps = None
        if "fps" in t:
            fps = self.typed("rates.fps", t["fps"], float)
            if not 1.0 <= fps <= MAX_FPS:
                expected = f"expected frames per second from 1 to {MAX_FPS:g} (Motive's cameras)"
                raise self.error("rates.fps", f"{expected}, got {fps!r}")
        sample_rate = None
        if "sample_rate" in t:
            sample_rate = self.typed("rates.sample_rate", t["sample_rate"], int)
            if not MIN_SAMPLE_RATE <= sample_rate <= MAX_SAMPLE_RATE:
                expected = f"expected {MIN_SAMPLE_RATE} to {MAX_SAMPLE_RATE} Hz"
                raise self.error("rates.sample_rate", f"{expected}, got {sample_rate}")
        divider = self.typed("rates.pulse_divider", t.get("pulse_divider", 1), int)
        if not 1 <= divider <= MAX_PULSE_DIVIDER:
            expected = f"expected an integer from 1 to {MAX_PULSE_DIVIDER} (frames per pulse)"
            raise self.error("rates.pulse_divider", f"{expected}, got {divider}")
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
                problem = f"the port {port!r} is not a TCP port (1 to 65535, or * for any)"
                raise self.error(f"bus.{name}", f"{url}: {problem}")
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
                advice = "add a [bus.curve] section (secret_key_file, authorized_keys_dir) to bind it with CURVE keys"
                raise self.error(f"bus.{name}", f"{url} is reachable from other hosts: {advice}")
            if curve.authorized_keys_dir is None:
                advice = "authorized_keys_dir must list the clients it accepts"
                raise self.error("bus.curve", f"bus.{name} = {url} binds beyond loopback: {advice}")
        return BusConfig(curve=curve, recorder_base_port=base, **endpoints)

    def recorder_ports(self, value: Any, recorders: int, endpoints: dict[str, str]) -> int:
        """``recorder_base_port``: recorder ``i`` takes ports ``base+2i`` and ``base+2i+1`` (the Supervisor's plan)."""
        key = "bus.recorder_base_port"
        base = self.port(key, value)
        last = base + 2 * recorders - 1
        if last > 65535:
            recorders_take = f"{recorders} recorder{'s' if recorders != 1 else ''} take ports {base} to {last}"
            raise self.error(key, f"{recorders_take}, beyond 65535: start at {65536 - 2 * recorders} or lower")
        for name, url in endpoints.items():
            port = url.rsplit(":", 1)[-1]
            if url.startswith("tcp://") and port.isdigit() and base <= int(port) <= last:
                raise self.error(key, f"the recorders' ports {base} to {last} include bus.{name}'s ({url})")
        return base

    def curve(self, value: Any) -> CurveConfig:
        t = self.table("bus.curve", value, ("secret_key_file", "authorized_keys_dir", "server_public_key_file"))
        if "secret_key_file" not in t:
            missing = "missing secret_key_file (this host's .key_secret, from rig.bus.curve.save_keypair)"
            raise self.error("bus.curve", missing)
        names = ("authorized_keys_dir", "server_public_key_file")
        optional = {k: self.path(f"bus.curve.{k}", t[k]) for k in names if k in t}
        if not optional:
            advice = "set authorized_keys_dir (to serve) and/or server_public_key_file (to connect)"
            raise self.error("bus.curve", advice)
        return CurveConfig(secret_key_file=self.path("bus.curve.secret_key_file", t["secret_key_file"]), **optional)

    def lsl(self, value: Any) -> LslConfig:
        t = self.table("lsl", value, tuple(LslConfig.__dataclass_fields__))
        enabled = self.typed("lsl.enabled", t.get("enabled", False), bool)
        mocap = self.typed("lsl.mocap", t.get("mocap", True), bool)
        markers = self.typed("lsl.markers", t.get("markers", True), bool)
        audio = self.typed("lsl.audio", t.get("audio", "level"), str)
        if audio not in ("full", "level", "off"):
            raise self.error("lsl.audio", f"{audio!r}: choose full (every sample), level (each channel's level) or off")
        level_hz = self.typed("lsl.level_hz", t.get("level_hz", 100.0), float)
        if not 1.0 <= level_hz <= 1000.0:
            raise self.error("lsl.level_hz", f"{level_hz!r}: from 1 to 1000 (levels per second)")
        prefix = self.typed("lsl.name_prefix", t.get("name_prefix", "rig"), str)
        if not 1 <= len(prefix) <= 64 or not prefix.isprintable():
            raise self.error("lsl.name_prefix", f"{prefix!r}: 1 to 64 printable characters")
        if enabled and importlib.util.find_spec("pylsl") is None:
            raise self.error("lsl.enabled", "pylsl is not installed: pip install 'talking-hands-rig[lsl]'")
        return LslConfig(enabled, mocap, audio, float(level_hz), markers, prefix)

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
            if not allow_remote and not is_loopback_host(host):
                advice = "set allow_remote = true (and allowed_senders) to accept a tablet on the network"
                unauthenticated = f"{control} listens beyond loopback, and OSC has no authentication"
                raise self.error("osc.control", f"{unauthenticated}: {advice}")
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
            if name in SIM_PATHS:
                v = str(self.path(key, v))
            elif name in ("command_port", "data_port"):
                self.port(key, v, low=0)  # 0: any free port (tests)
            problem = SIM_CHECKS[name](v) if name in SIM_CHECKS else None
            if problem:
                raise self.error(key, problem)
            out[name] = v
        # One rig, one set of rates: the simulated Motive must not stream at another rate than [rates] says.
        for name in ("fps", "sample_rate", "pulse_divider"):
            rig_value = getattr(rates, name)
            if name in out and rig_value is not None and out[name] != rig_value:
                contradiction = f"{out[name]!r} contradicts rates.{name} = {rig_value!r}"
                raise self.error(f"sim.{name}", f"{contradiction}; leave it out (the simulator follows [rates])")
        self.sim_combinations(out)
        if uses_sim:
            self.sim_rates(rates)
        return out

    def sim_combinations(self, out: dict[str, Any]) -> None:
        """What rig.sim.rig.SimConfig refuses of two [sim] keys together."""
        ports = [out.get(name, default) for name, default in (("command_port", 1510), ("data_port", 1511))]
        if ports[0] == ports[1] != 0:
            key = "sim.data_port" if "data_port" in out else "sim.command_port"
            both = f"sim.command_port and sim.data_port are both {ports[0]}"
            raise self.error(key, f"{both}: the simulated Motive binds one UDP socket to each")
        if out.get("ltc") is not None and out.get("ltc_channel", 4) == 3 and out.get("sync_channel", True):
            advice = "set sync_channel = false to put the LTC there, or ltc_channel = 4"
            raise self.error("sim.ltc_channel", f"input 3 carries the genlock pulse: {advice}")

    def sim_rates(self, rates: Rates) -> None:
        """sim:// devices stream at [rates] (:meth:`RigConfig.sim_options`): rates the simulator has."""
        for name in ("fps", "sample_rate"):
            value = getattr(rates, name)
            problem = None if value is None else SIM_CHECKS[name](value)
            if problem:
                raise self.error(f"rates.{name}", f"{problem} (the sim:// devices follow [rates])")
