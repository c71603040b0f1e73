"""The pulse train: edge positions checked against their regular grid.

Edges found on the sync channel (:mod:`rig.pulse.edges`), or a pulse box's clock values,
should sit on a grid of the nominal spacing (48 kHz / 90 Hz = 1600/3 samples per pulse);
:func:`check_pulse_train` reports the edges missing, the extra ones off the grid, the places
where the grid itself moved, and a train that is no train at all::

    >>> import numpy as np
    >>> edges = 1000.5 + np.arange(20) * 1600 / 3
    >>> report = check_pulse_train(edges, 1600 / 3)
    >>> report.ok, report.messages
    (True, [])
    >>> print(check_pulse_train(np.delete(edges, [5, 6]), 1600 / 3))
    pulse train: 18 edges, nominal spacing 533.333
      - 2 edges missing in 1 gap (2 after 3133.8)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rig.pulse.edges import EdgeStats

__all__ = ["check_pulse_train", "TrainReport", "MissingEdges", "PhaseJump"]


@dataclass(frozen=True)
class MissingEdges:
    """``count`` edges missing between the edges at positions ``after`` and ``before``."""

    after: float
    before: float
    count: int


@dataclass(frozen=True)
class PhaseJump:
    """The grid moved at the edge at ``position`` by ``offset`` samples (in −spacing/2 … +spacing/2).

    Dropped audio samples (an overflow: the offset is −lost samples, modulo the spacing),
    a lost lock, or a glitch: the train went on regularly on a new grid.
    """

    position: float
    offset: float


@dataclass
class TrainReport:
    """The result of :func:`check_pulse_train`: what is wrong with a train of edge positions.

    ``missing`` (spacings of about m·nominal, m ≥ 2), ``extra`` (positions of edges off the
    grid, or too close to the previous one), ``jumps`` (the grid moved and stayed there),
    ``no_pulses`` (nothing to align to), ``messages`` (one clear sentence per problem, for the
    take's warnings). ``ok`` is true when there is nothing to report.
    """

    n_edges: int
    nominal_spacing: float
    missing: list[MissingEdges] = field(default_factory=list)
    extra: np.ndarray = field(default_factory=lambda: np.zeros(0))
    jumps: list[PhaseJump] = field(default_factory=list)
    no_pulses: bool = False
    expected: int | None = None
    messages: list[str] = field(default_factory=list)

    @property
    def n_missing(self) -> int:
        return sum(m.count for m in self.missing)

    @property
    def ok(self) -> bool:
        return not self.messages

    def __str__(self) -> str:
        head = f"pulse train: {self.n_edges} edges, nominal spacing {self.nominal_spacing:.6g}"
        return head + ("; ok" if self.ok else "".join("\n  - " + m for m in self.messages))


def check_pulse_train(
    positions: np.ndarray,
    nominal_spacing: float,
    *,
    tolerance: float = 0.02,
    stats: EdgeStats | None = None,
    span: tuple[float, float] | None = None,
    max_listed: int = 5,
) -> TrainReport:
    """Check edge positions against a regular grid of ``nominal_spacing`` (samples per pulse).

    Walking the train, each edge is compared with the last edge on the grid: a spacing of
    m·nominal (|m − round(m)| ≤ ``tolerance``, a fraction of the spacing: 2 %, ~11 samples at
    48 kHz and 90 Hz, far above the edges' jitter and 100 ppm of drift) is on the grid,
    with round(m) − 1 edges missing before it; anything else is an *extra* edge, unless the
    train carries on regularly from it — then the grid itself moved (a :class:`PhaseJump`).
    The comparison is local, so a slowly drifting rate (a lost lock, ±100 ppm) never looks
    like an error here; the timebase measures that. A loss of samples that is a whole number
    of spacings, or within ``tolerance`` of one, cannot be seen in the train alone (it looks
    like missing edges, or like nothing); the audio block log and host times must find it.

    ``stats`` (the detector's :class:`EdgeStats`) lets the report say *why* there are no
    pulses; ``span`` = (first, end) sample of the recording says how many were expected and
    reports a train that starts late or stops early.
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 1:
        raise ValueError(f"positions must be 1-D, got shape {p.shape}")
    if not (nominal_spacing > 0 and math.isfinite(nominal_spacing)):
        raise ValueError(f"nominal_spacing must be positive, got {nominal_spacing!r}")
    if not 0 < tolerance < 0.5:
        raise ValueError(f"tolerance is a fraction of the spacing in (0, 0.5), got {tolerance!r}")
    if len(p) > 1 and np.any(np.diff(p) < 0):
        raise ValueError("positions must be in ascending order")
    nom = float(nominal_spacing)
    rep = TrainReport(n_edges=len(p), nominal_spacing=nom)
    if span is not None:
        rep.expected = int(max(0.0, (span[1] - span[0])) // nom)
    if len(p) == 0:
        rep.no_pulses = True
        rep.messages.append(_no_pulse_message(stats, span))
        return rep
    if rep.expected and len(p) < 0.01 * rep.expected:
        rep.no_pulses = True
        rep.messages.append(
            f"almost no pulses: {len(p)} edges where {rep.expected} were expected — "
            "is the sync cable unplugged? these few are probably glitches"
        )

    missing, extra, jumps = _walk(p, nom, tolerance)
    rep.missing = missing
    rep.extra = np.asarray(extra, dtype=np.float64)
    rep.jumps = jumps
    if missing:
        listed = ", ".join(f"{m.count} after {m.after:.1f}" for m in missing[:max_listed])
        more = f" and {len(missing) - max_listed} more gaps" if len(missing) > max_listed else ""
        gaps = "1 gap" if len(missing) == 1 else f"{len(missing)} gaps"
        edges = "edges" if rep.n_missing > 1 else "edge"
        rep.messages.append(f"{rep.n_missing} {edges} missing in {gaps} ({listed}{more})")
    if len(extra):
        listed = ", ".join(f"{e:.1f}" for e in extra[:max_listed])
        more = f" and {len(extra) - max_listed} more" if len(extra) > max_listed else ""
        edges = "edges" if len(extra) > 1 else "edge"
        rep.messages.append(f"{len(extra)} extra {edges} off the pulse grid (at {listed}{more})")
    for jmp in jumps[:max_listed]:
        rep.messages.append(
            f"the pulse grid moves by {jmp.offset:+.2f} samples at {jmp.position:.1f} "
            "(samples lost, lock lost, or a glitch) and continues from there"
        )
    if len(jumps) > max_listed:
        rep.messages.append(f"... and {len(jumps) - max_listed} more grid jumps")
    if span is not None:
        lead = (p[0] - span[0]) / nom
        tail = (span[1] - p[-1]) / nom
        if lead > 2:
            rep.messages.append(
                f"the pulses start {int(lead)} spacings after the start of the recording (at {p[0]:.1f})"
            )
        if tail > 2:
            rep.messages.append(
                f"the pulses stop {int(tail)} spacings before the end of the recording (at {p[-1]:.1f})"
            )
    if stats is not None and stats.polarity > 0 and stats.duty_cycle > 0.5:
        rep.messages.append(
            f"the pulses look inverted (high {100 * stats.duty_cycle:.0f} % of the time): these edges are "
            "probably the trailing ones; detect with polarity=-1 or 'auto'"
        )
    return rep


def _no_pulse_message(stats: EdgeStats | None, span) -> str:
    where = ""
    if span is not None:
        where = f" in {span[1] - span[0]:.0f} samples"
    if stats is None:
        return f"no pulses: no edges{where} — is the sync cable unplugged?"
    noise = stats.noise
    if not (noise > 0):
        return f"no pulses: no edges{where}; the channel is silent (digital zero?) — is the sync cable unplugged?"
    dbfs = 20 * math.log10(noise * math.sqrt(2.0))
    largest = stats.largest_range
    detail = f"largest level range {largest:.3g} = {largest / noise:.1f} × the noise rms {noise:.3g} ({dbfs:.0f} dBFS)"
    if stats.rejected_slow:
        detail += f"; {stats.rejected_slow} slow level changes (hum? drift?) rejected as edges"
    return f"no pulses: no edges{where} ({detail}) — is the sync cable unplugged?"


def _walk(p: np.ndarray, nom: float, tol: float):
    """Sequential grid walk, vectorised over the regular stretches."""
    d = np.diff(p) / nom
    regular = np.abs(d - 1.0) <= tol
    if regular.all():
        return [], [], []
    missing: list[MissingEdges] = []
    extra: list[float] = []
    jumps: list[PhaseJump] = []

    def on_grid(x: float, ref: float) -> tuple[bool, int]:
        m = (x - ref) / nom
        r = round(m)
        return (r >= 1 and abs(m - r) <= tol), r

    anchor = 0  # index of the last edge on the grid
    confirmed = bool(len(regular)) and bool(regular[0])  # the anchor has a regular neighbour
    i = 1
    n = len(p)
    while i < n:
        if i - 1 == anchor and regular[i - 1]:  # the common case, stepped quickly
            irregular = np.flatnonzero(~regular[i - 1 :])
            if not len(irregular):
                break
            nxt = i - 1 + int(irregular[0])  # the spacing nxt -> nxt+1 is irregular
            anchor, confirmed, i = nxt, True, nxt + 1
            continue
        good, r = on_grid(p[i], p[anchor])
        if good:
            if r >= 2:
                missing.append(MissingEdges(float(p[anchor]), float(p[i]), r - 1))
            anchor, confirmed = i, True
            i += 1
            continue
        # Off the grid of the anchor: an extra edge, or the grid moved here.
        follows = i + 1 < n and on_grid(p[i + 1], p[i])[0] and not on_grid(p[i + 1], p[anchor])[0]
        if follows:
            if not confirmed:  # the anchor never had a regular neighbour: it was the odd one
                extra.append(float(p[anchor]))
            else:
                m = (p[i] - p[anchor]) / nom
                jumps.append(PhaseJump(float(p[i]), float((m - round(m)) * nom)))
            anchor, confirmed = i, True
        else:
            extra.append(float(p[i]))
        i += 1
    extra.sort()
    return missing, extra, jumps
