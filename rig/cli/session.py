"""``rig session run|resume|status`` and ``rig demo``: a capture session by its protocol.

::

    rig session run [PROTOCOL.toml] [--session S01] [--participants P01,P02] [--seed N] [--auto]
                    [--osc-cue HOST:PORT ...] [--osc-control HOST:PORT] [--config rig.toml] [--root DIR]
    rig session resume S01 [--auto] [...]
    rig session status S01 [--json]
    rig demo [--root DIR] [--session NAME]

``run`` walks the operator through the protocol (the shipped default without PROTOCOL):
each instruction is printed, and the operator answers on the terminal or from an OSC
tablet: Enter (or ``n``) = next, ``m TEXT`` = mark, ``s`` = skip, ``r`` = redo, ``a`` =
abort. ``--auto`` runs unattended: each take starts at once and stops at its target time.
``resume`` continues a session after a crash or an abort, exactly where it stopped.
``demo`` runs the shipped demo protocol on the simulated rig with ``--auto``: the
participants' audio and clap calibration, a short free conversation and a short retelling,
every take finalized, verified and handed off; then the summary, and the consumer side of
the hand-off: the session's takes caught up from the spool, their features
(``<root>/features/<session>/``) and exports (``<root>/export/<session>/``) written.

Exit codes: 0 the session finished and every take is ready; 1 it stopped early or a take is
not ready (the summary says which; ``resume`` continues); 2 bad arguments, a protocol or
config error, an unknown participant or a session that exists; 3 the storage root is held by
another coordinator.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from rig.store import InvalidNameError, validate_name

from .common import config_from_args, newest_profiles, running_rig, status_line, stop_on_sigterm, wait_ready

# The coordinator, the bus and the sessions load only when a command runs (``rig --help`` stays quick).

__all__ = ["register", "session_run", "session_resume", "session_status", "demo_command"]

_KEYS = {
    "": "next",
    "n": "next",
    "next": "next",
    "stop": "stop",
    "m": "mark",
    "mark": "mark",
    "s": "skip",
    "skip": "skip",
    "r": "redo",
    "redo": "redo",
    "a": "abort",
    "q": "abort",
    "abort": "abort",
}


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig session run|resume|status`` and ``rig demo`` to the ``rig`` parser's commands."""
    session = commands.add_parser("session", help="run a capture session by its protocol; resume it; show its state")
    subcommands = session.add_subparsers(dest="subcommand", required=True)
    run = subcommands.add_parser("run", help="run a session: calibration, free conversations, video retellings")
    run.add_argument("protocol", nargs="?", help="the protocol file (TOML; default: the shipped default session)")
    run.add_argument("--session", help="the session name (default: the protocol's)")
    run.add_argument("--participants", help="the two participants' ids, A then B (default: the protocol's)")
    run.add_argument("--seed", type=int, help="the topic draw's seed (default: the protocol's)")
    resume = subcommands.add_parser("resume", help="continue a session after a crash or an abort")
    resume.add_argument("session")
    for p in (run, resume):
        _config_options(p)
        p.add_argument("--auto", action="store_true", help="unattended: start each take at once, stop it at its target")
        p.add_argument(
            "--osc-cue", action="append", default=[], metavar="HOST:PORT", help="send OSC cues here too (repeatable)"
        )
        p.add_argument(
            "--osc-control", metavar="HOST:PORT", help="listen for OSC remote control here (default: [osc] control)"
        )
        p.add_argument("--json", action="store_true", help="print the summary as JSON")
    run.set_defaults(run=session_run)
    resume.set_defaults(run=session_resume)
    status = subcommands.add_parser("status", help="where a session is: units done and to do, its takes")
    status.add_argument("session")
    _config_options(status)
    status.add_argument("--json", action="store_true")
    status.set_defaults(run=session_status)

    demo = commands.add_parser("demo", help="a complete short session on the simulated rig (the README's main command)")
    _config_options(demo)
    demo.add_argument("--session", help="the session name (default: demo-YYYYMMDD-HHMMSS)")
    demo.add_argument(
        "--json", action="store_true", help="print one JSON object (summary, hand-off); the rest on stderr"
    )
    demo.set_defaults(run=demo_command)


def _config_options(p: argparse.ArgumentParser) -> None:
    """The options every session command takes: the configuration, the storage root, the recorders' log level."""
    p.add_argument("--config", help="rig.toml (default: the simulated rig)")
    p.add_argument("--root", help="the storage root (overrides the config's)")
    p.add_argument("--recorder-log-level", default="WARNING", help=argparse.SUPPRESS)


# ---------------------------------------------------------------------------- commands


def session_run(args: argparse.Namespace, emit=None) -> int:
    """``rig session run [PROTOCOL]``: a new session by its protocol (the shipped default without one).

    ``emit(summary)`` receives the session's summary instead of its being printed (``rig demo``).
    """
    from sessions.protocol import ProtocolError, load_protocol

    config = config_from_args(args, "rig session run")
    if config is None:
        return 2
    overrides: dict[str, Any] = {}
    try:
        if args.session:
            overrides["session"] = validate_name("session", args.session)
        if args.participants:
            ids = [p.strip() for p in args.participants.split(",")]
            if len(ids) != 2:
                raise ValueError(f"--participants: give two ids, A then B (got {args.participants!r})")
            overrides["participants"] = {
                "A": validate_name("participant", ids[0]),
                "B": validate_name("participant", ids[1]),
            }
        if args.seed is not None:
            overrides["seed"] = args.seed
        protocol = load_protocol(args.protocol, **overrides)
    except (ProtocolError, InvalidNameError, ValueError, OSError) as exc:
        print(f"rig session run: {exc}", file=sys.stderr)
        return 2
    problem = _refuse(config, protocol)
    if problem:
        print(f"rig session run: {problem}", file=sys.stderr)
        return 2
    text = Path(protocol.source).read_text(encoding="utf-8")

    def make(coordinator: Any, **kw: Any) -> Any:
        return _new_runner(coordinator, protocol, text, overrides, **kw)

    return _drive(args, config, "rig session run", make, emit)


def session_resume(args: argparse.Namespace) -> int:
    """``rig session resume SESSION``: continue a session where its journal says it stopped."""
    from sessions.journal import JournalError, JournalState, read_entries
    from sessions.runner import SessionError, SessionRunner

    config = config_from_args(args, "rig session resume")
    if config is None:
        return 2
    try:
        validate_name("session", args.session)
        journal = _journal_of(config, args.session)
        if JournalState.replay(read_entries(journal)).finished:
            # refused before the rig starts, as SessionRunner.resume would refuse it once the rig is up
            print(
                f"rig session resume: session {args.session} is finished ({journal}); nothing to resume",
                file=sys.stderr,
            )
            return 2
    except (InvalidNameError, JournalError) as exc:
        print(f"rig session resume: {exc}", file=sys.stderr)
        return 2

    def make(coordinator, **kw):
        try:
            return SessionRunner.resume(coordinator, args.session, **kw)
        except SessionError as exc:
            raise _Refused(str(exc)) from None

    return _drive(args, config, "rig session resume", make)


def session_status(args: argparse.Namespace) -> int:
    """``rig session status SESSION``: the units done and to do, and the takes, from the journal."""
    from sessions.journal import JournalError
    from sessions.runner import summarize

    config = config_from_args(args, "rig session status")
    if config is None:
        return 2
    try:
        validate_name("session", args.session)
        summary = summarize(_journal_of(config, args.session).parent)
    except (InvalidNameError, JournalError) as exc:
        print(f"rig session status: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary.to_json(), indent=2, default=str) if args.json else "\n".join(summary.lines()))
    return 0


def demo_command(args: argparse.Namespace) -> int:
    """``rig demo``: the demo protocol on the simulated rig, unattended, ending with the summary and the hand-off.

    With ``--json`` what it says goes to stderr and stdout is one JSON object: the session,
    its summary, the hand-off of every take and the exit code.
    """
    from sessions.protocol import DEMO_PROTOCOL

    config = config_from_args(args, "rig demo")
    if config is None:
        return 2
    if not config.uses_sim:
        print(
            "rig demo: the demo records from the simulated rig; this config names real devices (use rig session run)",
            file=sys.stderr,
        )
        return 2
    out = sys.stderr if args.json else sys.stdout
    session = args.session or "demo-" + _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    print(
        f"rig demo: a short session on the simulated rig: {session} under {config.storage.root}", file=out, flush=True
    )
    demo = argparse.Namespace(
        **{
            **vars(args),
            "protocol": str(DEMO_PROTOCOL),
            "session": session,
            "participants": None,
            "seed": None,
            "auto": True,
            "osc_cue": [],
            "osc_control": None,
        }
    )
    started = time.monotonic()
    report: dict[str, Any] = {"session": session, "path": str(Path(config.storage.root) / session)}

    def emit(summary: Any) -> None:
        report["summary"] = summary.to_json()
        print("\n".join(summary.lines()), file=out, flush=True)

    code = session_run(demo, emit)
    if code in (0, 1):
        report["handoff"] = _demo_handoff(config, session, out)
        if any("refused" in take for take in report["handoff"]):
            code = 1
        outcome = "done" if code == 0 else "finished with problems (see above)"
        print(
            f"rig demo: {outcome} in {time.monotonic() - started:.0f} s; the session is in {report['path']}", file=out
        )
    if args.json:
        report.update(exit_code=code, elapsed_s=round(time.monotonic() - started, 1))
        print(json.dumps(report, indent=2, default=str), flush=True)
    return code


# ---------------------------------------------------------------------------- driving a runner


class _Refused(Exception):
    pass


def _journal_of(config, session: str) -> Path:
    from sessions.journal import JOURNAL_FILE, JournalError

    path = Path(config.storage.root) / session / JOURNAL_FILE
    if not path.is_file():
        raise JournalError(f"no session {session!r} under {config.storage.root} ({path} does not exist)")
    return path


def _refuse(config, protocol) -> str | None:
    """Why the session must not start (an unknown participant, a session that exists), or None."""
    from calibration.profile import ProfileStore

    root = Path(config.storage.root)
    if (root / protocol.session).exists():
        return (
            f"session {protocol.session} already exists under {root}: `rig session resume {protocol.session}` "
            "continues it, or give another --session"
        )
    if not protocol.calibration.steps:
        store = ProfileStore(root)
        unknown = [p.id for p in protocol.participants if not store.versions(p.id)]
        if unknown:
            return (
                f"unknown participant(s) {', '.join(unknown)}: no calibration profile under {root / 'profiles'} "
                f"and the protocol does not calibrate; run `rig calibrate --participant {unknown[0]}` or use a "
                "protocol with [calibration] steps"
            )
    return None


def _new_runner(coordinator, protocol, text: str, overrides: dict, **kw):
    from sessions.runner import SessionRunner

    return SessionRunner(coordinator, protocol, protocol_text=text, overrides=overrides, **kw)


def _drive(args: argparse.Namespace, config, prog: str, make_runner, emit=None) -> int:
    """Run the session on the started rig; ``emit(summary)`` instead of printing it, when given."""
    from rig.coordinator import CoordinatorError, RootLockedError
    from sessions.osc import CueSender, OscError, RemoteControl, parse_osc_target

    signal.signal(signal.SIGTERM, stop_on_sigterm)
    try:
        cues = CueSender(list(config.osc.cues) + list(args.osc_cue))
        control_at = args.osc_control or config.osc.control
        if control_at:
            parse_osc_target(control_at)
    except (OscError, ValueError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    remote = None
    try:
        with running_rig(config, log_level=args.recorder_log_level) as coordinator:
            wait_ready(coordinator)
            cues.listeners.append(lambda address, a: coordinator.lsl_marker(" ".join(["cue", address, *map(str, a)])))
            say, tick = _operator_output(sys.stderr if args.json else sys.stdout)
            runner = make_runner(
                coordinator, say=say, tick=tick, auto=args.auto, simulated=config.cues_simulator, cues=cues
            )
            if control_at:
                host, port = parse_osc_target(control_at)
                remote = RemoteControl(
                    lambda name, a: _forward(runner, name, a),
                    host=host,
                    port=port,
                    allow_remote=config.osc.allow_remote,
                    allowed_senders=config.osc.allowed_senders,
                ).start()
                print(
                    f"{prog}: OSC remote control on {remote.address[0]}:{remote.address[1]} (/rig/next, /rig/mark, "
                    "/rig/stop, /rig/skip, /rig/redo, /rig/abort)",
                    file=sys.stderr if args.json else sys.stdout,
                    flush=True,
                )
            if not args.auto:
                _read_terminal(runner)
            summary = runner.run()
    except _Refused as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except RootLockedError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 1
    except (CoordinatorError, OSError, ValueError, RuntimeError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    finally:
        if remote is not None:
            remote.close()
        cues.close()
    _write_reports(summary, sys.stderr if args.json else sys.stdout)
    if emit is not None:
        emit(summary)
    else:
        print(
            json.dumps(summary.to_json(), indent=2, default=str) if args.json else "\n".join(summary.lines()),
            flush=True,
        )
    ok = summary.finished and all(row.state in ("ready", "recovered") for row in summary.takes)
    return 0 if ok else 1


def _write_reports(summary, out) -> None:
    """The session's take pages and index (rig report), after the run; a failure is said, never fatal."""
    from features.report import write_session_report

    from .report import report_dir_of

    session_dir = Path(summary.path)
    try:
        index = write_session_report(session_dir, report_dir_of(session_dir))
    except Exception as exc:
        print(f"reports of {session_dir}: not written: {type(exc).__name__}: {exc}", file=sys.stderr)
        return
    print(f"reports: {index}", file=out, flush=True)


def _forward(runner, name: str, args: tuple) -> None:
    runner.command(name, *args)


def _operator_output(out=None):
    out = out or sys.stdout
    tty = out.isatty()
    last = [0.0]

    def say(text: str) -> None:
        if tty:
            print("\r" + " " * 120 + "\r", end="", file=out)
        print(f"operator: {text}", file=out, flush=True)

    def tick(info: dict) -> None:
        now = time.monotonic()
        if not tty and now - last[0] < 5.0:
            return
        last[0] = now
        elapsed, target = info["elapsed_s"], info["target_s"]
        line = f"{info['unit']} {_mmss(elapsed)} of {_mmss(target)}"
        if info.get("status"):
            line += " | " + status_line(info["status"])
        print(f"\r{line[:160]:<160}" if tty else line, end="" if tty else "\n", file=out, flush=True)

    return say, tick


def _mmss(seconds: float) -> str:
    return f"{int(seconds // 60):02d}:{seconds % 60:04.1f}"


def _read_terminal(runner) -> None:
    """Operator keys from stdin, on a thread: Enter/n next, m TEXT mark, s skip, r redo, a abort."""

    def read() -> None:
        for line in sys.stdin:
            word, _, rest = line.strip().partition(" ")
            name = _KEYS.get(word.lower())
            if name is None:
                print(f"operator: {word!r}? Enter/n next, m TEXT mark, s skip, r redo, a abort", flush=True)
                continue
            runner.command(name, *([rest] if rest and name == "mark" else []))

    threading.Thread(target=read, name="rig.session.terminal", daemon=True).start()


def _demo_handoff(config, session: str, out) -> list[dict]:
    """The consumer side of the demo: catch up on the session's takes from the spool, then features and exports.

    Says what it did on ``out``; returns one entry per take (its outputs, or why it was refused).
    """
    from features.extract import extract_take
    from rig.export import export_take
    from rig.handoff import TakeConsumer
    from rig.take.aligned import TakeNotReadyError

    root = Path(config.storage.root)
    # the consumers' notes (frames at the take's edges outside the audio) go to features.json and
    # metadata.json; on the terminal they would bury the summary
    for name in ("features", "rig.export"):
        logging.getLogger(name).setLevel(logging.ERROR)
    # the calibration of this session: the skeletons of the BVHs and of the features' FK
    profiles = newest_profiles(root)
    done: list[dict] = []
    with TakeConsumer(root, name=f"demo-{session}") as consumer:
        entries = [e for e in consumer.pending() if (e.get("manifest") or {}).get("session") == session]
        print(
            f"hand-off: {len(entries)} take(s) ready (spooled in {root / 'spool'}, announced as take.ready on "
            f"{config.bus.handoff})",
            file=out,
        )
        for entry in entries:
            manifest = entry.get("manifest") or {}
            if str(manifest.get("protocol_step") or "").startswith("calibration"):
                consumer.ack(entry["name"])
                continue
            try:
                features = extract_take(
                    entry["take_path"], root / "features" / session, backend="auto", profiles=profiles
                )
                exported = export_take(entry["take_path"], root / "export" / session, overwrite=True, profiles=profiles)
            except (TakeNotReadyError, OSError, ValueError, KeyError) as exc:
                print(f"  {manifest.get('take')}: refused: {exc}", file=out)
                done.append({"take": manifest.get("take"), "refused": str(exc)})
                continue
            consumer.ack(entry["name"])
            print(_handed_off_line(manifest, features, exported), file=out)
            done.append(
                {
                    "take": manifest.get("take"),
                    "features": str(features["out"]),
                    "export": str(exported.get("out")),
                    "files": sorted(n for n in exported["files"] if not n.startswith("take_")),
                    "notes": len(features["warnings"]) + len(exported.get("warnings", [])),
                }
            )
    return done


def _handed_off_line(manifest: dict, features: dict, exported: dict) -> str:
    """What the demo says of one take it caught up on: its features and exports, and how many notes they left."""
    names = [n for n in exported["files"] if not n.startswith("take_")]  # the plain-name aliases
    seconds = max([(exported["files"][n].get("duration_s") or 0.0) for n in names if n.endswith(".bvh")] or [0.0])
    kinds = sorted({Path(f).name.split("-")[0] for f in features["files"] if f.endswith(".npz")})
    notes = len(features["warnings"]) + len(exported.get("warnings", []))
    line = (
        f"  {manifest.get('take')}: features ({', '.join(kinds)}) in {features['out']}; "
        f"exports ({', '.join(sorted(names))}, {seconds:.1f} s) in {exported.get('out')}"
    )
    return line + (f"; {notes} note(s) in features.json, metadata.json" if notes else "")
