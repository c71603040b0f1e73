"""``rig calibrate``: the calibration routine of one participant, and stored reports.

::

    rig calibrate --participant P01 [--asset Performer1] [--channel 1] [--rom full|quick] [--config rig.toml] [--root DIR] [--yes]
    rig calibrate report P01 [--version N] [--root DIR] [--json]

The routine prompts the operator step by step (T-pose and the range-of-motion video, the
audio step, five claps), records one take per step in session ``calibration``, writes the
participant's profile (``<root>/profiles/P01/vNNNN.json``) and prints the report. Without
``--yes`` it waits for Enter before each step. On the simulated rig (``sim://`` devices, or
``[motive] simulator = true`` for a separately started ``rig sim``) the simulated participant
follows the prompts by itself (and the other one steps out of view). A step that fails is redone once
(asked first, unless ``--yes``). Exit codes: 0 profile written;
1 a step failed (the message says what to redo; no profile is written); 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys

from calibration.profile import ProfileError, ProfileStore
from calibration.routine import CalibrationFailed, CalibrationRoutine, calibration_steps, report_lines
from rig.coordinator import CoordinatorError, RootLockedError

from .record import _load, _stop_on_sigterm, _wait_ready, running_rig

__all__ = ["calibrate_command", "report_command"]


def calibrate_command(args: argparse.Namespace) -> int:
    config = _load(args, "rig calibrate")
    if config is None:
        return 2
    channel = args.channel - 1
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    store = ProfileStore(config.storage.root)

    def prompt(text: str) -> None:
        print(f"operator: {text}", flush=True)

    def confirm(text: str) -> None:
        input(f"next: {text}\n  press Enter when ready ")

    def redo(failure: CalibrationFailed) -> bool:
        answer = input(f"{failure}\n  redo this step now? [Y/n] ").strip().lower()
        return answer in ("", "y", "yes")

    try:
        with running_rig(config, log_level=args.recorder_log_level) as coordinator:
            _wait_ready(coordinator)
            interactive = not (args.yes or config.uses_sim)
            other = {"Performer1": "Performer2", "Performer2": "Performer1"}.get(args.asset) if config.cues_simulator else None
            routine = CalibrationRoutine(coordinator, args.participant, asset=args.asset, channel=channel, store=store,
                                         other_asset=other, other_channel=None if other is None else 1 - channel if channel in (0, 1) else None,
                                         prompt=prompt, confirm=confirm if interactive else None,
                                         redo=redo if interactive else None, simulated=config.cues_simulator,
                                         steps=calibration_steps(rom=getattr(args, "rom", "full")))  # fmt: skip
            result = routine.run()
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
    config = _load(args, "rig calibrate report")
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
