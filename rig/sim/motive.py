"""A simulated Motive: a NatNet server that streams a scene, faithful on the wire.

It follows ``../shared/reference/natnet-protocol.md`` §10: a command socket that
answers connect and discovery in every payload variant, model definitions,
echo and the string commands an operator's software sends; frames by
multicast, or by unicast to the endpoint that connected (dropped after a
keep-alive timeout) and optionally also to ``client_ip:data_port``, always from the
data socket (source port 1511) as Motive sends them. A unicast client's requested
bitstream is honoured when the sim can encode it and it is not newer than the simulated
Motive's own NatNet (SERVERINFO always announces that one); a client is sent frames
only once its SERVERINFO reply has gone out::

    >>> from rig.sim.motive import MotiveConfig, SimMotive             # doctest: +SKIP
    >>> motive = SimMotive(MotiveConfig(natnet_version="4.1", multicast=False), scene, clock, timeline).start()
    >>> motive.endpoints()                                              # doctest: +SKIP
    {'address': '127.0.0.1', 'command_port': 1510, 'data_port': 1511, 'multicast': False, ...}

Timing. Frame ``k`` of the genlock timeline is exposed at ``T_k``; like Motive,
the sim reports it ~5.5 ms later: the camera data reaches the PC
``exposure_to_receive_s`` after mid-exposure, and the frame leaves
``receive_to_transmit_s`` after that (the real deltas seen at 120 Hz). The
master clock (JACK's sample clock, or the host's) decides when ``T_k`` has
come. The three HPC timestamps are the host's monotonic clock in ticks of
``clock_frequency``, as Motive's QueryPerformanceCounter is: mid-exposure <
data received < transmit. ``fTimestamp`` is ``frame_number / fps`` as in every
capture, and the SMPTE timecode (30 or 25 fps timecode, 29.97 drop-frame for
NTSC rates) counts genlock time from ``timecode_start`` with the subframe
index of the mocap frame within the timecode frame. With ``ltc_rate`` (one of
:data:`rig.sim.ltc.LTC_RATES`) the timecode is that of the sync generator's LTC
on the eSync 2's timecode input, as :class:`rig.sim.ltc.LtcSignal` renders it on
the audio: the LTC frame in progress at the frame's mid-exposure, and the index
of the mocap frame within it (:func:`rig.sim.ltc.natnet_timecode`).

Simulation commands. Besides Motive's own string commands the sim answers
``SimActivity,<performer>,<activity>`` (performer: asset name or 1-based index;
activity: one of :data:`rig.sim.activities.ACTIVITIES`): the performer switches
:data:`~rig.sim.activities.COMMAND_LEAD_S` (0.1 s) after the command arrives, so no
frame or audio block already made is contradicted; the reply is int 0, or int 1
with the reason logged (unknown performer or activity, a scene that has no
activities). ``SimActivity,<performer>`` replies, as text, the activity last
scheduled for the performer (the one it is in or switching to). This is how
``rig calibrate`` cues a simulated participant; real Motive answers
"unrecognized", which the routine tolerates. The clap contacts of the ``claps``
activity go to the ground truth (``claps.csv``) as the stream passes them.

Motive quirks reproduced: stale bytes after the NUL of the server name (when
``quirks`` is set), a 264-byte junk payload on unrecognized requests, frames
numbered from a large value (Motive counts from its own start). A client that
sends garbage is counted and logged, never fatal.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from rig.devices.simconfig import SIM_MAX_FPS, SIM_MIN_FPS
from rig.natnet import (
    LATEST,
    Connect,
    ConnectForm,
    Disconnect,
    EchoRequest,
    EchoResponse,
    FrameOfData,
    FrameParams,
    KeepAlive,
    ModelDefinitions,
    NatNetDecodeError,
    Request,
    RequestFrame,
    RequestModelDef,
    Response,
    RigidBodies,
    RigidBodyDescription,
    ServerInfo,
    UnrecognizedRequest,
    Version,
    decode,
    encode,
)

from .activities import COMMAND_LEAD_S
from .faults import FaultyLink, NetworkFaults
from .ltc import LtcRate, natnet_timecode, smpte
from .motive_config import MOTIVE_FOR_NATNET, STREAMABLE, MotiveConfig, MotiveStats, Scene
from .timeline import MasterClock, Timeline

log = logging.getLogger(__name__)

CURRENT_MODE_LIVE, CURRENT_MODE_RECORDING, CURRENT_MODE_EDIT = 0, 1, 2


@dataclass
class _Client:
    endpoint: tuple[str, int]
    version: Version
    last_seen: float
    bitstream_changed: bool = False


class SimMotive:
    """The simulated Motive. ``start()`` binds and streams; ``stop()`` ends it."""

    def __init__(
        self,
        config: MotiveConfig,
        scene: Scene,
        clock: MasterClock,
        timeline: Timeline,
        faults: NetworkFaults | None = None,
        truth=None,
    ):
        self.config = config
        self.scene = scene
        self.clock = clock
        self.timeline = timeline
        self.faults = faults or NetworkFaults()
        self.truth = truth
        self.stats = MotiveStats()
        self.fps = float(config.fps)
        self.recording = False
        self.edit_mode = False
        self.take_name = ""
        self.subscriptions: list[str] = []
        self.clients: dict[tuple[str, int], _Client] = {}
        self._connecting: _Client | None = None  # a unicast client whose SERVERINFO reply is being sent
        self._extra_models: list = []
        self._models_changed_frames = 0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._frame_base = config.first_frame_number
        self._k = 0  # genlock frame index of the next frame
        self._T_next = 0.0
        self._pending_restarts: list[float] = []
        self._pending_model_changes: list[float] = []
        self._tick_origin_ns = time.perf_counter_ns() - 3_600 * 1_000_000_000  # "the PC booted an hour ago"
        ntsc = abs(self.fps - round(self.fps)) > 1e-6 and abs(self.fps * 1.001 - round(self.fps * 1.001)) < 1e-3
        tc_rate = 30 if ntsc or round(self.fps) % 30 == 0 else 25
        self._tc_rate = tc_rate
        self._tc_drop = ntsc and tc_rate == 30  # 29.97 drop-frame timecode for the NTSC mocap rates
        hh, mm, ss, ff = (int(x) for x in config.timecode_start.replace(";", ":").split(":"))
        origin = ((hh * 60 + mm) * 60 + ss) * tc_rate + ff
        if self._tc_drop:  # the start is a drop-frame label: two labels fewer per minute but every tenth
            minutes = hh * 60 + mm
            origin -= 2 * (minutes - minutes // 10)
        self._tc_origin = origin
        self._ltc = None if config.ltc_rate is None else LtcRate.parse(config.ltc_rate)
        if self._ltc is not None:
            self._tc_rate, self._tc_drop = self._ltc.nominal, self._ltc.drop_frame
            self._tc_origin = self._ltc.count_of(config.timecode_start)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "SimMotive":
        c = self.config
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.command.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.command.bind((c.address, c.command_port))
        self.command_port = self.command.getsockname()[1]
        self.command.settimeout(0.1)
        self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(c.multicast_interface))
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, c.multicast_ttl)
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self.data.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
        try:
            self.data.bind((c.address, c.data_port))  # Motive sends frames from :1511, as in the capture
        except OSError:
            self.data.bind((c.address, 0))  # the data port is taken (a client on this host listens there)
            log.warning(
                "the data port %d is taken: frames leave from port %d instead, and clients that check the source "
                "(rig.natnet, NatNetLib in unicast) drop them",
                c.data_port,
                self.data.getsockname()[1],
            )
        period = 1.0 / self.fps
        self._multicast_link = FaultyLink(self.data, self.faults, c.seed, period)
        # Unicast frames leave from the data socket too (source port 1511), as Motive's do: NatNetLib
        # drops frames that come from the server's command port (natnet-protocol.md §2, "Source port").
        self._unicast_link = FaultyLink(self.data, self.faults, c.seed + 1, period)
        self._stop.clear()
        self._T_next = max(0.0, self.timeline.time_at_sample(self.clock.now_samples()))
        self._k = int(round(self._T_next * self.fps))
        self._T_next = self._k / self.fps
        self._threads = [
            threading.Thread(target=self._serve_commands, name="sim-motive-commands", daemon=True),
            threading.Thread(target=self._stream, name="sim-motive-frames", daemon=True),
        ]
        for t in self._threads:
            t.start()
        log.info(
            "simulated Motive on %s:%d (NatNet %s, %s, %.0f fps)",
            c.address,
            self.command_port,
            c.natnet_version,
            "multicast" if c.multicast else "unicast",
            self.fps,
        )
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        for link in (self._multicast_link, self._unicast_link):
            link.close()
        self.command.close()
        self.data.close()

    def __enter__(self) -> "SimMotive":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def endpoints(self) -> dict:
        c = self.config
        return {
            "address": c.address,
            "command_port": self.command_port,
            "data_port": c.data_port,
            "multicast": c.multicast,
            "multicast_group": c.multicast_group if c.multicast else None,
            "natnet_version": str(c.natnet_version),
            "fps": self.fps,
        }

    # ------------------------------------------------------------------ faults the plan schedules

    def schedule_restart(self, T: float) -> None:
        self._pending_restarts.append(T)

    def schedule_model_change(self, T: float) -> None:
        self._pending_model_changes.append(T)

    def restart(self) -> None:
        """Motive restarts: frame numbers start again, unicast clients are forgotten."""
        with self._lock:
            self.stats.restarts += 1
            self._frame_base = 1 - self._k  # the next frame is number 1
            self.clients.clear()
            self.recording = False
        log.warning("simulated Motive restarted at genlock %.3f s", self._T_next)
        self._event("restart")

    def change_models(self) -> None:
        """An asset appears (a rigid body is enabled): frames flag the change until clients re-ask."""
        with self._lock:
            self.stats.model_changes += 1
            body_id = 100 + len(self._extra_models)
            self._extra_models.append(
                RigidBodyDescription(f"Prop{len(self._extra_models) + 1}", body_id, -1, [0.0, 0.9, 0.0])
            )
            self._models_changed_frames = max(3, int(self.fps * 0.1))
        self._event("model_change")

    def _event(self, kind: str, **extra) -> None:
        if self.truth is not None:
            self.truth.event(kind, genlock_time=self._T_next, frame_index=self._k, **extra)

    # ------------------------------------------------------------------ the command socket

    def ticks_now(self) -> int:
        return self._ticks_at(time.perf_counter_ns())

    def _ticks_at(self, host_ns: int) -> int:
        return (host_ns - self._tick_origin_ns) * self.config.clock_frequency // 1_000_000_000

    def server_info(self) -> ServerInfo:
        c = self.config
        padding = b"\x00ib\x00gidBody 1\x00" if c.quirks else b""  # what real Motive leaves there
        return ServerInfo(
            "Motive",
            MOTIVE_FOR_NATNET.get(tuple(c.natnet_version[:2]), Version(3, 1)),
            c.natnet_version,
            c.clock_frequency,
            c.data_port,
            c.multicast,
            c.multicast_group,
            padding,
        )

    def model_definitions(self) -> ModelDefinitions:
        with self._lock:
            return ModelDefinitions(list(self.scene.model_definitions()) + list(self._extra_models))

    def _serve_commands(self) -> None:
        while not self._stop.is_set():
            try:
                data, source = self.command.recvfrom(70_000)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            self.stats.requests += 1
            try:
                message = decode(data)
            except NatNetDecodeError as exc:
                self.stats.bad_requests += 1
                if self.stats.bad_requests <= 10 or self.stats.bad_requests % 1000 == 0:
                    log.warning("bad request #%d from %s:%d: %s", self.stats.bad_requests, *source, exc)
                continue
            try:
                replies = self._answer(message, source)
            except Exception:  # a request the sim cannot answer must not end the server
                log.exception("while answering %r from %s", message, source)
                continue
            for reply in replies:
                try:
                    self.command.sendto(reply, source)
                except OSError as exc:
                    log.debug("cannot reply to %s: %s", source, exc)
            if self._connecting is not None:
                with self._lock:
                    self.clients[self._connecting.endpoint] = self._connecting
                self._connecting = None

    def _client_version(self, source) -> Version:
        client = self.clients.get(source)
        return client.version if client is not None else self.config.natnet_version

    def _answer(self, message, source) -> list[bytes]:
        now = time.monotonic()
        if isinstance(message, Connect):  # and Discovery
            version = self.config.natnet_version
            if (
                not self.config.multicast
                and message.form is ConnectForm.SENDER_OPTIONS
                and message.bitstream_version != Version(0)
                and self._can_stream(message.bitstream_version)
            ):
                version = Version(*message.bitstream_version[:2])  # honoured only in unicast, as Motive does
            if not self.config.multicast and type(message) is Connect:
                # registered once the SERVERINFO reply is out (_serve_commands): no frame may reach a
                # new client before it, a client cannot decode one without the server's description
                self._connecting = _Client(source, version, now)
            return [encode(self.server_info())]
        if isinstance(message, KeepAlive):
            with self._lock:
                if source in self.clients:
                    self.clients[source].last_seen = now
            return []
        if isinstance(message, Disconnect):
            with self._lock:
                self.clients.pop(source, None)
            return []
        if isinstance(message, RequestModelDef):
            return [encode(self.model_definitions(), self._client_version(source))]
        if isinstance(message, RequestFrame):
            return [encode(self._make_frame(self._k - 1, self._T_next - 1 / self.fps, 0), self._client_version(source))]
        if isinstance(message, EchoRequest):
            return [encode(EchoResponse(message.timestamp, self.ticks_now()))]
        if isinstance(message, Request):
            self.stats.commands.append(message.command)
            return [encode(self._command(message.command, source))]
        return []

    def _command(self, text: str, source):
        name, _, args = text.partition(",")
        ok, error = Response.of_int(0), Response.of_int(1)
        if name == "FrameRate":
            return Response.of_float(self.fps)
        if name == "UnitsToMillimeters":
            return Response.of_float(1000.0)
        if name == "CurrentMode":
            mode = (
                CURRENT_MODE_EDIT if self.edit_mode else CURRENT_MODE_RECORDING if self.recording else CURRENT_MODE_LIVE
            )
            return Response.of_int(mode)
        if name in ("StartRecording", "StopRecording"):
            if self.edit_mode:
                return error
            self.recording = name == "StartRecording"
            self._event("recording", on=self.recording, take=self.take_name)
            return ok
        if name == "SetRecordTakeName":
            self.take_name = args
            return ok
        if name in ("LiveMode", "EditMode"):
            self.edit_mode = name == "EditMode"
            return ok
        if name in (
            "TimelinePlay",
            "TimelineStop",
            "SetPlaybackTakeName",
            "SetPlaybackCurrentFrame",
            "SetCurrentSession",
        ):
            return ok
        if name == "AnalogSamplesPerMocapFrame":
            return Response.of_int(0)
        if name == "Bitstream":
            if not args:
                version = self._client_version(source)
                return Response.of_text(f"Bitstream,{version.major}.{version.minor}")
            return self._set_bitstream(args, source)
        if name == "GetProperty":
            node, _, prop = args.partition(",")
            if prop.strip().lower() in ("master rate", "frame rate"):
                return Response.of_text(f"{self.fps:g}")
            return Response.of_text("")
        if name == "SetProperty":
            node, _, rest = args.partition(",")
            prop, _, value = rest.partition(",")
            if prop.strip().lower() in ("master rate", "frame rate"):
                try:
                    fps = float(value)
                except ValueError:
                    return error
                if not SIM_MIN_FPS <= fps <= SIM_MAX_FPS:
                    return error
                self.fps = fps
                self._event("frame_rate", fps=fps)
                return ok
            return error
        if name in ("SubscribeToData", "SubscribeByID", "SubscribedDataOnly"):
            # Kept, not applied: the sim streams every section to every client.
            self.subscriptions.append(text)
            return ok
        if name == "Disconnect":
            with self._lock:
                self.clients.pop(source, None)
            return ok
        if name == "SimActivity":
            return self._sim_activity(args)
        return UnrecognizedRequest(bytes(264) if self.config.quirks else b"")

    def _sim_activity(self, args: str):
        """``SimActivity,<performer>[,<activity>]``: cue a simulated performer, or ask what it does."""
        who, _, activity = (x.strip() for x in args.partition(","))
        scene = self.scene
        if not hasattr(scene, "set_activity"):
            log.warning("SimActivity,%s: the scene has no performers to cue", args)
            return Response.of_int(1)
        try:
            performer = scene.performer_index(int(who) - 1 if who.isdigit() else who)
        except ValueError as exc:
            log.warning("SimActivity,%s: %s (performers are 1-based indices or names)", args, exc)
            return Response.of_int(1)
        if not activity:
            return Response.of_text(scene.activity(performer))
        try:
            now = float(self.timeline.time_at_sample(self.clock.now_samples()))
        except RuntimeError:  # a master clock that has not started: the next frame is now
            now = self._T_next
        try:
            change = scene.set_activity(performer, activity, at=max(now, self._T_next) + COMMAND_LEAD_S)
        except ValueError as exc:
            log.warning("SimActivity,%s: %s", args, exc)
            return Response.of_int(1)
        log.info("performer %d switches to %s at genlock %.3f s", performer + 1, activity, change.T)
        return Response.of_int(0)

    def _truth_claps(self, t0: float, t1: float) -> None:
        """Write the claps whose contact the stream passed in ``[t0, t1)`` to the ground truth."""
        claps = getattr(self.scene, "claps_between", None)
        if claps is None:
            return
        names = getattr(self.scene, "names", ("Performer1", "Performer2"))
        for clap in claps(t0, t1):
            tl = self.timeline
            self.truth.clap(
                names[clap.performer],
                clap.performer + 1,
                clap.index,
                clap.T,
                tl.sample_at(clap.T),
                clap.point,
                clap.mic_distance,
                clap.travel_s,
                [tl.sample_at(clap.T + d) for d in clap.travel_s],
            )

    def _can_stream(self, version: Version) -> bool:
        """A bitstream this Motive can send: one the sim encodes, and not newer than its own NatNet.

        A Motive whose NatNet is 4.1 cannot stream 4.2; the SDK 4.3 Python sample asks for 4.2 in its
        NAT_CONNECT and then decodes with the version in SERVERINFO (natnet-protocol.md §3.1).
        """
        own = tuple(self.config.natnet_version[:2])
        return tuple(version[:2]) in [tuple(v[:2]) for v in STREAMABLE] and tuple(version[:2]) <= own

    def _set_bitstream(self, args: str, source):
        try:
            version = Version.parse(args)
        except ValueError:
            return Response.of_int(1)
        with self._lock:
            client = self.clients.get(source)
            if self.config.multicast or client is None or not self._can_stream(version):
                return Response.of_int(1)  # multicast always streams Motive's own bitstream, and never a newer one
            client.version = Version(*version[:2])
            client.bitstream_changed = True
        return Response.of_int(0)

    # ------------------------------------------------------------------ frames

    def _timecode(self, k: int, T: float | None = None) -> tuple[int, int]:
        """(packed timecode, subframe) of genlock frame ``k``, exposed at ``T`` (``k / fps`` if not given)."""
        if self._ltc is not None:  # the LTC frame in progress at mid-exposure (the frame rate may have changed)
            return natnet_timecode(k / self.fps if T is None else T, self.fps, self._ltc, self._tc_origin)
        sub_per_frame = max(1, round(self.fps / (29.97 if self._tc_drop else self._tc_rate)))
        count = self._tc_origin + k // sub_per_frame
        hh, mm, ss, ff = smpte(count, self._tc_rate, self._tc_drop)
        return (hh << 24) | (mm << 16) | (ss << 8) | ff, k % sub_per_frame

    def _make_frame(self, k: int, T: float, extra_params: int) -> FrameOfData:
        content = self.scene.frame(k, T)
        c = self.config
        exposure_ns = self.clock.host_ns_at(self.timeline.sample_at(T))
        mid = self._ticks_at(exposure_ns)
        received = mid + int(c.exposure_to_receive_s * c.clock_frequency)
        number = self._frame_base + k
        timecode, subframe = self._timecode(k, T)
        params = (
            extra_params
            | (FrameParams.RECORDING if self.recording else 0)
            | (FrameParams.EDIT_MODE if self.edit_mode else 0)
        )
        rigid_bodies = getattr(content, "rigid_bodies", None) or RigidBodies()
        if self._extra_models:  # the props that appeared: at rest where they were put
            props = RigidBodies.from_columns(
                [m.id for m in self._extra_models],
                [m.offset for m in self._extra_models],
                [[0, 0, 0, 1]] * len(self._extra_models),
            )
            rigid_bodies = RigidBodies(np.concatenate([rigid_bodies.records, props.records]))
        return FrameOfData(
            number,
            marker_sets=list(content.marker_sets),
            rigid_bodies=rigid_bodies,
            skeletons=list(content.skeletons),
            labeled_markers=content.labeled_markers,
            timecode=timecode,
            timecode_subframe=subframe,
            timestamp=number / self.fps,
            mid_exposure_ticks=mid,
            data_received_ticks=received,
            transmit_ticks=max(self.ticks_now(), received + 1),
            precision_timestamp_secs=0,
            precision_timestamp_frac=0,
            params=int(params),
        )

    def _stream(self) -> None:
        c = self.config
        latency_s = c.exposure_to_receive_s + c.receive_to_transmit_s
        frame = None
        clap_cursor = None  # claps before this genlock time are in the truth already
        while not self._stop.is_set():
            T = self._T_next
            k = self._k
            self._run_scheduled(T)
            if frame is None:
                # Built before its due time, so that building the performers' poses
                # (a few hundred µs) does not show as jitter in when frames leave.
                changed = 0
                with self._lock:
                    if self._models_changed_frames:
                        self._models_changed_frames -= 1
                        changed = FrameParams.MODELS_CHANGED
                frame = self._make_frame(k, T, changed)
            due_ns = self.clock.host_ns_at(self.timeline.sample_at(T + latency_s))
            wait = (due_ns - time.perf_counter_ns()) / 1e9
            if wait > 0:
                if self._stop.wait(min(wait, 0.1)):
                    return
                if wait > 0.1:
                    continue
            frame.transmit_ticks = max(self.ticks_now(), frame.data_received_ticks + 1)
            outcome = self._send(frame)
            self.stats.frames += 1
            if self.truth is not None:
                self.truth.frame(
                    frame.frame_number,
                    k,
                    T,
                    self.timeline.sample_at(T),
                    frame.mid_exposure_ticks,
                    time.perf_counter_ns(),
                    outcome,
                )
                self._truth_claps(T - 1.0 / self.fps if clap_cursor is None else clap_cursor, T)
                clap_cursor = T
            self._k = k + 1
            self._T_next = T + 1.0 / self.fps
            frame = None

    def _run_scheduled(self, T: float) -> None:
        for pending, action in (
            (self._pending_restarts, self.restart),
            (self._pending_model_changes, self.change_models),
        ):
            due = [t for t in pending if t <= T]
            for t in due:
                pending.remove(t)
                action()

    def _send(self, frame: FrameOfData) -> str:
        c = self.config
        if c.multicast:
            outcome = self._multicast_link.send(encode(frame, c.natnet_version), [(c.multicast_group, c.data_port)])
            self.stats.datagrams_out += 1
            return outcome
        now = time.monotonic()
        by_version: dict[tuple[Version, bool], list] = {}
        with self._lock:
            for endpoint, client in list(self.clients.items()):
                if now - client.last_seen > c.keepalive_timeout_s:
                    log.info("unicast client %s:%d timed out", *endpoint)
                    del self.clients[endpoint]
                    continue
                targets = by_version.setdefault((client.version, client.bitstream_changed), [])
                targets.append(endpoint)
                if c.also_to_data_port:
                    targets.append((endpoint[0], c.data_port))
                client.bitstream_changed = False
        outcome = "no_client"
        for (version, changed), targets in by_version.items():
            if changed:
                frame.params = (frame.params or 0) | FrameParams.BITSTREAM_CHANGED
            outcome = self._unicast_link.send(encode(frame, version), targets)
            self.stats.datagrams_out += len(targets)
            frame.params = (frame.params or 0) & ~FrameParams.BITSTREAM_CHANGED
        return outcome


__all__ = ["MotiveConfig", "SimMotive", "Scene", "STREAMABLE", "smpte", "LATEST"]
