"""``rig campaign run|follow ROOT``: a storage root's takes processed on Dask distributed (:mod:`features.campaign`).

::

    rig campaign run /data/takes                                   # a LocalCluster of 2 workers on this machine
    rig campaign run /data/takes --scheduler tcp://10.0.0.5:8786   # a running Dask scheduler
    rig campaign run /data/takes --steps features,report --workers 8 --json
    rig campaign follow /data/takes --config rig.toml --scheduler tcp://10.0.0.5:8786   # each take as it is ready

``run``: one task per take and step, outputs keyed by the take's manifest hash, the step's
code version and the calibration profiles: a rerun does only what changed. ``follow``: the
rig's hand-off (the spool's backlog, then each ``take.ready`` on ``[bus] handoff`` of
``--config``, with CURVE when it is not on this host) submitted take by take, each spool entry
acknowledged when its tasks have finished; it runs until Ctrl-C / SIGTERM (or ``--idle-exit``).

Both print a line per finished task (on a terminal, a running count instead), the scheduler
and its dashboard link when it has one, then the totals and where the run's manifest is.
Exit codes: 0 every task done; 1 some failed (listed); 2 bad arguments, no takes, no
scheduler, or a worker that cannot see them.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

from .common import bus_client_curve, config_from_args

__all__ = ["register", "campaign_run", "campaign_follow"]


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig campaign run`` and ``rig campaign follow`` to the ``rig`` parser's commands."""
    campaign = commands.add_parser("campaign", help="a whole capture campaign on a Dask cluster, resumable")
    sub = campaign.add_subparsers(dest="subcommand", required=True)
    run = sub.add_parser("run", help="process every take of a storage root (only what changed since the last run)")
    _common_arguments(run, "features,export,report", "features,export,analyze,report")
    run.set_defaults(run=campaign_run)
    follow = sub.add_parser("follow", help="process each take as the rig hands it off (until Ctrl-C)")
    _common_arguments(follow, "features,export,report", "features,export,report")
    follow.add_argument("--config", metavar="rig.toml", help="the rig configuration, for [bus] handoff and its keys")
    follow.add_argument("--endpoint", help="the hand-off endpoint (default: [bus] handoff of --config)")
    follow.add_argument(
        "--no-live", action="store_true", help="no subscription: only the spool, listed every --rescan seconds"
    )
    follow.add_argument("--rescan", type=float, default=5.0, help="seconds between listings of the spool (default 5)")
    follow.add_argument(
        "--idle-exit", type=float, metavar="SECONDS", help="end once nothing has been in flight or new for SECONDS"
    )
    follow.set_defaults(run=campaign_follow)


def _common_arguments(p: argparse.ArgumentParser, default_steps: str, choices: str) -> None:
    p.add_argument("root", metavar="ROOT", help="the storage root: <ROOT>/<session>/<take>")
    p.add_argument("--scheduler", default="local", help="'local' (a LocalCluster here) or tcp://HOST:PORT")
    p.add_argument("--workers", type=int, default=2, help="workers of the local cluster (default 2)")
    p.add_argument(
        "--steps", default=default_steps, help=f"a comma-separated subset of {choices} (default {default_steps})"
    )
    p.add_argument("--retries", type=int, default=2, help="retries of a task whose worker is lost (default 2)")
    p.add_argument(
        "--path-map",
        action="append",
        default=[],
        metavar="CLIENT=WORKER",
        help="the takes are under WORKER on the workers where this machine has them under CLIENT (repeatable)",
    )
    p.add_argument("--json", action="store_true", help="print the run's summary as JSON")


def _options(args: argparse.Namespace, prog: str) -> dict[str, Any] | None:
    """The keyword arguments both commands pass on; None (after saying why) when one is malformed."""
    path_map = {}
    for item in args.path_map:
        client, sep, worker = item.partition("=")
        if not sep or not client or not worker:
            print(f"{prog}: --path-map {item!r}: give CLIENT_PREFIX=WORKER_PREFIX", file=sys.stderr)
            return None
        path_map[client] = worker
    return {
        "scheduler": args.scheduler,
        "workers": max(1, args.workers),
        "steps": tuple(s.strip() for s in args.steps.split(",") if s.strip()),
        "retries": max(0, args.retries),
        "path_map": path_map or None,
    }


class _Reporter:
    """What the commands print as the work goes: the cluster at the start, then each task (or a count)."""

    def __init__(self, args: argparse.Namespace, prog: str) -> None:
        from .progress import progress_wanted

        self.prog, self.json = prog, args.json
        self.live = progress_wanted(args.quiet)

    def start(self, info: dict[str, Any]) -> None:
        if self.json and not self.live:
            return
        where = f"{info['scheduler']} ({info['workers']} worker(s), {info.get('threads', 0)} thread(s))"
        extra = f"; dashboard {info['dashboard']}" if info.get("dashboard") else ""
        what = f"{info['tasks']} task(s) on {where}" if "tasks" in info else f"following the hand-off into {where}"
        print(f"{self.prog}: {what}{extra}", file=sys.stderr, flush=True)

    def progress(self, done: int, total: int, task: dict) -> None:
        if self.live:
            print(f"\r{self.prog}: {done}/{total} task(s)", end="", file=sys.stderr, flush=True)
        elif not self.json:
            state = "done" if task["ok"] else f"FAILED: {task['error']}"
            elapsed = task.get("elapsed_s") or 0
            print(f"{task['step']} {task['unit']}: {state} ({elapsed:.1f} s, {task.get('worker')})", flush=True)

    def take(self, line: dict) -> None:
        if self.live:
            print(file=sys.stderr)
        if not self.json:
            note = f" ({line['note']})" if line.get("note") else ""
            print(f"take {line['name']}: {line['state']}, {line['ran']} task(s) run, {line['failed']} failed{note}")

    def end(self, result: dict[str, Any]) -> int:
        if self.live:
            print(file=sys.stderr)
        if self.json:
            print(json.dumps(result, indent=2, default=str))
        else:
            for t in result["tasks"]:
                if not t["ok"]:
                    print(f"  failed: {t['step']} {t['unit']}: {t['error']}")
            print(
                f"{self.prog}: {result['ran']} task(s) run, {result['skipped']} up to date, {result['failed']} failed "
                f"in {result['elapsed_s']:.1f} s; manifest {result['manifest']}"
            )
        return 1 if result["failed"] else 0


def campaign_run(args: argparse.Namespace) -> int:
    """``rig campaign run ROOT``."""
    from features.campaign import CampaignError, run_campaign

    prog = "rig campaign run"
    options = _options(args, prog)
    if options is None:
        return 2
    report = _Reporter(args, prog)
    try:
        result = run_campaign(args.root, **options, on_progress=report.progress, on_start=report.start)
    except CampaignError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    return report.end(result)


def campaign_follow(args: argparse.Namespace) -> int:
    """``rig campaign follow ROOT``: until Ctrl-C / SIGTERM, or ``--idle-exit``."""
    from features.campaign import CampaignError
    from features.campaign_follow import follow_campaign

    prog = "rig campaign follow"
    options = _options(args, prog)
    config = config_from_args(args, prog) if options is not None else None
    if config is None:
        return 2
    endpoint = None if args.no_live else (args.endpoint or config.bus.handoff)
    try:
        curve = bus_client_curve(config, endpoint) if endpoint else None
    except ValueError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    report = _Reporter(args, prog)
    try:
        result = follow_campaign(
            args.root,
            endpoint=endpoint,
            curve=curve,
            stop=stop,
            idle_exit_s=args.idle_exit,
            rescan_s=max(0.2, args.rescan),
            on_start=report.start,
            on_progress=report.progress,
            on_take=report.take,
            **options,
        )
    except CampaignError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    return report.end(result)
