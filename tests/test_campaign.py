"""rig campaign on a Dask LocalCluster (features.campaign, features.campaign_follow): a small campaign processed, a
rerun that does no work, a bad take reported while the others finish, a worker killed mid-task, a blind worker named,
and follow taking the hand-off's backlog and a take handed off while it runs."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed", reason="the campaign needs dask distributed (pip install 'talking-hands-rig[campaign]')")

from rig.cli.common import running_rig, wait_ready  # noqa: E402
from rig.coordinator.config import load_config  # noqa: E402

from rig_config import sim_rig_toml  # noqa: E402

pytestmark = pytest.mark.network
CAST = {"P01": {"asset": "Performer1", "channel": 1}, "P02": {"asset": "Performer2", "channel": 2}}


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """Two 3-s takes of the simulated rig in session S01, and a copy of one that never finished (state stopped)."""
    tmp = tmp_path_factory.mktemp("campaign")
    root = tmp / "takes"
    with running_rig(load_config(sim_rig_toml(tmp, root, "campaign"))) as coordinator:
        wait_ready(coordinator)
        for name in ("T001", "T002"):
            coordinator.start_take(name, participants=tuple(CAST), cast=CAST, protocol_step="conversation: test")
            time.sleep(3.0)
            assert coordinator.stop_take(wait=True)["state"] == "ready"
    shutil.copytree(root / "S01" / "T002", root / "S01" / "T009")
    manifest = root / "S01" / "T009" / "take.json"
    manifest.write_text(manifest.read_text().replace('"state": "ready"', '"state": "stopped"'))  # not ready: refused
    return root


@pytest.fixture(autouse=True)
def unchanged_environment():
    """A LocalCluster's nannies set their workers' variables (OMP_NUM_THREADS, MALLOC_TRIM_THRESHOLD_,
    PYTHONHASHSEED) in the process that runs them: here pytest's, whose later subprocesses would inherit them."""
    saved = dict(os.environ)
    yield
    for name in set(os.environ) - set(saved):
        del os.environ[name]
    os.environ.update(saved)


def test_a_local_campaign_leaves_the_callers_environment_as_it_was(root):
    from features.campaign import connect

    before = dict(os.environ)
    with connect("local", 1, 1) as client:
        assert client.run(lambda: os.environ.get("OMP_NUM_THREADS")) != {}  # the workers have theirs
    assert dict(os.environ) == before


def _campaign(root: Path, *extra: str) -> dict:
    done = subprocess.run([sys.executable, "-m", "rig", "campaign", "run", str(root), "--workers", "2", "--json", *extra],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode in (0, 1), done.stderr[-3000:]
    return json.loads(done.stdout)


def test_a_campaign_runs_on_a_local_cluster_and_a_rerun_does_nothing(root):
    first = _campaign(root, "--steps", "features,report")
    by = {(Path(t["unit"]).name, t["step"]): t for t in first["tasks"]}
    assert {k for k, t in by.items() if t["ok"]} == {(n, s) for n in ("T001", "T002") for s in ("features", "report")}
    assert not by[("T009", "features")]["ok"] and "not ready" in by[("T009", "features")]["error"]  # reported, with why
    assert first["ran"] == 4 and first["failed"] == 2 and first["skipped"] == 0
    assert len({t["pid"] for t in first["tasks"] if t["ok"]}) >= 1
    for take in ("T001", "T002"):
        assert (root / "features" / "S01" / take / "features.json").is_file()
        assert (root / "reports" / "S01" / f"{take}.html").is_file()
    manifest = json.loads(Path(first["manifest"]).read_text())
    assert manifest["ran"] == 4 and all("elapsed_s" in t and "worker" in t for t in manifest["tasks"])
    again = _campaign(root, "--steps", "features,report")
    assert again["ran"] == 0 and again["skipped"] == 4  # keyed by manifest and code: nothing changed
    # a changed manifest is new work for that take only
    path = root / "S01" / "T001" / "take.json"
    path.write_text(path.read_text().replace('"conversation: test"', '"conversation: test, edited"'))
    third = _campaign(root, "--steps", "features")
    assert [(Path(t["unit"]).name, t["ok"]) for t in third["tasks"] if t["ok"]] == [("T001", True)]


def test_a_worker_that_cannot_see_the_takes_is_named_before_any_task(root):
    from features.campaign import CampaignError, run_campaign

    runs = set((root / "campaign" / "runs").glob("*.json"))
    with pytest.raises(CampaignError, match=r"worker tcp://127\.0\.0\.1:\d+ \(.*\) does not see /nowhere/takes"):
        run_campaign(root, workers=1, steps=("analyze",), path_map={str(root.parent): "/nowhere"})
    assert set((root / "campaign" / "runs").glob("*.json")) == runs  # nothing ran, no run recorded
    assert not (root / "analysis").exists()


def test_a_worker_with_other_code_is_named_before_any_task(root):
    from distributed import Client, LocalCluster

    from features.campaign import CampaignError, campaign_takes, check_placement, step_version

    takes = campaign_takes(root)
    with (
        LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1") as cluster,
        Client(cluster) as client,
    ):
        check_placement(client, root, takes, None, {"features": step_version("features")})  # the same code: fine
        with pytest.raises(CampaignError, match=r"worker tcp://127\.0\.0\.1:\d+ \(.*\) runs other code for step\(s\) "
                                                r"features than this client"):
            check_placement(client, root, takes, None, {"features": "0123456789abcdef"})


def test_a_new_calibration_profile_or_code_is_new_work(root, tmp_path):
    from features.campaign import campaign_takes, plan, record_done, step_version

    copy = tmp_path / "takes"
    shutil.copytree(root / "S01", copy / "S01")
    takes = campaign_takes(copy)
    versions = {"features": step_version("features")}
    units = [("features", t) for t in takes]
    todo, skipped = plan(copy, units, versions, {})
    assert len(todo) == len(takes) and not skipped
    for step, take, key in todo:
        record_done(copy, {"step": step, "unit": str(take), "key": key, "finished_utc": "now"})
    assert plan(copy, units, versions, {}) == ([], units)  # done, and nothing changed
    todo, _ = plan(copy, units, versions, {"P01": {"participant": "P01", "version": 2}})
    assert {u[1] for u in todo} == set(takes)  # a new profile: every take again
    todo, _ = plan(copy, units, {"features": "0" * 16}, {})
    assert {u[1] for u in todo} == set(takes)  # other code: every take again


def test_a_worker_killed_mid_task_is_retried_and_the_outputs_are_complete(root):
    from distributed import Client, LocalCluster

    from features.campaign import run_campaign

    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1") as cluster,
        Client(cluster) as watcher,
    ):
        pids = watcher.run(os.getpid)  # {worker address: its process}
        result: dict = {}
        runner = threading.Thread(
            target=lambda: result.update(run_campaign(root, scheduler=cluster.scheduler_address, steps=("export",)))
        )
        runner.start()
        killed = None
        deadline = time.monotonic() + 120
        while killed is None and time.monotonic() < deadline and runner.is_alive():
            for worker, keys in watcher.processing().items():
                if any(str(k).startswith("export-S01-T00") and not str(k).startswith("export-S01-T009") for k in keys):
                    os.kill(pids[worker], signal.SIGKILL)  # mid-task: the worker runs it on its one thread
                    killed = pids[worker]
                    break
            time.sleep(0.005)
        runner.join(300)
    assert killed is not None, "no export task was seen running"
    by = {Path(t["unit"]).name: t for t in result["tasks"]}
    assert by["T001"]["ok"] and by["T002"]["ok"], result["tasks"]
    assert killed not in {by["T001"]["pid"], by["T002"]["pid"]}  # the killed task ran again, elsewhere
    assert not by["T009"]["ok"] and "not ready" in by["T009"]["error"]
    for take in ("T001", "T002"):  # complete: every file the export's metadata names is there
        out = root / "export" / "S01" / take
        metadata = json.loads((out / "metadata.json").read_text())
        named = [f for f in metadata["files"]]
        assert {"bvh", "wav", "xdf"} <= {Path(n).suffix[1:] for n in named}
        assert all((out / n).stat().st_size > 0 for n in named)


def _record(coordinator, name: str, seconds: float = 2.0) -> None:
    coordinator.start_take(name, participants=tuple(CAST), cast=CAST, protocol_step="conversation: test")
    time.sleep(seconds)
    assert coordinator.stop_take(wait=True)["state"] == "ready"


def _wait_for(path: Path, process: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert process.poll() is None, process.communicate()[1][-3000:]
        assert time.monotonic() < deadline, f"{path} did not appear within {timeout:g} s"
        time.sleep(0.1)


def test_follow_takes_the_backlog_then_a_take_handed_off_while_it_runs(tmp_path):
    from rig.handoff import TakeConsumer

    root = tmp_path / "takes"
    toml = sim_rig_toml(tmp_path, root, "follow")
    acked = root / "spool" / "consumers" / "campaign" / "acked"
    with running_rig(load_config(toml)) as coordinator:
        wait_ready(coordinator)
        _record(coordinator, "T001")  # spooled before the follow starts: its backlog
        follow = subprocess.Popen(
            [sys.executable, "-m", "rig", "campaign", "follow", str(root), "--config", str(toml),
             "--workers", "1", "--steps", "report", "--rescan", "60", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            _wait_for(acked / "S01-T001.json", follow)
            _record(coordinator, "T002")  # heard live (the spool is listed only every 60 s)
            _wait_for(acked / "S01-T002.json", follow)
        finally:
            follow.send_signal(signal.SIGTERM)
            out, err = follow.communicate(timeout=120)
    assert follow.returncode == 0, err[-3000:]
    result = json.loads(out)
    assert [(t["name"], t["state"], t["ran"]) for t in result["takes"]] == [("S01-T001", "acked", 1), ("S01-T002", "acked", 1)]
    assert {Path(t["unit"]).name for t in result["tasks"] if t["ok"]} == {"T001", "T002"}
    for take in ("T001", "T002"):
        assert (root / "reports" / "S01" / f"{take}.html").is_file()
    assert TakeConsumer(root, name="campaign").pending() == []
    assert json.loads(Path(result["manifest"]).read_text())["kind"] == "follow"
    # the same outputs are up to date for a run: nothing to do
    again = _campaign(root, "--steps", "report")
    assert again["ran"] == 0 and again["skipped"] == 2
