"""The calibration routine on the simulated rig: bad input that must name what to redo instead
of writing a profile (`rig calibrate` end to end, against a separately started `rig sim`, is in
test_external_lab.py).

Real transports throughout (NatNet multicast, JACK through PortAudio, the pulse box pty, ZMQ);
the simulated participant follows the routine's cues through Motive's command channel.
"""

from __future__ import annotations

import contextlib
from dataclasses import replace
from pathlib import Path

import pytest

from calibration.profile import ProfileStore
from calibration.routine import STEPS, CalibrationFailed, CalibrationRoutine, Step
from rig.cli.simdevices import start_simulated_devices
from rig.coordinator import Coordinator
from rig.coordinator.config import load_config

from rig_config import sim_rig_toml

pytestmark = pytest.mark.network


def _config(tmp_path: Path, faults: str = "") -> Path:
    return sim_rig_toml(tmp_path, tmp_path / "data", "cal", faults=faults)


@contextlib.contextmanager
def _rig(tmp_path, faults):
    config = load_config(_config(tmp_path, faults))
    sim, devices = start_simulated_devices(config)
    coordinator = Coordinator(config, devices=devices, min_free_bytes=0).start()
    try:
        assert coordinator.wait_ready(30.0)
        yield coordinator, config
    finally:
        coordinator.shutdown()
        sim.stop()


def _routine(coordinator, config, steps, **options):
    return CalibrationRoutine(coordinator, "P01", asset="Performer1", channel=0, store=ProfileStore(config.storage.root),
                              other_asset="Performer2", other_channel=1, simulated=True, steps=steps, **options)  # fmt: skip


def test_a_dead_microphone_asks_to_check_it_and_writes_no_profile(tmp_path):
    # The routine's own audio step (prompt and cues), cut from 12 s to 5 s: a dead input is digital
    # silence from its first sample, and the analysis still gets a silent stretch and a spoken one.
    audio = replace(next(s for s in STEPS if s.name == "audio"), cues=((0.0, "silent"), (2.0, "speak")), seconds=5.0)
    with _rig(tmp_path, "mic-dead=1") as (coordinator, config):
        prompts = []
        with pytest.raises(CalibrationFailed, match="carries no signal") as info:
            _routine(coordinator, config, [audio], prompt=prompts.append).run()
    assert "plugged in" in info.value.what_to_redo
    assert ProfileStore(config.storage.root).versions("P01") == []
    # redone once after telling the operator what to redo; both attempts' takes are kept
    assert any("Again:" in p and "plugged in" in p for p in prompts)
    assert sorted(p.name for p in (config.storage.root / "calibration").iterdir()) == ["P01-audio", "P01-audio-2"]


def test_a_missing_hand_asks_to_check_the_glove(tmp_path):
    # 7 s: a glove that is never seen is refused at once, and the take still holds the 5 s in view
    # the analysis needs before it looks at the hands (a shorter take would be refused for that instead)
    short_rom = Step("rom", "{p}: T-pose, then the range-of-motion video", ((0.0, "tpose"), (3.0, "rom")), 7.0)
    with _rig(tmp_path, "hand-missing=1:L") as (coordinator, config):
        with pytest.raises(CalibrationFailed, match="left hand") as info:
            _routine(coordinator, config, [short_rom], attempts=1).run()
    assert "glove" in str(info.value)
    assert ProfileStore(config.storage.root).versions("P01") == []
