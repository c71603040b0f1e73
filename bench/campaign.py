"""A synthetic capture campaign processed on Dask distributed and on a process pool: throughput, scaling, overhead.

::

    python bench/campaign.py [--takes 24] [--minutes 5] [--distinct 4] [--workers 1,2] [--modes pool,dask]
                             [--steps features,export,report] [--cache DIR] [--scratch DIR] [--json PATH]

1. **The campaign.** ``--distinct`` realistic takes of ``--minutes`` (two performers, NatNet 4.1
   frames at 90 fps through the recorder's writer, two headsets and the sync channel at 48 kHz
   PCM_24 with the block log, the pulse box log; ``build_finalize_take`` of ``bench/record_soak.py``,
   different seeds), finalized once and cached under ``--cache``. The campaign root holds
   ``--takes`` takes, six per session, each a copy of one of them (recorder files hard-linked,
   its own manifest naming its session and take).
2. **Runs.** For every mode and worker count the steps run on a fresh root: ``dask`` is
   :func:`features.campaign.run_campaign` on a ``LocalCluster`` of that many single-threaded
   worker processes; ``pool`` runs the same tasks (:func:`features.campaign_tasks.run_step`,
   the same order) in a :class:`concurrent.futures.ProcessPoolExecutor`, as ``rig features`` /
   ``rig export`` do. BLAS and OpenMP are held to one thread per process in both (Dask's nanny
   does so for its workers; here it is set for the pool too), so a worker is a core.
3. **Figures.** Per run: the wall time, hours of capture per core-hour for all steps
   (capture hours / (wall hours x workers)) and per step (capture hours / core-hours its tasks
   took), the overhead per task (workers x wall - the tasks' own time, over the tasks). The
   scheduler's own overhead per task is measured apart, with 400 empty tasks. Then the ratio of
   Dask to the pool at the same worker count, the scaling from 1 to 2 workers, the rerun of the
   finished campaign (the acceptance wants 0 tasks in under 5 s) and the extrapolation to a
   50-hour campaign on N cores at the measured efficiency.

Every figure is printed as ``name: value (target ...)``, then a PASS/FAIL table. The exit
status is 0 unless the bench itself fails.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy: a worker is one core, in the pool as in Dask's nanny

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's rig, not an installed one

TARGETS = {"dask_vs_pool": 0.90, "scaling_1_to_2": 1.7, "rerun_s": 5.0}
TAKES_PER_SESSION = 6
LINKED = {"take.json", "events.jsonl"}  # rewritten or appended: copied, not linked


def distinct_takes(cache: Path, minutes: float, count: int) -> list[Path]:
    """``count`` finalized takes of ``minutes`` (seeds 0..count-1), generated once under ``cache``."""
    import importlib.util

    from rig.take import finalize

    # by its file: bench/ on sys.path would hide the features package behind bench/features.py
    spec = importlib.util.spec_from_file_location("record_soak", Path(__file__).with_name("record_soak.py"))
    record_soak = sys.modules["record_soak"] = importlib.util.module_from_spec(spec)  # its pool pickles by name
    spec.loader.exec_module(record_soak)

    cache.mkdir(parents=True, exist_ok=True)
    takes = []
    for seed in range(count):
        take = record_soak.build_finalize_take(cache, minutes, seed=seed)
        marker = cache / f"{take.name}.finalized"
        if not marker.exists():
            manifest = finalize(take)
            assert manifest["state"] == "ready", f"{take}: {manifest['state']}"
            marker.write_text("ready\n")
        takes.append(take)
    return takes


def campaign_root(root: Path, sources: list[Path], takes: int) -> list[Path]:
    """``takes`` take folders under ``root`` (``S01/T001`` …), each a linked copy of a source take."""
    if root.exists():
        shutil.rmtree(root)
    made = []
    for i in range(takes):
        session, name = f"S{i // TAKES_PER_SESSION + 1:02d}", f"T{i % TAKES_PER_SESSION + 1:03d}"
        src, dst = sources[i % len(sources)], root / session / name
        for path in src.rglob("*"):
            out = dst / path.relative_to(src)
            if path.is_dir():
                out.mkdir(parents=True, exist_ok=True)
                continue
            out.parent.mkdir(parents=True, exist_ok=True)
            if path.name in LINKED:
                shutil.copy2(path, out)
            else:
                os.link(path, out)
        manifest = json.loads((dst / "take.json").read_text())
        manifest.update(session=session, take=name)
        (dst / "take.json").write_text(json.dumps(manifest, indent=1) + "\n")
        made.append(dst)
    return made


def units_of(takes: list[Path], steps: tuple[str, ...]) -> list[tuple[str, Path]]:
    return [(s, t) for s in steps for t in takes]  # the order run_campaign submits in


def run_pool(root: Path, takes: list[Path], steps: tuple[str, ...], workers: int) -> dict:
    """The same tasks in a process pool; the run's wall time and each task's record."""
    from features.campaign_tasks import run_step

    started = time.perf_counter()
    records = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run_step, s, str(t), str(root), None, {}): (s, t) for s, t in units_of(takes, steps)}
        for future in as_completed(futures):
            step, take = futures[future]
            records.append({**future.result(), "step": step, "unit": str(take)})
    return {"elapsed_s": time.perf_counter() - started, "tasks": records}


def run_dask(root: Path, steps: tuple[str, ...], workers: int) -> dict:
    from features.campaign import run_campaign

    return run_campaign(root, scheduler="local", workers=workers, steps=steps)


def _nothing(i: int) -> int:
    return i


def scheduler_overhead(workers: int, tasks: int = 400) -> dict:
    """Seconds per empty task: Dask (a LocalCluster) and the process pool, at ``workers``."""
    from distributed import Client, LocalCluster

    with (
        LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None, host="127.0.0.1") as cluster,
        Client(cluster) as client,
    ):
        client.gather(client.map(_nothing, range(20), pure=False))  # warm
        t = time.perf_counter()
        client.gather([client.submit(_nothing, i, pure=False) for i in range(tasks)])
        dask_s = (time.perf_counter() - t) / tasks
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_nothing, range(20)))
        t = time.perf_counter()
        for f in [pool.submit(_nothing, i) for i in range(tasks)]:
            f.result()
        pool_s = (time.perf_counter() - t) / tasks
    return {"dask_s": dask_s, "pool_s": pool_s}


def figures(run: dict, workers: int, capture_h: float, steps: tuple[str, ...]) -> dict:
    """Throughput and overhead of one run from its tasks' records."""
    tasks = run["tasks"]
    failed = [t for t in tasks if not t["ok"]]
    busy = sum(t["elapsed_s"] or 0.0 for t in tasks)
    per_step = {}
    for step in steps:
        step_s = sum(t["elapsed_s"] or 0.0 for t in tasks if t["step"] == step)
        per_step[step] = capture_h / (step_s / 3600.0) if step_s else None
    wall = run["elapsed_s"]
    return {
        "wall_s": wall,
        "tasks": len(tasks),
        "failed": len(failed),
        "first_failure": failed[0]["error"] if failed else None,
        "capture_h_per_core_h": capture_h / (wall / 3600.0 * workers),
        "per_step_capture_h_per_core_h": per_step,
        "overhead_per_task_s": (workers * wall - busy) / max(1, len(tasks)),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--takes", type=int, default=24)
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--distinct", type=int, default=4, help="takes generated (the others are copies of them)")
    p.add_argument("--workers", default="1,2")
    p.add_argument("--modes", default="pool,dask")
    p.add_argument("--steps", default="features,export,report")
    p.add_argument("--cache", type=Path, default=Path("/tmp/rig-campaign-bench/cache"))
    p.add_argument("--scratch", type=Path, default=Path("/tmp/rig-campaign-bench/runs"))
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    import distributed  # noqa: F401  (it sets its loggers' levels when imported: quiet them after)

    logging.basicConfig(level=logging.ERROR)
    for name in ("features", "rig", "distributed"):
        logging.getLogger(name).setLevel(logging.ERROR)
    steps = tuple(s for s in args.steps.split(",") if s)
    counts = [int(n) for n in args.workers.split(",")]
    modes = [m for m in args.modes.split(",") if m]
    capture_h = args.takes * args.minutes / 60.0

    t = time.perf_counter()
    sources = distinct_takes(args.cache, args.minutes, args.distinct)
    for path in (f for src in sources for f in src.rglob("*") if f.is_file()):
        with path.open("rb") as f:  # into the page cache: the first run does not pay for the disk alone
            while f.read(1 << 24):
                pass
    print(f"[campaign] {args.distinct} distinct {args.minutes:g}-minute takes ready in {time.perf_counter() - t:.0f} s")
    print(f"[campaign] {args.takes} takes = {capture_h:.2f} h of capture; steps {', '.join(steps)}; os cores "
          f"{os.cpu_count()}", flush=True)  # fmt: skip
    out: dict = {"takes": args.takes, "minutes": args.minutes, "capture_h": capture_h, "steps": steps, "runs": {}}
    last_dask_root = None
    for workers in counts:
        for mode in modes:
            root = args.scratch / f"{mode}-{workers}"
            takes = campaign_root(root, sources, args.takes)
            print(f"[campaign] {mode}, {workers} worker(s) ...", flush=True)
            run = run_dask(root, steps, workers) if mode == "dask" else run_pool(root, takes, steps, workers)
            fig = figures(run, workers, capture_h, steps)
            out["runs"][f"{mode}-{workers}"] = fig
            steps_line = ", ".join(f"{s} {v:.1f}" for s, v in fig["per_step_capture_h_per_core_h"].items() if v)
            print(f"  {mode}-{workers}: {fig['tasks']} tasks ({fig['failed']} failed) in {fig['wall_s']:.0f} s; "
                  f"{fig['capture_h_per_core_h']:.2f} h of capture per core-hour (per step: {steps_line}); "
                  f"overhead {fig['overhead_per_task_s'] * 1000:.0f} ms per task", flush=True)  # fmt: skip
            if fig["failed"]:
                print(f"  first failure: {fig['first_failure']}")
            if last_dask_root is not None and last_dask_root != root:
                shutil.rmtree(last_dask_root, ignore_errors=True)
            if mode == "dask":
                last_dask_root = root
            else:
                shutil.rmtree(root, ignore_errors=True)  # outputs are ~0.6 GB per 5-minute take

    results: list[tuple[str, str, bool | None]] = []
    runs = out["runs"]

    def line(name: str, value: str, target: str = "", ok: bool | None = None) -> None:
        print(f"{name}: {value}" + (f" (target {target})" if target else ""))
        if ok is not None:
            results.append((name, value, ok))

    print()
    over = {w: scheduler_overhead(w) for w in counts}
    out["scheduler_overhead"] = over
    for w, o in over.items():
        figure = f"Dask {o['dask_s'] * 1000:.2f} ms, pool {o['pool_s'] * 1000:.2f} ms"
        line(f"empty-task overhead, {w} worker(s)", figure)
    for w in counts:
        if f"dask-{w}" in runs and f"pool-{w}" in runs:
            ratio = runs[f"dask-{w}"]["capture_h_per_core_h"] / runs[f"pool-{w}"]["capture_h_per_core_h"]
            out[f"dask_vs_pool_{w}"] = ratio
            line(f"Dask / pool throughput, {w} worker(s)", f"{ratio:.3f}", ">= 0.90", ratio >= TARGETS["dask_vs_pool"])
    for mode in modes:
        if f"{mode}-1" in runs and f"{mode}-2" in runs:
            scale = runs[f"{mode}-1"]["wall_s"] / runs[f"{mode}-2"]["wall_s"]
            out[f"scaling_{mode}"] = scale
            line(f"{mode}: 1 -> 2 workers", f"{scale:.2f}x", ">= 1.7x", scale >= TARGETS["scaling_1_to_2"])
    if last_dask_root is not None:
        from features.campaign import run_campaign

        t = time.perf_counter()
        again = run_campaign(last_dask_root, scheduler="local", workers=max(counts), steps=steps)
        rerun_s = time.perf_counter() - t
        out["rerun"] = {"s": rerun_s, "ran": again["ran"], "skipped": again["skipped"]}
        line("rerun of the finished campaign", f"{rerun_s:.2f} s, {again['ran']} task(s) run, {again['skipped']} "
             "up to date", "< 5 s, 0 tasks", rerun_s < TARGETS["rerun_s"] and again["ran"] == 0)  # fmt: skip
        shutil.rmtree(last_dask_root, ignore_errors=True)
    best = max((k for k in runs if k.startswith("dask-")), key=lambda k: int(k.split("-")[1]), default=None)
    if best is not None:
        per_core = runs[best]["capture_h_per_core_h"]
        core_h = 50.0 / per_core
        out["campaign_50h_core_hours"] = core_h
        line("50-hour campaign", f"{core_h:.0f} core-hours at {per_core:.2f} h of capture per core-hour ({best})")
        for n in (2, 8, 32, 64):
            line(f"  on {n} cores", f"{core_h / n:.1f} h of wall time (at {best}'s efficiency per core)")

    print("\n| figure | value | verdict |\n|---|---|---|")
    for name, value, ok in results:
        print(f"| {name} | {value} | {'PASS' if ok else 'FAIL'} |")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
