"""The ``rig`` operator command.

Thin by design: it parses arguments, calls the library and prints. Everything
it does can be done from Python with the modules it calls.

    rig natnet decode [--version X.Y] FILE...
    rig natnet listen [--server HOST] [--multicast|--unicast] [--local IP] [--duration S]
    rig sim [--natnet-version 4.1] [--fps 90] [--unicast|--multicast] [--audio jack|inproc|none]
            [--seed N] [--faults SPEC] [--truth DIR] [--duration S] [--json]
    rig take info|verify|recover PATH [--json]
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from pathlib import Path

from .natnet import NatNetDecodeError, NatNetError, ServerInfo, Version, decode
from .natnet.client import COMMAND_PORT, NatNetClient
from .natnet.jsonview import to_jsonable


def _version(text: str) -> Version:
    try:
        return Version.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def natnet_decode(args: argparse.Namespace) -> int:
    """Print each packet file as one JSON object per line; errors go to stderr."""
    version = args.version
    failures = 0
    for name in args.files:
        path = Path(name)
        try:
            data = path.read_bytes()
        except OSError as exc:
            print(f"rig natnet decode: {path}: cannot read: {exc.strerror}", file=sys.stderr)
            failures += 1
            continue
        try:
            message = decode(data, version)
        except NatNetDecodeError as exc:
            print(f"rig natnet decode: {path}: {exc}", file=sys.stderr)
            failures += 1
            continue
        if isinstance(message, ServerInfo) and args.version is None:
            version = message.natnet_version  # frames after it on the command line use its version
        print(json.dumps({"file": str(path), **to_jsonable(message)}, allow_nan=False))
    return 1 if failures else 0


def _latency_ms(client: NatNetClient) -> tuple[float | None, float | None]:
    """(system latency: exposure to transmit; total: exposure to arrival here), in ms."""
    latest = client.latest()
    info = client.server_info
    if latest is None or info is None or not info.clock_frequency:
        return None, None
    packet, frame = latest
    if not frame.mid_exposure_ticks or not frame.transmit_ticks:
        return None, None
    system = (frame.transmit_ticks - frame.mid_exposure_ticks) / info.clock_frequency * 1e3
    clock = client.clock
    if clock is None or clock.estimate() is None:
        return system, None
    return system, (packet.recv_ns - clock.to_local_ns(frame.mid_exposure_ticks)) / 1e6


def natnet_listen(args: argparse.Namespace) -> int:
    """Connect and print a one-line summary every second until Ctrl-C (or --duration)."""
    multicast = {"multicast": True, "unicast": False}.get(args.mode)
    client = NatNetClient(args.server, local=args.local, multicast=multicast, command_port=args.command_port, queue_datagrams=False)
    try:
        info = client.connect(timeout=args.timeout)
    except NatNetError as exc:
        print(f"rig natnet listen: {exc}", file=sys.stderr)
        client.close()
        return 1
    mode = "multicast" if client.multicast else "unicast"
    print(f"connected to {info.app_name} {info.app_version} at {args.server}, NatNet {client.version}, {mode}", flush=True)
    started = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - started < args.duration:
            time.sleep(1.0)
            s = client.stats
            system, total = _latency_ms(client)
            estimate = client.clock.estimate() if client.clock else None
            parts = [
                f"frame {s.last_frame_number}",
                f"{s.fps:6.1f} fps",
                f"dropped {s.dropped_frames}",
                f"malformed {s.malformed}",
                f"restarts {s.restarts}",
                f"latency {system:.2f} ms" if system is not None else "latency -",
                f"to here {total:.2f} ms" if total is not None else "to here -",
                f"clock ±{estimate.uncertainty_ns / 1e3:.0f} µs" if estimate else "clock -",
            ]
            print("  ".join(parts), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        client.close()
    return 0


def _describe(endpoints: dict) -> str:
    natnet = endpoints["natnet"]
    parts = [f"natnet {natnet['address']}:{natnet['command_port']} (data {natnet['data_port']}"
             + (f", multicast {natnet['multicast_group']})" if natnet["multicast"] else ", unicast)")
             + f" NatNet {natnet['natnet_version']} {natnet['fps']:g} fps"]
    if "jack" in endpoints:
        jack = endpoints["jack"]
        parts.append(f"jack server {jack['server']} ports {','.join(jack['ports'])}")
    else:
        parts.append(f"audio {endpoints['audio']}")
    if "pulse_box" in endpoints:
        parts.append(f"pulse box {endpoints['pulse_box']['path']}")
    if "truth" in endpoints:
        parts.append(f"truth {endpoints['truth']}")
    return "ready " + "; ".join(parts)


def _stop_on_sigterm(_signum, _frame):
    raise KeyboardInterrupt


def sim_run(args: argparse.Namespace) -> int:
    """Run the simulated rig in the foreground until Ctrl-C or --duration."""
    from .sim.faults import FaultSpecError
    from .sim.rig import SimConfig, SimRig

    try:
        config = SimConfig(
            natnet_version=args.natnet_version, fps=args.fps, multicast=args.mode != "unicast", audio=args.audio,
            sample_rate=args.sample_rate, seed=args.seed, faults=args.faults or "", truth=args.truth,
            command_port=args.command_port, data_port=args.data_port, jack_server=args.jack_server,
            pulse_box=not args.no_pulse_box, pulse_link=args.pulse_link,
        )  # fmt: skip
        rig = SimRig(config)
    except (ValueError, FaultSpecError) as exc:
        print(f"rig sim: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    try:
        rig.start()
    except (OSError, RuntimeError, FileExistsError) as exc:
        print(f"rig sim: cannot start: {exc}", file=sys.stderr)
        return 1
    try:
        endpoints = rig.endpoints()
        print("ready " + json.dumps(endpoints) if args.json else _describe(endpoints), flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        rig.stop()
    return 0


def take_command(args: argparse.Namespace) -> int:
    """``rig take info|verify|recover PATH [--json]``: a readable summary, or JSON; exit 1 on problems."""
    from .take import lifecycle

    try:
        if args.command == "info":
            out = lifecycle.info(args.path)
            problems = []
        elif args.command == "verify":
            report = lifecycle.verify(args.path)
            if not report.ok and report.problems and "is not a take" in report.problems[0]:
                raise lifecycle.TakeError(report.problems[0])
            out = {"path": args.path, "ok": report.ok, "checked": report.checked, "problems": report.problems}
            problems = report.problems
        else:
            lifecycle.recover(args.path)
            out = lifecycle.info(args.path)
            problems = []
    except lifecycle.TakeError as exc:
        print(f"rig take {args.command}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        for key, value in out.items():
            if isinstance(value, list):
                print(f"{key}:" + ("" if value else " none"))
                for item in value:
                    print(f"  - {item}")
            else:
                print(f"{key}: {value}")
    return 1 if problems else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rig", description="Acquisition and sync of a two-person conversational mocap rig.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="log more (-vv for debug)")
    rooms = parser.add_subparsers(dest="room", required=True)

    natnet = rooms.add_parser("natnet", help="the NatNet protocol: decode packets, listen to a server")
    natnet_commands = natnet.add_subparsers(dest="command", required=True)

    dec = natnet_commands.add_parser("decode", help="print packet files as JSON lines")
    dec.add_argument("--version", type=_version, help="NatNet version of frames and model definitions (else from a server-info file before them)")
    dec.add_argument("files", nargs="+", metavar="FILE")
    dec.set_defaults(run=natnet_decode)

    listen = natnet_commands.add_parser("listen", help="connect and print a live summary each second")
    listen.add_argument("--server", default="127.0.0.1", help="the server's address (default: loopback)")
    mode = listen.add_mutually_exclusive_group()
    mode.add_argument("--multicast", dest="mode", action="store_const", const="multicast")
    mode.add_argument("--unicast", dest="mode", action="store_const", const="unicast")
    listen.add_argument("--local", default="127.0.0.1", help="local interface address (binds the socket, joins multicast)")
    listen.add_argument("--command-port", type=int, default=COMMAND_PORT)
    listen.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the server")
    listen.add_argument("--duration", type=float, help="stop after this many seconds")
    listen.set_defaults(run=natnet_listen, mode=None)

    sim = rooms.add_parser("sim", help="run the simulated rig (Motive, performers, headsets, pulse box)")
    sim.add_argument("--natnet-version", default="4.1", help="3.0, 3.1, 4.0, 4.1 or 4.2 (default 4.1)")
    sim.add_argument("--fps", type=float, default=90.0, help="mocap frame rate, 30..360 (default 90)")
    sim_mode = sim.add_mutually_exclusive_group()
    sim_mode.add_argument("--unicast", dest="mode", action="store_const", const="unicast")
    sim_mode.add_argument("--multicast", dest="mode", action="store_const", const="multicast")
    sim.add_argument("--audio", choices=("jack", "inproc", "none"), default="jack",
                     help="jack: a JACK server (dummy driver) that PortAudio records from; inproc/none: no real audio")
    sim.add_argument("--sample-rate", type=int, choices=(48_000, 44_100), default=48_000)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--faults", metavar="SPEC", help="e.g. loss=0.05,burst=0.01:20,jitter=2ms,restart@600 (see rig.sim.faults)")
    sim.add_argument("--truth", metavar="DIR", help="write the ground truth here (a new or empty directory)")
    sim.add_argument("--duration", type=float, help="stop after this many seconds")
    sim.add_argument("--json", action="store_true", help="print the ready line's endpoints as JSON")
    sim.add_argument("--command-port", type=int, default=1510)
    sim.add_argument("--data-port", type=int, default=1511)
    sim.add_argument("--jack-server", default="rig-sim", help="name of the JACK server to start or join")
    sim.add_argument("--pulse-link", metavar="PATH", help="a stable symlink to the pulse box's pseudo-terminal")
    sim.add_argument("--no-pulse-box", action="store_true")
    sim.set_defaults(run=sim_run, mode="multicast")

    take = rooms.add_parser("take", help="a take on disk: info, verify, recover")
    take_commands = take.add_subparsers(dest="command", required=True)
    for name, text in (("info", "print a summary of a take"), ("verify", "check every file against the manifest"),
                       ("recover", "after a crash: keep every complete record, mark recovered, finalize")):
        cmd = take_commands.add_parser(name, help=text)
        cmd.add_argument("path", metavar="PATH", help="the take directory")
        cmd.add_argument("--json", action="store_true", help="print JSON")
        cmd.set_defaults(run=take_command)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)],
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
