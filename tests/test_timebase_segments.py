"""Resets, counter gaps and audio sample gaps (rig.timebase.segments) on synthetic data with known answers."""

from __future__ import annotations

import logging
from fractions import Fraction

import numpy as np
import pytest

from rig.timebase.counting import assign_indices
from rig.timebase.segments import Gap, close_sample_gaps, find_gaps, find_sample_gaps, split_at_resets

R90 = Fraction(1600, 3)
S90 = float(R90)


# ---------------------------------------------------------------------------- resets


def test_restart_splits_late_packets_do_not():
    rng = np.random.default_rng(0)
    first = np.arange(50_000, 60_000)
    second = np.arange(0, 5000)
    c = np.r_[first, second]
    # reorder: swap some neighbours (late by up to 5 frames), duplicate a few
    for i in rng.choice(len(first) - 6, 200, replace=False):
        c[i], c[i + 5] = c[i + 5], c[i]
    c = np.insert(c, 300, c[299])
    parts = split_at_resets(c)
    assert len(parts) == 2
    assert parts[0] == slice(0, 10_001) and parts[1] == slice(10_001, 15_001)
    assert c[parts[1]][0] == 0


def test_several_resets_and_edge_cases():
    c = [10_000, 10_001, 10_002, 0, 1, 2, 3, 500, 501, 5, 6]
    assert split_at_resets(c) == [slice(0, 3), slice(3, 9), slice(9, 11)]
    assert split_at_resets([]) == []
    assert split_at_resets([7]) == [slice(0, 1)]
    assert split_at_resets([100, 60, 61], window=50) == [slice(0, 3)]
    assert split_at_resets([100, 60, 61], window=10) == [slice(0, 1), slice(1, 3)]


def test_forward_jumps_are_gaps_unless_max_jump():
    c = [1, 2, 3, 1_000_000, 1_000_001]
    assert split_at_resets(c) == [slice(0, 5)]
    assert split_at_resets(c, max_jump=10_000) == [slice(0, 3), slice(3, 5)]


def test_counters_must_be_whole_numbers():
    with pytest.raises(ValueError, match="whole numbers"):
        split_at_resets([1.0, 2.5])


# ---------------------------------------------------------------------------- gaps


def test_gaps_are_exact():
    rng = np.random.default_rng(1)
    frames = np.arange(1000, 101_000)
    lost = np.zeros(frames.size, bool)
    truth = []
    for start in np.sort(rng.choice(frames.size - 50, 40, replace=False)):
        if lost[max(start - 1, 0) : start + 22].any():
            continue
        n = int(rng.integers(1, 20))
        lost[start : start + n] = True
        truth.append((int(frames[start - 1]), n))
    got = frames[~lost]
    got = np.insert(got, 500, got[499])  # a duplicate
    got[[700, 701]] = got[[701, 700]]  # a late arrival
    gaps = find_gaps(got)
    assert [(g.after, g.missing) for g in gaps] == truth
    assert sum(g.missing for g in gaps) == int(lost.sum())
    for g in gaps:
        assert got[g.position] == g.stop and g.first == g.after + 1 and g.segment == 0


def test_gaps_per_run_across_a_restart():
    c = [50, 51, 53, 54, 0, 1, 2, 6, 7]
    gaps = find_gaps(c, window=10)
    assert gaps == [Gap(51, 1, 0, 2), Gap(2, 3, 1, 7)]


def test_gaps_with_a_step():
    c = np.arange(0, 300, 3)
    c = c[(c != 30) & (c != 33) & (c != 99)]
    gaps = find_gaps(c, step=3)
    assert [(g.after, g.missing, g.first, g.stop) for g in gaps] == [(27, 2, 30, 36), (96, 1, 99, 102)]


def test_no_gaps():
    assert find_gaps([]) == []
    assert find_gaps([5, 6, 6, 7, 8]) == []


# ---------------------------------------------------------------------------- sample gaps


def _recorded(n_pulses, seed, losses, *, drift_ppm=0.0, drift_from=0, noise=0.03, missing=0.0, blocksize=512):
    """Pulse edges as recorded: losses = [(block, blocks lost)] in a stream of ``blocksize`` blocks.

    Returns edge positions (recorded samples), true pulse indices, recorded block starts, the overflow-flagged
    blocks (recorded numbering: the first block delivered after each loss) and the true sizes.
    """
    rng = np.random.default_rng(seed)
    k = np.arange(n_pulses)
    true = 77.7 + S90 * k + np.maximum(k - drift_from, 0) * S90 * drift_ppm * 1e-6 + rng.normal(0, noise, n_pulses)
    keep = rng.random(n_pulses) >= missing
    k, true = k[keep], true[keep]
    total_blocks = int(true[-1] // blocksize) + 2
    lost_blocks = set()
    for b, m in losses:
        lost_blocks.update(range(b, b + m))
    kept_blocks = [b for b in range(total_blocks) if b not in lost_blocks]
    rec_start = {b: i * blocksize for i, b in enumerate(kept_blocks)}
    flagged = [kept_blocks.index(b + m) for b, m in losses]
    block_of = (true // blocksize).astype(int)
    inside = np.array([b not in lost_blocks for b in block_of])
    pos = np.array([rec_start[b] + (t - b * blocksize) for b, t in zip(block_of[inside], true[inside])])
    block_starts = np.arange(len(kept_blocks)) * blocksize
    return pos, k[inside], block_starts, flagged, [m * blocksize for _, m in losses]


@pytest.mark.parametrize("drift_ppm", [0.0, 20.0])
def test_overflow_sizes_to_a_tenth_of_a_sample(drift_ppm):
    losses = [(3000, 1), (9000, 2), (15_000, 5)]  # 512, 1024 and 2560 samples
    pos, k, starts, flagged, sizes = _recorded(20_000, 3, losses, drift_ppm=drift_ppm)
    gaps = find_sample_gaps(pos, k, R90, starts, flagged)
    assert len(gaps) == 3
    for g, size, block in zip(gaps, sizes, flagged):
        assert abs(g.missing_estimate - size) < 0.1
        assert g.missing == size and g.plausible and g.located and g.block == block
        assert g.at == starts[block] and g.lo < g.at <= g.hi
        assert g.uncertainty < 0.03
    closed = close_sample_gaps(pos, gaps)
    true = 77.7 + S90 * k + np.maximum(k, 0) * S90 * drift_ppm * 1e-6
    assert np.max(np.abs(closed - true)) < 0.2  # back on the device's own sample axis (edge noise 0.03)


def test_small_and_odd_losses_without_a_block_log():
    pos, k = _recorded(6000, 4, [])[:2]
    for at, g in ((1000, 1), (2500, 37), (4000, 3)):
        pos = np.where(k >= at, pos - g, pos)
    gaps = find_sample_gaps(pos, k, R90)
    assert [g.missing for g in gaps] == [1, 37, 3]
    assert [g.index_after for g in gaps] == [1000, 2500, 4000]
    assert all(abs(g.missing_estimate - m) < 0.1 and not g.located for g, m in zip(gaps, [1, 37, 3]))
    assert all(g.lo < g.at < g.hi for g in gaps)


def test_through_assign_indices_with_missing_pulses_and_drift():
    pos, k, starts, flagged, _ = _recorded(30_000, 5, [(12_000, 1)], drift_ppm=20.0, drift_from=10_000, missing=0.05)
    a = assign_indices(pos, R90)
    assert a.indices.tolist() == (k - k[0]).tolist()
    (g,) = find_sample_gaps(a.positions, a.indices, R90, starts, flagged)
    assert abs(g.missing_estimate - 512) < 0.1 and g.missing == 512


def test_outlier_edges_are_not_gaps():
    pos, k = _recorded(5000, 6, [])[:2]
    pos[[100, 2000, 2001, 3500]] += [1.5, -2.0, 2.0, 0.8]
    assert find_sample_gaps(pos, k, R90) == []


def test_a_step_up_is_flagged_not_trusted(caplog):
    pos, k = _recorded(3000, 7, [])[:2]
    pos[k >= 1500] += 21.33  # what a 512-sample loss looks like when the index across it is one short
    with caplog.at_level(logging.WARNING, logger="rig.timebase.segments"):
        (g,) = find_sample_gaps(pos, k, R90)
    assert not g.plausible and g.missing_estimate == pytest.approx(-21.33, abs=0.1)
    assert "steps up" in g.note


def test_flagged_overflow_without_a_step(caplog):
    """1600 samples (three pulse spacings exactly) lost: the train cannot see it; the block log says so."""
    pos, k = _recorded(3000, 8, [])[:2]
    starts = np.arange(0, int(pos[-1]) + 512, 512)
    b = int(np.searchsorted(starts, pos[1200])) + 0  # a block boundary just after edge 1199
    with caplog.at_level(logging.WARNING, logger="rig.timebase.segments"):
        gaps = find_sample_gaps(pos, k, R90, starts, [b])
    (g,) = gaps
    assert g.block == b and g.located and g.missing == 0 and not g.plausible
    assert "whole number of pulse spacings" in g.note


def test_sample_gap_input_checks():
    with pytest.raises(ValueError, match="strictly increasing"):
        find_sample_gaps([0.0, 1.0, 2.0], [0, 2, 2], R90)
    with pytest.raises(ValueError, match="needs block_starts"):
        find_sample_gaps([0.0, 1.0], [0, 1], R90, overflow_blocks=[1])
    assert find_sample_gaps([1.0], [0], R90) == []
