"""Acoustic features: the numpy path's speed, openSMILE's beside it, and how well they agree.

::

    python bench/features.py [--minutes 10] [--seed 3] [--sample-rate 48000] [--fps 90] [--skip-opensmile]

One headset of the simulated rig (:class:`rig.sim.headsets.HeadsetSignal`: speaker 0's voice,
5 % bleed of speaker 1, a −70 dBFS noise floor), rendered offline for ``--minutes``, with
mocap frame centres ``φ + k·Fs/fps`` (φ = 100.25 samples: a fractional phase, as a sync map
has). Printed:

* the numpy path's speed as × real time on one core (CPU time of this process, best of 3 runs
  as ``timeit`` does: the machine is shared; BLAS/OpenMP threads are pinned to 1 before numpy
  loads) and its wall time;
* the openSMILE path's (eGeMAPSv02 LLDs on the whole signal + resampling to the frames), and
  the ratio;
* agreement over the frames where the sim says speaker 0 speaks: Pearson r of loudness,
  alpha ratio and Hammarberg (numpy vs openSMILE aligned by each group's half frame, and
  without the shift), F0 median |Δ| in semitones where both call the frame voiced, the share
  within 0.5 st, and voicing agreement.

Figures only; nothing is asserted.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from features import acoustic  # noqa: E402
from rig.sim.conversation import Conversation  # noqa: E402
from rig.sim.headsets import HeadsetSignal  # noqa: E402
from rig.sim.timeline import Timeline  # noqa: E402

PHASE = 100.25


def render(minutes: float, seed: int, sample_rate: int, fps: float) -> tuple[np.ndarray, Conversation]:
    conversation = Conversation(seed=seed)
    signal = HeadsetSignal(conversation, Timeline(fps=fps, sample_rate=sample_rate), channels=("headset1",), seed=seed)
    total = int(minutes * 60 * sample_rate)
    conversation.extend(total / sample_rate)
    blocks = [signal.render(a, min(sample_rate * 30, total - a))[:, 0] for a in range(0, total, sample_rate * 30)]
    return np.concatenate(blocks), conversation


def timed(fn, *args, **kwargs):
    cpu, wall = time.process_time(), time.perf_counter()
    result = fn(*args, **kwargs)
    return result, time.process_time() - cpu, time.perf_counter() - wall


def pearson(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    ok = mask & np.isfinite(a) & np.isfinite(b)
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def agreement(label: str, ours: acoustic.AcousticFeatures, theirs: np.ndarray, speech: np.ndarray) -> None:
    cols = {n: theirs[:, acoustic.LLD_NAMES.index(n)] for n in acoustic.LLD_NAMES}
    rs = "  ".join(f"{n} r={pearson(ours[n], cols[n], speech):.5f}" for n in ("loudness", "alpha_ratio", "hammarberg"))
    print(f"  {label:<22} {rs}")
    f0, g0 = ours["f0_semitone"], cols["f0_semitone"]
    both = speech & (f0 > 0) & (g0 > 0)
    d = np.abs(f0[both] - g0[both])
    agree = np.mean((f0[speech] > 0) == (g0[speech] > 0))
    print(f"  {'':<22} F0 median |Δ| {np.median(d):.3f} st ({np.mean(d < 0.5) * 100:.1f} % within 0.5 st, {both.sum()} frames "
          f"both voiced); voicing agreement {agree * 100:.1f} %")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--sample-rate", type=int, default=48_000)
    ap.add_argument("--fps", type=float, default=90.0)
    ap.add_argument("--skip-opensmile", action="store_true")
    args = ap.parse_args(argv)
    sr, fps = args.sample_rate, args.fps

    (x, conversation), cpu, _ = timed(render, args.minutes, args.seed, sr, fps)
    seconds = len(x) / sr
    positions = PHASE + np.arange(int((len(x) - PHASE) * fps / sr)) * (sr / fps)
    speech = conversation.speaking(0, positions / sr)
    print(f"signal: {seconds:.0f} s of simulated headset audio at {sr} Hz (rendered in {cpu:.1f} s), {len(positions)} frames "
          f"at {fps:g} fps ({sr / fps:.2f} samples per frame), {speech.mean() * 100:.0f} % speech")  # fmt: skip

    acoustic.frame_features(x[: sr * 2], sr, positions[:100], backend="numpy")  # plans and caches: not timed
    runs = [timed(acoustic.frame_features, x, sr, positions, backend="numpy") for _ in range(3)]
    ours, cpu, wall = min(runs, key=lambda r: r[1])
    print(f"numpy path:     {seconds / cpu:8.0f}x real time on one core (CPU {cpu:.2f} s, best of 3; "
          f"worst {max(r[1] for r in runs):.2f} s; wall {wall:.2f} s)")
    if args.skip_opensmile or not acoustic.opensmile_available():
        print("openSMILE path: skipped" + ("" if args.skip_opensmile else " (opensmile is not installed)"))
        return
    table, os_cpu, os_wall = timed(acoustic.opensmile_lld_table, x, sr)
    theirs, rs_cpu, rs_wall = timed(acoustic.opensmile_at, table, sr, positions)
    total = os_cpu + rs_cpu
    print(f"openSMILE path: {seconds / total:8.0f}x real time (CPU {total:.2f} s of which resampling {rs_cpu:.2f} s, "
          f"wall {os_wall + rs_wall:.2f} s)")  # fmt: skip
    print(f"numpy / openSMILE speed: {total / cpu:.0f}x")
    print(f"agreement over {speech.sum()} speech frames (numpy vs openSMILE at the mocap frames):")
    agreement("aligned (+10/+30 ms)", ours, theirs, speech)
    agreement("without the shift", ours, acoustic.opensmile_at(table, sr, positions, align=False), speech)


if __name__ == "__main__":
    main()
