"""Live Lab Streaming Layer outlets: the rig as LabRecorder and other LSL tools see it (``[lsl]``, ``pylsl`` extra).

::

    settings = LslSettings.from_dict({"enabled": True, "audio": "level"})
    mocap = MocapOutlets(settings, clock_frequency=info.clock_frequency)   # in the mocap recorder
    recorder = MocapRecorder(client, on_datagram=mocap.feed)               # every frame and model definition
    audio = AudioOutlet(settings, 48_000, ["P01 headset", "P02 headset", "sync"])
    capture.on_block = audio.feed                                          # in the audio recorder
    markers = MarkerOutlet(settings)                                       # in the coordinator
    markers.push("take start S01/T003")

Streams (``name_prefix`` before each name, ``rig`` by default):

* ``<prefix> <asset>`` (type ``MoCap``), one per skeleton in Motive's model definitions:
  per bone ``X Y Z`` (m) and ``QX QY QZ QW`` as Motive streams them (the root in world, the
  others relative to their parent bone), float32, nominal rate = the mocap rate (``[rates]
  fps``, else measured from the first frames' exposure times); bone names and parents in the
  description. Stamped with each frame's mid-exposure on the host clock
  (its arrival less the latency Motive reports), which is LSL's clock: both are
  ``CLOCK_MONOTONIC`` (``time.perf_counter_ns`` and ``lsl_local_clock``; the offset is
  measured once at start, ~1 µs).
* ``<prefix> audio`` (type ``Audio``): the recorder's channels (both headsets and the sync
  channel) at the sample rate, float32, ``audio = "full"``; or ``<prefix> audio level``
  (type ``AudioLevel``): each channel's RMS in dBFS at ``level_hz``, ``audio = "level"``
  (the default: a network-friendly view). Stamped by counting samples from an anchor that
  follows the callbacks' earliest arrivals (re-anchored every 10 s): as regular as the samples,
  within about a millisecond of when they were heard.
* ``<prefix> markers`` (type ``Markers``, irregular, one string channel): take start and stop,
  operator marks, protocol cues, device faults, the sync verdict and warnings of every
  finalized take, stamped when they happened.

Pushing never blocks the recorder: the mocap frames go through a bounded queue to a thread
of their own (frames a full queue cannot take are counted in ``dropped`` and logged, the
recording is not touched). Outlets publish only on the machine's network interfaces LSL is
configured for (``lsl_api.cfg``); a lab that keeps LSL on one machine sets
``ResolveScope = machine`` there.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["LslSettings", "LslError", "MocapOutlets", "AudioOutlet", "MarkerOutlet", "lsl_available", "AUDIO_MODES"]

log = logging.getLogger(__name__)

AUDIO_MODES = ("full", "level", "off")
MOCAP_QUEUE = 512  # frames waiting for the outlet thread (5.7 s at 90 fps)
REANCHOR_S = 10.0  # how often the audio stamps' anchor follows the callbacks' floor
#: Motive's camera rates: a measured rate within 0.5 % of one is that one (the outlet's nominal rate).
STANDARD_RATES = (24, 25, 30, 50, 60, 90, 100, 120, 144, 180, 200, 240, 250, 300, 360, 480, 500, 1000)
_FRAME, _MODEL_DEF = 7, 5  # NatNet message ids


class LslError(RuntimeError):
    """pylsl is not installed, or an outlet could not be made."""


def lsl_available() -> bool:
    """Whether pylsl (and its liblsl) can be imported."""
    try:
        import pylsl  # noqa: F401
    except Exception:  # ImportError, or liblsl missing (RuntimeError)
        return False
    return True


def _pylsl():
    try:
        import pylsl
    except Exception as exc:
        raise LslError(f"LSL outlets need pylsl (pip install 'talking-hands-rig[lsl]'): {exc}") from exc
    return pylsl


@dataclass(frozen=True)
class LslSettings:
    """``[lsl]`` of rig.toml (``rig.coordinator.config.LslConfig``): what the live outlets publish. Off unless
    ``enabled``; then the mocap skeletons (``mocap``), the audio (``audio``: ``"full"`` every sample,
    ``"level"`` each channel's level at ``level_hz``, ``"off"``) and the markers (``markers``), each
    stream named ``<name_prefix> …``."""

    enabled: bool = False
    mocap: bool = True
    audio: str = "level"
    level_hz: float = 100.0
    markers: bool = True
    name_prefix: str = "rig"

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> LslSettings:
        return cls(**(data or {}))

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class _Clock:
    """Host ``perf_counter_ns`` to LSL seconds: the offset of the two clocks, measured once (both are monotonic)."""

    def __init__(self, pylsl) -> None:
        best = None
        for _ in range(5):
            a = time.perf_counter_ns()
            lsl = pylsl.local_clock()
            b = time.perf_counter_ns()
            if best is None or b - a < best[0]:
                best = (b - a, lsl - (a + b) / 2e9)
        self.offset = best[1]

    def at(self, host_ns: float) -> float:
        return host_ns / 1e9 + self.offset


class MocapOutlets:
    """One LSL outlet per skeleton of Motive's model definitions, fed with the recorder's datagrams."""

    def __init__(self, settings: LslSettings, *, fps: float | None = None, clock_frequency: int | None = None):
        self.pylsl = _pylsl()
        self.settings = settings
        self.fps = fps
        self.clock_frequency = clock_frequency
        self.clock = _Clock(self.pylsl)
        self.pushed = 0
        self.dropped = 0
        self.undecodable = 0
        self._queue: queue.Queue = queue.Queue(MOCAP_QUEUE)
        self._outlets: dict[int, tuple[Any, list[int]]] = {}  # skeleton id -> (outlet, bone ids in order)
        self._layout: tuple | None = None
        self._pending = None  # model definitions waiting for the rate
        self._ticks: list[int] = []
        self._thread = threading.Thread(target=self._run, name="lsl-mocap", daemon=True)
        self._thread.start()

    def feed(self, packet) -> None:
        """From the recorder's thread: a frame or model definition datagram (anything else is ignored)."""
        data = packet.data
        if len(data) < 2 or int.from_bytes(data[:2], "little") not in (_FRAME, _MODEL_DEF):
            return
        try:
            self._queue.put_nowait(packet)
        except queue.Full:
            self.dropped += 1
            if self.dropped in (1, 100) or self.dropped % 10_000 == 0:
                log.warning(
                    "LSL mocap outlet behind: %d frame(s) not published (the recording is not affected)", self.dropped
                )

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(2.0)
        self._outlets.clear()

    def _run(self) -> None:
        from rig.natnet import NatNetDecodeError, decode
        from rig.natnet.frames import FrameOfData
        from rig.natnet.messages import ModelDefinitions

        while True:
            packet = self._queue.get()
            if packet is None:
                return
            try:
                message = decode(packet.data, packet.version)
            except NatNetDecodeError:
                self.undecodable += 1
                continue
            try:
                if isinstance(message, ModelDefinitions):
                    self._define(message)
                elif isinstance(message, FrameOfData):
                    self._push(message, packet.recv_ns)
            except Exception:  # an outlet problem must never reach the recorder
                log.exception("LSL mocap outlet failed on frame data")

    def _define(self, definitions) -> None:
        from rig.natnet.messages import SkeletonDescription

        skeletons = definitions.of_type(SkeletonDescription)
        layout = tuple((s.id, s.name, tuple(b.id for b in s.bones)) for s in skeletons)
        if layout == self._layout:
            return
        if not self.fps:  # the nominal rate comes first: the outlets wait for the frames to give it
            self._pending = definitions
            return
        self._layout = layout
        self._outlets.clear()
        pylsl = self.pylsl
        for s in skeletons:
            names = {b.id: b.name for b in s.bones}
            info = pylsl.StreamInfo(
                f"{self.settings.name_prefix} {s.name}",
                "MoCap",
                7 * len(s.bones),
                float(self.fps or 0.0),
                pylsl.cf_float32,
                f"{self.settings.name_prefix}-mocap-{s.name}",
            )
            desc = info.desc()
            desc.append_child_value("asset", s.name)
            desc.append_child_value("coordinates", "as Motive streams them: root in world, bones in their parent's")
            channels = desc.append_child("channels")
            for b in s.bones:
                for c in ("X", "Y", "Z", "QX", "QY", "QZ", "QW"):
                    ch = channels.append_child("channel")
                    ch.append_child_value("label", f"{b.name}_{c}")
                    ch.append_child_value("unit", "m" if c in "XYZ" else "")
            skeleton = desc.append_child("skeleton")
            for b in s.bones:
                bone = skeleton.append_child("bone")
                bone.append_child_value("name", b.name)
                bone.append_child_value("parent", names.get(b.parent_id, ""))
            self._outlets[s.id] = (pylsl.StreamOutlet(info, 0, 360), [b.id & 0xFFFF for b in s.bones])
        log.info("LSL: %d mocap outlet(s): %s", len(skeletons), ", ".join(s.name for s in skeletons))

    def _measure_rate(self, frame) -> None:
        """The mocap rate from the frames' mid-exposure ticks (a standard rate when within 0.5 % of one)."""
        if frame.mid_exposure_ticks and self.clock_frequency:
            self._ticks.append(frame.mid_exposure_ticks)
        if len(self._ticks) < 16:
            return
        step = float(np.median(np.diff(np.asarray(self._ticks, np.float64)))) / self.clock_frequency
        self._ticks.clear()
        if step <= 0:
            return
        rate = 1.0 / step
        near = min(STANDARD_RATES, key=lambda r: abs(r - rate))
        self.fps = float(near) if abs(near - rate) <= 0.005 * near else round(rate, 2)
        log.info("LSL: the mocap rate is %g fps (measured from the frames)", self.fps)
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self._define(pending)

    def _push(self, frame, recv_ns: int) -> None:
        if not self.fps:
            self._measure_rate(frame)
            return
        stamp_ns = float(recv_ns)
        if self.clock_frequency and frame.mid_exposure_ticks and frame.transmit_ticks:
            latency = (frame.transmit_ticks - frame.mid_exposure_ticks) / self.clock_frequency
            if 0.0 <= latency < 1.0:
                stamp_ns -= latency * 1e9
        stamp = self.clock.at(stamp_ns)
        for sk in frame.skeletons:
            entry = self._outlets.get(sk.id)
            if entry is None:
                continue
            outlet, bones = entry
            rec = sk.bones.records
            by_bone = {int(i) & 0xFFFF: k for k, i in enumerate(rec["id"])}
            sample = np.full((len(bones), 7), np.nan, np.float32)
            for row, bone in enumerate(bones):
                k = by_bone.get(bone)
                if k is not None:
                    sample[row, :3] = rec["position"][k]
                    sample[row, 3:] = rec["orientation"][k]
            outlet.push_sample(sample.reshape(-1), stamp)
            self.pushed += 1


class AudioOutlet:
    """The audio recorder's channels as one LSL stream: every sample (``full``) or each channel's level (``level``)."""

    def __init__(self, settings: LslSettings, sample_rate: int, channel_names: list[str]):
        pylsl = _pylsl()
        self.settings = settings
        self.sample_rate = int(sample_rate)
        self.clock = _Clock(pylsl)
        self.level = settings.audio == "level"
        n = len(channel_names)
        name = f"{settings.name_prefix} audio" + (" level" if self.level else "")
        rate = float(settings.level_hz) if self.level else float(sample_rate)
        info = pylsl.StreamInfo(
            name, "AudioLevel" if self.level else "Audio", n, rate, pylsl.cf_float32, f"{settings.name_prefix}-audio"
        )
        channels = info.desc().append_child("channels")
        for label in channel_names:
            ch = channels.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("unit", "dBFS" if self.level else "full scale")
        self.outlet = pylsl.StreamOutlet(info, 0 if self.level else 4800, 10)
        self._window = max(1, int(round(self.sample_rate / float(settings.level_hz)))) if self.level else 0
        self._acc = np.zeros((0, n))
        self._acc_first = 0  # the stream sample of the level window being filled
        self._anchor: tuple[int, float] | None = None  # (stream sample, its host ns)
        self._lateness: float | None = None  # the smallest (seen - counted) since the anchor

    def feed(self, block: np.ndarray, first_sample: int, frames: int, host_ns: int) -> None:
        """From the capture's consumer thread: one block (``frames`` × channels), called back at ``host_ns``."""
        x = np.asarray(block, dtype=np.float32)
        start = self._stamp_of(first_sample, host_ns - frames * 1e9 / self.sample_rate)
        if not self.level:  # liblsl stamps a chunk by its most recent sample: the block's last
            self.outlet.push_chunk(x, self.clock.at(start + (len(x) - 1) * 1e9 / self.sample_rate))
            return
        if not len(self._acc):
            self._acc_first = first_sample
        self._acc = np.concatenate([self._acc, x.astype(np.float64)])
        w = self._window
        whole = len(self._acc) // w
        if not whole:
            return
        windows = self._acc[: whole * w].reshape(whole, w, -1)
        rms = np.sqrt(np.mean(windows**2, axis=1))
        levels = np.where(rms > 0, 20.0 * np.log10(np.maximum(rms, 1e-12)), -150.0).astype(np.float32)
        # each level is stamped at its window's first sample; liblsl takes the chunk's last one's stamp
        last = self._stamp_of(self._acc_first + (whole - 1) * w)
        self.outlet.push_chunk(levels, self.clock.at(last))
        self._acc = self._acc[whole * w :]
        self._acc_first += whole * w

    def _stamp_of(self, sample: int, seen_ns: float | None = None) -> float:
        """Host ns of stream sample ``sample``, counted at the sample rate from an anchor.

        ``seen_ns`` is when a block starting there was seen (its callback, less its length):
        callbacks come late, never early, so every :data:`REANCHOR_S` the anchor moves by the
        smallest lateness seen meanwhile. The stamps are as regular as the samples and follow
        the interface's clock against the host's (its ppm) to within the callbacks' floor.
        """
        if self._anchor is None:
            self._anchor, self._lateness = (sample, float(seen_ns if seen_ns is not None else 0.0)), None
        s0, t0 = self._anchor
        counted = t0 + (sample - s0) * 1e9 / self.sample_rate
        if seen_ns is not None:
            late = seen_ns - counted
            self._lateness = late if self._lateness is None else min(self._lateness, late)
            if sample - s0 >= REANCHOR_S * self.sample_rate:
                self._anchor, self._lateness = (sample, counted + self._lateness), None
                return self._anchor[1]
        return counted

    def close(self) -> None:
        self.outlet = None


class MarkerOutlet:
    """The rig's events as an LSL marker stream (see the module docstring)."""

    def __init__(self, settings: LslSettings):
        pylsl = _pylsl()
        self.clock = _Clock(pylsl)
        info = pylsl.StreamInfo(
            f"{settings.name_prefix} markers", "Markers", 1, 0.0, pylsl.cf_string, f"{settings.name_prefix}-markers"
        )
        self.outlet = pylsl.StreamOutlet(info)
        self._lock = threading.Lock()
        self.pushed = 0

    def push(self, text: str, host_ns: int | None = None) -> None:
        """One marker, stamped at ``host_ns`` (now by default)."""
        stamp = self.clock.at(time.perf_counter_ns() if host_ns is None else host_ns)
        with self._lock:
            self.outlet.push_sample([str(text)], stamp)
            self.pushed += 1

    def push_event(self, entry: dict) -> None:
        """A take journal entry (``{"kind", "host_ns", ...}``) as ``kind label`` with its fields as JSON."""
        fields = {k: v for k, v in entry.items() if k not in ("utc", "host_ns")}
        kind = str(fields.pop("kind", "event"))
        words = " ".join(str(fields[k]) for k in ("label", "fault", "detail", "reason") if k in fields)
        text = f"{kind} {words}".strip() + ("  " + json.dumps(fields, default=str, sort_keys=True) if fields else "")
        host_ns = entry.get("host_ns")
        self.push(text, host_ns if isinstance(host_ns, int) and not math.isnan(host_ns) else None)

    def close(self) -> None:
        self.outlet = None
