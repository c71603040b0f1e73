"""The simulated headsets: two speech-like voices, the genlock pulse train and LTC, as audio samples.

:class:`HeadsetSignal` is a pure function of the sample index: ``render(n0, frames)``
gives the same samples whatever block size, order or thread asks for them, so
every backend (and every test) sees one signal::

    >>> from rig.sim.conversation import Conversation
    >>> from rig.sim.timeline import Timeline
    >>> sig = HeadsetSignal(Conversation(seed=1), Timeline(fps=90, sample_rate=48_000))
    >>> block = sig.render(48_000, 1024)                 # 1 s into the simulation
    >>> block.shape, block.dtype.name, sig.channels
    ((1024, 3), 'float32', ('headset1', 'headset2', 'sync'))
    >>> float(sig.pulse_sample_positions(3))             # exactly 3 × 1600/3
    1600.0
    >>> import numpy as np
    >>> bool(np.array_equal(sig.render(0, 4000), np.concatenate([sig.render(0, 1234), sig.render(1234, 2766)])))
    True

Channels (any order, any subset, by name):

``headset1`` / ``headset2``
    Speaker 0's / 1's voice at their own headset: a glottal-like harmonic source
    at :meth:`Conversation.f0 <rig.sim.conversation.Conversation.f0>` (spectral
    tilt ≈ −6.6 dB/oct, band-limited to 5 kHz; a fixed number of harmonics per voice
    reaches 5 kHz down to 3/4 of the speaker's mean pitch), shaped by four formant
    resonances (one vowel per voiced segment), plus pitch-synchronous breath
    noise, with loudness :meth:`Conversation.energy
    <rig.sim.conversation.Conversation.energy>` (energy 1 peaks near
    ``speech_peak_dbfs``, −12 dBFS); plus ``bleed`` × the other speaker's voice
    delayed by the 1.5 m between them (at 343 m/s, rounded to whole samples);
    plus an independent white noise floor.
``sync``
    The genlock reference pulse train: a rectangular pulse (``pulse_width_s``,
    ``pulse_amplitude``) beginning at every :meth:`Timeline.pulse_time
    <rig.sim.timeline.Timeline.pulse_time>` ``j`` (also for ``j < 0``: the
    reference ran before the simulation started). Each pulse sits at its
    *fractional* sample position :meth:`Timeline.sample_at
    <rig.sim.timeline.Timeline.sample_at>` ``(pulse_time(j))``, so word-clock
    drift shows in the pulse train. Its edges are raised-cosine steps
    ``edge_samples`` wide, centred on the true edge: a linearly interpolated
    crossing of half the amplitude recovers the edge to ~0.01 sample (0.2 µs at
    48 kHz). With ``ac_coupling_hz`` the pulse train passes a first-order
    high-pass (as an AC-coupled line input would), evaluated analytically.
``ltc``
    SMPTE linear timecode from the sync generator, on the genlock timeline
    (:class:`rig.sim.ltc.LtcSignal`, given as ``ltc``; by default 30 fps LTC, 29.97
    drop-frame for NTSC mocap rates, 25 where the rate is no multiple of 30, from
    ``10:00:00:00`` at genlock 0): ±``level_dbfs`` (−10 dBFS) with 40 µs transitions,
    plus the noise floor (unless ``sync_noise=False``, as for ``sync``).
``silence``
    An unused input: the noise floor only.

The calibration routine's activities (:mod:`rig.sim.activities`, given as
``activities``, the performers' schedule) change what the headsets carry: a
performer's own voice follows the script only in ``conversation``; in
``speak`` it reads aloud (a continuous :class:`~rig.sim.activities.Monologue`
in the same voice), in every other activity the mouth is closed (the headset
still carries the noise floor and the other's bleed). The voice fades over the
activities' 0.3 s blend. Every clap contact (:class:`~rig.sim.activities.ClapEvent`)
is an impulsive broadband sound in both headsets: a noise burst (random signs,
magnitudes 0.5..1) decaying as ``exp(−t/0.7 ms)`` for 5 ms, starting exactly at
the contact time plus the travel time from the contact point to that mic
(343 m/s; the mic sits at :data:`rig.sim.skeleton.MIC_OFFSET` on the head), at
a peak of ``clap_dbfs_at_1m`` (−13 dBFS) at 1 m, falling as 1/distance (about
−5 dBFS at the clapper's own mic, −13 dBFS at the other's). Faults at the
interface: ``dead_mics`` (0-based performers) carry only a −90 dBFS noise floor
(an unplugged mic: no voice, no bleed, no claps); ``swap_mics`` swaps what
``headset1`` and ``headset2`` carry (the cables swapped at the interface).

Levels: a peak level in dBFS is ``20·log10(|x|)``; an rms level follows AES17
(a full-scale sine is 0 dBFS), so ``noise_dbfs=-70`` is an rms of 2.2e-4.

Audio sample ``n`` is taken at genlock time :meth:`Timeline.time_at_sample
<rig.sim.timeline.Timeline.time_at_sample>` ``(n)``; the sample rate is the
timeline's (48 kHz by default, 44.1 kHz selectable). Everything is computed in
float64 on a grid of 64-sample tiles aligned to the absolute sample index and
rounded to float32 at the end, which is what makes chunked renders bit-identical
to one-shot renders (numpy's SIMD kernels then see every sample in the same
position whatever the request).

The backends that play this signal live next door:
:class:`rig.sim.inproc_audio.InProcessInputStream` (sounddevice's callback
contract, in-process) and :class:`rig.sim.jack_backend.JackHeadsets` (a real
JACK client). Both record a :class:`~rig.sim.audio_blocks.BlockTruth` per block and share
the dropped-block fault of :class:`~rig.sim.audio_blocks.DropPolicy`.
"""

from __future__ import annotations

import math
import threading
import zlib
from collections.abc import Collection

import numpy as np

from rig.devices.acoustics import SPEED_OF_SOUND
from rig.sim.activities import Activities, ClapEvent, Monologue
from rig.sim.conversation import Conversation
from rig.sim.counter_random import gaussian, stream_key, uniform
from rig.sim.ltc import LtcSignal, default_rate
from rig.sim.timeline import Timeline

__all__ = ["HeadsetSignal", "CHANNEL_KINDS"]

CHANNEL_KINDS = ("headset1", "headset2", "sync", "ltc", "silence")

_GRID = 64  # tile size of the absolute sample grid (see the module docstring)
_CHUNK = 4096  # samples per vectorised voice computation (bounds memory: 4096 × harmonics)
_F_MAX = 5000.0  # Hz; harmonics fade out above 0.8·_F_MAX and are exactly zero above it
_TILT = 1.1  # source spectrum ∝ k^-_TILT
# Peak-to-rms ratio assumed for the normalised voice. Measured over 60 s (seed 1): the 99.9th
# percentile of |x|/rms is 2.6-3.2 and the largest peak 3.4-4.5 × rms, so with 3.4 the loudest
# syllables (energy 1) peak within ~1 dB of speech_peak_dbfs.
_CREST = 3.4
# Vowel formants (F1..F4, Hz) and bandwidths of an adult male voice; the higher voice
# scales them by 1.17 (a typical female/male ratio).
_VOWELS = np.array(
    [
        [730.0, 1090.0, 2440.0, 3400.0],  # a
        [530.0, 1840.0, 2480.0, 3500.0],  # e
        [270.0, 2290.0, 3010.0, 3600.0],  # i
        [570.0, 840.0, 2410.0, 3300.0],  # o
        [300.0, 870.0, 2240.0, 3300.0],  # u
    ]
)
_BANDWIDTHS = np.array([80.0, 100.0, 150.0, 250.0])
CLAP_DECAY_S = 0.0007  # a clap's noise burst decays with this time constant
CLAP_LENGTH_S = 0.005  # and is cut after this long (e^-7)


# ---------------------------------------------------------------------- the signal


class HeadsetSignal:
    """Both headsets and the sync channel as a stateless, deterministic function of sample index.

    ``conversation`` says who speaks when (loudness and pitch), ``timeline`` maps sample
    indices to genlock time and carries the pulse schedule and any word-clock drift.
    ``seed`` draws the noise, vowel colours and phases (the script's own seed is the
    conversation's). See the module docstring for what each channel carries.

    Threads: renders may come from any thread; the signal serialises its own use of
    the conversation with a lock (held for well under a millisecond per block). A
    real-time player should not share the signal with a thread that renders long
    stretches — render those from a twin built from the same seeds instead (it gives
    identical samples). The lock does not cover other users of the same
    :class:`Conversation` object (it is not thread-safe while it generates); generate
    the script ahead (:meth:`prepare`) before several threads read it.
    """

    def __init__(
        self,
        conversation: Conversation,
        timeline: Timeline,
        channels: tuple[str, ...] = ("headset1", "headset2", "sync"),
        bleed: float = 0.05,
        noise_dbfs: float | None = -70.0,
        seed: int = 0,
        *,
        bleed_distance_m: float = 1.5,
        speech_peak_dbfs: float = -12.0,
        breath: float = 0.04,
        pulse_width_s: float = 1e-3,
        pulse_amplitude: float = 0.5,
        edge_samples: float = 4.0,
        ac_coupling_hz: float | None = None,
        sync_noise: bool = True,
        activities: Activities | None = None,
        dead_mics: Collection[int] = (),
        swap_mics: bool = False,
        dead_mic_dbfs: float = -90.0,
        clap_dbfs_at_1m: float = -13.0,
        ltc: LtcSignal | None = None,
    ):
        channels = tuple(channels)
        unknown = [c for c in channels if c not in CHANNEL_KINDS]
        if unknown or not channels:
            raise ValueError(f"unknown headset channel(s) {unknown!r}; accepted: {', '.join(CHANNEL_KINDS)}")
        period_s = timeline.pulse_divider / timeline.fps
        edge_s = edge_samples / timeline.sample_rate
        if not 0.0 < pulse_width_s < period_s - 2 * edge_s:
            raise ValueError(f"pulse_width_s must be in (0, {period_s - 2 * edge_s:.6f}) s for {timeline.fps} fps")
        if not 1.0 <= edge_samples <= 64.0:
            raise ValueError("edge_samples must be in [1, 64]")
        if ac_coupling_hz is not None and not 0.0 < ac_coupling_hz < timeline.sample_rate / 4:
            raise ValueError("ac_coupling_hz must be positive and well below the sample rate")
        self.conversation = conversation
        self.timeline = timeline
        self.channels = channels
        self.bleed = float(bleed)
        self.noise_dbfs = noise_dbfs
        self.seed = int(seed)
        self.bleed_distance_m = float(bleed_distance_m)
        self.bleed_delay_samples = int(round(bleed_distance_m / SPEED_OF_SOUND * timeline.sample_rate))
        self.speech_peak_dbfs = float(speech_peak_dbfs)
        self.breath = float(breath)
        self.pulse_width_s = float(pulse_width_s)
        self.pulse_amplitude = float(pulse_amplitude)
        self.edge_samples = float(edge_samples)
        self.ac_coupling_hz = ac_coupling_hz
        self.sync_noise = bool(sync_noise)
        self._noise_rms = 0.0 if noise_dbfs is None else 10.0 ** (noise_dbfs / 20.0) / math.sqrt(2.0)
        self._gain = 10.0 ** (speech_peak_dbfs / 20.0) / _CREST
        # Enough harmonics to reach _F_MAX down to 3/4 of the speaker's mean pitch (lower pitches are
        # band-limited a little lower); a fixed count keeps every sample's arithmetic the same.
        self._harmonics = tuple(int(math.ceil(_F_MAX / (0.75 * f))) for f in conversation.mean_f0)
        self._formant_scale = tuple(1.17 if f > 160.0 else 1.0 for f in conversation.mean_f0)
        # Conversation is generated lazily and is not thread-safe; a backend thread and
        # the caller may render at once.
        self._lock = threading.Lock()
        self._segments: dict[int, tuple[int, tuple[np.ndarray, ...]]] = {}
        self._breath_keys = (stream_key(self.seed, 0xB4, 0), stream_key(self.seed, 0xB4, 1))
        self._noise_keys: dict[str, np.uint64] = {}
        self.activities = activities
        self.dead_mics = frozenset(int(m) for m in dead_mics)
        if not self.dead_mics <= {0, 1}:
            raise ValueError(f"dead_mics are performers 0 and/or 1 (0-based), not {sorted(self.dead_mics)}")
        self.swap_mics = bool(swap_mics)
        self._dead_rms = 10.0 ** (dead_mic_dbfs / 20.0) / math.sqrt(2.0)
        self.clap_dbfs_at_1m = float(clap_dbfs_at_1m)
        self._readers: dict[int, Monologue] = {}
        self._bursts: dict[tuple, tuple[int, np.ndarray]] = {}
        if ltc is None and "ltc" in channels:
            ltc = LtcSignal(timeline, default_rate(timeline.fps))
        if ltc is not None and ltc.timeline != timeline:
            raise ValueError("the LTC signal must run on the headsets' timeline (one genlock)")
        self.ltc = ltc

    # ------------------------------------------------------------------ public API

    @property
    def sample_rate(self) -> int:
        return self.timeline.sample_rate

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    def render(self, first_sample: int, frames: int) -> np.ndarray:
        """Samples ``first_sample … first_sample + frames − 1`` as a ``(frames, n_channels)`` float32 array."""
        first_sample, frames = int(first_sample), int(frames)
        if frames < 0:
            raise ValueError("frames must be >= 0")
        out = np.zeros((frames, self.n_channels), np.float32)
        if frames == 0:
            return out
        end = first_sample + frames
        a, b = _floor_grid(first_sample), _ceil_grid(end)
        lo, hi = first_sample - a, end - a
        need = {self._mic_of(c) for c in self.channels if c.startswith("headset")} - self.dead_mics
        voices: dict[int, tuple[int, np.ndarray]] = {}
        for speaker in need | ({1 - s for s in need} if self.bleed else set()):
            va = _floor_grid(first_sample - self.bleed_delay_samples)
            voices[speaker] = (va, self._voice_grid(speaker, va, b))
        sync = self._sync_grid(a, b) if "sync" in self.channels else None
        ltc = self.ltc.render64(a, b - a) if "ltc" in self.channels else None
        for col, name in enumerate(self.channels):
            noisy = self._noise_rms and (name not in ("sync", "ltc") or self.sync_noise)
            x = self._noise_grid(name, a, b)[lo:hi] if noisy else 0.0
            if name == "sync":
                x = sync[lo:hi] + x
            elif name == "ltc":
                x = ltc[lo:hi] + x
            elif name.startswith("headset"):
                own = self._mic_of(name)  # the mic this channel carries (swap-mics)
                if own in self.dead_mics:
                    out[:, col] = self._noise_grid(f"headset{own + 1}", a, b, self._dead_rms)[lo:hi]
                    continue
                if own != ("headset1", "headset2").index(name):
                    x = self._noise_grid(f"headset{own + 1}", a, b)[lo:hi] if self._noise_rms else 0.0
                va, v = voices[own]
                x = v[first_sample - va : end - va] + x
                if self.bleed:
                    va, v = voices[1 - own]
                    d = self.bleed_delay_samples
                    x = x + self.bleed * v[first_sample - d - va : end - d - va]
                if self.activities is not None and self.activities.any:
                    claps = self._clap_grid(own, a, b)
                    if claps is not None:
                        x = x + claps[lo:hi]
            out[:, col] = x
        return out

    def _mic_of(self, channel: str) -> int:
        """The performer (0-based) whose mic a headset channel carries."""
        mic = ("headset1", "headset2").index(channel)
        return 1 - mic if self.swap_mics else mic

    def prepare(self, until_sample: int) -> None:
        """Generate the conversation script up to sample ``until_sample`` now, and warm the caches.

        Rendering does this lazily; a real-time caller (the JACK process callback) has a helper
        thread call it ahead of time, so that no script is generated inside the audio cycle.
        """
        t = float(self.timeline.time_at_sample(float(until_sample)))
        with self._lock:
            self.conversation.extend(t)
            for speaker in (0, 1):
                self.conversation.energy(speaker, np.array([t]))
                self._segment_arrays(speaker)
            for speaker, reader in list(self._readers.items()):
                reader.energy(0, np.array([t]))
                self._segment_arrays(speaker, reader)

    def voice(self, speaker: int, first_sample: int, frames: int) -> np.ndarray:
        """Speaker ``speaker``'s clean voice at their own headset (float64, no bleed, no noise)."""
        if speaker not in (0, 1):
            raise ValueError("speaker must be 0 or 1")
        end = int(first_sample) + int(frames)
        a = _floor_grid(int(first_sample))
        return self._voice_grid(speaker, a, _ceil_grid(end))[int(first_sample) - a : end - a]

    def pulse_sample_positions(self, j):
        """Exact fractional sample positions of the rising edges (half-amplitude points) of pulses ``j``.

        These are ground truth: ``Timeline.sample_at(Timeline.pulse_time(j))``, drift included.
        With ``ac_coupling_hz`` a fixed-threshold crossing sits a little off them (the baseline
        moves), by a nearly constant amount.
        """
        tl = self.timeline
        return tl.sample_at(tl.pulse_time(np.asarray(j, dtype=np.float64) if np.ndim(j) else float(j)))

    def pulse_indices(self, first_sample: int, frames: int) -> np.ndarray:
        """Indices ``j`` of the pulses whose rising edge lies in ``[first_sample, first_sample + frames)``."""
        tl = self.timeline
        per = tl.pulse_divider / tl.fps
        t0 = tl.time_at_sample(float(first_sample))
        t1 = tl.time_at_sample(float(first_sample + frames))
        j = np.arange(math.floor(t0 / per) - 1, math.ceil(t1 / per) + 2, dtype=np.int64)
        pos = self.pulse_sample_positions(j)
        return j[(pos >= first_sample) & (pos < first_sample + frames)]

    # ------------------------------------------------------------------ the voice

    def _segment_arrays(self, speaker: int, reader: Monologue | None = None):
        """Start, end, f0 at start and end, phase offset and formants per voiced segment (cached).

        With ``reader``, the segments of ``speaker`` reading aloud (the monologue's speaker 0).
        """
        conv = self.conversation if reader is None else reader
        slot = speaker if reader is None else speaker + 2
        cached = self._segments.get(slot)
        if cached is not None and cached[0] == len(conv.voiced):
            return cached[1]
        segs = sorted(
            (v for v in conv.voiced if v.speaker == (speaker if reader is None else 0)), key=lambda v: v.start
        )
        start = np.array([v.start for v in segs], float)
        end = np.array([v.end for v in segs], float)
        f0a = np.array([v.f0_start for v in segs], float)
        f0b = np.array([v.f0_end for v in segs], float)
        # Per-segment colour keyed by the segment's start time, so it never depends on indexing.
        tag = np.round(start * 1e6).astype(np.int64)
        phase0 = 2.0 * np.pi * uniform(stream_key(self.seed, 0xF0, slot), tag)
        vowel = np.minimum(
            (uniform(stream_key(self.seed, 0xA0, slot), tag) * len(_VOWELS)).astype(np.int64), len(_VOWELS) - 1
        )
        jitter = 1.0 + 0.08 * (uniform(stream_key(self.seed, 0xB0, slot), tag) - 0.5)
        formants = _VOWELS[vowel] * (self._formant_scale[speaker] * jitter)[:, None]
        arrays = (start, end, f0a, f0b, phase0, formants)
        self._segments[slot] = (len(conv.voiced), arrays)
        return arrays

    def _reader(self, speaker: int) -> Monologue:
        reader = self._readers.get(speaker)
        if reader is None:
            reader = self._readers[speaker] = Monologue(
                seed=self.seed * 2 + speaker + 0x5EAD, f0=self.conversation.mean_f0[speaker]
            )
        return reader

    def _voice_grid(self, speaker: int, a: int, b: int) -> np.ndarray:
        """The voice on the grid-aligned range [a, b) (float64)."""
        out = np.zeros(b - a)
        n = np.arange(a, b, dtype=np.int64)
        t = np.asarray(self.timeline.time_at_sample(n.astype(np.float64)), dtype=np.float64)
        with self._lock:
            energy = self.conversation.energy(speaker, t)
            segments = self._segment_arrays(speaker)
        gates = None if self.activities is None else self.activities.voice_gates(speaker, t)
        if gates is None:
            return self._voice_tiles(out, speaker, a, b, t, energy, segments, self._breath_keys[speaker])
        out = self._voice_tiles(out, speaker, a, b, t, energy * gates[0], segments, self._breath_keys[speaker])
        if gates[1].any():  # reading aloud (the speak activity)
            with self._lock:
                reader = self._reader(speaker)
                energy = reader.energy(0, t) * gates[1]
                segments = self._segment_arrays(speaker, reader)
            out = out + self._voice_tiles(
                np.zeros(b - a), speaker, a, b, t, energy, segments, self._breath_keys[speaker] ^ np.uint64(0x5EAD)
            )
        return out

    def _voice_tiles(self, out, speaker, a, b, t, energy, segments, breath_key) -> np.ndarray:
        """Synthesise the voice into ``out`` (the grid [a, b)) wherever ``energy`` is non-zero."""
        if not len(segments[0]):
            return out
        tiles = np.flatnonzero((energy.reshape(-1, _GRID) > 0.0).any(axis=1))
        if not len(tiles):
            return out
        # Breath noise: a first-difference (tilted) Gaussian noise; the filter needs one sample before.
        noise = gaussian(breath_key, np.arange(a - 1, b, dtype=np.int64))
        breath = noise[1:] - 0.9 * noise[:-1]
        per_chunk = _CHUNK // _GRID
        out2 = out.reshape(-1, _GRID)
        for c0 in range(0, len(tiles), per_chunk):
            sel = tiles[c0 : c0 + per_chunk]
            rows = lambda x: x.reshape(-1, _GRID)[sel]  # noqa: E731
            out2[sel] = self._synthesise(speaker, a + sel * _GRID, rows(t), rows(energy), rows(breath), segments)
        return out

    def _synthesise(self, speaker, tile_start, t, energy, breath, segments) -> np.ndarray:
        """Voice samples for whole tiles: ``t``, ``energy``, ``breath`` are (tiles, 64) arrays."""
        start, end, f0a, f0b, phase0, formants = segments
        last = len(start) - 1
        i = np.clip(np.searchsorted(start, t, side="right") - 1, 0, last)
        dur = np.maximum(end[i] - start[i], 1e-9)
        u = np.clip(t - start[i], 0.0, dur)
        slope = (f0b[i] - f0a[i]) / dur
        # f0 is linear in time within a segment, so the phase is its exact integral.
        phase = 2.0 * np.pi * (f0a[i] * u + 0.5 * slope * u * u) + phase0[i]
        # The source spectrum through the formants, evaluated at both ends of each tile (with the
        # segment of the tile's loudest sample) and interpolated linearly in between: the pitch moves
        # < 0.1 % in a tile, and where a tile holds two segments the loudness is nearly zero.
        seg = i[np.arange(len(i)), np.argmax(energy, axis=1)]
        tl = self.timeline
        t_ends = np.asarray(
            tl.time_at_sample(np.concatenate([tile_start, tile_start + _GRID]).astype(np.float64)), dtype=np.float64
        )
        seg2 = np.concatenate([seg, seg])
        d2 = np.maximum(end[seg2] - start[seg2], 1e-9)
        f0_ends = f0a[seg2] + (f0b[seg2] - f0a[seg2]) / d2 * np.clip(t_ends - start[seg2], 0.0, d2)
        coef = self._coefficients(speaker, f0_ends, formants[seg2])
        c0, c1 = coef[: len(seg)], coef[len(seg) :]
        frac = (np.arange(_GRID, dtype=np.float64) / _GRID)[None, :, None]
        c = c0[:, None, :] + (c1 - c0)[:, None, :] * frac  # (tiles, 64, K)
        # Harmonic k's phasor e^{ikφ} as successive powers of e^{iφ} (one multiply per harmonic).
        z = np.exp(1j * phase)
        powers = np.cumprod(np.broadcast_to(z[..., None], c.shape), axis=-1)
        harmonic = np.sum((c * powers).real, axis=-1)
        # Breath noise, strongest while the glottis is open (pitch-synchronous).
        aspiration = self.breath * breath * (0.5 + 0.5 * np.cos(phase))
        return self._gain * energy * (harmonic + aspiration)

    def _coefficients(self, speaker: int, f0: np.ndarray, formants: np.ndarray) -> np.ndarray:
        """Complex harmonic amplitudes (rows × K) for pitches ``f0``, normalised to unit rms."""
        k = np.arange(1, self._harmonics[speaker] + 1, dtype=np.float64)
        f = f0[:, None] * k
        taper = np.where(
            f < 0.8 * _F_MAX,
            1.0,
            np.where(f < _F_MAX, 0.5 + 0.5 * np.cos(np.pi * (f - 0.8 * _F_MAX) / (0.2 * _F_MAX)), 0.0),
        )
        # The formant cascade 1/D(f), D = Π (1 − (f/Fm)² + i·f·Bm/Fm²), at every harmonic.
        d = np.ones(f.shape, np.complex128)
        for m in range(formants.shape[1]):
            F = formants[:, m : m + 1]
            d = d * ((1.0 - (f / F) ** 2) + 1j * (f * (_BANDWIDTHS[m] / (F * F))))
        c = taper * k**-_TILT / d
        rms = np.sqrt(0.5 * np.sum(c.real**2 + c.imag**2, axis=-1))
        return c / np.maximum(rms, 1e-300)[:, None]

    # ------------------------------------------------------------------ noise and the pulse train

    def _noise_grid(self, name: str, a: int, b: int, rms: float | None = None) -> np.ndarray:
        key = self._noise_keys.get(name)
        if key is None:
            key = self._noise_keys[name] = stream_key(self.seed, 0x4E, zlib.crc32(name.encode()))
        return (self._noise_rms if rms is None else rms) * gaussian(key, np.arange(a, b, dtype=np.int64))

    # ------------------------------------------------------------------ claps

    def clap_arrival_sample(self, clap: ClapEvent, mic: int) -> float:
        """Fractional sample index at which ``clap``'s sound reaches performer ``mic``'s microphone (ground truth)."""
        return float(self.timeline.sample_at(clap.T + clap.travel_s[mic]))

    def _clap_grid(self, mic: int, a: int, b: int) -> np.ndarray | None:
        """The claps' sound at performer ``mic``'s microphone on the grid [a, b), or ``None`` if there is none."""
        tl = self.timeline
        t_a, t_b = float(tl.time_at_sample(float(a))), float(tl.time_at_sample(float(b)))
        out = None
        for clap in self.activities.claps_between(t_a - 0.1, t_b):  # sound travels < 0.1 s in any room
            n0, burst = self._burst(clap, mic)
            lo, hi = max(a, n0), min(b, n0 + len(burst))
            if lo < hi:
                if out is None:
                    out = np.zeros(b - a)
                out[lo - a : hi - a] += burst[lo - n0 : hi - n0]
        return out

    def _burst(self, clap: ClapEvent, mic: int) -> tuple[int, np.ndarray]:
        """(first sample, samples) of one clap at one mic, computed whole (so every render agrees)."""
        cache_key = (clap.performer, clap.index, clap.T, mic)
        cached = self._bursts.get(cache_key)
        if cached is not None:
            return cached
        rate = self.sample_rate
        arrival = self.clap_arrival_sample(clap, mic)
        n0 = math.ceil(arrival)
        n = np.arange(n0, n0 + int(math.ceil(CLAP_LENGTH_S * rate)), dtype=np.int64)
        key = stream_key(self.seed, 0xC1A9, clap.performer, int(round(clap.T * 1e6)), mic)
        sign = np.where(uniform(key, n) < 0.5, -1.0, 1.0)
        magnitude = 0.5 + 0.5 * uniform(key ^ np.uint64(0x3C6EF372FE94F82B), n)
        peak = 10.0 ** (self.clap_dbfs_at_1m / 20.0) / max(clap.mic_distance[mic], 0.05)
        burst = peak * np.exp(-(n - arrival) / (CLAP_DECAY_S * rate)) * sign * magnitude
        if len(self._bursts) > 256:
            self._bursts.clear()
        self._bursts[cache_key] = (n0, burst)
        return n0, burst

    def _sync_grid(self, a: int, b: int) -> np.ndarray:
        tl = self.timeline
        W = self.edge_samples
        per_s = tl.pulse_divider / tl.fps
        per = per_s * tl.sample_rate  # nominal pulse period in samples
        if self.ac_coupling_hz is None:
            tau = None
            back = 1  # with width < period only the latest pulse can be non-zero
        else:
            tau = tl.sample_rate / (2.0 * np.pi * self.ac_coupling_hz)  # in samples
            back = int(math.ceil(30.0 * tau / per)) + 1  # e^-30: the rest is below float64 noise
        n = np.arange(a, b, dtype=np.float64)
        t_lo = tl.time_at_sample(float(a) - W)
        t_hi = tl.time_at_sample(float(b) + W)
        j = np.arange(math.floor(t_lo / per_s) - back - 2, math.ceil(t_hi / per_s) + 2, dtype=np.int64)
        rise = np.asarray(tl.sample_at(tl.pulse_time(j.astype(np.float64))), dtype=np.float64)
        fall = np.asarray(tl.sample_at(tl.pulse_time(j.astype(np.float64)) + self.pulse_width_s), dtype=np.float64)
        latest = np.searchsorted(rise, n + 0.5 * W, side="right") - 1
        value = np.zeros_like(n)
        for m in range(back - 1, -1, -1):  # a fixed order per sample keeps renders bit-identical
            jj = latest - m
            value += self._edge(n - rise[jj], tau) - self._edge(n - fall[jj], tau)
        return self.pulse_amplitude * value

    def _edge(self, u: np.ndarray, tau: float | None) -> np.ndarray:
        """A unit step centred at u = 0 with a raised-cosine rise ``edge_samples`` wide (high-passed if ``tau``)."""
        W = self.edge_samples
        h = 0.5 * W
        uc = np.clip(u, -h, h)
        rising = 0.5 + 0.5 * np.sin(np.pi * uc / W)
        if tau is None:
            return np.where(u <= -h, 0.0, np.where(u >= h, 1.0, rising))
        # First-order high-pass y = x − (1/τ)∫x·e^{−(t−s)/τ}: inside the edge to first order in W/τ
        # (error ~(W/τ)², < 1e-5 of the amplitude), then an exact exponential decay from the edge's end.
        inside = rising - (0.5 * (uc + h) - (W / (2.0 * np.pi)) * np.cos(np.pi * uc / W)) / tau
        after = (1.0 - h / tau) * np.exp(-np.maximum(u - h, 0.0) / tau)
        return np.where(u <= -h, 0.0, np.where(u >= h, after, inside))


def _floor_grid(n: int) -> int:
    return (n // _GRID) * _GRID


def _ceil_grid(n: int) -> int:
    return -((-n) // _GRID) * _GRID
