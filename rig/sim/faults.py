"""Faults of the simulated rig: what goes wrong on a capture day, reproducible by seed.

One spec string configures every device, as ``rig sim --faults`` takes it::

    >>> plan = FaultPlan.parse("loss=0.05,burst=0.01:20,jitter=2ms,restart@600,drift=20ppm@600")
    >>> plan.network.loss, plan.network.burst_probability, plan.network.burst_length
    (0.05, 0.01, 20)
    >>> plan.restart_at, plan.drift_ppm, plan.drift_onset
    ([600.0], 20.0, 600.0)

Keys (times are genlock seconds from the start of the simulation; the forms and the limits of
their values are :mod:`rig.devices.simconfig`'s, which the configuration loader checks too):

=====================  ==========================================================
``loss=P``             each frame datagram lost with probability P
``burst=P:N``          a burst of N consecutive frames lost starts with probability P
``reorder=P``          a frame is held back 1–3 frame periods (arrives out of order)
``dup=P``              a frame is sent twice
``jitter=Xms``         every frame delayed by a uniform 0..X ms (± X/2 around X/2)
``truncate=P``         a frame datagram cut short at a random length
``restart@T``          Motive restarts at T (frame numbers reset, clients forgotten)
``models@T``           the asset list changes at T (a rigid body appears)
``overflow@T[:N]``     the audio interface drops N blocks (default 1) at T, with no
                       overflow flag (the loss PortAudio cannot see)
``xrun@T``             the simulated headsets' JACK client stalls for 1.5 periods at
                       T: a real JACK xrun, which PortAudio flags (nothing is lost)
``jack-restart@T:D``   the JACK server goes away at T and comes back D seconds later
                       (the audio interface unplugged and plugged in again); the
                       genlock runs on (:class:`rig.sim.timeline.HoldoverClock`)
``drift=Xppm@T``       the audio sample clock drifts X ppm from T on (word clock lost)
``pulse-miss=P``       the pulse box misses a pulse with probability P
``pulse-extra=P``      the pulse box reports a spurious pulse with probability P
``serial-noise=P``     a pulse-box line is corrupted with probability P
``stuck@T:D``          the pulse box stops reporting pulses at T for D seconds
``disconnect@T:D``     the pulse box's serial device vanishes at T for D seconds
``mic-dead=P``         performer P's headset carries only a −90 dBFS noise floor
                       (an unplugged mic: no voice, no bleed, no claps)
``hand-missing=P:H``   the glove markers of performer P's hand H (``L`` or ``R``)
                       are never seen (the suit's wrist and hand markers still are)
``swap-mics``          the two headset channels are swapped at the interface
                       (``headset1`` carries performer 2's mic and vice versa)
=====================  ==========================================================

Keys with ``@`` may be given several times (``restart@60,restart@120``), and so may
``mic-dead`` and ``hand-missing``. A performer ``P`` is its 1-based index (``1``, ``2``)
or its asset name (``Performer1``); names are checked when the rig starts::

    >>> plan = FaultPlan.parse("mic-dead=2,hand-missing=1:L,swap-mics")
    >>> plan.mic_dead, plan.hand_missing, plan.swap_mics
    ([2], [(1, 'L')], True)
"""

from __future__ import annotations

import heapq
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from rig.devices.simconfig import (
    SIM_FAULT_MAX_COUNT,
    SIM_FAULT_MAX_DRIFT_PPM,
    SIM_FAULT_MAX_JITTER_MS,
    SIM_FAULT_MAX_TIME_S,
    SIM_FAULTS,
    fault_key,
)

__all__ = ["FaultSpecError", "NetworkFaults", "FaultPlan", "FaultyLink", "drop_times"]


class FaultSpecError(ValueError):
    """A fault spec that cannot be understood; the message lists what is accepted."""

    def __init__(self, spec: str, item: str, reason: str):
        super().__init__(f"fault spec {spec!r}: {item!r}: {reason}. Accepted: {', '.join(SIM_FAULTS)}")


@dataclass
class NetworkFaults:
    """What happens to frame datagrams between the simulated Motive and its clients."""

    loss: float = 0.0
    burst_probability: float = 0.0
    burst_length: int = 0
    reorder: float = 0.0
    duplicate: float = 0.0
    jitter_s: float = 0.0
    truncate: float = 0.0

    @property
    def delays(self) -> bool:
        return self.reorder > 0 or self.jitter_s > 0

    @property
    def any(self) -> bool:
        return any((self.loss, self.burst_probability, self.reorder, self.duplicate, self.jitter_s, self.truncate))


@dataclass
class FaultPlan:
    """Every fault of one simulation run."""

    network: NetworkFaults = field(default_factory=NetworkFaults)
    restart_at: list[float] = field(default_factory=list)
    models_at: list[float] = field(default_factory=list)
    overflow_at: list[float] = field(default_factory=list)
    overflow_blocks: list[int] = field(default_factory=list)  # per overflow_at entry: blocks dropped in a row
    xrun_at: list[float] = field(default_factory=list)
    jack_restart: list[tuple[float, float]] = field(default_factory=list)
    drift_ppm: float = 0.0
    drift_onset: float | None = None
    pulse_miss: float = 0.0
    pulse_extra: float = 0.0
    serial_noise: float = 0.0
    stuck: list[tuple[float, float]] = field(default_factory=list)
    disconnect: list[tuple[float, float]] = field(default_factory=list)
    mic_dead: list[int | str] = field(default_factory=list)  # performers: 1-based index or name
    hand_missing: list[tuple[int | str, str]] = field(default_factory=list)
    swap_mics: bool = False
    spec: str = ""

    @classmethod
    def parse(cls, spec: str | None) -> "FaultPlan":
        plan = cls(spec=spec or "")
        for raw in (spec or "").split(","):
            item = raw.strip()
            if item:
                plan._apply(spec, item)
        return plan

    def _apply(self, spec: str, item: str) -> None:
        def number(text: str, what: str, unit: str = "", low: float = -math.inf, high: float = math.inf) -> float:
            text = text.strip()
            if unit and text.endswith(unit):
                text = text[: -len(unit)]
            try:
                value = float(text)
            except ValueError:
                raise FaultSpecError(spec, item, f"{what} {text!r} is not a number") from None
            if not low <= value <= high:  # also NaN
                raise FaultSpecError(spec, item, f"{what} {text}{unit} is not within {low:g}..{high:g}{unit}")
            return value

        def when(text: str) -> float:
            return number(text, "time", low=0.0, high=SIM_FAULT_MAX_TIME_S)

        def duration(text: str) -> float:
            d = number(text, "duration", low=0.0, high=SIM_FAULT_MAX_TIME_S)
            if d <= 0:
                raise FaultSpecError(spec, item, f"duration {text} is not above 0")
            return d

        def count(text: str, what: str) -> int:
            value = number(text, what, low=1, high=SIM_FAULT_MAX_COUNT)
            if value != int(value):
                raise FaultSpecError(spec, item, f"{what} {text} is not a whole number")
            return int(value)

        def probability(text: str) -> float:
            p = number(text, "probability")
            if not 0.0 <= p <= 1.0:
                raise FaultSpecError(spec, item, f"probability {p} is not within 0..1")
            return p

        def performer(text: str) -> int | str:
            text = text.strip()
            if text.isdigit():
                if int(text) not in (1, 2):
                    raise FaultSpecError(spec, item, f"performer {text} is not 1 or 2")
                return int(text)
            if not text:
                raise FaultSpecError(spec, item, "needs a performer (1, 2 or a name)")
            return text

        if item == "swap-mics":
            self.swap_mics = True
            return
        key, form = fault_key(item)
        if form == "@":
            at = item.partition("@")[2]
            if key == "overflow":
                start, sep, n_blocks = at.partition(":")
                blocks = count(n_blocks, "block count") if sep else 1
                self.overflow_at.append(when(start))
                self.overflow_blocks.append(blocks)
                return
            if key in ("restart", "models", "xrun"):
                getattr(self, f"{key}_at").append(when(at))
                return
            if key in ("stuck", "disconnect", "jack-restart"):
                start, sep, length = at.partition(":")
                if not sep:
                    raise FaultSpecError(spec, item, "needs a duration: KEY@T:D")
                getattr(self, key.replace("-", "_")).append((when(start), duration(length)))
                return
            raise FaultSpecError(spec, item, f"unknown fault {key!r}")
        if form != "=":
            raise FaultSpecError(spec, item, "expected KEY=VALUE or KEY@TIME")
        value = item.partition("=")[2]
        n = self.network
        if key == "loss":
            n.loss = probability(value)
        elif key == "burst":
            p, sep, length = value.partition(":")
            if not sep:
                raise FaultSpecError(spec, item, "needs a length: burst=P:N")
            n.burst_probability, n.burst_length = probability(p), count(length, "length")
        elif key == "reorder":
            n.reorder = probability(value)
        elif key == "dup":
            n.duplicate = probability(value)
        elif key == "jitter":
            n.jitter_s = number(value, "jitter", "ms", 0.0, SIM_FAULT_MAX_JITTER_MS) / 1000.0
        elif key == "truncate":
            n.truncate = probability(value)
        elif key == "drift":
            rate, sep, onset = value.partition("@")
            self.drift_ppm = number(rate, "drift", "ppm", -SIM_FAULT_MAX_DRIFT_PPM, SIM_FAULT_MAX_DRIFT_PPM)
            self.drift_onset = when(onset) if sep else 0.0
        elif key == "pulse-miss":
            self.pulse_miss = probability(value)
        elif key == "pulse-extra":
            self.pulse_extra = probability(value)
        elif key == "serial-noise":
            self.serial_noise = probability(value)
        elif key == "mic-dead":
            self.mic_dead.append(performer(value))
        elif key == "hand-missing":
            who, sep, hand = value.partition(":")
            if not sep or hand.strip().upper() not in ("L", "R"):
                raise FaultSpecError(spec, item, "needs a hand: hand-missing=P:L or hand-missing=P:R")
            self.hand_missing.append((performer(who), hand.strip().upper()))
        else:
            raise FaultSpecError(spec, item, f"unknown fault {key!r}")


class FaultyLink:
    """Sends datagrams through :class:`NetworkFaults`: loss, bursts, duplicates, truncation, delay.

    Decisions come from one seeded generator, so a run is reproducible. Delayed
    datagrams (jitter, reordering) go out from a small delivery thread in the
    order of their due times. ``send(packet, targets)`` returns what happened
    (``"sent"``, ``"lost"``, ``"burst"``, ``"truncated"``, ``"duplicated"``,
    ``"delayed"``), which the ground truth records.
    """

    def __init__(self, sock, faults: NetworkFaults, seed: int = 0, period_s: float = 1 / 90):
        self.sock = sock
        self.faults = faults
        self.period_s = period_s
        self._rng = np.random.default_rng(seed)
        self._burst_left = 0
        self._heap: list[tuple[float, int, bytes, tuple]] = []
        self._seq = 0
        self._cv = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        if faults.delays:
            self._thread = threading.Thread(target=self._deliver, name="sim-link", daemon=True)
            self._thread.start()

    def send(self, packet: bytes, targets: list[tuple[str, int]]) -> str:
        f = self.faults
        if not f.any:
            self._sendto(packet, targets)
            return "sent"
        rng = self._rng
        if self._burst_left > 0:
            self._burst_left -= 1
            return "burst"
        if f.burst_probability and rng.random() < f.burst_probability:
            self._burst_left = f.burst_length - 1
            return "burst"
        if f.loss and rng.random() < f.loss:
            return "lost"
        outcome = "sent"
        if f.truncate and rng.random() < f.truncate:
            packet = packet[: int(rng.integers(1, max(2, len(packet))))]
            outcome = "truncated"
        copies = 2 if f.duplicate and rng.random() < f.duplicate else 1
        if copies == 2 and outcome == "sent":
            outcome = "duplicated"
        for _ in range(copies):
            delay = rng.uniform(0, f.jitter_s) if f.jitter_s else 0.0
            if f.reorder and rng.random() < f.reorder:
                delay += self.period_s * rng.integers(1, 4)
                outcome = "delayed"
            if delay > 0:
                self._later(time.monotonic() + delay, packet, targets)
            else:
                self._sendto(packet, targets)
        return outcome

    def _sendto(self, packet: bytes, targets) -> None:
        for target in targets:
            try:
                self.sock.sendto(packet, target)
            except OSError:
                pass  # a vanished client must not stop the stream

    def _later(self, due: float, packet: bytes, targets) -> None:
        with self._cv:
            self._seq += 1
            heapq.heappush(self._heap, (due, self._seq, packet, tuple(targets)))
            self._cv.notify()

    def _deliver(self) -> None:
        with self._cv:
            while not self._stop:
                if not self._heap:
                    self._cv.wait(0.1)
                    continue
                due = self._heap[0][0]
                wait = due - time.monotonic()
                if wait > 0:
                    self._cv.wait(wait)
                    continue
                _, _, packet, targets = heapq.heappop(self._heap)
                self._sendto(packet, targets)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(1.0)


def drop_times(plan: FaultPlan, block_s: float) -> list[float]:
    """Genlock times of every block the overflow faults drop (``N`` blocks of ``block_s`` from each ``T``)."""
    counts = plan.overflow_blocks + [1] * (len(plan.overflow_at) - len(plan.overflow_blocks))
    return [t + k * block_s for t, n in zip(plan.overflow_at, counts) for k in range(n)]
