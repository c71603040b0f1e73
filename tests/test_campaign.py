"""rig campaign run on a Dask LocalCluster: a small campaign processed, a rerun that does no work, a bad take
reported while the others finish (features.campaign)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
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

    with pytest.raises(CampaignError, match=r"worker tcp://127\.0\.0\.1:\d+ \(.*\) does not see /nowhere/takes"):
        run_campaign(root, workers=1, steps=("export",), path_map={str(root.parent): "/nowhere"})
    assert not (root / "export").exists()  # nothing ran
