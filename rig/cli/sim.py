"""``rig sim``: the simulated rig in the foreground."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time

from rig.devices.url import LTC_RATES

from .common import stop_on_sigterm

__all__ = ["register", "sim_run", "describe_endpoints", "SIM_NICE"]

_LTC_HELP = (
    f"SMPTE LTC at this rate ({', '.join(LTC_RATES)}) on audio input 4, and as Motive's timecode "
    '(input 3 instead of the pulse: --options \'{"ltc_channel": 3, "sync_channel": false}\')'
)


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig sim`` to the ``rig`` parser's commands."""
    sim = commands.add_parser("sim", help="run the simulated rig (Motive, performers, headsets, pulse box)")
    sim.add_argument("--natnet-version", default="4.1", help="3.0, 3.1, 4.0, 4.1 or 4.2 (default 4.1)")
    sim.add_argument("--fps", type=float, default=90.0, help="mocap frame rate, 30..360 (default 90)")
    mode = sim.add_mutually_exclusive_group()
    mode.add_argument("--unicast", dest="mode", action="store_const", const="unicast")
    mode.add_argument("--multicast", dest="mode", action="store_const", const="multicast")
    sim.add_argument(
        "--audio",
        choices=("jack", "inproc", "none"),
        default="jack",
        help="jack: a JACK server (dummy driver) that PortAudio records from; inproc/none: no real audio",
    )
    sim.add_argument("--sample-rate", type=int, choices=(48_000, 44_100), default=48_000)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument(
        "--faults", metavar="SPEC", help="e.g. loss=0.05,burst=0.01:20,jitter=2ms,restart@600 (see rig.sim.faults)"
    )
    sim.add_argument("--truth", metavar="DIR", help="write the ground truth here (a new or empty directory)")
    sim.add_argument("--duration", type=float, help="stop after this many seconds")
    sim.add_argument("--json", action="store_true", help="print the ready line's endpoints as JSON")
    sim.add_argument("--command-port", type=int, default=1510)
    sim.add_argument("--data-port", type=int, default=1511)
    sim.add_argument("--jack-server", default="rig-sim", help="name of the JACK server to start or join")
    sim.add_argument("--pulse-link", metavar="PATH", help="a stable symlink to the pulse box's pseudo-terminal")
    sim.add_argument("--no-pulse-box", action="store_true")
    sim.add_argument("--ltc", choices=LTC_RATES, metavar="RATE", help=_LTC_HELP)
    sim.add_argument("--options", metavar="JSON", help="simulator settings as a JSON object (override the flags)")
    sim.add_argument(
        "--exit-with-parent", action="store_true", help="stop when the process that started this one is gone"
    )
    sim.set_defaults(run=sim_run, mode="multicast")


def describe_endpoints(endpoints: dict) -> str:
    """The ready line ``rig sim`` prints: ``ready natnet ...; jack server ...; pulse box ...``."""
    natnet = endpoints["natnet"]
    parts = [
        f"natnet {natnet['address']}:{natnet['command_port']} (data {natnet['data_port']}"
        + (f", multicast {natnet['multicast_group']})" if natnet["multicast"] else ", unicast)")
        + f" NatNet {natnet['natnet_version']} {natnet['fps']:g} fps"
    ]
    if "jack" in endpoints:
        jack = endpoints["jack"]
        parts.append(f"jack server {jack['server']} ports {','.join(jack['ports'])}")
    elif "audio" in endpoints:
        parts.append(f"audio {endpoints['audio']}")
    if endpoints.get("ltc"):
        ltc = endpoints["ltc"]
        parts.append(f"LTC {ltc['rate']} fps from {ltc['start']} on input {ltc['channel']}")
    if "pulse_box" in endpoints:
        parts.append(f"pulse box {endpoints['pulse_box']['path']}")
    if "truth" in endpoints:
        parts.append(f"truth {endpoints['truth']}")
    return "ready " + "; ".join(parts)


def _options(text: str) -> dict:
    """``--options '{"fps": 120, ...}'``: SimConfig fields as a JSON object (how ``rig record`` passes ``[sim]``)."""
    try:
        options = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--options is not JSON: {exc}") from None
    if not isinstance(options, dict):
        raise ValueError("--options must be a JSON object of simulator settings")
    return options


#: The simulated rig stands in for hardware (Motive's cameras, the audio interface, the pulse
#: box), which no other program on the host can hold up: it runs before ordinary programs, as
#: the recorders do (``rig.recorders.process.NICENESS``), where the system allows it.
SIM_NICE = -10


def sim_run(args: argparse.Namespace) -> int:
    """Run the simulated rig in the foreground until Ctrl-C or --duration."""
    from rig.recorders.process import raise_priority
    from rig.sim.faults import FaultSpecError
    from rig.sim.rig import SimConfig, SimRig

    raise_priority(SIM_NICE)  # before any thread starts: its threads inherit it

    try:
        options = dict(
            natnet_version=args.natnet_version,
            fps=args.fps,
            multicast=args.mode != "unicast",
            audio=args.audio,
            sample_rate=args.sample_rate,
            seed=args.seed,
            faults=args.faults or "",
            truth=args.truth,
            command_port=args.command_port,
            data_port=args.data_port,
            jack_server=args.jack_server,
            pulse_box=not args.no_pulse_box,
            pulse_link=args.pulse_link,
            ltc=args.ltc,
        )
        if args.options:
            options.update(_options(args.options))
        rig = SimRig(SimConfig(**options))
    except (ValueError, TypeError, FaultSpecError) as exc:
        print(f"rig sim: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, stop_on_sigterm)
    # The simulator's real-time threads (the JACK callback, the NatNet sender) wait for the GIL while
    # its render thread works: a short switch interval keeps that wait well under a millisecond.
    sys.setswitchinterval(2e-4)
    try:
        rig.start()
    except (OSError, RuntimeError, FileExistsError) as exc:
        print(f"rig sim: cannot start: {exc}", file=sys.stderr)
        return 1
    try:
        endpoints = rig.endpoints()
        print("ready " + json.dumps(endpoints) if args.json else describe_endpoints(endpoints), flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        parent = os.getppid()
        while deadline is None or time.monotonic() < deadline:
            if args.exit_with_parent and os.getppid() != parent:
                break  # whoever started us is gone (even by kill -9): no orphaned devices
            time.sleep(0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        rig.stop()
    return 0
