"""The whole simulated rig: Motive, two performers, headsets, the pulse box, on one timeline.

::

    >>> from rig.sim.rig import SimConfig, SimRig
    >>> with SimRig(SimConfig(audio="none", pulse_box=False, command_port=0)) as rig:   # doctest: +SKIP
    ...     print(rig.endpoints()["natnet"]["command_port"])

With ``audio="jack"`` the rig starts (or joins) a JACK server with the dummy
driver, plays the headsets and the sync channel into the input ports of any
recorder that connects through PortAudio, and takes JACK's sample clock as the
master of everything: mocap frames and audio are then genlocked for real.
The interface's inputs are ``headset1``, ``headset2`` and the pulse on input 3
(``sync_channel=False``: an unused input there); ``ltc`` (``"24"``, ``"25"``,
``"29.97df"`` or ``"30"``) adds the sync generator's SMPTE LTC on input
``ltc_channel`` (4, or 3 instead of the pulse, with ``sync_channel=False``), and
the simulated Motive then stamps its frames with the same timecode (both from
``10:00:00:00`` at genlock 0; :mod:`rig.sim.ltc`).
With ``audio="inproc"`` or ``"none"`` the host's monotonic clock is the master;
``inproc`` keeps an in-process input stream (:attr:`SimRig.audio_stream`) for
tests in the same process.

The performers and the headsets share one activity schedule
(:attr:`SimRig.performers` ``.activities``), which the simulated Motive's
``SimActivity`` command drives (:mod:`rig.sim.activities`); the fault spec's
``mic-dead``, ``hand-missing`` and ``swap-mics`` go to the headsets and the
performers. With ``truth`` the rig also writes ``bodies.json`` (the true bone
lengths), ``claps.csv`` and the activity changes (:mod:`rig.sim.truth`).
"""

from __future__ import annotations

import datetime as _dt
import gc
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from rig.devices.simconfig import SIM_AUDIO_BACKENDS, SIM_SAMPLE_RATES
from rig.natnet import Version

from .conversation import Conversation
from .faults import FaultPlan, drop_times
from .motive import MotiveConfig, SimMotive
from .timeline import HostClock, Timeline
from .truth import TruthWriter

log = logging.getLogger(__name__)

LTC_START = "10:00:00:00"  # the label of the LTC frame at genlock 0, and the start of Motive's timecode


#: A garbage collection longer than this is logged (it delays the headsets' JACK cycle as long).
LONG_COLLECTION_S = 0.010
_collection_started = [0.0]


def _log_long_collections(phase: str, info: dict) -> None:
    now = time.perf_counter()
    if phase == "start":
        _collection_started[0] = now
    elif _collection_started[0] and now - _collection_started[0] > LONG_COLLECTION_S:
        log.warning(
            "simulated rig: a garbage collection (generation %s, %d objects collected) held the GIL for %.1f ms",
            info.get("generation"),
            info.get("collected", 0),
            (now - _collection_started[0]) * 1e3,
        )


@dataclass
class SimConfig:
    """The simulated rig's options: the ``[sim]`` keys of ``rig.toml`` (:data:`rig.devices.simconfig.SIM_KEYS`)."""

    natnet_version: str = "4.1"
    fps: float = 90.0
    multicast: bool = True
    audio: str = "jack"
    sample_rate: int = 48_000
    seed: int = 0
    faults: str = ""
    truth: str | None = None
    address: str = "127.0.0.1"
    command_port: int = 1510
    data_port: int = 1511
    multicast_group: str = "239.255.42.99"
    jack_server: str = "rig-sim"
    # Python callbacks on both ends of JACK (the headsets here, sounddevice in the recorder):
    # 2048 frames (42.7 ms) keep xruns away on two busy cores, where 1024 had a few a minute at 360 fps.
    jack_period: int = 2048
    pulse_box: bool = True
    pulse_link: str | None = None  # a stable path (symlink) for the pulse box's pty
    pulse_divider: int = 1
    sync_channel: bool = True  # the genlock pulse on input 3 (False: an unused input)
    ltc: str | None = None  # SMPTE LTC at this rate (rig.sim.ltc.LTC_RATES) on input ltc_channel; None: no LTC
    ltc_channel: int = 4  # 4 (after the pulse) or 3 (instead of it: sync_channel=False)
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.audio not in SIM_AUDIO_BACKENDS:
            raise ValueError(f"audio backend {self.audio!r} is not one of {', '.join(SIM_AUDIO_BACKENDS)}")
        from .motive import STREAMABLE

        try:
            version = Version.parse(self.natnet_version)
        except ValueError as exc:
            raise ValueError(f"{exc}; the simulated Motive streams {', '.join(map(str, STREAMABLE))}") from None
        if version[:2] not in [v[:2] for v in STREAMABLE]:
            raise ValueError(
                f"NatNet {version} is not streamed by the simulated Motive; choose {', '.join(map(str, STREAMABLE))}"
            )
        if self.sample_rate not in SIM_SAMPLE_RATES:
            raise ValueError(f"sample rate {self.sample_rate} is not {' or '.join(map(str, SIM_SAMPLE_RATES))}")
        if self.ltc is not None:
            from .ltc import LtcRate

            self.ltc = LtcRate.parse(self.ltc).name  # "30" for 30
        if isinstance(self.ltc_channel, bool) or self.ltc_channel not in (3, 4):
            raise ValueError(f"ltc_channel is input 3 (instead of the pulse) or 4 (after it), not {self.ltc_channel!r}")
        if self.ltc is not None and self.ltc_channel == 3 and self.sync_channel:
            raise ValueError(
                "input 3 carries the genlock pulse: set sync_channel=False to put the LTC there, or ltc_channel=4"
            )

    @property
    def audio_channels(self) -> tuple[str, ...]:
        """What the interface's inputs 1, 2, ... carry (:data:`rig.sim.headsets.CHANNEL_KINDS`)."""
        third = "sync" if self.sync_channel else "silence"
        if self.ltc is None:
            return ("headset1", "headset2", third)
        return ("headset1", "headset2", "ltc") if self.ltc_channel == 3 else ("headset1", "headset2", third, "ltc")


class SimRig:
    """Start everything with :meth:`start` (or ``with``); :meth:`endpoints` says where it is."""

    def __init__(self, config: SimConfig):
        self.config = config
        self.plan = FaultPlan.parse(config.faults)
        self.timeline = Timeline(
            fps=config.fps,
            sample_rate=config.sample_rate,
            drift_ppm=self.plan.drift_ppm,
            drift_onset=self.plan.drift_onset,
            pulse_divider=config.pulse_divider,
        )
        self.conversation = Conversation(seed=config.seed)
        from .performers import Performers

        plan = self.plan
        names = ("Performer1", "Performer2")
        self.performers = Performers(
            self.conversation,
            seed=config.seed,
            names=names,
            hand_missing=[(self._performer(who, names), hand) for who, hand in plan.hand_missing],
        )
        self.dead_mics = sorted({self._performer(who, names) for who in plan.mic_dead})
        self.truth: TruthWriter | None = None
        self.jack_server = None
        self.headsets = None
        self._retired_headsets: list = []  # the headsets of JACK servers that went away (jack-restart)
        self._restarter: threading.Thread | None = None
        self._stopping = threading.Event()
        self.audio_stream = None
        self.pulse_box = None
        self.motive: SimMotive | None = None
        self.clock = None

    @staticmethod
    def _performer(who: int | str, names: tuple[str, str]) -> int:
        """0-based performer of a fault spec's ``P`` (1-based index or asset name)."""
        if isinstance(who, int):
            return who - 1
        if who not in names:
            raise ValueError(f"fault spec: no performer {who!r}; the performers are 1, 2, {', '.join(names)}")
        return names.index(who)

    def bodies(self) -> dict:
        """The performers' true bodies, as ``bodies.json`` of the ground truth has them."""
        perf = self.performers
        from rig.devices.skeleton import BONE_NAMES

        out = {}
        for p, (name, body) in enumerate(zip(perf.names, perf.bodies)):
            offsets = body.offsets()
            out[name] = {
                "index": p + 1,
                "skeleton_id": perf.ids[p],
                "height": body.height,
                "hand_scale": body.hand_scale,
                "bone_lengths": body.bone_lengths(),
                "offsets": {b: offsets[i].tolist() for i, b in enumerate(BONE_NAMES)},
                "tip_lengths": body.tip_lengths(),
                "mic_offset": body.mic_offset().tolist(),
            }
        return out

    def _truth_activity(self, change) -> None:
        truth = self.truth
        if truth is not None:
            truth.event(
                "activity",
                genlock_time=change.T,
                performer=self.performers.names[change.performer],
                performer_index=change.performer + 1,
                activity=change.activity,
            )

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "SimRig":
        c = self.config
        try:
            if c.truth:
                self.truth = TruthWriter(c.truth, self._meta())
                self.truth.bodies(self.bodies())
                self.performers.activities.listeners.append(self._truth_activity)
            self.clock = self._start_audio()
            self.motive = SimMotive(
                MotiveConfig(
                    natnet_version=c.natnet_version,
                    fps=c.fps,
                    multicast=c.multicast,
                    address=c.address,
                    command_port=c.command_port,
                    data_port=c.data_port,
                    multicast_group=c.multicast_group,
                    seed=c.seed,
                    timecode_start=LTC_START,
                    ltc_rate=c.ltc,
                ),
                self.performers,
                self.clock,
                self.timeline,
                self.plan.network,
                self.truth,
            )
            for t in self.plan.restart_at:
                self.motive.schedule_restart(t)
            for t in self.plan.models_at:
                self.motive.schedule_model_change(t)
            self.motive.start()
            if c.pulse_box:
                self._start_pulse_box()
        except BaseException:
            self.stop()
            raise
        # The headsets' JACK callback shares this process's GIL with everything else here, and a
        # garbage collection holds it throughout: what start-up built (modules, the conversation
        # script, the skeletons) is frozen out of every later collection's walk, the truth kept
        # as it runs is untracked (rig.sim.records), and a long collection is logged.
        gc.freeze()
        if _log_long_collections not in gc.callbacks:
            gc.callbacks.append(_log_long_collections)
        return self

    def stop(self) -> None:
        """Stop every part that started, in reverse order; safe to call twice."""
        self._stopping.set()
        if self._restarter is not None:
            self._restarter.join(15.0)
        end_T = None
        if self.truth is not None and self.clock is not None:
            try:  # where the timeline got to, read while the master clock still runs
                end_T = self.timeline.time_at_sample(self.clock.now_samples())
            except RuntimeError:
                log.warning("the master clock stopped before the simulation did: pulse truth left out")
        for part in (self.pulse_box, self.motive, self.audio_stream, self.headsets, self.jack_server):
            if part is None:
                continue
            for name in ("stop", "close"):  # a JACK client must be closed before its server stops
                method = getattr(part, name, None)
                if method is None:
                    continue
                try:
                    method()
                except Exception:  # one part failing to stop must not keep the others running
                    log.exception("while stopping %s", type(part).__name__)
        if self.truth is not None:
            for number, headsets in enumerate([*self._retired_headsets, self.headsets]):
                if headsets is not None:  # JACK's xrun reports, per server the headsets played into
                    self.truth.event(
                        "jack_xruns", server=number, xruns=headsets.xruns, render_misses=headsets.render_misses
                    )
        if self.audio_stream is not None:
            self._write_audio_truth(self.audio_stream)
        else:
            for headsets in [*self._retired_headsets, self.headsets]:  # every server's, in order
                if headsets is not None:
                    self._write_audio_truth(headsets)
        if self.pulse_box is not None and self.truth is not None:
            self.pulse_box.write_truth(Path(self.config.truth) / "pulsebox.csv")
        if self.truth is not None:
            if end_T is not None:
                self._write_pulse_truth(end_T)
            try:
                self.performers.activities.listeners.remove(self._truth_activity)
            except ValueError:
                pass
            self.truth.close()
            self.truth = None
        self.pulse_box = self.motive = self.audio_stream = self.headsets = self.jack_server = None

    def __enter__(self) -> "SimRig":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ parts

    def _start_audio(self):
        c = self.config
        if c.audio == "none":
            return HostClock(c.sample_rate)
        from .headsets import HeadsetSignal
        from .ltc import LtcSignal

        ltc = (
            None if c.ltc is None else LtcSignal(self.timeline, c.ltc, LTC_START)
        )  # the timecode Motive's frames carry
        signal = HeadsetSignal(
            self.conversation,
            self.timeline,
            channels=c.audio_channels,
            seed=c.seed,
            activities=self.performers.activities,
            dead_mics=self.dead_mics,
            swap_mics=self.plan.swap_mics,
            ltc=ltc,
        )
        self.signal = signal
        if c.audio == "inproc":
            from .inproc_audio import InProcessInputStream

            clock = HostClock(c.sample_rate)
            self.audio_stream_factory = lambda **kw: InProcessInputStream(
                signal=signal,
                clock=clock,
                drop_at=drop_times(self.plan, c.jack_period / c.sample_rate),
                seed=c.seed,
                **kw,
            )
            return clock
        from .jack_backend import JackHeadsets, JackServer

        self.jack_server = JackServer(
            name=c.jack_server,
            sample_rate=c.sample_rate,
            period=c.jack_period,
            capture_channels=max(8, len(c.audio_channels)),
        ).start()
        self.headsets = JackHeadsets(
            signal,
            server_name=self.jack_server.name,
            seed=c.seed,
            stall_at=self.plan.xrun_at,
            drop_at=drop_times(self.plan, c.jack_period / c.sample_rate),
        ).start()
        if not self.plan.jack_restart:
            return self.headsets.clock
        from .timeline import HoldoverClock

        clock = HoldoverClock(self.headsets.clock, c.sample_rate)
        self._restarter = threading.Thread(
            target=self._restart_jack, args=(clock, signal), name="sim-jack-restart", daemon=True
        )
        self._restarter.start()
        return clock

    def _restart_jack(self, clock, signal) -> None:
        """The jack-restart fault: the server goes away at T and is back D seconds later; the genlock runs on."""
        from .jack_backend import JackHeadsets, JackServer

        c = self.config
        for T, D in sorted(self.plan.jack_restart):
            due = self.timeline.sample_at(T)
            while not self._stopping.is_set() and clock.now_samples() < due:
                self._stopping.wait(0.01)
            if self._stopping.is_set():
                return
            log.warning("simulated JACK server %s going away at genlock %.3f s for %.1f s", c.jack_server, T, D)
            if self.truth is not None:
                self.truth.event("jack_restart", genlock_time=T, duration_s=D)
            clock.hold()
            old = self.headsets
            self._retired_headsets.append(old)
            # The server first, as an interface that is unplugged: the recorder's callbacks stop there and
            # then (closing the headsets first would leave it a few cycles of silence from nowhere).
            self.jack_server.stop()
            try:
                old.close()
            except Exception:  # its server is gone: nothing to say goodbye to
                log.debug("closing the headsets of a stopped JACK server", exc_info=True)
            if self._stopping.wait(D):
                return
            self.jack_server = JackServer(
                name=c.jack_server,
                sample_rate=c.sample_rate,
                period=c.jack_period,
                capture_channels=max(8, len(c.audio_channels)),
            ).start()
            now = clock.now_samples()
            later = [t for t in self.plan.xrun_at if self.timeline.sample_at(t) > now]
            self.headsets = JackHeadsets(
                signal,
                server_name=self.jack_server.name,
                seed=c.seed,
                stall_at=later,
                drop_at=[
                    t for t in drop_times(self.plan, c.jack_period / c.sample_rate) if self.timeline.sample_at(t) > now
                ],
                start_sample=clock.now_samples,
                first_block=old._block,
            ).start()
            clock.follow(self.headsets.clock)
            log.warning(
                "simulated JACK server %s back at genlock %.3f s",
                c.jack_server,
                self.timeline.time_at_sample(clock.now_samples()),
            )

    def _start_pulse_box(self) -> None:
        from .pulsebox import PulseBox, PulseBoxFaults

        c = self.config
        faults = PulseBoxFaults(
            miss_probability=self.plan.pulse_miss,
            extra_probability=self.plan.pulse_extra,
            noise_probability=self.plan.serial_noise,
            stuck=list(self.plan.stuck),
            disconnect=list(self.plan.disconnect),
        )
        self.pulse_box = PulseBox(self.timeline, self.clock, faults=faults, seed=c.seed, link=c.pulse_link).start()

    def _meta(self) -> dict:
        c = self.config
        return {
            "fps": c.fps,
            "sample_rate": c.sample_rate,
            "natnet_version": str(Version.parse(c.natnet_version)),
            "seed": c.seed,
            "faults": c.faults,
            "clock_frequency": 10_000_000,
            "drift_ppm": self.plan.drift_ppm,
            "drift_onset": self.plan.drift_onset,
            "pulse_divider": c.pulse_divider,
            "audio": c.audio,
            "audio_channels": list(c.audio_channels),
            "ltc": self._ltc_meta(),
            "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(),
            "pid": os.getpid(),
        }

    def _ltc_meta(self) -> dict | None:
        c = self.config
        if c.ltc is None:
            return None
        from .ltc import LtcRate

        rate = LtcRate.parse(c.ltc)
        return {
            "rate": rate.name,
            "fps": str(rate.fps),
            "drop_frame": rate.drop_frame,
            "start": LTC_START,
            "start_count": rate.count_of(LTC_START),
            "origin_genlock_s": 0.0,
            "channel": c.audio_channels.index("ltc") + 1,
        }

    def _write_audio_truth(self, source) -> None:
        if self.truth is None:
            return
        for record in getattr(source, "truth", []):
            self.truth.audio_block(
                record.block,
                record.first_sample,
                record.frames,
                record.genlock_time,
                record.dropped,
                record.device_frame,
                record.fingerprint,
            )

    def _write_pulse_truth(self, last_T: float) -> None:
        """The sync channel's pulses up to ``last_T``: they follow from the timeline exactly."""
        j = 0
        while (T := self.timeline.pulse_time(j)) <= last_T:
            self.truth.pulse(j, T, self.timeline.sample_at(T))
            j += 1

    def endpoints(self) -> dict:
        """Every endpoint, for the ``ready`` line."""
        out = {"natnet": self.motive.endpoints() if self.motive else None}
        if self.config.audio == "jack" and self.headsets is not None:
            out["jack"] = {
                "server": self.jack_server.name,
                "client": self.headsets.client_name,
                "ports": list(self.headsets.port_names),
                "sample_rate": self.config.sample_rate,
                "channels": list(self.config.audio_channels),
            }
        else:
            out["audio"] = self.config.audio
        if self.config.ltc is not None:
            out["ltc"] = self._ltc_meta()
        if self.pulse_box is not None:
            out["pulse_box"] = {"path": self.pulse_box.path, "link": self.config.pulse_link}
        if self.config.truth:
            out["truth"] = str(self.config.truth)
        return out
