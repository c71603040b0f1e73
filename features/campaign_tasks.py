"""What a campaign worker runs: one step of one take (or of one session, for ``analyze``).

::

    from features.campaign_tasks import run_step
    run_step("features", "/data/takes/S01/T003", "/data/takes")
    # {"ok": True, "out": "/data/takes/features/S01/T003", "worker": "node7", "pid": 4242, "elapsed_s": 24.9}

The functions here are what :mod:`features.campaign` submits to Dask workers (and what the
benchmark's process pool runs): plain functions of plain arguments, importing their step's
code on the worker. Paths are the client's; ``path_map`` (``{client prefix: worker prefix}``)
turns them into the worker's when the takes are mounted elsewhere there.
"""

from __future__ import annotations

import hashlib
import os
import socket
import time
from pathlib import Path
from typing import Any

__all__ = ["STEPS", "run_step", "map_path", "sees", "step_version"]

#: The campaign's steps, in the order a take goes through them (``analyze`` is per session).
STEPS = ("features", "export", "analyze", "report")
#: The source files each step's outputs depend on (their hash is the step's code version): the
#: step's own modules and, for every step, how takes are read (a folder stands for its modules).
_READING = ("rig/take", "rig/store", "rig/devices", "calibration/profile.py", "features/campaign_tasks.py")
_STEP_SOURCES = {
    "features": (
        "features/extract.py",
        "features/acoustic.py",
        "features/motion.py",
        "features/synthesis.py",
        "features/kinematics.py",
        "features/quaternions.py",
    ),
    "export": ("rig/export",),
    "analyze": ("features/analysis.py", "features/acoustic.py", "features/motion.py", "features/kinematics.py"),
    "report": ("features/report.py", "rig/export"),
}
_ROOT = Path(__file__).resolve().parent.parent


def step_version(step: str) -> str:
    """The hash of a step's source files: a change of code changes every key of that step."""
    h = hashlib.sha256(step.encode())
    for rel in (*_STEP_SOURCES[step], *_READING):
        path = _ROOT / rel
        for f in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            h.update(f.relative_to(_ROOT).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def map_path(path: str, path_map: dict[str, str] | None) -> str:
    """``path`` as the worker sees it: the first client prefix of ``path_map`` it starts with, replaced."""
    for client_prefix, worker_prefix in (path_map or {}).items():
        if path.startswith(client_prefix):
            return worker_prefix + path[len(client_prefix) :]
    return path


def sees(root: str, probes: list[str], steps: tuple[str, ...] = ()) -> dict[str, Any]:
    """On a worker: whether it sees the root and a few takes' manifests, and its code version of ``steps``.

    ``missing``: the paths it does not see; ``versions``: :func:`step_version` of each step here.
    """
    missing = [p for p in [root, *probes] if not os.path.exists(p)]
    versions = {s: step_version(s) for s in steps}
    return {"host": socket.gethostname(), "missing": missing, "versions": versions}


def run_step(
    step: str,
    unit: str,
    root: str,
    path_map: dict[str, str] | None = None,
    profiles: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """On a worker: one step of one take (or session, for ``analyze``); ``{"ok", "worker", "pid", "elapsed_s", ...}``.

    Outputs go where ``rig features`` / ``rig export`` / ``rig report`` put them under ``root``
    (``analyze``: ``<root>/analysis/<session>/``). ``profiles`` are the participants' calibration profiles (JSON data)
    the client chose, so every worker uses the same ones. A take that cannot be processed (not
    ready, failing verification, bad input) is ``ok: False`` with the reason: the campaign
    reports it and Dask does not retry it. Anything else raises, and Dask retries the task.
    """
    from rig.take import TakeError

    runner = _STEP_RUNNERS.get(step)
    if runner is None:
        raise ValueError(f"unknown step {step!r}: choose from {', '.join(STEPS)}")
    started = time.perf_counter()
    unit_path, root_path = Path(map_path(unit, path_map)), Path(map_path(root, path_map))
    session = unit_path.name if step == "analyze" else unit_path.parent.name
    try:
        out = runner(unit_path, root_path, session, profiles)
    except (TakeError, OSError, ValueError, KeyError) as exc:
        return _answer(False, started, error=f"{type(exc).__name__}: {exc}")
    return _answer(True, started, out=out)


def _answer(ok: bool, started: float, **fields: Any) -> dict[str, Any]:
    return {
        "ok": ok,
        **fields,
        "worker": socket.gethostname(),
        "pid": os.getpid(),
        "elapsed_s": time.perf_counter() - started,
    }


def _features(take: Path, root: Path, session: str, profiles: dict | None) -> str:
    from features.extract import extract_take

    return extract_take(take, root / "features" / session, backend="numpy", profiles=profiles)["out"]


def _export(take: Path, root: Path, session: str, profiles: dict | None) -> str:
    from rig.export import export_take

    return export_take(take, root / "export" / session, overwrite=True, profiles=profiles)["directory"]


def _report(take: Path, root: Path, session: str, profiles: dict | None) -> str:
    from features.report import REPORTS_DIR, write_take_report

    return str(write_take_report(take, root / REPORTS_DIR / session, profiles=profiles))


def _analyze(session_dir: Path, root: Path, session: str, profiles: dict | None) -> str:
    from features.analysis import analyze_session

    out = root / "analysis" / session
    analyze_session(session_dir, out, backend="numpy", overwrite=True)
    return str(out)


_STEP_RUNNERS = {"features": _features, "export": _export, "report": _report, "analyze": _analyze}
