"""The simulated lab run as a new user would: ``rig sim --truth`` on its own, ``rig record`` through real URLs.

::

    take = record_lab_take(Path("/tmp/cell"), fps=360, faults="overflow@10:2", seconds=20)
    judge = rig.sim.judge.Judge.load(take.parents[2] / "truth", take)

The simulator is started as its own process (the lab: Motive on UDP, the headsets on a JACK
server of its own, the pulse box on a pseudo-terminal, LTC on input 4), with free ports, a
multicast group and a JACK server name of its own, and writes its ground truth into
``OUT/truth``. ``rig record`` is given a ``rig.toml`` that names the devices by their real
URLs (``natnet://``, ``sounddevice://system?hostapi=JACK&jack_server=NAME&channels=1,2,3,4&sync=3&ltc=4``,
``serial://``), exactly what a lab's configuration would say, and records ``OUT/takes/S01/T1``.
:class:`Lab` is the lab alone, for a whole routine (``rig calibrate``, ``rig session run``)
against it; ``cues=True`` says in the configuration that its Motive takes the simulator's cues.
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

__all__ = ["Lab", "fault_times", "free_port", "record_lab_take"]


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


class Lab:
    """``rig sim`` started on its own, as a lab would run it: ``Lab(out).start()`` (or ``with Lab(out) as lab``).

    ``lab.config`` is the ``rig.toml`` it wrote (storage under ``OUT/takes``, the devices by their real
    URLs, the JACK server by name in the audio URL, ``[motive] simulator = true`` when ``cues``),
    ``lab.endpoints`` what ``rig sim`` reported, ``lab.truth`` its ground truth directory.
    """

    def __init__(
        self,
        out: Path,
        *,
        fps: float = 90.0,
        faults: str = "",
        seed: int = 0,
        ltc: str | None = "30",
        cues: bool = False,
        session: str = "S01",
    ) -> None:
        self.out = Path(out)
        self.fps, self.ltc, self.cues, self.session = fps, ltc, cues, session
        self.truth = self.out / "truth"
        self.config = self.out / "rig.toml"
        self.options = dict(
            fps=fps,
            faults=faults,
            truth=str(self.truth),
            seed=seed,
            jack_server=f"lab-{os.getpid()}-{random.randint(0, 99999)}",
            command_port=free_port(),
            data_port=free_port(),
            multicast_group=f"239.255.78.{random.randint(2, 250)}",
            pulse_link=str(self.out / "pulsebox"),
            ltc=ltc,
            ltc_channel=4,
        )
        self.process: subprocess.Popen | None = None
        self.endpoints: dict = {}

    def start(self) -> "Lab":
        self.out.mkdir(parents=True, exist_ok=True)
        self.process = subprocess.Popen(
            [sys.executable, "-m", "rig", "sim", "--json", "--options", json.dumps(self.options)],
            stdout=subprocess.PIPE,
            text=True,
        )
        line = self.process.stdout.readline()
        if not line.startswith("ready "):
            self.stop()
            raise RuntimeError(f"rig sim did not start: {line!r}")
        self.endpoints = json.loads(line[len("ready ") :])
        self.config.write_text(self.config_text())
        return self

    def config_text(self) -> str:
        """The lab's ``rig.toml``: what an operator writes for this rig (see docs/real-lab.md)."""
        ep = self.endpoints
        n = ep["natnet"]
        channels = "channels=1,2,3,4&sync=3&ltc=4" if self.ltc else "channels=1,2,3&sync=3"
        audio = f"sounddevice://system?hostapi=JACK&jack_server={ep['jack']['server']}&rate=48000&{channels}"
        return f"""
[storage]
root = "{self.out / "takes"}"
session = "{self.session}"
[devices]
mocap = "natnet://127.0.0.1?command_port={n["command_port"]}&multicast={1 if n["multicast"] else 0}&local=127.0.0.1"
audio = "{audio}"
pulse = "serial://{ep["pulse_box"]["path"]}"
[rates]
fps = {self.fps}
sample_rate = 48000
[bus]
control = "tcp://127.0.0.1:{free_port()}"
status = "tcp://127.0.0.1:{free_port()}"
handoff = "tcp://127.0.0.1:{free_port()}"
""" + ("[motive]\nsimulator = true\n" if self.cues else "")

    def stop(self) -> None:
        if self.process is None:
            return
        self.process.terminate()
        try:
            self.process.wait(15)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        if self.process.stdout:
            self.process.stdout.close()
        self.process = None

    def __enter__(self) -> "Lab":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def record_lab_take(out: Path, fps: float, faults: str, seconds: float, seed: int = 0, ltc: str | None = "30") -> Path:
    """``rig sim`` as the lab and ``rig record`` through real URLs.

    Returns the take directory (``OUT/takes/S01/T1``).
    """
    out.mkdir(parents=True)
    with Lab(out, fps=fps, faults=faults, seed=seed, ltc=ltc) as lab:
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "rig",
                "record",
                "--config",
                str(lab.config),
                "--take",
                "T1",
                "--duration",
                str(seconds),
                "--json",
            ],
            capture_output=True,
            text=True,
        )
        (out / "record.log").write_text(done.stdout + "\n" + done.stderr)
        if done.returncode not in (0, 1):
            raise RuntimeError(f"rig record exited {done.returncode}: {done.stderr[-2000:]}")
    return out / "takes" / "S01" / "T1"
