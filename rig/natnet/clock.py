"""Map the server's high-resolution clock to the local clock from echo exchanges.

Motive answers ``NAT_ECHOREQUEST`` with the request's 8 bytes and its own clock
(QueryPerformanceCounter ticks) at reception: the base of the camera timestamps
of every frame. Each exchange brackets that server instant between the local
send and receive times, so it lies within ±RTT/2 of their midpoint (Cristian).
Exchanges delayed by a busy network or scheduler have long round trips and are
worth little, so only those close to the smallest round trip seen recently are
used (the clock filter of NTP), and a robust line through them gives the
offset and the drift between the two oscillators::

    >>> clock = ServerClock(frequency=10_000_000)
    >>> for k in range(20):          # request sent at t, answered 100 µs later
    ...     t = 1_000_000_000 + k * 250_000_000
    ...     _ = clock.add(t, t + 100_000, server_ticks=5_000_000 + (t + 50_000 - 1_000_000_000) // 100)
    >>> clock.to_local_ns(5_000_000)       # the server instant of the first midpoint
    1000000000
    >>> clock.estimate().uncertainty_ns <= 50_000 + 1
    True

The uncertainty reported is the half round trip of the best exchange (what
cannot be resolved without a symmetric path) plus the spread of the accepted
exchanges around the line.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClockEstimate:
    """The fitted mapping ``local_ns = local_ref_ns + (1 + drift) · (ticks - ticks_ref) / f``."""

    ticks_ref: int
    local_ref_ns: int
    rate: float  # local seconds per server second (1 + drift)
    uncertainty_ns: float
    best_rtt_ns: int
    samples_used: int
    samples_seen: int

    @property
    def drift_ppm(self) -> float:
        return (self.rate - 1.0) * 1e6


class ServerClock:
    """Server clock ↔ local clock from NatNet echo exchanges (thread-safe).

    ``frequency`` is the server's ``HighResClockFrequency`` (ticks per second).
    Local times are whatever clock the caller uses for send and receive times
    (``time.perf_counter_ns()`` in :class:`rig.natnet.client.NatNetClient`).
    ``window`` bounds the exchanges kept; with one echo a second it spans
    minutes, long enough to see the drift of two crystal oscillators (tens of
    ppm) and short enough to follow its temperature changes.
    """

    def __init__(self, frequency: int, window: int = 256, rtt_slack_ns: int = 50_000):
        if frequency <= 0:
            raise ValueError(f"server clock frequency must be positive, got {frequency}")
        self.frequency = int(frequency)
        self.rtt_slack_ns = int(rtt_slack_ns)
        self._samples: deque[tuple[int, int, int]] = deque(maxlen=window)  # (local mid ns, rtt ns, ticks)
        self._seen = 0
        self._estimate: ClockEstimate | None = None
        self._lock = threading.Lock()

    def add(self, sent_ns: int, received_ns: int, server_ticks: int) -> bool:
        """Record one exchange; True when it improved or confirmed the estimate."""
        rtt = received_ns - sent_ns
        if rtt < 0:
            return False
        with self._lock:
            self._seen += 1
            self._samples.append((sent_ns + rtt // 2, rtt, int(server_ticks)))
            best = min(s[1] for s in self._samples)
            if rtt > best + max(self.rtt_slack_ns, best // 2):
                return False  # a delayed exchange: keep it for the window's minimum, do not fit it
            self._estimate = self._fit(best)
            return True

    def _fit(self, best_rtt: int) -> ClockEstimate:
        limit = best_rtt + max(self.rtt_slack_ns, best_rtt // 2)
        good = [s for s in self._samples if s[1] <= limit]
        mids = np.array([s[0] for s in good], dtype=np.int64)
        ticks = np.array([s[2] for s in good], dtype=np.int64)
        ticks_ref, mid_ref = int(ticks[-1]), int(mids[-1])
        server_s = (ticks - ticks_ref) / self.frequency
        local_s = (mids - mid_ref) / 1e9
        rate, offset_s, spread_s = 1.0, float(np.median(local_s - server_s)), 0.0
        span = server_s.max() - server_s.min() if len(good) else 0.0
        if len(good) >= 5 and span > 2.0:
            # imported here, not at the top: scipy.stats takes most of a second to import, and a
            # recorder restarted after a crash must be recording again within one
            from scipy.stats import theilslopes

            rate, offset_s, *_ = theilslopes(local_s, server_s, method="joint")
        if len(good) >= 3:
            spread_s = float(np.median(np.abs(local_s - (offset_s + rate * server_s))))
        return ClockEstimate(
            ticks_ref=ticks_ref,
            local_ref_ns=mid_ref + int(round(offset_s * 1e9)),
            rate=float(rate),
            uncertainty_ns=best_rtt / 2 + spread_s * 1e9,
            best_rtt_ns=int(best_rtt),
            samples_used=len(good),
            samples_seen=self._seen,
        )

    def estimate(self) -> ClockEstimate | None:
        """The current mapping, or ``None`` before the first exchange."""
        return self._estimate

    def to_local_ns(self, server_ticks: int) -> int:
        """The local time (ns) of a server clock reading, e.g. a frame's mid-exposure."""
        e = self._require()
        return e.local_ref_ns + int(round((int(server_ticks) - e.ticks_ref) / self.frequency * e.rate * 1e9))

    def to_server_ticks(self, local_ns: int) -> float:
        """The server clock reading at a local time: the exact inverse of :meth:`to_local_ns`."""
        e = self._require()
        return e.ticks_ref + (int(local_ns) - e.local_ref_ns) / 1e9 / e.rate * self.frequency

    def reset(self) -> None:
        """Forget every exchange (the server restarted and its clock with it)."""
        with self._lock:
            self._samples.clear()
            self._estimate = None
            self._seen = 0

    def _require(self) -> ClockEstimate:
        e = self._estimate
        if e is None:
            raise RuntimeError("no echo exchange with the server yet: the server clock is not mapped")
        return e
