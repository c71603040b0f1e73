"""``rig calibrate``: the calibration routine of one participant, and stored reports.

::

    rig calibrate --participant P01 [--asset Performer1] [--channel 1] [--rom full|quick] [--config rig.toml]
                  [--root DIR] [--yes]
    rig calibrate report P01 [--version N] [--root DIR] [--json]

The routine prompts the operator step by step (T-pose and the range-of-motion video, the
audio step, five claps), records one take per step in session ``calibration``, writes the
participant's profile (``<root>/profiles/P01/vNNNN.json``) and prints the report. Without
``--yes`` it waits for Enter before each step. On the simulated rig (``sim://`` devices, or
``[motive] simulator = true`` for a separately started ``rig sim``) the simulated participant
follows the prompts by itself (and the other one steps out of view). A step that fails is redone once
(asked first, unless ``--yes``). Exit codes: 0 profile written;
1 a step failed (the message says what to redo; no profile is written); 2 bad arguments.

``report`` is a subcommand of its own; the options it shares with the routine (``--config``,
``--root``, ``--version``, ``--json``) may come before or after it.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from typing import Any

from .common import config_from_args, running_rig, stop_on_sigterm, wait_ready

# Calibration and the coordinator load only when a command runs (``rig --help`` stays quick).

__all__ = ["register", "calibrate_command", "report_command"]


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig calibrate`` and its ``report`` subcommand to the ``rig`` parser's commands."""
    cal = commands.add_parser(
        "calibrate",
        help="calibrate a participant (skeleton, audio levels, clap latency), or show a report",
        description="rig calibrate --participant P01 | rig calibrate report P01",
    )
    cal.add_argument("--participant", metavar="ID", help="the participant to calibrate")
    cal.add_argument(
        "--asset", default="Performer1", help="the participant's skeleton asset in Motive (default Performer1)"
    )
    cal.add_argument(
        "--channel",
        type=int,
        default=1,
        help="the participant's headset input, 1-based column of the recording (default 1)",
    )
    cal.add_argument("--version", type=int, help="report: a profile version (default: the newest)")
    cal.add_argument("--json", action="store_true", help="report: print the profile as JSON")
    cal.add_argument(
        "--rom",
        choices=("full", "quick"),
        default="full",
        help="the range-of-motion video: full (59 s, default) or quick (the same movements at three times the pace)",
    )
    cal.add_argument("--yes", action="store_true", help="do not wait for Enter before each step")
    cal.add_argument("--config", metavar="rig.toml")
    cal.add_argument("--root", metavar="DIR")
    cal.add_argument("--recorder-log-level", default="WARNING")
    cal.set_defaults(run=calibrate_command)

    subcommands = cal.add_subparsers(dest="subcommand")
    report = subcommands.add_parser(
        "report",
        help="show a participant's stored profile",
        description="rig calibrate report P01 [--version N] [--root DIR] [--json]",
    )
    report.add_argument("participant", nargs="?", metavar="ID", help="the participant")
    # SUPPRESS: given before ``report``, the calibrate parser's value stands
    report.add_argument(
        "--version", type=int, default=argparse.SUPPRESS, help="a profile version (default: the newest)"
    )
    report.add_argument("--json", action="store_true", default=argparse.SUPPRESS, help="print the profile as JSON")
    report.add_argument("--config", metavar="rig.toml", default=argparse.SUPPRESS)
    report.add_argument("--root", metavar="DIR", default=argparse.SUPPRESS)
    report.set_defaults(run=report_command)


def _other_performer(args: argparse.Namespace, config: Any) -> tuple[str | None, int | None]:
    """The other simulated performer's asset and headset column (it steps out of view), or ``(None, None)``."""
    other = {"Performer1": "Performer2", "Performer2": "Performer1"}.get(args.asset) if config.cues_simulator else None
    channel = args.channel - 1
    if other is None or channel not in (0, 1):
        return other, None
    return other, 1 - channel


def _run_routine(args: argparse.Namespace, config: Any) -> Any:
    """Start the rig, run the routine with the operator's prompts, return its result."""
    from calibration.profile import ProfileStore
    from calibration.routine import CalibrationFailed, CalibrationRoutine, calibration_steps

    def prompt(text: str) -> None:
        print(f"operator: {text}", flush=True)

    def confirm(text: str) -> None:
        input(f"next: {text}\n  press Enter when ready ")

    def redo(failure: CalibrationFailed) -> bool:
        answer = input(f"{failure}\n  redo this step now? [Y/n] ").strip().lower()
        return answer in ("", "y", "yes")

    store = ProfileStore(config.storage.root)
    with running_rig(config, log_level=args.recorder_log_level) as coordinator:
        wait_ready(coordinator)
        interactive = not (args.yes or config.uses_sim)
        other, other_channel = _other_performer(args, config)
        routine = CalibrationRoutine(
            coordinator,
            args.participant,
            asset=args.asset,
            channel=args.channel - 1,
            store=store,
            other_asset=other,
            other_channel=other_channel,
            prompt=prompt,
            confirm=confirm if interactive else None,
            redo=redo if interactive else None,
            simulated=config.cues_simulator,
            steps=calibration_steps(rom=args.rom),
        )
        return routine.run()


def calibrate_command(args: argparse.Namespace) -> int:
    """``rig calibrate --participant ID``: the routine; exit 0 profile written, 1 a step failed, 2 bad arguments."""
    if args.participant is None:
        print("rig calibrate: give --participant ID (or: rig calibrate report ID)", file=sys.stderr)
        return 2
    from calibration.routine import CalibrationFailed
    from rig.coordinator import CoordinatorError, RootLockedError

    config = config_from_args(args, "rig calibrate")
    if config is None:
        return 2
    signal.signal(signal.SIGTERM, stop_on_sigterm)
    try:
        result = _run_routine(args, config)
    except CalibrationFailed as exc:
        print(f"rig calibrate: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rig calibrate: interrupted; no profile written", file=sys.stderr)
        return 1
    except RootLockedError as exc:
        print(f"rig calibrate: {exc}", file=sys.stderr)
        return 3
    except (CoordinatorError, OSError, ValueError) as exc:
        print(f"rig calibrate: {exc}", file=sys.stderr)
        return 1
    print("\n".join(result.report_lines()))
    print(f"profile written: {result.path}")
    return 0


def report_command(args: argparse.Namespace) -> int:
    """``rig calibrate report ID``: a stored profile's report (or JSON); exit 2 when there is none."""
    if not args.participant:
        print("rig calibrate report: give the participant: rig calibrate report P01", file=sys.stderr)
        return 2
    from calibration.profile import ProfileError, ProfileStore
    from calibration.routine import report_lines

    config = config_from_args(args, "rig calibrate report")
    if config is None:
        return 2
    try:
        profile = ProfileStore(config.storage.root).load(args.participant, args.version)
    except (ProfileError, ValueError) as exc:
        print(f"rig calibrate report: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(profile.to_json(), indent=2))
    else:
        print("\n".join(report_lines(profile)))
    return 0
