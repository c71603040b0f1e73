"""Compute a take's sync map from what its recorders logged.

::

    >>> from rig.take.sync import SyncInputs, MocapLog, AudioLog, compute_sync_map   # doctest: +SKIP
    >>> sync_map = compute_sync_map(SyncInputs(mocap=mocap_log, audio=audio_log))
    >>> sync_map.verdict, sync_map.bound_s
    ('locked', 1e-06)

The map is a pure function of the inputs, so finalize can run it again at any time (say
after a decoder fix). Which evidence places the frames, best first (the method; what each
promises is :mod:`rig.take.verdict`):

``sync_channel``
    Rising edges of the genlock pulse on a spare audio channel.
``ltc``
    SMPTE LTC from the sync generator on a spare audio channel, decoded by libltc: every
    LTC frame start is a labelled edge.
``pulse_box``
    The serial pulse box: its microsecond clock latched at every edge, mapped to host time;
    the audio is mapped to host time through its block log.
``host_clock``
    No genlock evidence: both streams against host time.

**Stretches.** The audio is cut into *stretches* in which no sample is missing: at every
flagged discontinuity (an ``input_overflow``, a recorder restart) and at every step of the
pulse train (samples lost without a flag: ``position − ratio · index`` jumps by what was
lost, modulo one pulse period). Inside a stretch, the edges' relative pulse indices are
exact (they follow from the grid) and the phase is fitted with the exact nominal ratio.

**How many pulse periods a gap holds** is what the edges cannot say: a gap of 2048 samples
at 90 fps looks like one of 448 or 981.3. Each stretch is placed on the take's genlock count
independently by every clue the take has, each with its own bound (``margin`` is the
distance of the measured offset from a rounding boundary, in periods; a clue is used only
when its error bound is under half a period):

* *NatNet frames* (frame numbers are exact genlock counters inside a run between server
  restarts): the frames received while the stretch was recorded are paired with its edges
  by host time, Motive's own latency taken out with its ticks. The bound is the host-time
  jitter and the unexplained latency between the two paths against the period: a window of
  −0.5..+0.3 period (−5.6..+3.3 ms at 90 fps, −1.4..+0.8 ms at 360 fps) pairs.
* *The pulse box* (its counter counts the same pulses): its lines are paired with the edges
  by host time the same way; window ±0.4 period.
* *LTC* on the audio: absolute labels, so every stretch that holds LTC frames is placed
  exactly, with no host time at all (an LTC frame start is measured to a fraction of a
  sample, a pulse period is hundreds of samples).
* *Motive's ticks* across a server restart: Motive's clock keeps running when frame numbers
  start again, so two runs are joined by their mid-exposure ticks (a clock error of ppm over
  seconds: far under a period).
* *The block log's host times* (last resort, only where nothing above joins two stretches):
  the host time elapsed across the gap, counted in pulses. It assumes the audio device's
  callbacks kept time with the genlock across the gap, which is what a lost buffer does not
  always do; so it never overrules a measured clue, and a disagreement is a warning.

Clues are combined as a graph of integer offsets (stretches, runs of frame numbers, runs of
the box's counter, LTC) solved from the strongest clue down; a clue that contradicts the
stretch's placement by a stronger one *disputes* the stretch, and a disputed or unplaced
stretch maps no frame (a warning says which clues disagreed). Never a guess: a frame whose
pulse cannot be decided keeps no genlock time and no audio position.

**Word-clock lock.** Per stretch the lock monitor (:mod:`rig.timebase.lock`) compares the
free slope with the nominal one; where the word clock let go, positions follow the
measured edges, smoothed by a sliding line over ±``UNLOCKED_HALF_WINDOW`` edges (a free
crystal is a straight line over a second; the edge noise averages down).

The modules: :mod:`~rig.take.sync.inputs` (what the recorders logged, the assumed latencies),
:mod:`~rig.take.sync.mocap` (runs of frame numbers), :mod:`~rig.take.sync.parts` (the audio
between flags), :mod:`~rig.take.sync.stretches` (sync-channel and LTC stretches),
:mod:`~rig.take.sync.clues` (the clues and the offset graph), :mod:`~rig.take.sync.box` (the
pulse-box method), :mod:`~rig.take.sync.compute` (:func:`compute_sync_map` and the other
methods), :mod:`~rig.take.sync.notes` (what the computation finds on the way).
"""

from .box import BOX_DRIFT_MIN_S, BOX_MIN_PIECE_S, BOX_SMOOTH_S, BOX_STEP_S, BOX_STEP_WINDOW_S
from .clues import LABEL_MARGIN, MIN_PAIRED, PAIR_MARGIN
from .compute import compute_sync_map
from .inputs import (
    AUDIO_DELAY_S,
    BOX_DELAY_S,
    BOX_UNLOCKED_PPM,
    BOX_UNLOCKED_S,
    MIN_EDGES,
    MOTIVE_PIPELINE_S,
    NETWORK_S,
    REORDER_WINDOW,
    AudioLog,
    MocapLog,
    PulseLog,
    SyncInputs,
)
from .parts import FLOOR_WINDOW_S
from .stretches import UNLOCKED_HALF_WINDOW

__all__ = [
    "AUDIO_DELAY_S",
    "BOX_DELAY_S",
    "BOX_DRIFT_MIN_S",
    "BOX_MIN_PIECE_S",
    "BOX_SMOOTH_S",
    "BOX_STEP_S",
    "BOX_STEP_WINDOW_S",
    "BOX_UNLOCKED_PPM",
    "BOX_UNLOCKED_S",
    "FLOOR_WINDOW_S",
    "LABEL_MARGIN",
    "MIN_EDGES",
    "MIN_PAIRED",
    "MOTIVE_PIPELINE_S",
    "NETWORK_S",
    "PAIR_MARGIN",
    "REORDER_WINDOW",
    "UNLOCKED_HALF_WINDOW",
    "AudioLog",
    "MocapLog",
    "PulseLog",
    "SyncInputs",
    "compute_sync_map",
]
