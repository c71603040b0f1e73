"""rig.cli.common.session_takes: listing takes never blocks or fails on a take.json that is not a manifest."""

from __future__ import annotations

import json
import os

from rig.cli.common import session_takes


def test_session_takes_lists_what_is_not_a_manifest_for_the_job_to_refuse(tmp_path):
    # The hostile campaign (bench/hostile_campaign.py): a JSON list as take.json made `rig export` end in a
    # traceback here, and a FIFO or /dev/zero in its place would have blocked the listing for ever.
    def take(name: str) -> str:
        (tmp_path / name).mkdir()
        return str(tmp_path / name / "take.json")

    with open(take("a-list"), "w") as f:
        f.write("[1, 2, 3]")
    with open(take("b-step-int"), "w") as f:
        json.dump({"protocol_step": 5}, f)
    os.mkfifo(take("c-fifo"))
    os.symlink("/dev/zero", take("d-zero"))
    with open(take("e-calibration"), "w") as f:
        json.dump({"protocol_step": "calibration: rom"}, f)
    with open(take("f-deep"), "w") as f:
        f.write("[" * 100_000 + "]" * 100_000)
    listed = [p.name for p in session_takes(tmp_path)]
    assert listed == ["a-list", "b-step-int", "c-fifo", "d-zero", "f-deep"]
    assert "e-calibration" in [p.name for p in session_takes(tmp_path, include_calibration=True)]
