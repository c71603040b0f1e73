"""Recorder logs of a whole take, made offline from the simulation's models, with their truth.

Running the simulated rig in real time for a 20-minute take is slow; the sync
map does not need the sockets, only what the recorders would have written. This
module produces exactly that, from the same :class:`~rig.sim.timeline.Timeline`,
the same sync-channel renderer (:class:`~rig.sim.headsets.HeadsetSignal`) and the
same kinds of faults, together with the truth to measure alignment against::

    >>> take = synthesize(SyntheticSpec(duration_s=30, loss=0.05, seed=1))
    >>> len(take.frame_number) < 30 * 90                   # frames were lost
    True
    >>> take.true_audio_sample_rec[:2] / take.spec.sample_rate   # frame 0 at genlock 0
    array([0.        , 0.01111111])

Clocks of the synthetic rig:

* genlock ``T`` (truth); mocap frame ``k`` exposed at ``T = k / fps``; pulse ``j``
  at ``j · divider / fps``;
* the audio interface's sample ``n`` at ``T(n)`` (word clock, optionally drifting
  from ``drift_onset``); the recorder's own count skips the samples of a dropped
  block (an overflow);
* the host clock (``perf_counter_ns``) runs ``host_ppm`` off the genlock, from an
  arbitrary origin; every host stamp is the true host time of its event plus a
  positive latency (network, scheduler, serial line), never minus;
* the pulse box's microsecond clock runs ``box_ppm`` off the genlock.

Recorder restarts (:class:`RecorderRestart`, ``SyntheticSpec(recorder_restarts=[...])``):
a recorder process dies at genlock ``at_s`` and its successor records again from
``at_s + gap_s``, into the next segment (``<role>/segment-N/`` on disk). Nothing is logged
in between; what the restarted recorder logs goes to segment N (``*_segment`` columns). A
restarted audio recorder opens a new stream (``open_s`` before it records, at an arbitrary
sample, so its blocks lie on a new grid) whose sample counter starts again at 0
(``block_stream_first_sample``); ``block_first_sample`` is then the position in the
concatenation of the segments' files, and so is the truth::

    >>> take = synthesize(SyntheticSpec(duration_s=20, recorder_restarts=[RecorderRestart("audio", 8.0)]))
    >>> take.block_segment.max(), int(take.block_stream_first_sample[take.block_segment == 1][0]) < 48_000
    (1, True)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .conversation import Conversation
from .headsets import HeadsetSignal
from .timeline import Timeline

ROLES = ("mocap", "audio", "pulse")


@dataclass(frozen=True)
class RecorderRestart:
    """A recorder process that crashed at genlock ``at_s`` and logged again from ``at_s + gap_s``."""

    role: str  # "mocap", "audio" or "pulse"
    at_s: float
    gap_s: float = 1.5
    open_s: float = 0.3  # audio: the new stream ran this long before the take was resumed on it

    def __post_init__(self):
        if self.role not in ROLES:
            raise ValueError(f"recorder role {self.role!r} is not one of {ROLES}")
        if not self.gap_s > 0 or self.open_s < 0:
            raise ValueError(f"a restart needs gap_s > 0 and open_s >= 0, got {self.gap_s}, {self.open_s}")


@dataclass
class SyntheticSpec:
    """What a synthetic take holds: its rates, the faults of each path, the clocks' offsets, and the seed."""

    duration_s: float = 1200.0
    fps: float = 90.0
    sample_rate: int = 48_000
    block_frames: int = 1024
    seed: int = 0
    # mocap path
    loss: float = 0.0  # fraction of frames lost, in bursts
    mean_burst: float = 4.0  # frames per loss burst
    jitter_s: float = 0.002  # network delay 0..jitter on top of Motive's pipeline
    system_latency_s: float = 0.0055  # mid-exposure → transmit (the frames say it)
    restart_at_s: float | None = None  # NatNet server restart: frame numbers start again
    restart_outage_s: float = 2.0
    first_frame_number: int = 120_000
    # audio path
    overflow_at_s: list[float] = field(default_factory=list)  # a block dropped there (PortAudio flags the next one)
    silent_drops: list[tuple[float, int]] = field(default_factory=list)  # (T, n): n blocks dropped at T with no flag
    flags_without_loss_at_s: list[float] = field(
        default_factory=list
    )  # an overflow flag at T, nothing lost (a JACK xrun)
    drift_ppm: float = 0.0
    drift_onset_s: float | None = None
    callback_delay_s: float = 0.0004  # mean extra delay of the audio callback after its block
    audio_delay_s: float = 0.0003  # the audio path's delivery delay: the earliest a callback runs after its block
    # host and box clocks
    host_ppm: float = 30.0
    box_ppm: float = -15.0
    serial_delay_s: float = 0.0003  # mean delay of a pulse line after its edge
    pulse_divider: int = 1
    # recorder processes that crashed and were restarted into a new segment
    recorder_restarts: list[RecorderRestart] = field(default_factory=list)


@dataclass
class SyntheticTake:
    """What each recorder of a synthetic take logged, and the truth to measure a sync map against."""

    spec: SyntheticSpec
    timeline: Timeline
    # what the mocap recorder logged, one row per datagram in arrival order
    frame_number: np.ndarray
    recv_ns: np.ndarray
    mid_exposure_ticks: np.ndarray
    transmit_ticks: np.ndarray
    clock_frequency: int
    # what the audio recorder logged, one row per delivered block
    block_first_sample: np.ndarray  # in the recorder's own count
    block_frames: np.ndarray
    block_host_ns: np.ndarray
    block_overflow: np.ndarray  # the flag PortAudio sets on the block after a loss
    # the pulse box log
    pulse_index: np.ndarray
    pulse_box_us: np.ndarray
    pulse_host_ns: np.ndarray
    # truth
    genlock_index: np.ndarray  # k of each mocap datagram
    run: np.ndarray  # which run of frame numbers (0, then 1 after a server restart) each datagram belongs to
    true_audio_sample_rec: np.ndarray  # per genlock frame k: its audio sample position in the recorder's count
    dropped_true_samples: list[tuple[int, int]]  # (first true sample, count) of each dropped block (or restart gap)
    signal: HeadsetSignal
    # recorder segments (all 0 without restarts) and what each audio block was on its stream
    mocap_segment: np.ndarray | None = None  # per datagram
    block_segment: np.ndarray | None = None  # per block
    block_stream_first_sample: np.ndarray | None = None  # per block, in its own stream's count (what blocks.rec says)
    block_true_first: np.ndarray | None = None  # per block, true sample of its first frame
    pulse_segment: np.ndarray | None = None  # per pulse

    def alignment_error_us(
        self, frame_number: np.ndarray, mocap_segment: np.ndarray, audio_sample: np.ndarray
    ) -> np.ndarray:
        """Computed − true audio position (µs) of every row of a sync map that has one.

        Rows are (run, frame number) pairs; runs are numbered in take order, as a
        sync map numbers its mocap segments.
        """
        if not len(self.run) == len(self.frame_number) == len(self.genlock_index):
            raise ValueError("the take's datagram columns differ in length (filtered some but not all?)")
        k_of = {}
        for run, number, k in zip(self.run.tolist(), self.frame_number.tolist(), self.genlock_index.tolist()):
            k_of.setdefault((run, number), k)
        rows = np.flatnonzero(np.isfinite(audio_sample))
        k = np.array([k_of[(int(mocap_segment[r]), int(frame_number[r]))] for r in rows], dtype=np.int64)
        return (np.asarray(audio_sample)[rows] - self.true_audio_sample_rec[k]) / self.spec.sample_rate * 1e6

    def recorded_to_true(self, n_rec: np.ndarray) -> np.ndarray:
        """True sample index of recorder sample ``n_rec`` (undoing the dropped blocks and restart gaps)."""
        n = np.asarray(n_rec, dtype=np.float64)
        # the delivered block that holds it (before the first: the first; past the last: the last, extended)
        b = np.clip(np.searchsorted(self.block_first_sample, n, side="right") - 1, 0, len(self.block_first_sample) - 1)
        return self.block_true_first[b] + (n - self.block_first_sample[b])

    def segment_range(self, segment: int) -> tuple[int, int]:
        """``(first, stop)`` positions of audio segment ``segment``'s file in the concatenation."""
        rows = np.flatnonzero(self.block_segment == segment)
        if not len(rows):
            raise ValueError(f"the take has no audio segment {segment}")
        return int(self.block_first_sample[rows[0]]), int(
            self.block_first_sample[rows[-1]] + self.block_frames[rows[-1]]
        )

    def render_sync(self, first_rec: int, frames: int) -> np.ndarray:
        """The sync channel as the recorder stored it, samples ``first_rec .. first_rec+frames``."""
        true = self.recorded_to_true(np.arange(first_rec, first_rec + frames)).astype(np.int64)
        out = np.empty(frames, dtype=np.float32)
        # contiguous runs of true indices render in one call each
        breaks = np.flatnonzero(np.diff(true) != 1) + 1
        for run in np.split(np.arange(frames), breaks):
            if len(run):
                out[run] = self.signal.render(int(true[run[0]]), len(run))[:, 0]
        return out


def synthesize(spec: SyntheticSpec) -> SyntheticTake:
    """The recorder logs of the take ``spec`` describes, and their truth (every draw from ``spec.seed``)."""
    rng = np.random.default_rng(spec.seed)
    restart_rng = np.random.default_rng([spec.seed, 1])  # its own stream: restarts leave the other draws as they were
    timeline = Timeline(
        fps=spec.fps,
        sample_rate=spec.sample_rate,
        drift_ppm=spec.drift_ppm,
        drift_onset=spec.drift_onset_s,
        pulse_divider=spec.pulse_divider,
    )
    signal = HeadsetSignal(Conversation(seed=spec.seed), timeline, channels=("sync",), seed=spec.seed)
    host = _HostClock(7_000_000_000_000 + int(rng.integers(0, 10**9)), spec.host_ppm)
    # the draws in this order: mocap, audio, pulse box
    mocap = _mocap_side(spec, rng, host)
    audio = _audio_side(spec, timeline, rng, restart_rng, host)
    s_rec = _true_positions(timeline, mocap.T, audio, spec.block_frames)
    pulses = _pulse_side(spec, timeline, rng, host)
    idx, keep = mocap.idx, pulses.keep
    return SyntheticTake(
        spec=spec,
        timeline=timeline,
        frame_number=mocap.frame_number[idx],
        recv_ns=mocap.recv[idx].astype(np.int64),
        mid_exposure_ticks=mocap.mid_ticks[idx],
        transmit_ticks=(mocap.transmit_host[idx] * mocap.freq / 1e9).astype(np.int64),
        clock_frequency=mocap.freq,
        block_first_sample=audio.first_rec,
        block_frames=np.full(len(audio.first_rec), spec.block_frames, np.int64),
        block_host_ns=audio.host.astype(np.int64),
        block_overflow=audio.overflow,
        pulse_index=pulses.j[keep],
        pulse_box_us=pulses.box_us[keep],
        pulse_host_ns=pulses.line_host[keep].astype(np.int64),
        genlock_index=mocap.k[idx],
        run=mocap.run[idx],
        true_audio_sample_rec=s_rec,
        dropped_true_samples=audio.drops,
        signal=signal,
        mocap_segment=mocap.segment[idx],
        block_segment=audio.segment,
        block_stream_first_sample=audio.stream_first,
        block_true_first=audio.delivered_true,
        pulse_segment=pulses.segment[keep],
    )


@dataclass(frozen=True)
class _HostClock:
    """The host clock (``perf_counter_ns``): ``ppm`` off the genlock, from an arbitrary origin."""

    origin_ns: int
    ppm: float

    def __call__(self, T) -> np.ndarray:
        """Host ns at genlock time ``T`` (s)."""
        return self.origin_ns + np.asarray(T, dtype=np.float64) * (1 + self.ppm * 1e-6) * 1e9


@dataclass
class _MocapSide:
    """Every genlock frame of the take (``k``, exposed at ``T``) as Motive sent it; ``idx``: the datagrams the
    recorder logged, in arrival order."""

    k: np.ndarray
    T: np.ndarray
    frame_number: np.ndarray
    run: np.ndarray
    freq: int
    mid_ticks: np.ndarray
    transmit_host: np.ndarray
    recv: np.ndarray
    segment: np.ndarray
    idx: np.ndarray


def _mocap_side(spec: SyntheticSpec, rng: np.random.Generator, host: _HostClock) -> _MocapSide:
    """Frames lost in bursts, a server restart, Motive's latency and the network's jitter, recorder restarts."""
    n_frames = int(spec.duration_s * spec.fps)
    k = np.arange(n_frames, dtype=np.int64)
    T = k / spec.fps
    frame_number = spec.first_frame_number + k
    keep = np.ones(n_frames, bool)
    run = np.zeros(n_frames, np.int64)
    if spec.loss > 0:
        starts = rng.random(n_frames) < spec.loss / spec.mean_burst
        for s in np.flatnonzero(starts):
            keep[s : s + max(1, int(rng.geometric(1 / spec.mean_burst)))] = False
    if spec.restart_at_s is not None:
        r0 = int(spec.restart_at_s * spec.fps)
        r1 = int((spec.restart_at_s + spec.restart_outage_s) * spec.fps)
        keep[r0:r1] = False
        frame_number[r1:] = 1 + (k[r1:] - r1)
        run[r1:] = 1
    freq = 10_000_000
    exposure_host = host(T)
    mid_ticks = (exposure_host * freq / 1e9).astype(np.int64)
    transmit_host = exposure_host + spec.system_latency_s * 1e9 + rng.uniform(0, 0.0003, n_frames) * 1e9
    recv = transmit_host + 50_000 + rng.uniform(0, spec.jitter_s, n_frames) * 1e9
    mocap_segment = np.zeros(n_frames, np.int64)
    for r in spec.recorder_restarts:
        if r.role == "mocap":  # the recorder was down: nothing received is logged
            keep &= ~((recv >= host(r.at_s)) & (recv < host(r.at_s + r.gap_s)))
            mocap_segment += recv >= host(r.at_s + r.gap_s)
    order = np.argsort(recv[keep], kind="stable")  # jitter may reorder arrivals
    idx = np.flatnonzero(keep)[order]
    return _MocapSide(k, T, frame_number, run, freq, mid_ticks, transmit_host, recv, mocap_segment, idx)


@dataclass
class _AudioSide:
    """The blocks of the take's audio streams (``true_first``, and which were ``dropped``) and what the recorder
    logged of the delivered ones; ``drops``: (first true sample, count) of every dropped block and restart gap."""

    true_first: np.ndarray
    dropped: np.ndarray
    delivered_true: np.ndarray
    first_rec: np.ndarray
    stream_first: np.ndarray
    segment: np.ndarray
    host: np.ndarray
    overflow: np.ndarray
    drops: list[tuple[int, int]]


def _audio_side(
    spec: SyntheticSpec,
    timeline: Timeline,
    rng: np.random.Generator,
    restart_rng: np.random.Generator,
    host: _HostClock,
) -> _AudioSide:
    """The audio streams' blocks, the ones dropped (flagged or not), and the block log of the delivered ones."""
    bf = spec.block_frames
    streams = _audio_streams(spec, timeline, restart_rng)
    block_true_first, block_stream_first, block_segment = _stream_blocks(spec, timeline, streams)
    drops, silent = _dropped_blocks(spec, timeline, block_true_first)
    dropped = np.isin(block_true_first, [d[0] for d in drops])
    delivered_true = block_true_first[~dropped]
    block_segment = block_segment[~dropped]
    # A stream counts the frames it delivered (a dropped block is not counted): from the first recorded block on,
    # contiguous.
    block_stream_first = block_stream_first[~dropped]
    for number in range(len(streams)):
        rows = np.flatnonzero(block_segment == number)
        if len(rows):
            block_stream_first[rows] = block_stream_first[rows[0]] + np.arange(len(rows), dtype=np.int64) * bf
    block_first_rec = np.arange(len(delivered_true), dtype=np.int64) * bf  # the concatenation of the recorded files
    end_T = timeline.time_at_sample(delivered_true + bf)
    block_host = host(end_T) + (spec.audio_delay_s + rng.exponential(spec.callback_delay_s, len(delivered_true))) * 1e9
    overflow_flag = _overflow_flags(spec, timeline, delivered_true, drops, silent)
    for number in range(1, len(streams)):  # a restart gap: from the end of one segment's blocks to the next's first
        rows = np.flatnonzero(block_segment == number)
        if len(rows) and rows[0] > 0:
            end_before = int(delivered_true[rows[0] - 1]) + bf
            drops.append((end_before, int(delivered_true[rows[0]]) - end_before))
    drops.sort()
    return _AudioSide(
        block_true_first,
        dropped,
        delivered_true,
        block_first_rec,
        block_stream_first,
        block_segment,
        block_host,
        overflow_flag,
        drops,
    )


def _audio_streams(
    spec: SyntheticSpec, timeline: Timeline, restart_rng: np.random.Generator
) -> list[tuple[int, float | None, float | None]]:
    """One PortAudio stream per audio recorder process: (true sample of its count's 0, first and stop genlock time
    recorded)."""
    bf = spec.block_frames
    audio_restarts = sorted((r for r in spec.recorder_restarts if r.role == "audio"), key=lambda r: r.at_s)
    streams = [(0, None, audio_restarts[0].at_s if audio_restarts else None)]
    for i, r in enumerate(audio_restarts):
        origin = int(timeline.sample_at(r.at_s + r.gap_s - r.open_s)) + int(restart_rng.integers(0, bf))
        streams.append((origin, r.at_s + r.gap_s, audio_restarts[i + 1].at_s if i + 1 < len(audio_restarts) else None))
    return streams


def _stream_blocks(
    spec: SyntheticSpec, timeline: Timeline, streams: list[tuple[int, float | None, float | None]]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every block the streams recorded: its true first sample, its first in its stream's count, its stream."""
    total_true = int(timeline.sample_at(spec.duration_s))
    bf = spec.block_frames
    true_first, stream_first, segment_of_block = [], [], []
    for number, (origin, t_start, t_stop) in enumerate(streams):
        grid = np.arange(origin, total_true - bf, bf, dtype=np.int64)
        ends = timeline.time_at_sample(grid + bf)  # a block is delivered (its callback runs) when its last frame is in
        inside = np.ones(len(grid), bool)
        if t_start is not None:
            inside &= ends >= t_start
        if t_stop is not None:
            inside &= ends < t_stop
        true_first.append(grid[inside])
        stream_first.append(grid[inside] - origin)
        segment_of_block.append(np.full(int(inside.sum()), number, np.int64))
    return np.concatenate(true_first), np.concatenate(stream_first), np.concatenate(segment_of_block)


def _dropped_blocks(
    spec: SyntheticSpec, timeline: Timeline, block_true_first: np.ndarray
) -> tuple[list[tuple[int, int]], set[int]]:
    """(first true sample, count) of every block dropped by an overflow or silently, and the silent ones' firsts."""
    bf = spec.block_frames
    drops = []
    silent: set[int] = set()
    for t_drop, n_blocks in sorted([(t, 1) for t in spec.overflow_at_s] + [(t, -n) for t, n in spec.silent_drops]):
        s_drop = int(timeline.sample_at(t_drop))
        hit = np.flatnonzero((block_true_first <= s_drop) & (s_drop < block_true_first + bf))
        for h in hit[:1]:
            for b in range(int(h), min(int(h) + abs(n_blocks), len(block_true_first))):
                drops.append((int(block_true_first[b]), bf))
                if n_blocks < 0:
                    silent.add(int(block_true_first[b]))
    return drops, silent


def _overflow_flags(
    spec: SyntheticSpec, timeline: Timeline, delivered_true: np.ndarray, drops: list[tuple[int, int]], silent: set[int]
) -> np.ndarray:
    """PortAudio's flag on the block after each loss it saw, and on the blocks of the flags without a loss."""
    overflow_flag = np.zeros(len(delivered_true), bool)
    for first, _ in drops:
        after = np.searchsorted(delivered_true, first)
        if after < len(overflow_flag) and first not in silent:
            overflow_flag[after] = True
    for t_flag in spec.flags_without_loss_at_s:
        after = np.searchsorted(delivered_true, int(timeline.sample_at(t_flag)))
        if after < len(overflow_flag):
            overflow_flag[after] = True
    return overflow_flag


def _true_positions(timeline: Timeline, T: np.ndarray, audio: _AudioSide, bf: int) -> np.ndarray:
    """True audio position of every genlock frame, in the recorder's count.

    From the block (delivered or dropped, which sits where the next delivered one starts) at or before it.
    """
    s_true = np.asarray(timeline.sample_at(T), dtype=np.float64)
    position_of_block = np.r_[0, np.cumsum(np.where(audio.dropped, 0, bf))[:-1]]
    b = np.clip(np.searchsorted(audio.true_first, s_true, side="right") - 1, 0, len(audio.true_first) - 1)
    return position_of_block[b] + (s_true - audio.true_first[b])


@dataclass
class _PulseSide:
    """Every pulse ``j`` of the take: the box's µs clock at its edge, its line's host arrival, whether it was logged
    (``keep``) and into which segment."""

    j: np.ndarray
    box_us: np.ndarray
    line_host: np.ndarray
    keep: np.ndarray
    segment: np.ndarray


def _pulse_side(spec: SyntheticSpec, timeline: Timeline, rng: np.random.Generator, host: _HostClock) -> _PulseSide:
    """The pulse box's lines: its own clock ``box_ppm`` off the genlock, a serial delay, recorder restarts."""
    n_pulses = int(spec.duration_s * spec.fps / spec.pulse_divider)
    j = np.arange(n_pulses, dtype=np.int64)
    Tj = timeline.pulse_time(j)
    box_us = (5_000_000 + Tj * (1 + spec.box_ppm * 1e-6) * 1e6).astype(np.int64)
    line_host = host(Tj) + (0.00008 + rng.exponential(spec.serial_delay_s, n_pulses)) * 1e9
    pulse_keep = np.ones(n_pulses, bool)
    pulse_segment = np.zeros(n_pulses, np.int64)
    for r in spec.recorder_restarts:
        if r.role == "pulse":
            pulse_keep &= ~((line_host >= host(r.at_s)) & (line_host < host(r.at_s + r.gap_s)))
            pulse_segment += line_host >= host(r.at_s + r.gap_s)
    return _PulseSide(j, box_us, line_host, pulse_keep, pulse_segment)
