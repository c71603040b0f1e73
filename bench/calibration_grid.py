"""The skeleton calibration over where the range of motion starts: the simulator's occlusion depends on it.

::

    python3 bench/calibration_grid.py [--shifts 0,0.13,0.37,0.5,0.71,0.9,1.3,1.77,2.1,2.9] [--seeds 0,1,2] [--occlusion 0.02]

For every (shift, seed) it renders the simulator's own T-pose + ROM activity
(:mod:`rig.sim.activities`) for performer 0 offline, the ROM starting ``shift`` seconds later
than the first (so the occlusion pattern of :mod:`rig.sim.performers`, a function of the
frame index, falls differently on the exercises), runs
:func:`calibration.skeleton.estimate_skeleton` and prints the bones it could not estimate
(beyond the toes, which this marker set cannot see), the bone-length RMS error against the
simulator's truth, the largest finger standard error, and the estimate's time. Figures only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.markers import MarkerTrajectories  # noqa: E402
from calibration.skeleton import UNOBSERVABLE, estimate_skeleton  # noqa: E402
from rig.sim import skeleton as sim  # noqa: E402
from rig.sim.activities import ROM_DURATION_S  # noqa: E402
from rig.sim.conversation import Conversation  # noqa: E402
from rig.sim.performers import Performers  # noqa: E402

FPS = 90.0
FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


def rom_markers(shift: float, seed: int, occlusion: float) -> tuple[np.ndarray, dict[str, float]]:
    """Performer 0's labeled markers (n, M, 3) over a T-pose and the ROM starting at 2 s + ``shift``; the true bone lengths."""
    perf = Performers(Conversation(seed=seed), seed=seed, occlusion_rate=occlusion)
    perf.set_activity(1, "absent", at=0.0)
    t0 = 2.0 + shift
    perf.set_activity(0, "tpose", at=t0)
    perf.set_activity(0, "rom", at=t0 + 3.0)
    k0 = int(t0 * FPS) - 45
    n = int((3.0 + ROM_DURATION_S + 1.5) * FPS)
    markers = np.full((n, len(sim.MARKER_NAMES), 3), np.nan)
    for j in range(n):
        lm = perf.frame(k0 + j, (k0 + j) / FPS).labeled_markers
        mine = lm.model_id == perf.ids[0]
        markers[j, lm.marker_id[mine] - 1] = lm.position[mine]
    return markers, perf.bodies[0].bone_lengths()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shifts", default="0,0.13,0.37,0.5,0.71,0.9,1.3,1.77,2.1,2.9")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--occlusion", type=float, default=0.02)
    args = parser.parse_args()
    shifts = [float(s) for s in args.shifts.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    missing_total, rms_all, se_all, times = 0, [], [], []
    print(f"{'shift':>6} {'seed':>4}  {'RMS mm':>7} {'max finger SE mm':>17} {'time s':>7}  missing (beyond the toes)")
    for shift in shifts:
        for seed in seeds:
            markers, truth = rom_markers(shift, seed, args.occlusion)
            traj = MarkerTrajectories(np.arange(len(markers)), markers, sim.MARKER_NAMES, asset="P", fps=FPS)
            started = time.perf_counter()
            cal = estimate_skeleton(traj, strict=False)
            elapsed = time.perf_counter() - started
            missing = sorted(set(cal.missing) - set(UNOBSERVABLE))
            err = np.array([(e.length_m - truth[b]) * 1000 for b, e in cal.bones.items()])
            rms = float(np.sqrt(np.mean(err**2)))
            finger_se = max((e.se_m * 1000 for b, e in cal.bones.items() if any(f in b for f in FINGERS)), default=float("nan"))
            missing_total += len(missing)
            rms_all.append(rms)
            se_all.append(finger_se)
            times.append(elapsed)
            print(f"{shift:6.2f} {seed:4d}  {rms:7.2f} {finger_se:17.2f} {elapsed:7.1f}  {', '.join(missing) or '-'}", flush=True)
    print(f"{len(rms_all)} runs: {missing_total} bone(s) missing in all, RMS {min(rms_all):.2f}-{max(rms_all):.2f} mm, "
          f"largest finger SE {max(se_all):.2f} mm, {np.median(times):.1f} s per estimate (median)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
