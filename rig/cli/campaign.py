"""``rig campaign run ROOT``: every take of a storage root processed on Dask distributed (:mod:`features.campaign`).

::

    rig campaign run /data/takes                                   # a LocalCluster of 2 workers on this machine
    rig campaign run /data/takes --scheduler tcp://10.0.0.5:8786   # a running Dask scheduler
    rig campaign run /data/takes --steps features,report --workers 8 --json

One task per take and step, outputs keyed by the take's manifest hash and the step's code
version: a rerun does only what changed. Prints a line per finished task (on a terminal, a
running count instead), then the totals and where the run's manifest is. Exit codes: 0 every
task done; 1 some failed (listed); 2 bad arguments, no takes, or a worker that cannot see them.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["register", "campaign_run"]


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig campaign run`` to the ``rig`` parser's commands."""
    campaign = commands.add_parser("campaign", help="a whole capture campaign on a Dask cluster, resumable")
    sub = campaign.add_subparsers(dest="subcommand", required=True)
    run = sub.add_parser("run", help="process every take of a storage root (only what changed since the last run)")
    run.add_argument("root", metavar="ROOT", help="the storage root: <ROOT>/<session>/<take>")
    run.add_argument("--scheduler", default="local", help="'local' (a LocalCluster here) or tcp://HOST:PORT")
    run.add_argument("--workers", type=int, default=2, help="workers of the local cluster (default 2)")
    run.add_argument(
        "--steps",
        default="features,export,report",
        help="a comma-separated subset of features,export,analyze,report (default features,export,report)",
    )
    run.add_argument("--retries", type=int, default=2, help="retries of a task whose worker is lost (default 2)")
    run.add_argument(
        "--path-map",
        action="append",
        default=[],
        metavar="CLIENT=WORKER",
        help="the takes are under WORKER on the workers where this machine has them under CLIENT (repeatable)",
    )
    run.add_argument("--json", action="store_true", help="print the run's summary as JSON")
    run.set_defaults(run=campaign_run)


def campaign_run(args: argparse.Namespace) -> int:
    """``rig campaign run ROOT``."""
    from features.campaign import CampaignError, run_campaign

    from .progress import progress_wanted

    steps = tuple(s.strip() for s in args.steps.split(",") if s.strip())
    path_map = {}
    for item in args.path_map:
        client, sep, worker = item.partition("=")
        if not sep or not client or not worker:
            print(f"rig campaign run: --path-map {item!r}: give CLIENT_PREFIX=WORKER_PREFIX", file=sys.stderr)
            return 2
        path_map[client] = worker
    live = progress_wanted(args.quiet)

    def progress(done: int, total: int, task: dict) -> None:
        if live:
            print(f"\rrig campaign: {done}/{total} task(s)", end="", file=sys.stderr, flush=True)
        elif not args.json:
            state = "done" if task["ok"] else f"FAILED: {task['error']}"
            print(f"{task['step']} {task['unit']}: {state} ({task.get('elapsed_s') or 0:.1f} s, {task.get('worker')})")

    try:
        result = run_campaign(
            args.root,
            scheduler=args.scheduler,
            workers=max(1, args.workers),
            steps=steps,
            retries=max(0, args.retries),
            path_map=path_map or None,
            on_progress=progress,
        )
    except CampaignError as exc:
        print(f"rig campaign run: {exc}", file=sys.stderr)
        return 2
    if live:
        print(file=sys.stderr)
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        for t in result["tasks"]:
            if not t["ok"]:
                print(f"  failed: {t['step']} {t['unit']}: {t['error']}")
        print(
            f"rig campaign: {result['ran']} task(s) run, {result['skipped']} up to date, {result['failed']} failed "
            f"in {result['elapsed_s']:.1f} s; manifest {result['manifest']}"
        )
    return 1 if result["failed"] else 0
