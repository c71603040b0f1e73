"""A capture campaign processed on Dask distributed: every take of a storage root, step by step, resumable.

::

    from features.campaign import run_campaign
    result = run_campaign("/data/takes", scheduler="local", workers=2, steps=("features", "export", "report"))
    result["ran"], result["skipped"], result["failed"]          # task counts
    result["manifest"]                                          # <root>/campaign/runs/<utc>.json

``rig campaign run ROOT`` runs it (and ``rig campaign follow ROOT``, :mod:`features.campaign_follow`,
takes each new take as the rig hands it off). One task per take and step (``analyze`` is one
per session), submitted to a Dask scheduler: ``local`` starts a
``LocalCluster`` of ``workers`` single-threaded worker processes, ``tcp://HOST:PORT`` uses a
running one. A task's outputs go where ``rig features`` / ``rig export`` / ``rig report`` put
them (``<root>/features/<session>/<take>/``, ``<root>/export/…``, ``<root>/reports/<session>/``;
``analyze`` into ``<root>/analysis/<session>/``) and are **keyed** by the take's manifest hash,
the step's code version (a hash of the step's source files) and the calibration profiles used:
``<root>/campaign/done/<step>/<session>/<take>.json`` records the key when the task finished,
so a rerun submits only what changed (a new take, an edited manifest, changed code, a new
profile).

Failures: a take that is not ready or fails verification is reported with its reason and not
retried; a task whose worker dies (killed, out of memory, its machine lost) is rescheduled on
another worker, up to ``retries`` times (the scheduler's ``allowed-failures``; for a running
scheduler, its own setting), and a task that raises unexpectedly is retried ``retries`` times.
Every run writes its manifest: what ran, on which worker and process, how long, every failure
with its reason.

Data placement (docs/campaign.md): the workers read the takes at the paths the client names
them (shared storage mounted at the same place on every machine), or through ``path_map``
entries ``{client prefix: worker prefix}``. Before any task, every worker is asked whether it
sees the root and a sample of the takes; one that does not is an error naming the worker and
the path it missed.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from rig.store.atomic import write_json_atomic

from .campaign_tasks import STEPS, map_path, run_step, sees, step_version
from .errors import FeaturesError

__all__ = [
    "STEPS",
    "QUIET_WORKERS",
    "CampaignError",
    "Unit",
    "run_campaign",
    "step_version",
    "campaign_takes",
    "connect",
    "check_placement",
]

log = logging.getLogger(__name__)

CAMPAIGN_DIR = "campaign"

#: One unit of work: (step, the take's folder — or the session's, for ``analyze`` —, its key).
Unit = tuple[str, Path, str]
#: Called with (tasks finished, tasks in all, the task's record) as each task ends.
ProgressCallback = Callable[[int, int, dict[str, Any]], None]


class CampaignError(FeaturesError, RuntimeError):
    """The campaign cannot run: no takes, a worker that cannot see them, an unknown step or scheduler."""


def check_steps(steps: Iterable[str]) -> tuple[str, ...]:
    """``steps`` as a tuple; :class:`CampaignError` naming any unknown one."""
    steps = tuple(steps)
    unknown = sorted(set(steps) - set(STEPS))
    if unknown or not steps:
        raise CampaignError(f"unknown step(s) {', '.join(unknown) or '(none given)'}: choose from {', '.join(STEPS)}")
    return steps


def is_calibration(manifest: Any) -> bool:
    """Whether a take's manifest (or a spool entry's copy of it) is a calibration take's."""
    step = manifest.get("protocol_step") if isinstance(manifest, dict) else None
    return isinstance(step, str) and step.startswith("calibration")


def campaign_takes(root: Path) -> list[Path]:
    """Every take folder under ``root`` (``<root>/<session>/<take>``), calibration takes left out."""
    from rig.store.layout import MANIFEST, take_dirs

    out = []
    for take in take_dirs(root, depth=2):
        if take.parent.name in ("calibration", CAMPAIGN_DIR):
            continue
        try:
            manifest = json.loads((take / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            manifest = None  # unreadable: the task reports it
        if not is_calibration(manifest):
            out.append(take)
    return out


# ---------------------------------------------------------------------------- keys and records


def _manifest_hash(take: Path) -> str:
    from rig.store.layout import MANIFEST

    try:
        return hashlib.sha256((take / MANIFEST).read_bytes()).hexdigest()[:16]
    except OSError:
        return "unreadable"  # the task reports why; the key is never recorded as done


def profiles_digest(profiles: dict[str, Any]) -> str:
    """A hash of the calibration profiles a run uses (part of every key)."""
    return hashlib.sha256(json.dumps(profiles, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _key(step: str, unit: Path, versions: dict[str, str], profiles: str) -> str:
    if step == "analyze":  # a session's analysis: every take's manifest
        from rig.store.layout import take_dirs

        parts = [_manifest_hash(t) for t in take_dirs(unit)]
    else:
        parts = [_manifest_hash(unit)]
    return hashlib.sha256("|".join([versions[step], profiles, *parts]).encode()).hexdigest()[:24]


def _done_file(root: Path, step: str, unit: Path) -> Path:
    return root / CAMPAIGN_DIR / "done" / step / unit.parent.name / f"{unit.name}.json"


def plan(
    root: Path, units: Iterable[tuple[str, Path]], versions: dict[str, str], profiles: dict[str, Any]
) -> tuple[list[Unit], list[tuple[str, Path]]]:
    """The units whose recorded key is not their key now (to do), and the others (up to date)."""
    digest = profiles_digest(profiles)
    todo, skipped = [], []
    for step, unit in units:
        key = _key(step, unit, versions, digest)
        try:
            if json.loads(_done_file(root, step, unit).read_text(encoding="utf-8")).get("key") == key:
                skipped.append((step, unit))
                continue
        except (OSError, ValueError, AttributeError):
            pass  # never done, or its record unreadable: do it
        todo.append((step, unit, key))
    return todo, skipped


def record_done(root: Path, task: dict[str, Any]) -> None:
    """Note a finished task's key, so that the next run skips it."""
    done = _done_file(root, task["step"], Path(task["unit"]))
    done.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(done, {"key": task["key"], "finished_utc": task["finished_utc"], "out": task.get("out")})


def write_run_manifest(root: Path, result: dict[str, Any], path: Path | None = None) -> Path:
    """Write (or rewrite) a run's manifest under ``<root>/campaign/runs``; returns its path."""
    if path is None:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
        path = root / CAMPAIGN_DIR / "runs" / f"{stamp}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, json.loads(json.dumps(result, default=str)))
    return path


# ---------------------------------------------------------------------------- the cluster


#: Dask's housekeeping, slowed for tasks that each run for seconds to minutes. Its defaults (an
#: event-loop tick every 20 ms, a stack-sampling profiler every 10 ms, system and memory monitors
#: at 0.5 and 0.1 s) in every worker, nanny and the scheduler took the GIL and the cores from the
#: steps: on two cores with two workers the tasks ran 25 % longer than in a process pool
#: (bench/campaign.py and docs/campaign.md; with these settings within 3 %).
QUIET_WORKERS = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}


@contextlib.contextmanager
def connect(scheduler: str, workers: int, retries: int):
    """A Dask client on ``scheduler`` (``local``: a LocalCluster of ``workers`` processes here), closed after."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler == "local":
        settings = {
            # a worker that dies takes its task along: the scheduler reschedules it up to allowed-failures times
            "distributed.scheduler.allowed-failures": retries,
            # Dask sets MALLOC_TRIM_THRESHOLD_ for its workers, which turns off glibc's adaptive mmap
            # threshold: every large numpy temporary is then mapped and unmapped, and the steps ran
            # 1.6x slower (bench/campaign.py); the workers keep the default allocator instead
            "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
            **QUIET_WORKERS,
        }
        saved = dict(os.environ)  # a nanny sets its workers' variables in its own process: ours
        with dask.config.set(settings):
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address="127.0.0.1:0",  # its HTTP server (a dashboard with bokeh): loopback, any port
                host="127.0.0.1",
            )
        _restore_environ(saved)
        client = Client(cluster)
    elif scheduler.startswith(("tcp://", "tls://")):
        from rig.bus import is_loopback

        if scheduler.startswith("tcp://") and not is_loopback(scheduler):
            log.warning(
                "%s: Dask's tcp:// is neither encrypted nor authenticated; beyond a closed lab network use tls:// "
                "with certificates (docs/campaign.md)",
                scheduler,
            )
        cluster = None
        try:
            client = Client(scheduler, timeout=30)
        except OSError as exc:
            raise CampaignError(f"--scheduler {scheduler}: no Dask scheduler answers there ({exc})") from exc
    else:
        raise CampaignError(f"--scheduler {scheduler!r}: 'local' or a scheduler address tcp://HOST:PORT")
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
            _restore_environ(saved)


def _restore_environ(saved: dict[str, str]) -> None:
    """Put back the environment a LocalCluster's nannies changed (OMP_NUM_THREADS=1, PYTHONHASHSEED, ...)."""
    for name in set(os.environ) - set(saved):
        del os.environ[name]
    os.environ.update(saved)


def _has_bokeh() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def cluster_info(client, scheduler: str) -> dict[str, Any]:
    """What the progress line says at the start: the scheduler, its workers, the dashboard link if any."""
    workers = client.scheduler_info().get("workers", {})
    return {
        "scheduler": scheduler if scheduler != "local" else client.scheduler.address,
        "workers": len(workers),
        "threads": sum(int(w.get("nthreads", 1)) for w in workers.values()),
        "dashboard": _dashboard_link(client, scheduler),
    }


def _dashboard_link(client, scheduler: str) -> str | None:
    """The scheduler's dashboard URL: a local cluster has one when bokeh is installed; a running one says."""
    if scheduler == "local" and not _has_bokeh():
        return None
    return client.dashboard_link


def check_placement(
    client, root: Path, takes: list[Path], path_map: dict[str, str] | None, versions: dict[str, str] | None = None
) -> None:
    """Every worker sees the root and the takes (a few probed) and runs this code of the steps.

    :class:`CampaignError` naming the worker and the path it misses, or the step whose code it
    runs in another version (its outputs would not be what their keys say).
    """
    from rig.store.layout import MANIFEST

    probes = [map_path(str(t / MANIFEST), path_map) for t in takes[:: max(1, len(takes) // 8)]]
    answers = client.run(sees, map_path(str(root), path_map), probes, tuple(versions or ()))
    blind = {w: a for w, a in answers.items() if a["missing"]}
    if blind:
        worker, answer = next(iter(blind.items()))
        raise CampaignError(
            f"worker {worker} ({answer['host']}) does not see {answer['missing'][0]}: mount the takes at the same path "
            f"on every worker, or give a path map (client prefix -> worker prefix); {len(blind)} worker(s) blind"
        )
    for worker, answer in answers.items():
        other = sorted(s for s, v in (versions or {}).items() if answer.get("versions", {}).get(s) != v)
        if other:
            raise CampaignError(
                f"worker {worker} ({answer['host']}) runs other code for step(s) {', '.join(other)} than this client: "
                "install the same talking-hands-rig on the client and every worker"
            )


def submit(client, root: Path, unit: Unit, retries: int, path_map, profiles: dict[str, Any]):
    """One task on the cluster: the future of :func:`~features.campaign_tasks.run_step` for ``unit``."""
    step, path, key = unit
    return client.submit(
        run_step,
        step,
        str(path),
        str(root),
        path_map,
        profiles,
        retries=retries,
        pure=False,
        key=f"{step}-{path.parent.name}-{path.name}-{key[:8]}",
    )


def task_record(future, unit: Unit) -> dict[str, Any]:
    """A finished future as the run manifest records it (what it returned, or why it never did)."""
    step, path, key = unit
    try:
        record = dict(future.result())
    except Exception as exc:  # the worker died more often than allowed, or the task raised every retry
        record = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "worker": None, "pid": None, "lost": True}
        record["elapsed_s"] = None
    record.update(step=step, unit=str(path), key=key, finished_utc=_dt.datetime.now(_dt.timezone.utc).isoformat())
    return record


# ---------------------------------------------------------------------------- a whole run


def run_campaign(
    root: str | os.PathLike[str],
    *,
    scheduler: str = "local",
    workers: int = 2,
    steps: Iterable[str] = ("features", "export", "report"),
    retries: int = 2,
    path_map: dict[str, str] | None = None,
    on_progress: ProgressCallback | None = None,
    on_start: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Process every take of ``root`` (module docstring); returns the run's summary (also written as its manifest).

    ``on_start`` is called once connected, with :func:`cluster_info` and the task count.
    """
    from calibration.profile import newest_profiles

    root = Path(root).resolve()
    steps = check_steps(steps)
    takes = campaign_takes(root)
    if not takes:
        from rig.store.layout import MANIFEST

        raise CampaignError(f"no takes under {root} (a take is <root>/<session>/<take>/{MANIFEST})")
    versions = {s: step_version(s) for s in steps}
    profiles = newest_profiles(root)
    units = [(s, t) for s in steps if s != "analyze" for t in takes]
    if "analyze" in steps:
        units += [("analyze", s) for s in sorted({t.parent for t in takes})]
    todo, skipped = plan(root, units, versions, profiles)
    started = time.perf_counter()
    tasks: list[dict[str, Any]] = []
    info: dict[str, Any] = {"scheduler": scheduler, "workers": 0, "dashboard": None}
    if todo:
        with connect(scheduler, workers, retries) as client:
            info = cluster_info(client, scheduler)
            check_placement(client, root, takes, path_map, versions)
            if on_start is not None:
                on_start({**info, "tasks": len(todo)})
            tasks = _run_tasks(client, root, todo, retries, path_map, profiles, on_progress)
    for task in tasks:
        if task["ok"]:
            record_done(root, task)
    result = {
        "kind": "run",
        "root": str(root),
        **info,
        "steps": list(steps),
        "versions": versions,
        "profiles": sorted(profiles),
        "ran": sum(1 for t in tasks if t["ok"]),
        "failed": sum(1 for t in tasks if not t["ok"]),
        "skipped": len(skipped),
        "elapsed_s": round(time.perf_counter() - started, 3),
        "tasks": tasks,
    }
    result["manifest"] = str(write_run_manifest(root, result))
    return result


def _run_tasks(client, root: Path, todo: list[Unit], retries: int, path_map, profiles, on_progress) -> list[dict]:
    from distributed import as_completed

    # analyze reads the takes themselves, not the features: every task can go at once
    futures = {submit(client, root, u, retries, path_map, profiles): u for u in todo}
    out: list[dict[str, Any]] = []
    for future in as_completed(futures):
        out.append(task_record(future, futures[future]))
        if on_progress is not None:
            on_progress(len(out), len(todo), out[-1])
    return out
