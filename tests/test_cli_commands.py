"""The ``rig`` command's shape: one module per command, ``rig calibrate report`` a subcommand, a quick start."""

from __future__ import annotations

import argparse
import ast
import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from calibration.profile import ParticipantProfile, ProfileStore
from rig.cli import COMMAND_MODULES, build_parser, calibrate, main, settle_global_options

CLI_DIR = Path(__file__).resolve().parents[1] / "rig" / "cli"

#: What ``rig --help`` must not load: each command loads its heavy parts in its handler.
HEAVY_MODULES = (
    "numpy", "scipy", "soundfile", "zmq", "rig.natnet", "rig.coordinator", "rig.recorders", "calibration",
    "features", "sessions",
)


def test_every_command_module_registers_its_commands_and_handlers():
    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "command")
    names = set(commands.choices)
    assert {"natnet", "sim", "record", "session", "demo", "monitor", "devices", "features", "export", "analyze", "report", "campaign",
            "calibrate", "take"} == names
    for module in COMMAND_MODULES:
        assert callable(module.register), module.__name__
    for name, sub in commands.choices.items():
        run = sub.get_default("run")
        nested = [a for a in sub._actions if a.dest == "subcommand"]
        assert run is not None or nested, name  # a handler, or subcommands that have one


def test_no_cli_module_imports_a_private_name():
    for path in sorted(CLI_DIR.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{path.name} imports {private} from {node.module}"


def test_calibrate_report_is_a_subcommand_and_shares_the_options_on_either_side():
    parser = build_parser()
    args = parser.parse_args(["calibrate", "report", "P01", "--version", "2", "--json", "--root", "/r"])
    assert args.run is calibrate.report_command
    assert (args.participant, args.version, args.json, args.root) == ("P01", 2, True, "/r")
    args = parser.parse_args(["calibrate", "--root", "/r", "--version", "3", "--json", "report", "P02"])
    assert args.run is calibrate.report_command
    assert (args.participant, args.version, args.json, args.root) == ("P02", 3, True, "/r")
    args = parser.parse_args(["calibrate", "--participant", "P01", "--rom", "quick", "--yes"])
    assert args.run is calibrate.calibrate_command
    assert (args.participant, args.rom, args.yes, args.asset, args.channel) == ("P01", "quick", True, "Performer1", 1)


def test_calibrate_without_a_participant_says_how(capsys):
    assert main(["calibrate"]) == 2
    assert "rig calibrate: give --participant ID (or: rig calibrate report ID)" in capsys.readouterr().err
    assert main(["calibrate", "report"]) == 2
    assert "rig calibrate report: give the participant: rig calibrate report P01" in capsys.readouterr().err


def test_calibrate_report_prints_a_stored_profile(tmp_path, capsys):
    ProfileStore(tmp_path).save(ParticipantProfile.new("P01", notes="made by the test"))
    assert main(["calibrate", "report", "P01", "--root", str(tmp_path), "--json"]) == 0
    profile = json.loads(capsys.readouterr().out)
    assert (profile["participant"], profile["version"], profile["notes"]) == ("P01", 1, "made by the test")
    assert main(["calibrate", "--root", str(tmp_path), "report", "P01"]) == 0
    assert capsys.readouterr().out.startswith("participant P01: profile v1 ")
    assert main(["calibrate", "report", "P01", "--root", str(tmp_path), "--version", "4"]) == 2
    assert "rig calibrate report: participant 'P01' has no profile version 4 (has 1)" in capsys.readouterr().err
    assert main(["calibrate", "report", "P02", "--root", str(tmp_path)]) == 2
    assert "rig calibrate report: no calibration profile for participant 'P02'" in capsys.readouterr().err


def test_take_without_a_subcommand_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["take"])
    assert exit_.value.code == 2
    assert "rig take: error: the following arguments are required: subcommand" in capsys.readouterr().err


def test_help_loads_no_heavy_module():
    code = ("import contextlib, io, sys\n"
            "from rig.cli import main\n"
            "for argv in ([], ['calibrate'], ['calibrate', 'report'], ['session', 'run'], ['take', 'info'], ['sim']):\n"
            "    with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
            "        main([*argv, '--help'])\n"
            f"print([m for m in {HEAVY_MODULES!r} if m in sys.modules])\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_rig_version_names_the_program_and_its_version(capsys):
    import rig

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"rig (talking-hands-rig) {rig.__version__}, Python ")
    # a subcommand's own --version (the NatNet version to decode with) is untouched
    args = build_parser().parse_args(["natnet", "decode", "--version", "4.1", "x.bin"])
    assert str(args.version) == "4.1"


@pytest.mark.parametrize(
    "argv, level, quiet",
    [
        (["take", "info", "X"], logging.WARNING, 0),
        (["-v", "take", "info", "X"], logging.INFO, 0),
        (["take", "info", "X", "-v"], logging.INFO, 0),
        (["-v", "take", "info", "X", "-v"], logging.DEBUG, 0),
        (["take", "-v", "info", "X"], logging.INFO, 0),
        (["-q", "take", "info", "X"], logging.ERROR, 1),
        (["take", "info", "X", "-qq"], logging.CRITICAL, 2),
        (["-vv", "take", "info", "X", "--log-level", "error"], logging.ERROR, 0),
        (["--log-level", "INFO", "export", "S", "-q"], logging.INFO, 1),
    ],
)
def test_global_options_before_or_after_the_command(argv, level, quiet):
    parser = build_parser()
    args = settle_global_options(parser, parser.parse_args(argv))
    assert (args.log_level, args.quiet) == (level, quiet)


def test_json_before_the_command_is_the_commands_json():
    parser = build_parser()
    for argv in (["--json", "take", "info", "X"], ["take", "info", "X", "--json"], ["--json", "natnet", "listen"],
                 ["--json", "demo"], ["--json", "devices"], ["--json", "session", "status", "S"]):
        assert settle_global_options(parser, parser.parse_args(argv)).json is True, argv
    assert settle_global_options(parser, parser.parse_args(["take", "info", "X"])).json is False


def test_every_command_reports_as_json_too():
    """Each command that reports has --json, so ``rig --json CMD`` is never refused."""
    def leaves(p, path):
        sub = next((a for a in p._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None:
            yield path, p
            return
        for name, child in sub.choices.items():
            yield from leaves(child, [*path, name])

    for path, leaf in leaves(build_parser(), []):
        assert any("--json" in a.option_strings for a in leaf._actions), " ".join(path)


def test_a_bad_log_level_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as done:
        main(["take", "info", "X", "--log-level", "loud"])
    assert done.value.code == 2
    assert "'loud' is not a log level" in capsys.readouterr().err
