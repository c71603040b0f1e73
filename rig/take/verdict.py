"""What a sync verdict promises: the largest alignment error of any mapped frame, per method.

A sync map (:mod:`rig.take.syncmap`) places every mocap frame it can in the audio; its
*verdict* and *bound* say how far any of those placements may be from the truth. This
module is the one place that defines them (``docs/sync-verdicts.md`` is the same table
for people)::

    >>> bound_s("sync_channel", 48_000)
    1e-06
    >>> round(bound_s("ltc", 48_000) * 1e6, 2)          # one audio sample
    20.83

The bound is a *promise about every mapped frame*, checked against the simulator's ground
truth across faults by ``bench/sync_truth.py`` (an independent judge, :mod:`rig.sim.judge`,
that never reads the sync map's models). A frame whose pulse cannot be decided is left
unmapped, never placed outside the bound.

=================  =========================================================================
method             bound (every mapped frame, mid-exposure ↔ audio sample)
=================  =========================================================================
``sync_channel``   1 µs: the genlock pulse on an audio channel, edges interpolated to a
                   small fraction of a sample; the phase is fitted over thousands of edges
                   with the exact ratio (locked), or, where the word clock let go, each
                   frame follows a sliding line through the measured edges near it.
``ltc``            1 audio sample (20.8 µs at 48 kHz): LTC frame starts as libltc reports
                   them, the phase fitted over the LTC frames with the exact ratio. It
                   assumes the LTC frame starts at the mid-exposure of the mocap frame it
                   labels with subframe 0 (the sync generator's LTC-to-video phase; a
                   constant that a pulse channel measures and LTC alone cannot).
``pulse_box``      :data:`PULSE_BOX_BOUND_S` (0.5 ms) when the audio path's delivery delay
                   is configured as measured (``[rates] audio_delay_ms``), else
                   :data:`PULSE_BOX_UNMEASURED_BOUND_S` (2 ms): the box's pulses reach the
                   audio only through host time (its serial lines, the audio callbacks), each
                   fitted under its arrivals; what is left is the difference of the two
                   paths' latency floors, which is that delay.
``host_clock``     :data:`HOST_CLOCK_BOUND_S`: no genlock evidence; both streams against
                   host time. The constant latency floors of the paths are not observable.
=================  =========================================================================

Verdicts:

``locked``
    genlock evidence (sync channel or LTC), every stretch of audio on the exact nominal
    ratio, every gap sized in whole periods and every frame that has audio mapped.
``degraded``
    genlock evidence, but something fell back: the word clock lost its lock somewhere,
    frames left unmapped because a gap could not be sized, pulse edges missing or off the
    grid, the pulse box only. Still within the method's bound.
``unlocked``
    host clocks only.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

__all__ = [
    "HOST_CLOCK_BOUND_S",
    "LTC_BOUND_SAMPLES",
    "PULSE_BOX_BOUND_S",
    "PULSE_BOX_UNMEASURED_BOUND_S",
    "SYNC_CHANNEL_BOUND_S",
    "VERDICTS",
    "assess",
    "bound_s",
    "format_bound",
]

VERDICTS = ("locked", "degraded", "unlocked")
SYNC_CHANNEL_BOUND_S = 1e-6
LTC_BOUND_SAMPLES = 1.0
PULSE_BOX_BOUND_S = 0.5e-3
PULSE_BOX_UNMEASURED_BOUND_S = 2e-3
HOST_CLOCK_BOUND_S = 20e-3

# Warnings that mean the evidence itself was imperfect (the verdict drops to degraded).
_DEGRADING = (
    "off the pulse grid",
    "missing on the sync channel",
    "disagrees",
    "could not be decided",
    "lock lost",
    "left unmapped",
)


def bound_s(method: str, sample_rate: int, *, delay_measured: bool = True) -> float:
    """The largest alignment error (s) the method promises for any mapped frame.

    ``delay_measured``: the audio path's delivery delay was configured from a measurement
    (it matters to the pulse box only).
    """
    if method == "sync_channel":
        return SYNC_CHANNEL_BOUND_S
    if method == "ltc":
        return LTC_BOUND_SAMPLES / sample_rate
    if method == "pulse_box":
        return PULSE_BOX_BOUND_S if delay_measured else PULSE_BOX_UNMEASURED_BOUND_S
    if method == "host_clock":
        return HOST_CLOCK_BOUND_S
    raise ValueError(f"unknown sync method {method!r}")


def assess(
    method: str,
    segments: Iterable,
    warnings: Iterable[str],
    unmapped: Mapping[str, int],
    sample_rate: int,
    *,
    delay_measured: bool = True,
) -> tuple[str, float]:
    """``(verdict, bound_s)`` of a map made by ``method`` with these audio segments, warnings and unmapped frames."""
    bound = bound_s(method, sample_rate, delay_measured=delay_measured)
    if method == "host_clock":
        return "unlocked", bound
    modes = {s.mode for s in segments if s.kind == "audio"}
    clean = not any(any(key in w for key in _DEGRADING) for w in warnings) and not any(unmapped.values())
    if method in ("sync_channel", "ltc") and modes == {"locked"} and clean:
        return "locked", bound
    return "degraded", bound


def format_bound(seconds: float | None) -> str:
    """A bound for people: ``1 µs``, ``20.8 µs``, ``0.5 ms`` (``?`` when unknown)."""
    if seconds is None:
        return "?"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.3g} µs"
    return f"{seconds * 1e3:.3g} ms"
