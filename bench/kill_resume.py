"""kill -9 of each recorder mid-take: how long until it records again.

    python bench/kill_resume.py [--trials 10] [--fps 120] [--kinds mocap,audio,pulse] [--json PATH]

The simulated rig (``sim://`` mocap over UDP multicast, the headsets through a real JACK
server into PortAudio, the pulse box on a pty; free ports, a unique multicast group and JACK
server name) and an in-process :class:`rig.coordinator.Coordinator`, as ``rig record`` runs
them. One take is opened; per trial, one recorder process is killed with SIGKILL, and

* **resume** is the time from the kill to the receive stamp of the first record the
  restarted process wrote into its new segment (``packets.rec`` for mocap, ``blocks.rec``
  for audio, ``events.rec`` for the pulse box): data captured again, on the host clock the
  recorders stamp with (``time.perf_counter_ns``, CLOCK_MONOTONIC: one clock for every
  process);
* its parts: **detect** (kill to the supervisor's ``recorder_crashed``), **spawn** (kill to
  ``recorder_restarted``), and **journaled** (kill to ``recorder_resumed``: the first status
  of the new process, which already records by then).

The victims take turns (mocap, audio, pulse, mocap …) with ``--gap`` seconds between kills,
so that each recorder was up for ``3 * gap`` s before it is killed again: long enough for its
standby (started ``STANDBY_DELAY``, 5 s, after it came up) to be waiting. The supervisor
treats a crash within ``STABLE_AFTER`` (10 s) of a start as a crash "in a row" and backs off
(0.5 s, 1 s, …): that policy is not what is measured here, so the bench lowers
``STABLE_AFTER`` to ``2 * gap`` and every kill counts as a first crash, as one kill -9 on a
capture day would. The issue's target: resume <= 1 s, median and worst (the figures before
this work: 5.1 s mocap, 1.85 s audio and pulse).

Figures are printed as ``name: value (target ...)``, then a PASS/FAIL table; the exit status
is 0 unless the bench itself fails (a bench reports, tests assert).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's rig, not an installed one

TARGET_S = 1.0
FIRST_RECORD = {"mocap": "packets.rec", "audio": "blocks.rec", "pulse": "events.rec"}
WAIT_S = 15.0  # a resume slower than this is reported as a failure of the trial


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rig_config(root: Path, fps: float, tag: str):
    from rig.coordinator.config import parse_config

    text = f"""
[storage]
root = "{root}"
session = "kill"

[devices]
mocap = "sim://"
audio = "sim://"
pulse = "sim://"

[rates]
fps = {fps:g}

[sim]
audio = "jack"
jack_server = "rig-kill-{tag}"
"""
    return parse_config(text, source="<kill_resume>")


def first_recv_ns(path: Path) -> int | None:
    """The receive stamp of the first complete record of ``path`` (None while there is none)."""
    from rig.store import RecordFileError, RecordReader

    if not path.exists():
        return None
    try:
        with RecordReader(path, resync=True) as reader:
            for record in reader:
                return record.recv_ns
    except (RecordFileError, OSError):
        return None  # its file header not written yet
    return None


def one_trial(coordinator, take_path: Path, victim: str) -> dict:
    sup = coordinator.supervisor
    rec = sup.recorders[victim]
    segment = rec.segment + 1
    path = take_path / victim / f"segment-{segment}" / FIRST_RECORD[victim]
    seen = len(sup.events)
    killed_ns = time.perf_counter_ns()
    os.kill(rec.pid, signal.SIGKILL)
    deadline = time.monotonic() + WAIT_S
    first = None
    while first is None and time.monotonic() < deadline:
        time.sleep(0.01)
        first = first_recv_ns(path)
    while time.monotonic() < deadline and not any(e["kind"] == "recorder_resumed" for e in sup.events[seen:]):
        time.sleep(0.01)
    at = {e["kind"]: (e["at_ns"] - killed_ns) / 1e9 for e in sup.events[seen:] if e.get("name") == victim and "at_ns" in e}
    return {"victim": victim, "segment": segment, "resume_s": None if first is None else (first - killed_ns) / 1e9,
            "detect_s": at.get("recorder_crashed"), "spawn_s": at.get("recorder_restarted"),
            "journaled_s": at.get("recorder_resumed")}  # fmt: skip


def summary(values: list[float]) -> dict:
    values = sorted(values)
    p90 = values[min(len(values) - 1, int(round(0.9 * (len(values) - 1))))]
    return {"n": len(values), "min": values[0], "median": statistics.median(values), "p90": p90, "worst": values[-1]}


def run(trials: int, fps: float, kinds: list[str], gap: float, root: Path) -> list[dict]:
    from rig.cli.simdevices import start_simulated_devices
    from rig.coordinator import Coordinator
    from rig.coordinator import supervisor

    supervisor.STABLE_AFTER = 2 * gap
    tag = str(os.getpid())
    group = f"239.255.{96 + os.getpid() % 16}.{10 + os.getpid() % 240}"
    config = rig_config(root, fps, tag)
    sim, devices = start_simulated_devices(config, command_port=0, data_port=free_port(), multicast_group=group)
    results: list[dict] = []
    try:
        coordinator = Coordinator(config, devices=devices, control="tcp://127.0.0.1:*", status="tcp://127.0.0.1:*",
                                  min_free_bytes=0, recorder_log_level="WARNING").start()  # fmt: skip
        try:
            if not coordinator.wait_ready(30.0):
                raise RuntimeError(f"recorders did not come up: {coordinator.supervisor.status()}")
            take = coordinator.start_take("T001")
            time.sleep(gap)
            for i in range(trials * len(kinds)):
                victim = kinds[i % len(kinds)]
                result = one_trial(coordinator, take.path, victim)
                results.append(result)
                shown = "no data" if result["resume_s"] is None else f"{result['resume_s'] * 1e3:.0f} ms"
                print(f"  trial {i // len(kinds) + 1:2d} {victim:5s}: resume {shown} (detect "
                      f"{_ms(result['detect_s'])}, spawn {_ms(result['spawn_s'])}, journaled {_ms(result['journaled_s'])})",
                      flush=True)  # fmt: skip
                time.sleep(gap)
            manifest = coordinator.stop_take()
            print(f"  take {manifest['state']}: {len(manifest.get('warnings', []))} warning(s)", flush=True)
        finally:
            coordinator.shutdown()
    finally:
        sim.stop()
    return results


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e3:.0f} ms"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=10, help="kills per recorder (default 10)")
    parser.add_argument("--fps", type=float, default=120.0)
    parser.add_argument("--kinds", default="mocap,audio,pulse")
    parser.add_argument("--gap", type=float, default=3.0, help="seconds between kills (default 3)")
    parser.add_argument("--root", type=Path, help="where the take is written (default: a temporary folder)")
    parser.add_argument("--json", type=Path, help="write every trial and the figures here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.CRITICAL, format="%(levelname)s %(name)s: %(message)s")
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    unknown = sorted(set(kinds) - set(FIRST_RECORD))
    if unknown:
        parser.error(f"unknown recorder kind(s) {', '.join(unknown)}; known: {', '.join(FIRST_RECORD)}")
    print(f"kill -9 resume: {args.trials} trials per recorder ({', '.join(kinds)}), {args.fps:g} fps, "
          f"{args.gap:g} s between kills; {os.cpu_count()} CPUs", flush=True)  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="kill-resume-") as tmp:
        results = run(args.trials, args.fps, kinds, args.gap, args.root or Path(tmp))
    figures: dict[str, dict] = {}
    verdicts = []
    for kind in kinds:
        mine = [r for r in results if r["victim"] == kind]
        resumed = [r["resume_s"] for r in mine if r["resume_s"] is not None]
        failed = len(mine) - len(resumed)
        if not resumed:
            print(f"{kind}: never resumed in {len(mine)} trials")
            verdicts.append((kind, False))
            continue
        s = figures[kind] = summary(resumed) | {"no_data": failed}
        for part in ("detect_s", "spawn_s", "journaled_s"):
            values = [r[part] for r in mine if r[part] is not None]
            if values:
                s[part.removesuffix("_s") + "_median"] = statistics.median(values)
        print(f"{kind}_resume_s: median {s['median']:.3f}, p90 {s['p90']:.3f}, worst {s['worst']:.3f}, "
              f"min {s['min']:.3f} over {s['n']} trials (target <= {TARGET_S:g} s median and worst)"
              + (f"; {failed} trial(s) without data within {WAIT_S:g} s" if failed else ""))  # fmt: skip
        print(f"  all: {', '.join(f'{v * 1e3:.0f}' for v in resumed)} ms")
        print(f"  parts (median): detect {_ms(s.get('detect_median'))}, spawn {_ms(s.get('spawn_median'))}, "
              f"first status {_ms(s.get('journaled_median'))}")  # fmt: skip
        verdicts.append((kind, failed == 0 and s["median"] <= TARGET_S and s["worst"] <= TARGET_S))
    print("\nverdict")
    for kind, ok in verdicts:
        print(f"  {'PASS' if ok else 'FAIL'}  {kind} resume <= {TARGET_S:g} s (median and worst)")
    if args.json:
        args.json.write_text(json.dumps({"trials": results, "figures": figures}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
