"""Ground truth of a simulation run, written so that alignment errors can be measured.

``rig sim --truth DIR`` writes (all times float64, all counters int64 in text):

``meta.json``
    ``fps``, ``sample_rate``, ``natnet_version``, ``seed``, ``faults`` (the spec),
    ``clock_frequency`` (server ticks per second), ``drift_ppm``, ``drift_onset``,
    ``pulse_divider``, ``audio_channels`` (what the interface's inputs 1, 2, ... carry:
    ``headset1``, ``headset2``, ``sync``, ``ltc``, ``silence``), ``ltc`` (``null`` without
    LTC, else ``{"rate": "24"|"25"|"29.97df"|"30", "fps": the exact rate as a fraction
    string ("30000/1001"), "drop_frame", "start": the label of the frame that begins at
    genlock ``origin_genlock_s`` (0.0), "start_count": that label as frames since
    00:00:00:00, "channel": its 1-based input}``: LTC frame ``start_count + n`` begins at
    genlock ``n / fps``, and the simulated Motive's NatNet timecode is the LTC frame in
    progress at each frame's mid-exposure, :mod:`rig.sim.ltc`), ``started_utc``.
``frames.csv``
    one row per mocap frame the simulated Motive produced, whether or not it
    reached a client: ``frame_number`` (as on the wire), ``genlock_index`` (k, counts
    frames of the genlock timeline, unaffected by restarts), ``genlock_time_s`` (T_k,
    mid-exposure), ``audio_sample`` (the true, fractional audio sample index taken
    at T_k), ``mid_exposure_ticks``, ``sent_host_ns`` (``time.perf_counter_ns`` when
    sent) and ``outcome`` (``sent``, ``lost``, ``burst``, ``truncated``,
    ``duplicated``, ``delayed``, ``no_client``).
``pulses.csv``
    one row per genlock reference pulse on the audio sync channel: ``pulse_index``,
    ``genlock_time_s``, ``audio_sample`` (fractional position of the rising edge).
``audio_blocks.csv``
    one row per audio block the headsets produced: ``block``, ``first_sample`` (true
    sample index of its first sample), ``frames``, ``genlock_time_s`` (of its first
    sample), ``dropped`` (1 = never reached the recorder: an overflow), ``device_frame``
    (JACK's frame counter where it was played; empty in-process) and ``fingerprint``
    (the block's first 16 samples of the first channel as played, space-separated;
    empty for a dropped block), by which :mod:`rig.sim.judge` finds each block in a
    recording without the recorder's logs.
``pulsebox.csv``
    the pulse box's own record (see :mod:`rig.sim.pulsebox`).
``claps.csv``
    one row per clap contact of a ``claps`` activity (:mod:`rig.sim.activities`),
    written as the mocap stream passes it: ``performer`` (asset name),
    ``performer_index`` (1-based), ``clap`` (1.. within the activity),
    ``genlock_time_s`` (T of the contact: the palms touch), ``audio_sample`` (the
    true, fractional audio sample index at T), ``contact_x``/``_y``/``_z`` (world, m:
    the midpoint of the two palms' surface centres), then per microphone ``mic1``
    (performer 1's headset mic) and ``mic2``: ``mic<i>_distance_m`` (contact point to
    mic at T), ``mic<i>_travel_s`` (that distance at 343 m/s) and
    ``mic<i>_arrival_sample`` (fractional sample index where the clap's sound begins
    in that mic's signal: the sample at T + travel). Which interface channel carries
    which mic is the headsets' business (``swap-mics`` swaps them; ``meta.json``
    has the faults).
``bodies.json``
    per performer (keyed by asset name) the true body the calibration should
    measure back: ``index`` (1-based), ``skeleton_id``, ``height``, ``hand_scale``,
    ``bone_lengths`` (bone name → metres: :meth:`rig.sim.skeleton.Body.bone_lengths`,
    the distance from the parent's joint; for ``Hip`` the hip height),
    ``offsets`` (bone name → [x, y, z], the T-pose offset from the parent joint in
    the skeleton frame), ``tip_lengths`` (head top, toes, distal phalanges) and
    ``mic_offset`` ([x, y, z] in the Head bone's frame).
``events.jsonl``
    one JSON object per event: ``{"event": "restart"|"model_change"|"recording"|
    "frame_rate"|"drift_onset"|"activity"|..., "genlock_time": T, ...}``. An
    ``activity`` event (written when the change is scheduled) has ``performer``
    (name), ``performer_index`` (1-based), ``activity`` and ``genlock_time`` (when
    the change takes effect; the pose blends over the next 0.3 s).

Rows are appended as they happen and flushed at least once a second, so a
simulation that is killed leaves a readable truth up to that point.
"""

from __future__ import annotations

import csv
import json
import threading
import time
from pathlib import Path

FRAME_COLUMNS = (
    "frame_number",
    "genlock_index",
    "genlock_time_s",
    "audio_sample",
    "mid_exposure_ticks",
    "sent_host_ns",
    "outcome",
)
PULSE_COLUMNS = ("pulse_index", "genlock_time_s", "audio_sample")
BLOCK_COLUMNS = ("block", "first_sample", "frames", "genlock_time_s", "dropped", "device_frame", "fingerprint")
CLAP_COLUMNS = (
    "performer",
    "performer_index",
    "clap",
    "genlock_time_s",
    "audio_sample",
    "contact_x",
    "contact_y",
    "contact_z",
    "mic1_distance_m",
    "mic1_travel_s",
    "mic1_arrival_sample",
    "mic2_distance_m",
    "mic2_travel_s",
    "mic2_arrival_sample",
)


class TruthWriter:
    """Appends ground-truth rows to ``directory`` (created; existing files are not overwritten)."""

    def __init__(self, directory: str | Path, meta: dict):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        for name in (
            "meta.json",
            "frames.csv",
            "pulses.csv",
            "audio_blocks.csv",
            "claps.csv",
            "bodies.json",
            "events.jsonl",
        ):
            if (self.directory / name).exists():
                raise FileExistsError(
                    f"{self.directory / name} exists: ground truth is never overwritten; choose an empty directory"
                )
        (self.directory / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        self._lock = threading.Lock()
        self._files = {}
        self._writers = {}
        for name, columns in (
            ("frames", FRAME_COLUMNS),
            ("pulses", PULSE_COLUMNS),
            ("audio_blocks", BLOCK_COLUMNS),
            ("claps", CLAP_COLUMNS),
        ):
            f = open(self.directory / f"{name}.csv", "w", newline="")
            writer = csv.writer(f)
            writer.writerow(columns)
            self._files[name], self._writers[name] = f, writer
        self._events = open(self.directory / "events.jsonl", "w")
        self._last_flush = time.monotonic()

    def _row(self, name: str, row) -> None:
        with self._lock:
            self._writers[name].writerow(row)
            self._maybe_flush()

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= 0.5:
            for f in (*self._files.values(), self._events):
                f.flush()
            self._last_flush = now

    def frame(
        self, frame_number, genlock_index, genlock_time_s, audio_sample, mid_exposure_ticks, sent_host_ns, outcome
    ) -> None:
        self._row(
            "frames",
            (
                frame_number,
                genlock_index,
                repr(float(genlock_time_s)),
                repr(float(audio_sample)),
                mid_exposure_ticks,
                sent_host_ns,
                outcome,
            ),
        )

    def pulse(self, pulse_index: int, genlock_time_s: float, audio_sample: float) -> None:
        self._row("pulses", (pulse_index, repr(float(genlock_time_s)), repr(float(audio_sample))))

    def audio_block(
        self,
        block: int,
        first_sample: int,
        frames: int,
        genlock_time_s: float,
        dropped: bool,
        device_frame: int | None = None,
        fingerprint: tuple[float, ...] | None = None,
    ) -> None:
        prints = "" if fingerprint is None else " ".join(repr(v) for v in fingerprint)
        self._row(
            "audio_blocks",
            (
                block,
                first_sample,
                frames,
                repr(float(genlock_time_s)),
                int(bool(dropped)),
                "" if device_frame is None else int(device_frame),
                prints,
            ),
        )

    def clap(
        self,
        performer: str,
        performer_index: int,
        clap: int,
        genlock_time_s: float,
        audio_sample: float,
        contact,
        distance_m,
        travel_s,
        arrival_sample,
    ) -> None:
        """One clap contact; ``distance_m``, ``travel_s``, ``arrival_sample`` are per mic (performer 1's first)."""
        per_mic = [repr(float(v)) for m in (0, 1) for v in (distance_m[m], travel_s[m], arrival_sample[m])]
        self._row(
            "claps",
            (
                performer,
                int(performer_index),
                int(clap),
                repr(float(genlock_time_s)),
                repr(float(audio_sample)),
                *(repr(float(c)) for c in contact),
                *per_mic,
            ),
        )

    def bodies(self, bodies: dict) -> None:
        """Write ``bodies.json`` (once): the performers' true bodies, see the module docstring."""
        path = self.directory / "bodies.json"
        with self._lock:
            if path.exists():
                raise FileExistsError(f"{path} exists: ground truth is never overwritten")
            path.write_text(json.dumps(bodies, indent=2) + "\n")

    def event(self, event: str, **fields) -> None:
        with self._lock:
            self._events.write(json.dumps({"event": event, **fields}) + "\n")
            self._maybe_flush()

    def close(self) -> None:
        with self._lock:
            for f in (*self._files.values(), self._events):
                f.close()
