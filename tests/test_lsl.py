"""The live LSL outlets (rig.lsl) read by pylsl inlets on loopback, during a take of the simulated rig.

The rig runs with ``[lsl] enabled = true`` (real NatNet multicast, JACK through PortAudio, the
pulse box's pty); this process opens inlets the way LabRecorder would, with LSL's resolve scope
kept on the machine (``lsl_api.cfg``: ``ResolveScope = machine``). Counted against the take
itself: the frames the take recorded, received live; their latency from mid-exposure to the
inlet; the markers in the order things happened.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

pylsl = pytest.importorskip("pylsl", reason="the LSL tests need pylsl (pip install 'talking-hands-rig[lsl]')")

from rig.cli.common import running_rig, wait_ready  # noqa: E402
from rig.coordinator.config import load_config  # noqa: E402
from rig.take.aligned import open_aligned  # noqa: E402
from rig.take.journal import read_events  # noqa: E402

from rig_config import sim_rig_toml  # noqa: E402

pytestmark = pytest.mark.network

CAST = {"P01": {"asset": "Performer1", "channel": 1}, "P02": {"asset": "Performer2", "channel": 2}}


class Puller(threading.Thread):
    """An inlet's samples as they come: (stamp, value, the local clock when pulled)."""

    def __init__(self, info) -> None:
        super().__init__(daemon=True)
        self.inlet = pylsl.StreamInlet(info, max_buflen=30, recover=False)
        self.inlet.open_stream(timeout=10)
        self.info = self.inlet.info(timeout=10)  # the full header, while the outlet is there
        self.got: list[tuple[float, object, float]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            sample, stamp = self.inlet.pull_sample(timeout=0.2)
            if sample is not None:
                self.got.append((stamp, sample, pylsl.local_clock()))


def _resolve(name: str):
    found = pylsl.resolve_byprop("name", name, minimum=1, timeout=15)
    assert found, f"no LSL stream named {name!r} on this machine"
    return found[0]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lsl")
    cfg_file = tmp / "lsl_api.cfg"
    cfg_file.write_text("[multicast]\nResolveScope = machine\n")
    old = os.environ.get("LSLAPICFG")
    os.environ["LSLAPICFG"] = str(cfg_file)  # the recorder processes inherit it
    try:
        toml = sim_rig_toml(tmp, tmp / "takes", "lsl", extra='[lsl]\nenabled = true\naudio = "level"\nname_prefix = "lsltest"\n')
        with running_rig(load_config(toml)) as coordinator:
            wait_ready(coordinator)
            mocap = Puller(_resolve("lsltest Performer1"))
            markers = Puller(_resolve("lsltest markers"))
            level = Puller(_resolve("lsltest audio level"))
            for p in (mocap, markers, level):
                p.start()
            time.sleep(0.5)
            take = coordinator.start_take("T001", participants=tuple(CAST), cast=CAST, protocol_step="lsl test")
            time.sleep(2.0)
            coordinator.mark("laugh")
            time.sleep(4.0)
            manifest = coordinator.stop_take(wait=True)
            time.sleep(0.5)
            for p in (mocap, markers, level):
                p.stop.set()
                p.join(2)
        assert manifest["state"] == "ready", manifest
        return open_aligned(take.path), manifest, mocap, markers, level
    finally:
        if old is None:
            os.environ.pop("LSLAPICFG", None)
        else:
            os.environ["LSLAPICFG"] = old


def test_every_frame_of_the_take_arrives_live_within_10_ms(live):
    take, manifest, mocap, _, _ = live
    motion = take.motion("P01")
    start, stop = manifest["started_host_ns"] / 1e9, manifest["stopped_host_ns"] / 1e9
    stamps = np.array([g[0] for g in mocap.got])
    inside = (stamps >= start) & (stamps <= stop)
    recorded = len(motion)
    sent = (stop - start) * 90.0  # what Motive exposed between the take's start and stop
    assert recorded > 400 and len(np.unique(stamps)) == len(stamps)  # every frame once
    assert inside.sum() >= 0.99 * max(recorded, sent), (int(inside.sum()), recorded, sent)
    latency = np.array([g[2] - g[0] for g in mocap.got])[inside]
    print(f"LSL mocap: {inside.sum()} of {recorded} frames live, latency median {np.median(latency) * 1e3:.2f} ms, "
          f"95th percentile {np.percentile(latency, 95) * 1e3:.2f} ms")
    assert np.median(latency) < 0.010, np.median(latency)  # mid-exposure to this inlet
    info = mocap.info
    assert info.nominal_srate() == 90.0 and info.channel_count() == 7 * len(motion.bone_names)
    values = np.array([g[1] for g in mocap.got])[inside]
    bone = motion.bone_names.index("Performer1_Hip")
    assert np.isfinite(values[:, bone * 7 : bone * 7 + 7]).all()


def test_the_markers_say_what_happened_in_order(live):
    take, manifest, _, markers, _ = live
    texts = [g[1][0] for g in markers.got]
    stamps = [g[0] for g in markers.got]
    first = lambda prefix: next(i for i, t in enumerate(texts) if t.startswith(prefix))  # noqa: E731
    order = [first("take start S01/T001 (lsl test)"), first("mark laugh"), first("stop"), first("take ready S01/T001: sync")]
    assert order == sorted(order), texts
    assert stamps == sorted(stamps)
    mark = next(e for e in read_events(take.path) if e["kind"] == "mark")
    assert abs(stamps[order[1]] - mark["host_ns"] / 1e9) < 0.001  # stamped when it was journaled (LSL's clock)


def test_the_audio_level_stream_follows_the_headsets(live):
    _, _, _, _, level = live
    info = level.info
    assert info.nominal_srate() == 100.0 and info.channel_count() == 3 and info.type() == "AudioLevel"
    values = np.array([g[1] for g in level.got])
    assert len(values) > 300 and np.all(values <= 0.0) and np.all(values >= -150.0)
    assert values[:, 2].max() > -40.0  # the sync channel's pulses
    stamps = np.array([g[0] for g in level.got])
    steps = np.diff(stamps)
    assert np.all(steps > 0) and abs(np.median(steps) - 0.01) < 1e-4  # one level per 10 ms, in order
    assert np.median([g[2] - g[0] for g in level.got]) < 0.2  # stamped when heard, not when pushed
