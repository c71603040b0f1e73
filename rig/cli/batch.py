"""``rig features`` and ``rig export``: every ready take of a session folder, in parallel across cores.

::

    rig features takes/S01 [--jobs N] [--backend auto|numpy|opensmile] [--out DIR] [--include-calibration]
    rig export takes/S01 [--formats bvh,wav,xdf] [--sample-rate 44100] [--subtype PCM_16|PCM_24|FLOAT]
               [--euler continuous|wrapped] [--jobs N] [--out DIR] [--include-calibration]

Each take is one job in a process pool (``--jobs``, default: the number of cores), with a
progress bar on stderr when it is a terminal (takes done, and the stage each running take
is at; none with ``-q``). The workers' warnings are printed once, with their take's result.
Outputs go to ``<root>/features/<session>/<take>/`` and
``<root>/export/<session>/<take>/`` (``--out`` replaces ``<root>/features`` or
``<root>/export``); the takes themselves are never written to. The participants' newest
calibration profiles (``<root>/profiles``) are used where they exist. Calibration takes are
left out unless ``--include-calibration``.

A take that is not ready, or fails verification, is refused with the reason and the others
go on; a take without audio gets its motion outputs and a warning. Exit codes: 0 every take
done; 1 some were refused or failed (listed); 2 bad arguments or no session there.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import ExitStack
from multiprocessing import Manager
from pathlib import Path
from typing import Any, Callable

from rig.store.layout import MANIFEST

from .common import newest_profiles, session_takes
from .progress import Progress

__all__ = ["register", "features_command", "export_command"]


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig features`` and ``rig export`` to the ``rig`` parser's commands."""
    features = commands.add_parser(
        "features", help="acoustic and motion features and synthesis-ready data for a session's takes"
    )
    features.add_argument(
        "--backend",
        choices=("auto", "numpy", "opensmile"),
        default="auto",
        help="acoustic features: openSMILE's eGeMAPSv02 (auto: when installed) or the numpy path",
    )
    export = commands.add_parser(
        "export", help="BVH, WAV and XDF exports and the metadata sidecar for a session's takes"
    )
    export.add_argument(
        "--formats", default="bvh,wav,xdf", help="a comma-separated subset of bvh,wav,xdf (default all)"
    )
    export.add_argument("--sample-rate", type=int, help="resample the WAVs (e.g. 44100: 490 samples per 90 fps frame)")
    export.add_argument(
        "--subtype",
        choices=("PCM_16", "PCM_24", "FLOAT"),
        default="PCM_24",
        help="the WAVs' samples (default PCM_24, the recording's own; PCM_16 as GENEA's tools read)",
    )
    export.add_argument(
        "--euler",
        choices=("continuous", "wrapped"),
        default="continuous",
        help="the BVH rotation channels: continuous across frames (default) or wrapped at ±180° as the TWH files are",
    )
    for p, run in ((features, features_command), (export, export_command)):
        p.add_argument("session_dir", metavar="SESSION_DIR", help="a session folder: <root>/<session>")
        p.add_argument(
            "--jobs", type=int, default=os.cpu_count() or 1, help="takes processed at once (default: the cores)"
        )
        p.add_argument("--out", help="the output folder (default: <root>/features or <root>/export)")
        p.add_argument("--include-calibration", action="store_true", help="also the calibration takes")
        p.add_argument("--json", action="store_true", help="print the results as JSON")
        p.set_defaults(run=run)


def _features_job(take: str, out: str, backend: str, profiles: dict, stages: Any = None) -> dict:
    from features.extract import extract_take

    return extract_take(take, out, backend=backend, profiles=profiles, on_stage=_stage_sender(stages, take))


def _export_job(take: str, out: str, formats: tuple[str, ...], options: dict, profiles: dict, stages: Any = None) -> dict:
    """One take's exports; ``options``: export_take's ``sample_rate``, ``subtype``, ``euler``."""
    from rig.export import export_take

    return export_take(
        take,
        out,
        formats=formats,
        profiles=profiles,
        on_stage=_stage_sender(stages, take),
        **options,
    )


def _stage_sender(stages: Any, take: str) -> Callable[[str], None] | None:
    """In a worker: an ``on_stage`` that tells the command's progress which stage ``take`` is at (None: no progress)."""
    if stages is None:
        return None
    name = Path(take).name
    return lambda what: stages.put((name, what))


def _worker_logging(level: int) -> None:
    """A worker logs errors only: its warnings come back in its result, which the command prints once.

    With ``-v`` (INFO or DEBUG) the worker logs at that level, warnings included.
    """
    logging.getLogger().setLevel(level if level < logging.WARNING else max(level, logging.ERROR))


def features_command(args: argparse.Namespace) -> int:
    """``rig features SESSION_DIR``: every take's features; exit 0 all done, 1 some refused, 2 bad arguments."""

    def job(take: Path, out: Path, profiles: dict) -> tuple:
        return _features_job, (str(take), str(out), args.backend, profiles)

    return _batch(args, "features", job)


def export_command(args: argparse.Namespace) -> int:
    """``rig export SESSION_DIR``: every take's exports; exit 0 all done, 1 some refused, 2 bad arguments."""
    formats = tuple(f.strip() for f in args.formats.split(",") if f.strip())
    unknown = sorted(set(formats) - {"bvh", "wav", "xdf"})
    if unknown or not formats:
        print(f"rig export: --formats: {', '.join(unknown) or 'empty'}: choose from bvh, wav, xdf", file=sys.stderr)
        return 2

    def job(take: Path, out: Path, profiles: dict) -> tuple:
        options = {"sample_rate": args.sample_rate, "subtype": args.subtype, "euler": args.euler}
        return _export_job, (str(take), str(out), formats, options, profiles)

    return _batch(args, "export", job)


def _batch(args: argparse.Namespace, what: str, job_of: Callable[[Path, Path, dict], tuple]) -> int:
    from rig.take import TakeError

    session_dir = Path(args.session_dir).resolve()
    if not session_dir.is_dir():
        print(f"rig {what}: {session_dir} is not a folder", file=sys.stderr)
        return 2
    takes = session_takes(session_dir, include_calibration=args.include_calibration)
    if not takes:
        print(f"rig {what}: no takes in {session_dir} (a take is a folder with a {MANIFEST})", file=sys.stderr)
        return 2
    root = session_dir.parent
    from rig.store.access import AccessPolicy

    AccessPolicy.of_takes(takes).apply()  # outputs as readable as the takes they come from, no more
    out_base = Path(args.out).resolve() if args.out else root / what
    profiles = newest_profiles(root)
    results: dict[str, Any] = {}
    jobs = max(1, min(args.jobs, len(takes)))
    with ExitStack() as stack:
        bar = stack.enter_context(Progress(f"rig {what}", len(takes), "take", quiet=args.quiet))
        stages = stack.enter_context(Manager()).Queue() if bar.enabled else None
        pool = stack.enter_context(
            ProcessPoolExecutor(max_workers=jobs, initializer=_worker_logging, initargs=(args.log_level,))
        )
        futures = {}
        for take in takes:
            fn, fn_args = job_of(take, out_base / session_dir.name, profiles)
            futures[pool.submit(fn, *fn_args, stages)] = take
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(stages, bar)
            for future in finished:
                take = futures[future]
                try:
                    results[take.name] = {"ok": True, **future.result()}
                # refused (not ready, failed verification) or bad input
                except (TakeError, OSError, ValueError, KeyError) as exc:
                    results[take.name] = {"ok": False, "error": str(exc)}
                bar.advance(take.name)
    failed = {name: r for name, r in results.items() if not r["ok"]}
    if args.json:
        print(json.dumps(results, indent=2, default=str))
    else:
        for name in sorted(results):
            r = results[name]
            if r["ok"]:
                print(f"{name}: {len(r.get('files', []))} file(s) in {r.get('out')}")
                for w in r.get("warnings", []):
                    print(f"  warning: {w}")
            else:
                print(f"{name}: refused: {r['error']}")
        done = len(results) - len(failed)
        print(f"rig {what}: {done} of {len(results)} take(s) done, into {out_base / session_dir.name}")
    return 1 if failed else 0


def _drain(stages: Any, bar: Progress) -> None:
    """Show the stages the workers reported since the last look."""
    while stages is not None:
        try:
            take, what = stages.get_nowait()
        except queue.Empty:
            return
        bar.stage(take, what)
