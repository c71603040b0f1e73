"""A hostile NatNet sender during a take: the take keeps only what the lab sent.

``rig sim`` runs as the lab and ``rig record`` records a 20 s take through real URLs
(:class:`rig.sim.lab.Lab`). Meanwhile a stranger on the same host sends to the multicast data
group and to Motive's command port: one forged frame (a real frame's layout with tick
counters out of range and a third skeleton no model definition describes) and 2,000 random
datagrams, some of them shaped as frames. Judged by the lab's own truth (``frames.csv``:
every frame number the simulated Motive sent) and the take's files.
"""

from __future__ import annotations

import csv
import json
import random
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from rig.natnet import FrameOfData, RigidBodies, SkeletonData, encode
from rig.sim.lab import Lab
from rig.take import read_manifest, verify

pytestmark = pytest.mark.network


def _forged(frame_number: int) -> bytes:
    bones = RigidBodies.from_columns(np.arange(1, 4, dtype=np.int32) + (77 << 16), np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1)),
                                     0.0, 1)  # fmt: skip
    frame = FrameOfData(frame_number, skeletons=[SkeletonData(77, bones)], mid_exposure_ticks=2**64 - 1,
                        data_received_ticks=2**64 - 1, transmit_ticks=2**64 - 1)  # fmt: skip
    return encode(frame, "4.1")


def _random_datagrams(n: int, seed: int = 5) -> list[bytes]:
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        payload = rng.randbytes(rng.randint(0, 600))
        message_id = rng.choice([0, 1, 3, 5, 7, 7, 7, 9, 10, 11, rng.randint(0, 65535)])
        out.append(message_id.to_bytes(2, "little") + len(payload).to_bytes(2, "little") + payload)
    return out


@pytest.fixture(scope="module")
def attacked_take(tmp_path_factory):
    out = tmp_path_factory.mktemp("hostile")
    with Lab(out, ltc=None) as lab:
        natnet = lab.endpoints["natnet"]
        record = subprocess.Popen([sys.executable, "-m", "rig", "record", "--config", str(lab.config), "--take", "T1",
                                   "--duration", "20", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        time.sleep(8.0)  # the take is recording
        targets = [(natnet["multicast_group"], natnet["data_port"]), ("127.0.0.1", natnet["command_port"])]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            for target in targets:
                s.sendto(_forged(10**6), target)
            for i, datagram in enumerate(_random_datagrams(2000)):
                s.sendto(datagram, targets[i % 2])
                if i % 100 == 0:
                    time.sleep(0.01)
        stdout, stderr = record.communicate(timeout=120)
        alive = lab.process.poll() is None
    return out, record.returncode, stdout, stderr, alive


def test_the_take_is_ready_verified_and_synced(attacked_take):
    out, code, stdout, stderr, alive = attacked_take
    assert code == 0, stdout + stderr
    assert alive, "the simulated Motive died of the datagrams sent to its command port"
    take = out / "takes" / "S01" / "T1"
    manifest = read_manifest(take)
    assert manifest["state"] == "ready" and verify(take).ok
    assert (take / "sync.npz").exists() and manifest["sync"]["verdict"] == "locked", manifest.get("sync")
    # the operator is told that someone else sent datagrams
    assert any("other senders" in w for w in manifest.get("warnings") or []), manifest.get("warnings")


def test_motion_holds_only_the_lab_s_performers_and_frames(attacked_take):
    out, *_ = attacked_take
    take = out / "takes" / "S01" / "T1"
    with open(out / "truth" / "frames.csv") as f:
        sent = {int(row["frame_number"]) for row in csv.DictReader(f)}
    with np.load(take / "mocap" / "motion.npz") as motion:
        performers = sorted({k.split("/")[0] for k in motion.files if "/" in k and k.split("/")[0] != "markers"})
        assert performers == ["Performer1", "Performer2"], performers
        for who in performers:
            numbers = set(motion[f"{who}/frame_number"].tolist())
            assert numbers <= sent and len(numbers) > 15 * 90
    motion = json.loads((take / "take.json").read_text())["motion"]
    assert motion["performers"] == ["Performer1", "Performer2"]
