"""The ``rig`` operator command.

Thin by design: it parses arguments, calls the library and prints. Everything
it does can be done from Python with the modules it calls.

    rig natnet decode [--version X.Y] FILE...
    rig natnet listen [--server HOST] [--multicast|--unicast] [--local IP] [--duration S]
    rig sim [--natnet-version 4.1] [--fps 90] [--unicast|--multicast] [--audio jack|inproc|none]
            [--seed N] [--faults SPEC] [--truth DIR] [--ltc 24|25|29.97df|30] [--duration S] [--json]
    rig take info|verify|recover PATH [--json]
    rig record --take NAME [--session S] [--duration S] [--config rig.toml] [--participants P01,P02]
    rig session run [PROTOCOL] [--session S] [--participants A,B] [--auto] [--osc-cue H:P] [--osc-control H:P]
    rig session resume SESSION | rig session status SESSION [--json]
    rig demo [--root DIR] [--session NAME]
    rig monitor [--config rig.toml] [--once] [--json] | rig devices [--config rig.toml] [--json]
    rig features|export SESSION_DIR [--jobs N] | rig analyze SESSION_DIR [--out DIR]
    rig calibrate --participant ID [--asset Performer1] [--channel 1] [--rom quick] | rig calibrate report ID
"""

from __future__ import annotations

import argparse
import logging
import sys

from rig.natnet.client import COMMAND_PORT
from rig.pulse.ltc import LTC_RATES

from . import analyze, batch, devices, monitor, session
from .natnet import _version, natnet_decode, natnet_listen
from .sim import sim_run
from .take import take_command

__all__ = ["build_parser", "main"]


def _record(args: argparse.Namespace) -> int:
    from .record import record_command  # the coordinator and the bus load only when used

    return record_command(args)


def _calibrate(args: argparse.Namespace) -> int:
    from .calibrate import calibrate_command, report_command

    if args.participant == "report":  # rig calibrate report ID
        if not args.report_id:
            print("rig calibrate report: give the participant: rig calibrate report P01", file=sys.stderr)
            return 2
        args.participant = args.report_id
        return report_command(args)
    return calibrate_command(args)


def _calibrate_entry(args: argparse.Namespace) -> int:
    if args.participant != "report":
        if args.participant_opt is None:
            print("rig calibrate: give --participant ID (or: rig calibrate report ID)", file=sys.stderr)
            return 2
        args.participant = args.participant_opt
    return _calibrate(args)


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
    sim.add_argument("--ltc", choices=LTC_RATES, metavar="RATE",
                     help=f"SMPTE LTC at this rate ({', '.join(LTC_RATES)}) on audio input 4, and as Motive's timecode "
                          "(input 3 instead of the pulse: --options '{\"ltc_channel\": 3, \"sync_channel\": false}')")
    sim.add_argument("--options", metavar="JSON", help="simulator settings as a JSON object (override the flags)")
    sim.add_argument("--exit-with-parent", action="store_true", help="stop when the process that started this one is gone")
    sim.set_defaults(run=sim_run, mode="multicast")

    record = rooms.add_parser("record", help="record one take (from the simulated rig without --config)")
    record.add_argument("--take", required=True, help="take name ([A-Za-z0-9_-], 1-64 characters)")
    record.add_argument("--session", help="session name (default: [storage] session of the config)")
    record.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    record.add_argument("--config", metavar="rig.toml", help="the rig configuration (default: the embedded simulated rig)")
    record.add_argument("--root", metavar="DIR", help="storage root (overrides the config's)")
    record.add_argument("--participants", metavar="P01,P02", help="participant names")
    record.add_argument("--step", help="protocol step, free text for the manifest")
    record.add_argument("--json", action="store_true", help="print the manifest as JSON instead of the status line and summary")
    record.add_argument("--recorder-log-level", default="WARNING", help="log level of the recorder processes")
    record.set_defaults(run=_record)

    session.register(rooms)  # rig session run|resume|status, rig demo
    monitor.register(rooms)
    devices.register(rooms)
    batch.register(rooms)  # rig features, rig export
    analyze.register(rooms)

    cal = rooms.add_parser("calibrate", help="calibrate a participant (skeleton, audio levels, clap latency), or show a report",
                           description="rig calibrate --participant P01 | rig calibrate report P01")
    cal.add_argument("participant", nargs="?", help=argparse.SUPPRESS)
    cal.add_argument("report_id", nargs="?", help=argparse.SUPPRESS)
    cal.add_argument("--participant", dest="participant_opt", metavar="ID", help="the participant to calibrate")
    cal.add_argument("--asset", default="Performer1", help="the participant's skeleton asset in Motive (default Performer1)")
    cal.add_argument("--channel", type=int, default=1, help="the participant's headset input, 1-based column of the recording (default 1)")
    cal.add_argument("--version", type=int, help="report: a profile version (default: the newest)")
    cal.add_argument("--json", action="store_true", help="report: print the profile as JSON")
    cal.add_argument("--rom", choices=("full", "quick"), default="full",
                     help="the range-of-motion video: full (59 s, default) or quick (the same movements at three times the pace)")
    cal.add_argument("--yes", action="store_true", help="do not wait for Enter before each step")
    cal.add_argument("--config", metavar="rig.toml")
    cal.add_argument("--root", metavar="DIR")
    cal.add_argument("--recorder-log-level", default="WARNING")
    cal.set_defaults(run=_calibrate_entry)

    take = rooms.add_parser("take", help="a take on disk: info, verify, recover")
    take_commands = take.add_subparsers(dest="command", required=True)
    for name, text in (("info", "print a summary of a take"),
                       ("verify", "check take.json and every file against it; exit 0: ok, or usable with damaged records "
                                  "(listed); 1: failed; 2: not a take"),
                       ("recover", "after a crash: keep every complete record, mark recovered, finalize")):
        cmd = take_commands.add_parser(name, help=text)
        cmd.add_argument("path", metavar="PATH", help="the take directory")
        cmd.add_argument("--json", action="store_true", help="print JSON")
        if name == "recover":
            cmd.add_argument("--force", action="store_true",
                             help="re-finalize a take that finished, keeping every file that changed since as a warning")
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
