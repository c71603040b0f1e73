"""A capture campaign processed on Dask distributed: every take of a storage root, step by step, resumable.

::

    from features.campaign import run_campaign
    result = run_campaign("/data/takes", scheduler="local", workers=2, steps=("features", "export", "report"))
    result["ran"], result["skipped"], result["failed"]          # task counts
    result["manifest"]                                          # <root>/campaign/runs/<utc>.json

``rig campaign run ROOT`` runs it. One task per take and step (``analyze`` is one per session,
after its takes' features), submitted to a Dask scheduler: ``local`` starts a ``LocalCluster``
of ``workers`` single-threaded worker processes, ``tcp://HOST:PORT`` uses a running one. A
task's outputs go where ``rig features`` / ``rig export`` / ``rig report`` put them
(``<root>/features/<session>/<take>/``, ``<root>/export/…``, ``<root>/reports/<session>/``) and
are **keyed** by the take's manifest hash and the step's code version (a hash of the step's
source files): ``<root>/campaign/done/<step>/<session>/<take>.json`` records the key when the
task finished, so a rerun submits only what changed (a new take, an edited manifest, changed
code). A take that is not ready or fails verification is reported with its reason (not
retried); a task whose worker is lost is retried by Dask on another worker (up to
``retries``). Every run writes its manifest: what ran, on which worker, how long, every
failure with its reason.

Data placement: the workers read the takes at the same paths the client names them (shared
storage mounted at the same place on every machine, or ``path_map`` entries ``{client
prefix: worker prefix}``). Before any task, every worker is asked whether it sees the root and
its takes; one that does not is an error naming the worker and the path it missed.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import os
import socket
import time
from pathlib import Path
from typing import Any

from .errors import FeaturesError

__all__ = ["STEPS", "CampaignError", "run_campaign", "step_version", "campaign_takes"]

log = logging.getLogger(__name__)

STEPS = ("features", "export", "analyze", "report")
CAMPAIGN_DIR = "campaign"
#: The source files each step's outputs depend on (their hash is the step's code version).
_STEP_SOURCES = {
    "features": (
        "features/extract.py",
        "features/acoustic.py",
        "features/motion.py",
        "features/synthesis.py",
        "features/kinematics.py",
        "features/quaternions.py",
        "rig/take/aligned.py",
    ),
    "export": ("rig/export",),
    "analyze": ("features/analysis.py", "features/acoustic.py", "features/motion.py"),
    "report": ("features/report.py", "rig/export/timeline.py"),
}
_ROOT = Path(__file__).resolve().parent.parent


class CampaignError(FeaturesError, RuntimeError):
    """The campaign cannot run: no takes, a worker that cannot see them, an unknown step or scheduler."""


def step_version(step: str) -> str:
    """The hash of a step's source files: a change of code changes every key of that step."""
    h = hashlib.sha256(step.encode())
    for rel in _STEP_SOURCES[step]:
        path = _ROOT / rel
        for f in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            h.update(f.relative_to(_ROOT).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def campaign_takes(root: Path) -> list[Path]:
    """Every take folder under ``root`` (``<root>/<session>/<take>``), calibration takes left out."""
    from rig.store.layout import MANIFEST, take_dirs

    out = []
    for take in take_dirs(root, depth=2):
        if take.parent.name in ("calibration", CAMPAIGN_DIR):
            continue
        try:
            step = json.loads((take / MANIFEST).read_text(encoding="utf-8")).get("protocol_step") or ""
        except (OSError, ValueError, AttributeError):
            step = ""  # unreadable: the task reports it
        if not str(step).startswith("calibration"):
            out.append(take)
    return out


def _manifest_hash(take: Path) -> str:
    from rig.store.layout import MANIFEST

    return hashlib.sha256((take / MANIFEST).read_bytes()).hexdigest()[:16]


def _done_file(root: Path, step: str, unit: Path) -> Path:
    return root / CAMPAIGN_DIR / "done" / step / unit.parent.name / f"{unit.name}.json"


def _key(step: str, unit: Path, versions: dict[str, str]) -> str:
    if step == "analyze":  # a session's analysis: every take's manifest
        from rig.store.layout import take_dirs

        parts = [_manifest_hash(t) for t in take_dirs(unit)]
    else:
        parts = [_manifest_hash(unit)]
    return hashlib.sha256("|".join([versions[step], *parts]).encode()).hexdigest()[:24]


# ---------------------------------------------------------------------------- what a worker runs


def _map_path(path: str, path_map: dict[str, str] | None) -> str:
    for client_prefix, worker_prefix in (path_map or {}).items():
        if path.startswith(client_prefix):
            return worker_prefix + path[len(client_prefix) :]
    return path


def _sees(root: str, probes: list[str]) -> dict:
    """On a worker: whether it sees the root and a few takes (their manifests)."""
    missing = [p for p in [root, *probes] if not os.path.exists(p)]
    return {"host": socket.gethostname(), "missing": missing}


def run_step(step: str, unit: str, root: str, path_map: dict[str, str] | None = None) -> dict:
    """On a worker: one step of one take (or session, for ``analyze``); ``{"ok", "worker", "elapsed_s", ...}``.

    A take that cannot be processed (not ready, failed verification, bad input) is ``ok: False``
    with the reason: the campaign reports it, Dask does not retry it.
    """
    from rig.take import TakeError

    started = time.perf_counter()
    unit_path, root_path = Path(_map_path(unit, path_map)), Path(_map_path(root, path_map))
    session = unit_path.parent.name if step != "analyze" else unit_path.name
    try:
        if step == "features":
            from features.extract import extract_take

            out = extract_take(unit_path, root_path / "features" / session, backend="numpy")["out"]
        elif step == "export":
            from rig.export import export_take

            out = export_take(unit_path, root_path / "export" / session, overwrite=True)["directory"]
        elif step == "report":
            from features.report import REPORTS_DIR, write_take_report

            out = str(write_take_report(unit_path, root_path / REPORTS_DIR / session))
        elif step == "analyze":
            from features.analysis import analyze_session

            out = str(root_path / "analysis" / session)
            analyze_session(unit_path, out, backend="numpy", overwrite=True)
        else:
            raise ValueError(f"unknown step {step!r}")
    except (TakeError, OSError, ValueError, KeyError) as exc:
        return {
            "ok": False,
            "error": f"{type(exc).__name__}: {exc}",
            "worker": socket.gethostname(),
            "pid": os.getpid(),
            "elapsed_s": time.perf_counter() - started,
        }
    return {
        "ok": True,
        "out": out,
        "worker": socket.gethostname(),
        "pid": os.getpid(),
        "elapsed_s": time.perf_counter() - started,
    }


# ---------------------------------------------------------------------------- the client side


def _client(scheduler: str, workers: int):
    from distributed import Client, LocalCluster

    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
        )
        return Client(cluster), cluster
    if not scheduler.startswith("tcp://"):
        raise CampaignError(f"--scheduler {scheduler!r}: 'local' or a scheduler address tcp://HOST:PORT")
    return Client(scheduler, timeout=30), None


def check_placement(client, root: Path, takes: list[Path], path_map: dict[str, str] | None) -> None:
    """Every worker sees the root and the takes (a few probed); CampaignError naming the worker and the path."""
    from rig.store.layout import MANIFEST

    probes = [_map_path(str(t / MANIFEST), path_map) for t in takes[:: max(1, len(takes) // 8)]]
    answers = client.run(_sees, _map_path(str(root), path_map), probes)
    blind = {w: a for w, a in answers.items() if a["missing"]}
    if blind:
        worker, answer = next(iter(blind.items()))
        raise CampaignError(
            f"worker {worker} ({answer['host']}) does not see {answer['missing'][0]}: mount the takes at the same path "
            f"on every worker, or give a path map (client prefix -> worker prefix); {len(blind)} worker(s) blind"
        )


def run_campaign(
    root: str | os.PathLike[str],
    *,
    scheduler: str = "local",
    workers: int = 2,
    steps: tuple[str, ...] = ("features", "export", "report"),
    retries: int = 2,
    path_map: dict[str, str] | None = None,
    on_progress=None,
) -> dict[str, Any]:
    """Process every take of ``root`` (module docstring); returns the run's summary (also written as its manifest)."""
    root = Path(root).resolve()
    unknown = sorted(set(steps) - set(STEPS))
    if unknown:
        raise CampaignError(f"unknown step(s) {', '.join(unknown)}: choose from {', '.join(STEPS)}")
    takes = campaign_takes(root)
    if not takes:
        from rig.store.layout import MANIFEST

        raise CampaignError(f"no takes under {root} (a take is <root>/<session>/<take>/{MANIFEST})")
    versions = {s: step_version(s) for s in steps}
    units = [(s, t) for s in steps if s != "analyze" for t in takes]
    if "analyze" in steps:
        units += [("analyze", s) for s in sorted({t.parent for t in takes})]
    todo, skipped = [], []
    for step, unit in units:
        key = _key(step, unit, versions)
        done = _done_file(root, step, unit)
        try:
            if json.loads(done.read_text()).get("key") == key:
                skipped.append((step, unit))
                continue
        except (OSError, ValueError):
            pass
        todo.append((step, unit, key))
    started = time.perf_counter()
    tasks: list[dict[str, Any]] = []
    dashboard = None
    if todo:
        client, cluster = _client(scheduler, workers)
        try:
            dashboard = getattr(client, "dashboard_link", None)
            check_placement(client, root, takes, path_map)
            tasks = _run_tasks(client, root, todo, retries, path_map, on_progress)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    for t in tasks:
        if t["ok"]:
            done = _done_file(root, t["step"], Path(t["unit"]))
            done.parent.mkdir(parents=True, exist_ok=True)
            done.write_text(
                json.dumps({"key": t["key"], "finished_utc": t["finished_utc"], "out": t.get("out")}) + "\n"
            )
    result = {
        "root": str(root),
        "scheduler": scheduler,
        "workers": workers,
        "steps": list(steps),
        "versions": versions,
        "dashboard": dashboard,
        "ran": sum(1 for t in tasks if t["ok"]),
        "failed": sum(1 for t in tasks if not t["ok"]),
        "skipped": len(skipped),
        "elapsed_s": round(time.perf_counter() - started, 3),
        "tasks": tasks,
    }
    runs = root / CAMPAIGN_DIR / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    manifest = runs / f"{stamp}.json"
    manifest.write_text(json.dumps(result, indent=2, default=str) + "\n")
    result["manifest"] = str(manifest)
    return result


def _run_tasks(client, root: Path, todo, retries: int, path_map, on_progress) -> list[dict[str, Any]]:
    from distributed import as_completed

    futures = {}
    for step, unit, key in todo:
        if step == "analyze":
            continue
        f = client.submit(
            run_step,
            step,
            str(unit),
            str(root),
            path_map,
            retries=retries,
            pure=False,
            key=f"{step}-{unit.parent.name}-{unit.name}-{key[:8]}",
        )
        futures[f] = (step, unit, key)
    out = _collect(as_completed(futures), futures, on_progress, len(todo))
    for step, unit, key in todo:  # a session's analysis, once its takes' features are done
        if step == "analyze":
            f = client.submit(run_step, step, str(unit), str(root), path_map, retries=retries, pure=False)
            out += _collect(as_completed([f]), {f: (step, unit, key)}, on_progress, len(todo), done=len(out))
    return out


def _collect(completed, futures: dict, on_progress, total: int, done: int = 0) -> list[dict[str, Any]]:
    out = []
    for future in completed:
        step, unit, key = futures[future]
        try:
            r = future.result()
        except Exception as exc:  # the worker died more often than retries allow, or the task raised
            r = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "worker": None, "elapsed_s": None}
        r.update(step=step, unit=str(unit), key=key, finished_utc=_dt.datetime.now(_dt.timezone.utc).isoformat())
        out.append(r)
        if on_progress is not None:
            on_progress(done + len(out), total, r)
    return out
