"""The simulated rig's one true time: the genlock reference, and the clocks that follow it.

Everything in the simulation is scheduled on the *genlock timeline* ``T``
(seconds of the sync pulse generator, origin at the start of the simulation):

* mocap frame ``k`` is exposed (mid-exposure) at ``T = k / fps``;
* the genlock reference pulse ``j`` (what the pulse box counts and the audio sync
  channel carries) comes at ``T = j · pulse_divider / fps`` — one pulse per
  exposure by default, as an eSync 2 output sends them;
* audio sample ``n`` of the interface is taken at ``T(n)``: ``n / Fs`` while the
  word clock is locked, and at a rate off by ``drift_ppm`` from ``drift_onset``
  on (the interface fell back to its internal clock).

::

    >>> tl = Timeline(fps=90, sample_rate=48_000)
    >>> tl.sample_at(tl.frame_time(3))          # 3 × 1600/3 samples
    1600.0
    >>> tl = Timeline(fps=90, sample_rate=48_000, drift_ppm=20, drift_onset=600)
    >>> round(tl.sample_at(601.0) - 601.0 * 48_000, 3)    # 20 ppm of one second
    0.96

A :class:`MasterClock` says where "now" is on that timeline. With the JACK
audio backend it is JACK's sample clock (so mocap and audio are genlocked for
real); otherwise the host's monotonic clock stands in for the reference.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Protocol


@dataclass(frozen=True)
class Timeline:
    """Genlock time ↔ audio sample index (with an optional loss of word-clock lock)."""

    fps: float = 90.0
    sample_rate: int = 48_000
    drift_ppm: float = 0.0
    drift_onset: float | None = None  # genlock seconds; None = locked throughout
    pulse_divider: int = 1  # one reference pulse every this many frames

    def __post_init__(self):
        # NTSC rates: "89.91" means 90000/1001 exactly (8008/15 samples per frame at 48 kHz)
        scaled = self.fps * 1.001
        if abs(self.fps - round(self.fps)) > 1e-6 and abs(scaled - round(scaled)) < 1e-3:
            object.__setattr__(self, "fps", round(scaled) / 1.001)

    @property
    def samples_per_frame(self) -> Fraction:
        """The exact nominal ratio, e.g. 1600/3 at 48 kHz and 90 fps."""
        return Fraction(self.sample_rate) / Fraction(self.fps).limit_denominator(1001)  # 90000/1001 → 8008/15

    def frame_time(self, k) -> float:
        return k / self.fps

    def pulse_time(self, j) -> float:
        return j * self.pulse_divider / self.fps

    def _drifting(self) -> bool:
        return self.drift_onset is not None and self.drift_ppm != 0.0

    def sample_at(self, T):
        """The (fractional) audio sample index taken at genlock time ``T`` (scalar or array)."""
        n = T * self.sample_rate
        if not self._drifting():
            return n
        import numpy as np

        extra = (
            np.maximum(np.asarray(T, dtype=float) - self.drift_onset, 0.0) * self.sample_rate * self.drift_ppm * 1e-6
        )
        return n + (extra if np.ndim(extra) else float(extra))

    def time_at_sample(self, n):
        """The genlock time of audio sample ``n`` (the inverse of :meth:`sample_at`)."""
        if not self._drifting():
            return n / self.sample_rate
        import numpy as np

        onset_sample = self.drift_onset * self.sample_rate
        n_arr = np.asarray(n, dtype=float)
        after = (n_arr - onset_sample) / (self.sample_rate * (1 + self.drift_ppm * 1e-6)) + self.drift_onset
        out = np.where(n_arr > onset_sample, after, n_arr / self.sample_rate)
        return out if np.ndim(out) else float(out)


class MasterClock(Protocol):
    """Where "now" is: the master's position in audio samples, and the host time of a position."""

    sample_rate: int

    def now_samples(self) -> float: ...

    def host_ns_at(self, samples: float) -> int: ...


class HoldoverClock:
    """A master clock that runs on when the device it follows goes away, like a lab's sync generator.

    The simulated rig is timed by JACK's sample clock (:class:`rig.sim.jack_backend.JackClock`).
    When the JACK server goes away (the ``jack-restart`` fault), the genlock does not: this
    clock then carries the position on from the last reading at the nominal rate by the host
    clock (:meth:`hold`), and follows the clock of a new server once it is there
    (:meth:`follow`; the new server is started at the position this clock has reached)::

        clock = HoldoverClock(headsets.clock, 48_000)
        clock.hold()                 # before the server stops
        ...                          # now_samples() runs on with perf_counter
        clock.follow(new_headsets.clock)
    """

    def __init__(self, clock: MasterClock, sample_rate: int):
        self.sample_rate = sample_rate
        self._clock: MasterClock | None = clock
        self._anchor: tuple[float, int] | None = None  # (samples, perf_counter_ns) of the last reading

    def hold(self) -> None:
        """Carry on alone from now (call while the followed clock still answers)."""
        clock = self._clock
        if clock is not None:
            self._anchor = (clock.now_samples(), time.perf_counter_ns())
        self._clock = None

    def follow(self, clock: MasterClock) -> None:
        self._clock = clock

    def now_samples(self) -> float:
        clock = self._clock
        if clock is not None:
            return clock.now_samples()
        if self._anchor is None:
            raise RuntimeError("the holdover clock has no reading to carry on from")
        samples, ns = self._anchor
        return samples + (time.perf_counter_ns() - ns) * self.sample_rate / 1e9

    def host_ns_at(self, samples: float) -> int:
        clock = self._clock
        if clock is not None:
            return clock.host_ns_at(samples)
        if self._anchor is None:
            raise RuntimeError("the holdover clock has no reading to carry on from")
        s0, ns = self._anchor
        return ns + int((samples - s0) * 1e9 / self.sample_rate)


class HostClock:
    """The host's monotonic clock as the master, at the nominal sample rate.

    Sample 0 is when the clock was made (``time.perf_counter_ns``).
    """

    def __init__(self, sample_rate: int = 48_000, origin_ns: int | None = None):
        self.sample_rate = sample_rate
        self.origin_ns = time.perf_counter_ns() if origin_ns is None else origin_ns

    def now_samples(self) -> float:
        return (time.perf_counter_ns() - self.origin_ns) * self.sample_rate / 1e9

    def host_ns_at(self, samples: float) -> int:
        return self.origin_ns + int(samples * 1e9 / self.sample_rate)
