"""Clock models from counters: exact ratios and phases (locked), robust fits (unlocked), gaps, the lock monitor.

Floor 1: depends on numpy, scipy and the standard library only. Times are
float64 seconds (or sample positions), counters int64.

The sync channel of a take, end to end::

    ratio = nominal_ratio(48_000, 90)                           # Fraction(1600, 3) samples per pulse
    a = assign_indices(edges, ratio)                            # integer pulse indices; extra edges rejected
    gaps = find_sample_gaps(a.positions, a.indices, ratio, block_starts, overflow_blocks)
    edges = close_sample_gaps(a.positions, gaps)                # back on the gap-free sample axis
    report = detect_lock_loss(a.indices, edges, ratio)          # locked / unlocked segments, onset of a loss
    for seg in report.segments:                                 # exact ratio, fitted phase, where locked
        if seg.locked: ...

    >>> from rig.timebase import nominal_ratio
    >>> nominal_ratio(48_000, 89.91)
    Fraction(8008, 15)

Modules:

``robust``
    :class:`LineFit`; :func:`siegel_fit`, :func:`theil_sen_fit` (joint intercept),
    :func:`lower_envelope_fit` (latency-biased host times), :func:`least_squares_fit` (baseline only).
``counting``
    :func:`nominal_ratio`, :func:`assign_indices`, :func:`fit_phase`, :func:`resolve_offset`.
``segments``
    :func:`split_at_resets`, :func:`find_gaps`, :func:`find_sample_gaps`, :func:`close_sample_gaps`.
``lock``
    :class:`LockMonitor` (incremental) and :func:`detect_lock_loss` (a whole take).
"""

from .counting import (
    AmbiguityError,
    IndexAssignment,
    OffsetResolution,
    PhaseFit,
    Slip,
    assign_indices,
    exact_multiple,
    exact_rate,
    fit_phase,
    nominal_ratio,
    resolve_offset,
)
from .lock import LockEvent, LockMonitor, LockReport, LockSegment, detect_lock_loss
from .robust import MAD_TO_SIGMA, LineFit, least_squares_fit, lower_envelope_fit, siegel_fit, theil_sen_fit
from .segments import REORDER_WINDOW, Gap, SampleGap, close_sample_gaps, find_gaps, find_sample_gaps, split_at_resets

__all__ = [
    "MAD_TO_SIGMA",
    "REORDER_WINDOW",
    "AmbiguityError",
    "Gap",
    "IndexAssignment",
    "LineFit",
    "LockEvent",
    "LockMonitor",
    "LockReport",
    "LockSegment",
    "OffsetResolution",
    "PhaseFit",
    "SampleGap",
    "Slip",
    "assign_indices",
    "close_sample_gaps",
    "detect_lock_loss",
    "exact_multiple",
    "exact_rate",
    "find_gaps",
    "find_sample_gaps",
    "fit_phase",
    "least_squares_fit",
    "lower_envelope_fit",
    "nominal_ratio",
    "resolve_offset",
    "siegel_fit",
    "split_at_resets",
    "theil_sen_fit",
]
