"""The simulated lab run as a new user would: ``rig sim --truth`` on its own, ``rig record`` through real URLs.

::

    take = record_lab_take(Path("/tmp/cell"), fps=360, faults="overflow@10:2", seconds=20)
    judge = rig.sim.judge.Judge.load(take.parents[2] / "truth", take)

The simulator is started as its own process (the lab: Motive on UDP, the headsets on a JACK
server of its own, the pulse box on a pseudo-terminal, LTC on input 4), with free ports, a
multicast group and a JACK server name of its own, and writes its ground truth into
``OUT/truth``. ``rig record`` is given a ``rig.toml`` that names the devices by their real
URLs (``natnet://``, ``sounddevice://system?hostapi=JACK&channels=1,2,3,4&sync=3&ltc=4``,
``serial://``), exactly what a lab's configuration would say, and records ``OUT/takes/S01/T1``.
Nothing here imports the recorder side: the two halves meet only through the protocols.
"""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
from pathlib import Path

__all__ = ["fault_times", "free_port", "record_lab_take"]


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def fault_times(spec: str) -> list[float]:
    """Genlock seconds at which the spec's timed faults happen (durations give both ends)."""
    out = []
    for item in filter(None, (i.strip() for i in spec.split(","))):
        if "@" in item:
            when = item.split("@", 1)[1]
            start, _, length = when.partition(":")
            out.append(float(start))
            if item.startswith(("disconnect", "stuck")) and length:
                out.append(float(start) + float(length))
    return out


def record_lab_take(out: Path, fps: float, faults: str, seconds: float, seed: int = 0, ltc: str | None = "30") -> Path:
    """``rig sim`` as the lab and ``rig record`` through real URLs; returns the take directory (``OUT/takes/S01/T1``)."""
    out.mkdir(parents=True)
    options = dict(fps=fps, faults=faults, truth=str(out / "truth"), seed=seed, jack_server=f"bench-{os.getpid()}-{random.randint(0, 99999)}",
                   command_port=free_port(), data_port=free_port(), multicast_group=f"239.255.78.{random.randint(2, 250)}",
                   pulse_link=str(out / "pulsebox"), ltc=ltc, ltc_channel=4)  # fmt: skip
    sim = subprocess.Popen([sys.executable, "-m", "rig", "sim", "--json", "--options", json.dumps(options)], stdout=subprocess.PIPE, text=True)
    try:
        line = sim.stdout.readline()
        if not line.startswith("ready "):
            raise RuntimeError(f"rig sim did not start: {line!r}")
        ep = json.loads(line[len("ready "):])
        n = ep["natnet"]
        audio = "sounddevice://system?hostapi=JACK&rate=48000&" + ("channels=1,2,3,4&sync=3&ltc=4" if ltc else "channels=1,2,3&sync=3")
        (out / "rig.toml").write_text(f"""
[storage]
root = "{out / 'takes'}"
session = "S01"
[devices]
mocap = "natnet://127.0.0.1?command_port={n['command_port']}&multicast={1 if n['multicast'] else 0}&local=127.0.0.1"
audio = "{audio}"
pulse = "serial://{ep['pulse_box']['path']}"
[rates]
fps = {fps}
sample_rate = 48000
[bus]
control = "tcp://127.0.0.1:{free_port()}"
status = "tcp://127.0.0.1:{free_port()}"
handoff = "tcp://127.0.0.1:{free_port()}"
""")
        env = dict(os.environ, JACK_DEFAULT_SERVER=ep["jack"]["server"])
        done = subprocess.run([sys.executable, "-m", "rig", "record", "--config", str(out / "rig.toml"), "--take", "T1",
                               "--duration", str(seconds), "--json"], env=env, capture_output=True, text=True)  # fmt: skip
        (out / "record.log").write_text(done.stdout + "\n" + done.stderr)
        if done.returncode not in (0, 1):
            raise RuntimeError(f"rig record exited {done.returncode}: {done.stderr[-2000:]}")
    finally:
        sim.terminate()
        try:
            sim.wait(15)
        except subprocess.TimeoutExpired:
            sim.kill()
    return out / "takes" / "S01" / "T1"
