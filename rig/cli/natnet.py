"""``rig natnet decode|listen``: the NatNet protocol from the command line."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # rig.natnet (numpy) loads in the handlers, so that `rig --help` stays quick
    from rig.natnet import Version
    from rig.natnet.client import NatNetClient

__all__ = ["register", "natnet_decode", "natnet_listen"]


def _version(text: str) -> Version:
    from rig.natnet import Version

    try:
        return Version.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig natnet decode|listen`` to the ``rig`` parser's commands."""
    natnet = commands.add_parser("natnet", help="the NatNet protocol: decode packets, listen to a server")
    subcommands = natnet.add_subparsers(dest="subcommand", required=True)

    dec = subcommands.add_parser("decode", help="print packet files as JSON lines")
    dec.add_argument(
        "--version",
        type=_version,
        help="NatNet version of frames and model definitions (else from a server-info file before them)",
    )
    dec.add_argument("--json", action="store_true", help="(its output is JSON lines in any case)")
    dec.add_argument("files", nargs="+", metavar="FILE")
    dec.set_defaults(run=natnet_decode)

    listen = subcommands.add_parser("listen", help="connect and print a live summary each second")
    listen.add_argument("--server", default="127.0.0.1", help="the server's address (default: loopback)")
    mode = listen.add_mutually_exclusive_group()
    mode.add_argument("--multicast", dest="mode", action="store_const", const="multicast")
    mode.add_argument("--unicast", dest="mode", action="store_const", const="unicast")
    listen.add_argument(
        "--local", default="127.0.0.1", help="local interface address (binds the socket, joins multicast)"
    )
    listen.add_argument("--command-port", type=int)  # default: the client's (Motive's 1510)
    listen.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the server")
    listen.add_argument("--duration", type=float, help="stop after this many seconds")
    listen.add_argument(
        "--json", action="store_true", help="one JSON object per line: the server, then each second's figures"
    )
    listen.set_defaults(run=natnet_listen, mode=None)


def natnet_decode(args: argparse.Namespace) -> int:
    """Print each packet file as one JSON object per line; errors go to stderr."""
    from rig.natnet import NatNetDecodeError, ServerInfo, decode
    from rig.natnet.jsonview import to_jsonable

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


def _listen_figures(client) -> dict:
    """This second's figures of a listening client (latencies in ms, the clock's uncertainty in µs; None: unknown)."""
    s = client.stats
    system, total = _latency_ms(client)
    estimate = client.clock.estimate() if client.clock else None
    return {
        "frame": s.last_frame_number,
        "fps": round(s.fps, 2),
        "dropped": s.dropped_frames,
        "malformed": s.malformed,
        "restarts": s.restarts,
        "latency_ms": None if system is None else round(system, 3),
        "to_here_ms": None if total is None else round(total, 3),
        "clock_uncertainty_us": None if estimate is None else round(estimate.uncertainty_ns / 1e3, 1),
    }


def _listen_line(f: dict) -> str:
    def ms(v):
        return f"{v:.2f} ms" if v is not None else "-"

    clock = f"±{f['clock_uncertainty_us']:.0f} µs" if f["clock_uncertainty_us"] is not None else "-"
    return "  ".join(
        [
            f"frame {f['frame']}",
            f"{f['fps']:6.1f} fps",
            f"dropped {f['dropped']}",
            f"malformed {f['malformed']}",
            f"restarts {f['restarts']}",
            f"latency {ms(f['latency_ms'])}",
            f"to here {ms(f['to_here_ms'])}",
            f"clock {clock}",
        ]
    )


def natnet_listen(args: argparse.Namespace) -> int:
    """Connect and print a one-line summary every second until Ctrl-C (or --duration)."""
    from rig.natnet import NatNetError
    from rig.natnet.client import COMMAND_PORT, NatNetClient

    multicast = {"multicast": True, "unicast": False}.get(args.mode)
    client = NatNetClient(
        args.server,
        local=args.local,
        multicast=multicast,
        command_port=args.command_port or COMMAND_PORT,
        queue_datagrams=False,
    )
    try:
        info = client.connect(timeout=args.timeout)
    except NatNetError as exc:
        print(f"rig natnet listen: {exc}", file=sys.stderr)
        client.close()
        return 1
    mode = "multicast" if client.multicast else "unicast"
    if args.json:
        server = {
            "app": info.app_name,
            "app_version": info.app_version,
            "server": args.server,
            "natnet": client.version,
        }
        print(json.dumps({"connected": {**server, "mode": mode}}), flush=True)
    else:
        print(
            f"connected to {info.app_name} {info.app_version} at {args.server}, NatNet {client.version}, {mode}",
            flush=True,
        )
    started = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - started < args.duration:
            time.sleep(1.0)
            figures = _listen_figures(client)
            print(json.dumps(figures) if args.json else _listen_line(figures), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        client.close()
    return 0
