"""``rig sim``: the simulated rig in the foreground."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time


def _describe(endpoints: dict) -> str:
    natnet = endpoints["natnet"]
    parts = [f"natnet {natnet['address']}:{natnet['command_port']} (data {natnet['data_port']}"
             + (f", multicast {natnet['multicast_group']})" if natnet["multicast"] else ", unicast)")
             + f" NatNet {natnet['natnet_version']} {natnet['fps']:g} fps"]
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


def _stop_on_sigterm(_signum, _frame):
    raise KeyboardInterrupt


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
            natnet_version=args.natnet_version, fps=args.fps, multicast=args.mode != "unicast", audio=args.audio,
            sample_rate=args.sample_rate, seed=args.seed, faults=args.faults or "", truth=args.truth,
            command_port=args.command_port, data_port=args.data_port, jack_server=args.jack_server,
            pulse_box=not args.no_pulse_box, pulse_link=args.pulse_link, ltc=args.ltc,
        )  # fmt: skip
        if args.options:
            options.update(_options(args.options))
        rig = SimRig(SimConfig(**options))
    except (ValueError, TypeError, FaultSpecError) as exc:
        print(f"rig sim: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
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
        print("ready " + json.dumps(endpoints) if args.json else _describe(endpoints), flush=True)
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
