"""``rig devices``: what the rig would use, and what this host can see.

::

    rig devices [--config rig.toml] [--json]

Lists, without starting anything that records:

* the configured devices (role, kind, URL) and for each what it finds: ``sim://`` is
  "simulated"; a ``natnet://`` server is pinged (a NatNet connect request in its "Ping"
  form, answered by server info) and answers within :data:`PING_TIMEOUT` or not; a
  ``sounddevice://`` URL is resolved the way the audio recorder resolves it
  (:func:`rig.audio.resolve_device`) to the input device it would open; a ``serial://``
  device path exists or not, and is a listed serial port or not (a pseudo-terminal is not);
* PortAudio's host APIs and input devices (``sounddevice.query_hostapis()`` /
  ``query_devices()``: name, inputs, default sample rate), each marked with the roles whose
  URL selects it and whether it is the default input;
* the serial ports (``serial.tools.list_ports.comports()``).

When the config has a ``sim://`` audio device and ``JACK_DEFAULT_SERVER`` is not set, the
listing looks at the simulator's JACK server (``[sim] jack_server``, default ``rig-sim``),
as ``rig record`` does for its recorders: the simulated headsets appear as the ``system``
device of PortAudio's JACK host API while ``rig sim`` (or ``rig record``) runs.

Without the PortAudio library the audio part says so (and how to install it) and the rest is
still listed; the configured devices are then read from the file without the full
validation (the configuration loader needs the audio stack). ``--json`` prints one JSON
object: ``config``, ``devices`` (each with ``status`` and ``ok``), ``ready``, ``portaudio``,
``serial_ports``. A go/no-go check before a capture day: exit 0 when every configured device
is usable (simulated, answering, selected, present), 1 when one is not (each named on stderr:
``NOT READY: audio (NOT FOUND: ...)``), 2 for a configuration that cannot be read.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
from typing import Any
from urllib.parse import urlsplit

from rig.devices.url import SCHEME_KINDS, AudioDeviceSpec, DeviceURLError, NatNetSpec, device_path

__all__ = ["register", "devices_command", "natnet_ping", "list_portaudio", "list_serial_ports", "PING_TIMEOUT", "main"]

#: Seconds a NatNet server has to answer the ping.
PING_TIMEOUT = 1.0
#: The simulator's JACK server unless ``[sim] jack_server`` names another (``rig.sim.rig.SimConfig``).
SIM_JACK_SERVER = "rig-sim"
PORTAUDIO_HINT = "install the PortAudio library: `apt-get install libportaudio2` (./setup.sh does it)"

# For the fallback without the configuration loader (it imports the audio stack): the
# embedded default's devices, kept equal to rig.coordinator.config's by a test.
DEFAULT_DEVICES = {"mocap": ("mocap", "sim://"), "audio": ("audio", "sim://"), "pulse": ("pulse", "sim://")}


# ---------------------------------------------------------------------------- probes


def natnet_ping(url: str, timeout: float = PING_TIMEOUT) -> dict[str, Any]:
    """Ask the NatNet server of a ``natnet://`` URL for its server info; never raises.

    Returns ``{"server", "command_port", "answered": True, "app", "natnet_version",
    "multicast", "rtt_ms"}`` or ``{"server", "command_port", "answered": False, "error"}``.
    The request is NAT_CONNECT in its "Ping" form (the SDK samples' ping); a unicast server
    that took it for a subscription is told ``Disconnect`` straight after, as
    :meth:`rig.natnet.client.NatNetClient.close` does.
    """
    from rig.natnet import Connect, ConnectForm, NatNetDecodeError, Request, ServerInfo, decode, encode
    from rig.natnet.client import CLIENT_NAME, COMMAND_PORT, MAX_DATAGRAM

    try:
        spec = NatNetSpec.parse(url)
    except DeviceURLError as exc:
        return {"server": None, "command_port": None, "answered": False, "error": str(exc)}
    server = spec.server
    port = spec.command_port if spec.command_port is not None else COMMAND_PORT
    out: dict[str, Any] = {"server": server, "command_port": port, "answered": False}
    local = spec.local
    if local is None:  # the client's default is loopback; a remote server needs a routable source
        local = "127.0.0.1" if server.startswith("127.") or server == "localhost" else ""
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    except OSError as exc:
        return {**out, "error": f"cannot open a UDP socket: {exc}"}
    try:
        sock.bind((local, 0))
        sent = time.perf_counter()
        sock.sendto(encode(Connect(CLIENT_NAME, form=ConnectForm.PING)), (server, port))
        deadline = sent + timeout
        while (left := deadline - time.perf_counter()) > 0:
            sock.settimeout(left)
            try:
                data, _source = sock.recvfrom(MAX_DATAGRAM)
            except TimeoutError:
                break
            try:
                message = decode(data)
            except NatNetDecodeError:
                continue  # unicast frames for an earlier connect, or garbage: not the answer
            if isinstance(message, ServerInfo):
                rtt = (time.perf_counter() - sent) * 1e3
                if message.multicast is False:
                    try:
                        sock.sendto(encode(Request("Disconnect")), (server, port))
                    except OSError:
                        pass
                return {
                    **out,
                    "answered": True,
                    "app": f"{message.app_name} {message.app_version}",
                    "natnet_version": str(message.natnet_version),
                    "multicast": message.multicast,
                    "rtt_ms": round(rtt, 2),
                }
        return {
            **out,
            "error": f"no answer from {server}:{port} within {timeout:g} s (Motive not running, "
            "streaming off, or another network/interface?)",
        }
    except (OSError, ValueError) as exc:
        return {**out, "error": f"cannot reach {server}:{port}: {exc}"}
    finally:
        sock.close()


def list_portaudio(*, rescan: bool = False) -> dict[str, Any]:
    """PortAudio's version, host APIs and input devices; ``error`` (and nothing else) when it cannot load.

    PortAudio scans its devices once, when sounddevice is imported; ``rescan`` re-initialises
    it (after ``JACK_DEFAULT_SERVER`` changed, say), as sounddevice's docs advise for hot-plugging.
    """
    try:
        import sounddevice as sd
    except (OSError, ImportError) as exc:  # sounddevice raises OSError when libportaudio is missing
        return {
            "available": False,
            "error": f"PortAudio is not available ({exc}): {PORTAUDIO_HINT}",
            "version": None,
            "hostapis": [],
            "input_devices": [],
        }
    try:
        if rescan:
            sd._terminate()
            sd._initialize()
        apis = [dict(a) for a in sd.query_hostapis()]
        devices = [dict(d) for d in sd.query_devices()]
        version = sd.get_portaudio_version()[1]
        default_input = sd.default.device[0]
    except Exception as exc:  # PortAudio loaded but will not answer: say what it said
        return {
            "available": False,
            "error": f"PortAudio does not answer: {type(exc).__name__}: {exc}",
            "version": None,
            "hostapis": [],
            "input_devices": [],
        }
    if default_input is None or default_input < 0:
        default_input = next((a["default_input_device"] for a in apis if a.get("default_input_device", -1) >= 0), -1)
    hostapis = [
        {
            "index": i,
            "name": a["name"],
            "devices": len(a.get("devices", ())),
            "default_input_device": a.get("default_input_device", -1),
        }
        for i, a in enumerate(apis)
    ]
    inputs = []
    for i, d in enumerate(devices):
        if d.get("max_input_channels", 0) <= 0:
            continue
        index = int(d.get("index", i))
        entry = {"index": index, "name": d["name"], "hostapi": d["hostapi"], "hostapi_name": apis[d["hostapi"]]["name"]}
        entry.update(max_input_channels=d["max_input_channels"], default_samplerate=d.get("default_samplerate"))
        inputs.append({**entry, "default_input": index == default_input, "selected_by": []})
    return {
        "available": True,
        "error": None,
        "version": version,
        "hostapis": hostapis,
        "input_devices": inputs,
        "default_input_device": default_input,
        "_raw": (devices, apis),
    }


def list_serial_ports() -> list[dict[str, Any]]:
    """The serial ports pyserial lists (``device``, ``description``, ``hwid``, ``manufacturer``, ``serial_number``)."""
    try:
        from serial.tools.list_ports import comports
    except ImportError:
        return []
    return [
        {
            "device": p.device,
            "description": p.description,
            "hwid": p.hwid,
            "manufacturer": p.manufacturer,
            "serial_number": p.serial_number,
        }
        for p in sorted(comports(), key=lambda p: p.device)
    ]


def _audio_selection(url: str, portaudio: dict[str, Any]) -> dict[str, Any]:
    """The input device a ``sounddevice://`` URL opens: ``{"index", "name", "hostapi_name"}`` or ``{"error"}``."""
    if not portaudio["available"]:
        return {"error": portaudio["error"]}
    from rig.audio import AudioCaptureError, resolve_device

    try:
        spec = AudioDeviceSpec.parse(url)
        devices, apis = portaudio["_raw"]
        index = resolve_device(spec, devices, apis)
    except (DeviceURLError, AudioCaptureError) as exc:
        return {"error": str(exc).split("\n", 1)[0]}
    if index is None:  # the URL names no device: PortAudio's default input
        index = portaudio["default_input_device"]
        if index is None or index < 0:
            return {"error": f"{url} asks for the default input device, and PortAudio has none"}
    found = next((d for d in portaudio["input_devices"] if d["index"] == index), None)
    if found is None:
        return {"error": f"{url} resolves to device [{index}], which has no inputs"}
    if found["max_input_channels"] < spec.stream_channels:
        return {
            "index": index,
            "name": found["name"],
            "hostapi_name": found["hostapi_name"],
            "error": f"[{index}] {found['name']!r} has {found['max_input_channels']} inputs; "
            f"{url} needs {spec.stream_channels}",
        }
    return {"index": index, "name": found["name"], "hostapi_name": found["hostapi_name"]}


def _serial_presence(url: str, ports: list[dict[str, Any]]) -> dict[str, Any]:
    try:
        path = device_path(url)
    except DeviceURLError as exc:
        return {"path": None, "exists": False, "listed": False, "error": str(exc)}
    real = os.path.realpath(path)
    listed = next((p for p in ports if os.path.realpath(p["device"]) == real), None)
    return {
        "path": path,
        "exists": os.path.exists(path),
        "listed": listed is not None,
        "description": listed["description"] if listed else None,
    }


# ---------------------------------------------------------------------------- configuration


def _load_devices(path: str | None) -> tuple[str, dict[str, tuple[str, str]], dict[str, Any], str | None]:
    """``(source, {role: (kind, url)}, sim options, note)``; raises ``ValueError`` for an unreadable config.

    The note says when the configuration could only be read without validation.
    """
    try:
        from rig.coordinator.config import ConfigError, load_config
    except OSError as exc:  # the loader imports rig.audio, which needs libportaudio: read the file plainly
        note = f"not validated: the configuration loader needs the audio stack, which cannot load: {exc}"
        return (*_raw_devices(path), note)
    try:
        config = load_config(path)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    devices = {role: (d.kind, d.url) for role, d in config.devices.items()}
    return config.source, devices, config.sim_options(), None


def _raw_devices(path: str | None) -> tuple[str, dict[str, tuple[str, str]], dict[str, Any]]:
    if path is None:
        return "<embedded default>", dict(DEFAULT_DEVICES), {}
    from rig.store.tomlfile import TomlFileError, read_toml  # bounded, regular files only, file:line errors

    try:
        data = read_toml(path).data
    except TomlFileError as exc:
        raise ValueError(str(exc)) from None
    devices = {}
    for role, entry in (data.get("devices") or {}).items():
        url = entry.get("url", "") if isinstance(entry, dict) else str(entry)
        scheme = urlsplit(url).scheme
        kind = (entry.get("kind") if isinstance(entry, dict) else None) or SCHEME_KINDS.get(scheme) or role
        devices[role] = (kind, url)
    sim = data.get("sim") if isinstance(data.get("sim"), dict) else {}
    return path, devices, sim


# ---------------------------------------------------------------------------- the command


def _describe(
    role: str, kind: str, url: str, *, portaudio: dict, ports: list, sim: dict, jack_server: str | None
) -> dict[str, Any]:
    entry: dict[str, Any] = {"role": role, "kind": kind, "url": url, "sim": urlsplit(url).scheme == "sim"}
    scheme = urlsplit(url).scheme
    if entry["sim"]:
        entry["status"] = "simulated"
        if kind == "audio":
            from .simdevices import SIM_AUDIO_URL

            sim_url = SIM_AUDIO_URL.format(rate=sim.get("sample_rate", 48_000))
            server = jack_server or SIM_JACK_SERVER
            entry["status"] = f"simulated: the headsets on JACK server {server!r} while the simulator runs"
            if portaudio["available"]:
                selection = _audio_selection(sim_url, portaudio)
                if "error" not in selection:
                    entry["selects"] = selection
    elif scheme == "natnet":
        ping = natnet_ping(url)
        entry["natnet"] = ping
        if ping["answered"]:
            mode = {True: "multicast", False: "unicast"}.get(ping["multicast"], "mode not said")
            server = f"{ping['app']}, NatNet {ping['natnet_version']}"
            entry["status"] = f"answers: {server}, {mode} ({ping['rtt_ms']:.1f} ms)"
        else:
            entry["status"] = f"NO ANSWER: {ping['error']}"
    elif scheme == "sounddevice":
        selection = _audio_selection(url, portaudio)
        entry["selects"] = selection
        if "index" in selection:
            entry["status"] = f"selects [{selection['index']}] {selection['name']!r} ({selection['hostapi_name']})"
            if selection.get("error"):
                entry["status"] += f": {selection['error']}"
        else:
            entry["status"] = f"NOT FOUND: {selection['error']}"
    elif scheme == "serial":
        presence = _serial_presence(url, ports)
        entry["serial"] = presence
        if presence.get("error"):
            entry["status"] = f"bad URL: {presence['error']}"
        elif not presence["exists"]:
            entry["status"] = f"MISSING: {presence['path']} does not exist (unplugged?)"
        elif presence["listed"]:
            entry["status"] = f"present ({presence['description']})"
        else:
            entry["status"] = "present (not a listed serial port: a pseudo-terminal?)"
    else:
        entry["status"] = f"unknown scheme {scheme + '://' if scheme else '(none)'}"
    entry["ok"] = _usable(entry, scheme)
    return entry


def _usable(entry: dict[str, Any], scheme: str) -> bool:
    """Go or no-go for one device: simulated, answering, selected without error, or present."""
    if entry["sim"]:
        return True
    if scheme == "natnet":
        return bool(entry["natnet"]["answered"])
    if scheme == "sounddevice":
        return "index" in entry["selects"] and not entry["selects"].get("error")
    if scheme == "serial":
        return not entry["serial"].get("error") and bool(entry["serial"]["exists"])
    return False


def _text(report: dict[str, Any]) -> str:
    out = [f"configuration: {report['config']}" + (f" ({report['config_note']})" if report.get("config_note") else "")]
    out.append("devices:")
    devices = report["devices"]
    w_role = max([len(d["role"]) for d in devices] + [4])
    w_url = min(60, max([len(d["url"]) for d in devices] + [3]))
    for d in devices:
        out.append(f"  {d['role']:<{w_role}}  {d['kind']:<5}  {d['url']:<{w_url}}  {d['status']}")
    pa = report["portaudio"]
    if not pa["available"]:
        out.append(f"PortAudio: {pa['error']}")
    else:
        jack = f" (JACK server {report['jack_server']!r})" if report.get("jack_server") else ""
        out.append(f"PortAudio: {pa['version']}{jack}")
        out.append("  host APIs:")
        for a in pa["hostapis"]:
            default = f", default input [{a['default_input_device']}]" if a["default_input_device"] >= 0 else ""
            noun = "device" if a["devices"] == 1 else "devices"
            out.append(f"    [{a['index']}] {a['name']} ({a['devices']} {noun}{default})")
        out.append("  input devices:" + ("" if pa["input_devices"] else " none"))
        for d in pa["input_devices"]:
            marks = (["default"] if d["default_input"] else []) + [f"<- {r}" for r in d["selected_by"]]
            rate = f"{d['default_samplerate']:.0f} Hz" if d.get("default_samplerate") else "? Hz"
            out.append(
                f"    [{d['index']}] {d['name']!r}  {d['hostapi_name']}  {d['max_input_channels']} in  {rate}"
                + ("  " + "  ".join(marks) if marks else "")
            )
    out.append("serial ports:" + ("" if report["serial_ports"] else " none"))
    for p in report["serial_ports"]:
        hwid = f"  {p['hwid']}" if p.get("hwid") and p["hwid"] != "n/a" else ""
        out.append(f"  {p['device']}  {p['description']}{hwid}")
    return "\n".join(out)


def devices_report(config_path: str | None) -> dict[str, Any]:
    """Everything ``rig devices`` shows, as JSON data; raises ``ValueError`` for a bad configuration."""
    source, devices, sim, note = _load_devices(config_path)
    jack_server = os.environ.get("JACK_DEFAULT_SERVER")
    rescan = False
    if any(kind == "audio" and url.startswith("sim:") for kind, url in devices.values()) and jack_server is None:
        # PortAudio's JACK host API reads the name when it initialises, which loading the
        # config (rig.audio imports sounddevice) may have done already: then scan again.
        jack_server = str(sim.get("jack_server") or SIM_JACK_SERVER)
        os.environ["JACK_DEFAULT_SERVER"] = jack_server
        rescan = "sounddevice" in sys.modules
    named = _url_jack_server(devices) if jack_server is None else None
    if named is not None:  # a sounddevice:// URL names its JACK server: list what PortAudio sees there
        jack_server = os.environ["JACK_DEFAULT_SERVER"] = named
        rescan = "sounddevice" in sys.modules
    portaudio = list_portaudio(rescan=rescan)
    ports = list_serial_ports()
    entries = [
        _describe(role, kind, url, portaudio=portaudio, ports=ports, sim=sim, jack_server=jack_server)
        for role, (kind, url) in devices.items()
    ]
    for entry in entries:
        index = (entry.get("selects") or {}).get("index")
        for d in portaudio["input_devices"]:
            if index is not None and d["index"] == index:
                d["selected_by"].append(entry["role"])
    portaudio.pop("_raw", None)
    return {
        "config": source,
        "config_note": note,
        "jack_server": jack_server,
        "devices": entries,
        "ready": all(e["ok"] for e in entries),
        "portaudio": portaudio,
        "serial_ports": ports,
    }


def _url_jack_server(devices: dict[str, tuple[str, str]]) -> str | None:
    """The first ``jack_server=`` of the configured ``sounddevice://`` URLs."""
    for _kind, url in devices.values():
        if url.startswith("sounddevice:"):
            try:
                name = AudioDeviceSpec.parse(url).jack_server
            except ValueError:
                continue  # its entry says what is wrong with it
            if name:
                return name
    return None


def devices_command(args: argparse.Namespace) -> int:
    """``rig devices``: see the module docstring.

    Exit 0 (every device usable), 1 (one is not), 2 (bad configuration).
    """
    try:
        report = devices_report(args.config)
    except ValueError as exc:
        print(f"rig devices: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report, indent=2, default=str))
    else:
        print(_text(report))
    if not report["portaudio"]["available"]:
        print(f"rig devices: {report['portaudio']['error']}", file=sys.stderr)
    if not report["ready"]:
        bad = [f"{e['role']} ({e['status']})" for e in report["devices"] if not e["ok"]]
        print(f"rig devices: NOT READY: {'; '.join(bad)}", file=sys.stderr)
        return 1
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig devices`` to the ``rig`` parser's commands."""
    p = commands.add_parser(
        "devices",
        help="list the configured devices and what this host sees (PortAudio, serial, NatNet)",
        description="List the configured devices and the audio inputs, serial ports and NatNet "
        "servers this host can see.",
    )
    p.add_argument("--config", metavar="rig.toml", help="the rig configuration (default: the embedded simulated rig)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=devices_command)


def main(argv: list[str] | None = None) -> int:
    """``python -m rig.cli.devices ...``: the command on its own (same arguments as ``rig devices``)."""
    parser = argparse.ArgumentParser(prog="rig")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["devices", *(sys.argv[1:] if argv is None else argv)])
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
