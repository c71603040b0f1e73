"""The echo clock mapping against a simulated server clock with drift and network jitter."""

from __future__ import annotations

import numpy as np
import pytest

from rig.natnet.clock import ServerClock

FREQ = 3_312_787  # Motive 2.1's QueryPerformanceCounter rate, from a real capture


def simulate(clock: ServerClock, *, drift_ppm: float, offset_s: float, n: int, period_s: float, seed: int,
             base_delay_us: float = 150.0, jitter_us: float = 2000.0, spike_fraction: float = 0.3):
    """Echo exchanges: each leg of the trip has a base delay plus occasional long queueing delays."""
    rng = np.random.default_rng(seed)
    truth = []
    for k in range(n):
        sent = int(1e9 + k * period_s * 1e9)
        up = base_delay_us + (rng.exponential(jitter_us) if rng.random() < spike_fraction else rng.uniform(0, 20))
        down = base_delay_us + (rng.exponential(jitter_us) if rng.random() < spike_fraction else rng.uniform(0, 20))
        at_server = sent + int(up * 1e3)
        server_s = offset_s + (at_server / 1e9) * (1 + drift_ppm * 1e-6)
        clock.add(sent, at_server + int(down * 1e3), int(round(server_s * FREQ)))
        truth.append((at_server, server_s))
    return truth


def true_local_ns(server_s: float, *, drift_ppm: float, offset_s: float) -> float:
    return (server_s - offset_s) / (1 + drift_ppm * 1e-6) * 1e9


@pytest.mark.parametrize("drift_ppm", [-40.0, 0.0, 25.0])
def test_mapping_error_is_within_the_reported_uncertainty(drift_ppm):
    clock = ServerClock(FREQ)
    offset = 1234.5
    simulate(clock, drift_ppm=drift_ppm, offset_s=offset, n=240, period_s=1.0, seed=7)
    estimate = clock.estimate()
    assert estimate.drift_ppm == pytest.approx(-drift_ppm, abs=2.0)  # local seconds per server second
    # A frame exposed now, 30 s later and 30 s earlier: mapped within the stated bound.
    for server_s in (offset + 240 * (1 + drift_ppm * 1e-6) + t for t in (-200.0, 0.0, 30.0)):
        mapped = clock.to_local_ns(int(round(server_s * FREQ)))
        error_ns = abs(mapped - true_local_ns(server_s, drift_ppm=drift_ppm, offset_s=offset))
        assert error_ns <= estimate.uncertainty_ns + 30_000  # + what 2 ppm of residual drift costs over 30 s
    assert estimate.uncertainty_ns < 200_000  # the best round trips are ~300 µs


def test_delayed_exchanges_are_not_fitted():
    clock = ServerClock(FREQ)
    simulate(clock, drift_ppm=0.0, offset_s=10.0, n=60, period_s=0.5, seed=3, spike_fraction=0.6)
    estimate = clock.estimate()
    assert estimate.samples_used < estimate.samples_seen
    assert estimate.best_rtt_ns < 400_000


def test_round_trip_conversion_and_reset():
    clock = ServerClock(FREQ)
    with pytest.raises(RuntimeError, match="not mapped"):
        clock.to_local_ns(0)
    simulate(clock, drift_ppm=10.0, offset_s=5.0, n=20, period_s=0.25, seed=1)
    local = 3_000_000_000
    assert clock.to_local_ns(round(clock.to_server_ticks(local))) == pytest.approx(local, abs=1_000)
    clock.reset()
    assert clock.estimate() is None


def test_rejects_a_nonsense_frequency():
    with pytest.raises(ValueError, match="frequency"):
        ServerClock(0)
