"""The sync verdict against ground truth: faults × frame rates × methods, judged by content, not by the sync map.

    python bench/sync_truth.py [--rates 90,120,360] [--faults all|NAME,...] [--seconds 20] [--check]
                               [--out DIR] [--json PATH] [--keep]

Each cell is a real take of the simulated lab recorded as a new user would: ``rig sim --truth``
started on its own as "the lab" (NatNet on UDP, the headsets played into a JACK server, the
pulse box on a pseudo-terminal, LTC on a fourth audio channel), and ``rig record`` through
``natnet://``, ``sounddevice://?hostapi=JACK&channels=1,2,3,4&sync=3&ltc=4`` and ``serial://``
URLs. From each take's logs the sync map is computed once per method, with the other evidence
taken away (:func:`rig.take.sync_inputs`):

``sync``        the pulse channel (and the NatNet frames, the pulse box, the block log)
``sync+ltc``    the pulse channel and LTC
``ltc``         LTC alone (no pulse channel)
``box``         the pulse box alone (no pulse channel, no LTC), with the delay of the audio
                against the box's lines as the ``sync+ltc`` map of the same take measured it (what a
                lab puts in ``[rates] box_delay_ms`` after one such take)
``box*``        the same with the delay left at its default (no measurement: a wider bound)

and judged by :mod:`rig.sim.judge`, which finds every played audio block in the recording by
its content and takes each frame's true mid-exposure sample from the truth: it never reads the
sync map's models, the block log or the sync channel. One row per cell: verdict, the bound it
states, the largest error of any mapped frame against the truth, how many frames are outside
the bound (a mapped frame whose audio was never recorded counts), the share of frames mapped
of those that could be (their mid-exposure was recorded), and the share mapped of the frames
no fault touched (more than 0.5 s from every fault's time).

``--check`` exits 1 when any cell has a frame outside its bound, when a ``sync`` cell states a
bound above 1 µs, or when fewer than 99 % of the untouched frames are mapped. A cell takes
about ``--seconds`` + 15 s; the whole matrix (14 faults × 3 rates) about 25 minutes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from rig.sim.judge import Judge  # noqa: E402
from rig.sim.lab import fault_times, record_lab_take  # noqa: E402
from rig.take import read_manifest, sync_inputs  # noqa: E402
from rig.take.sync import compute_sync_map  # noqa: E402
from rig.take.verdict import format_bound  # noqa: E402

#: name → (fault spec, genlock seconds of the faults, for "untouched"). Times are of the sim's
#: clock; a take starts about 4 s into it and lasts --seconds.
FAULTS: dict[str, str] = {
    "clean": "",
    "loss": "loss=0.05",
    "burst": "burst=0.01:20",
    "jitter": "jitter=2ms",
    "restart": "restart@11",
    "drop1": "overflow@10",
    "drop2": "overflow@10:2",
    "drop5": "overflow@10:5",
    "xrun": "xrun@10",
    "disconnect": "disconnect@9:4",
    "drift": "drift=20ppm@0",
    "unlock": "drift=20ppm@12",
    "jack": "jack-restart@10:3",
    "two": "overflow@9:2,restart@15",
}
METHODS = ("sync", "sync+ltc", "ltc", "box", "box*")
UNTOUCHED_S = 0.5


def inputs_for(take: Path, method: str, measured_delay_s: float | None = None):
    inputs = sync_inputs(take)
    a = inputs.audio
    if method == "sync":
        a.ltc = None
    elif method == "ltc":
        a.sync_edges = None
        inputs.pulses = None
    elif method in ("box", "box*"):
        a.sync_edges, a.ltc = None, None
        inputs.box_delay_s = measured_delay_s if method == "box" else None
    return inputs


@dataclasses.dataclass
class Cell:
    fault: str
    fps: float
    method: str
    verdict: str
    used: str
    bound_s: float
    max_error_s: float
    outside: int
    mapped: int
    recordable: int
    untouched: int
    untouched_mapped: int
    rows: int
    take: str = ""

    @property
    def mapped_share(self) -> float:
        return self.mapped / self.recordable if self.recordable else float("nan")

    @property
    def untouched_share(self) -> float:
        return self.untouched_mapped / self.untouched if self.untouched else float("nan")

    def row(self) -> str:
        return (f"{self.fault:10s} {self.fps:5.0f} {self.method:8s} {self.used:12s} {self.verdict:9s} {format_bound(self.bound_s):>8s} "
                f"{self.max_error_s * 1e6:12.4f} {self.outside:7d} {self.mapped:6d}/{self.recordable:<6d} {self.mapped_share:7.1%} "
                f"{self.untouched_share:9.1%}")  # fmt: skip


HEADER = (f"{'fault':10s} {'fps':>5s} {'method':8s} {'used':12s} {'verdict':9s} {'bound':>8s} {'max err µs':>12s} "
          f"{'outside':>7s} {'mapped/recordable':>13s} {'share':>7s} {'untouched':>9s}")  # fmt: skip


def judge_cells(take: Path, fault: str, fps: float, spec: str) -> list[Cell]:
    judge = Judge.load(take.parent.parent.parent / "truth", take)
    times = fault_times(spec)
    cells = []
    measured = None
    for method in METHODS:
        try:
            sm = compute_sync_map(inputs_for(take, method, measured))
            if method == "sync+ltc":
                measured = sm.stats.get("box_delay_s")
        except Exception as exc:  # a method with no evidence at all: say so, as a row
            print(f"  {fault} {fps:.0f} {method}: no map ({type(exc).__name__}: {exc})")
            continue
        check = judge.check(sm.frame_number, sm.mocap_segment, sm.audio_sample)
        truth_genlock = judge.genlock_of(sm.frame_number, sm.mocap_segment)
        recordable = judge.recordable(sm.frame_number, sm.mocap_segment)
        far = np.ones(len(sm.frame_number), bool)
        for t in times:
            far &= ~(np.abs(truth_genlock - t) < UNTOUCHED_S)
        untouched = far & recordable
        mapped = np.isfinite(sm.audio_sample)
        cells.append(Cell(fault, fps, method, sm.verdict, sm.method, float(sm.bound_s), check.max_error_s, check.outside(sm.bound_s),
                          check.mapped, check.recordable, int(untouched.sum()), int((untouched & mapped).sum()), check.rows,
                          str(take)))  # fmt: skip
    return cells


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rates", default="90,120,360")
    parser.add_argument("--faults", default="all", help=f"comma-separated: {', '.join(FAULTS)} (default all)")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--out", help="keep the takes here (default: a temporary directory, deleted)")
    parser.add_argument("--json", help="also write the rows here")
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--check", action="store_true", help="exit 1 when a cell breaks its promise")
    args = parser.parse_args(argv)
    names = list(FAULTS) if args.faults == "all" else [f.strip() for f in args.faults.split(",")]
    unknown = [n for n in names if n not in FAULTS]
    if unknown:
        parser.error(f"unknown fault(s) {unknown}; choose from {', '.join(FAULTS)}")
    rates = [float(r) for r in args.rates.split(",")]
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="sync-truth-"))
    cells: list[Cell] = []
    print(HEADER)
    try:
        for fps in rates:
            for name in names:
                out = root / f"{name}-{fps:.0f}"
                if out.exists():
                    shutil.rmtree(out)
                started = time.monotonic()
                take = record_lab_take(out, fps, FAULTS[name], args.seconds)
                rows = judge_cells(take, name, fps, FAULTS[name])
                for c in rows:
                    print(c.row(), flush=True)
                cells += rows
                if not (args.keep or args.out):
                    shutil.rmtree(out, ignore_errors=True)
                print(f"  ({name} at {fps:.0f} fps: {time.monotonic() - started:.0f} s; state {read_manifest(take).get('state') if take.exists() else '?'})", flush=True)
    finally:
        if not (args.keep or args.out):
            shutil.rmtree(root, ignore_errors=True)
    failures = [c for c in cells if c.outside or (c.method.startswith("sync") and c.bound_s > 1e-6) or c.untouched_share < 0.99]
    print(f"\n{len(cells)} cells; outside their bound: {sum(1 for c in cells if c.outside)}; "
          f"max error in sync cells {max((c.max_error_s for c in cells if c.method.startswith('sync')), default=0) * 1e6:.4f} µs; "
          f"cells under 99 % of untouched frames mapped: {sum(1 for c in cells if c.untouched_share < 0.99)}")  # fmt: skip
    for c in failures:
        print(f"  FAIL {c.fault} {c.fps:.0f} {c.method}: outside {c.outside}, bound {format_bound(c.bound_s)}, untouched {c.untouched_share:.1%}")
    if args.json:
        Path(args.json).write_text(json.dumps([dataclasses.asdict(c) for c in cells], indent=1) + "\n")
    return 1 if args.check and failures else 0


if __name__ == "__main__":
    sys.exit(main())
