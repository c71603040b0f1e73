"""A small NatNet server for the client tests: real UDP sockets, frames from the encoder.

It answers what the client asks (connect, discovery, model definitions, echo,
string commands, keep-alive) and streams frames by unicast to the endpoints
that connected (from its data port, as Motive does) or by multicast on loopback. Tests steer it: skip frame numbers
(dropped frames), change the models (frame params bit 0x02), stop and start
again with frame numbers reset (a server restart). The full Motive simulator
with performers lives in ``rig.sim``; this one only has to be exact on the wire.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from rig.natnet import (
    Connect,
    EchoRequest,
    EchoResponse,
    FrameOfData,
    KeepAlive,
    LabeledMarkers,
    MarkerSetData,
    MarkerSetDescription,
    ModelDefinitions,
    Request,
    RequestModelDef,
    Response,
    RigidBodies,
    RigidBodyDescription,
    ServerInfo,
    SkeletonData,
    SkeletonDescription,
    UnrecognizedRequest,
    Version,
    decode,
    encode,
)
from rig.natnet.errors import NatNetDecodeError

FREQUENCY = 10_000_000


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def skeleton_models(n_bones: int = 5, name: str = "Performer1") -> ModelDefinitions:
    bones = [RigidBodyDescription(f"{name}_Bone{k}", k, k - 1 if k > 1 else 0, [0, 0.1 * k, 0]) for k in range(1, n_bones + 1)]
    return ModelDefinitions([MarkerSetDescription(name, ("M1", "M2")), SkeletonDescription(name, 1, bones)])


class LoopbackServer:
    """``LoopbackServer(version="4.1", multicast=False).start()``; ``stop()`` when done."""

    def __init__(self, version="4.1", multicast: bool = False, fps: float = 120.0, group: str = "239.255.42.201",
                 command_port: int = 0, data_port: int | None = None, app_version=Version(3, 1), start_frame: int = 1000):
        self.version = Version.parse(version) if isinstance(version, str) else version
        self.multicast = multicast
        self.fps = fps
        self.group = group
        self.command_port = command_port
        self.data_port = data_port or free_udp_port()
        self.app_version = app_version
        self.models = skeleton_models()
        self.frame_number = start_frame
        self.skip_next = 0  # frame numbers to skip (not send) after the next frame
        self.models_changed_frames = 0
        self.clients: dict[tuple[str, int], float] = {}
        self.requests: list[str] = []
        self.frames_sent = 0
        self.recording = False
        self._t0 = time.perf_counter_ns()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    # ---------------------------------------------------------------- control

    def start(self) -> "LoopbackServer":
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.command.bind(("127.0.0.1", self.command_port))
        self.command_port = self.command.getsockname()[1]
        self.command.settimeout(0.05)
        self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        # Motive sends frames from its data port (1511), not from the command port the client talks
        # to (NatNetLib drops unicast frames from the command port): so does this server
        self.data.bind(("127.0.0.1", self.data_port))
        self._stop.clear()
        self._threads = [threading.Thread(target=self._serve, daemon=True), threading.Thread(target=self._stream, daemon=True)]
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2)
        self.command.close()
        self.data.close()

    def change_models(self, models: ModelDefinitions) -> None:
        with self._lock:
            self.models = models
            self.models_changed_frames = 3

    # ---------------------------------------------------------------- protocol

    def ticks(self) -> int:
        # Motive's clock has run since the PC booted: never near zero.
        return 123_456_789_000 + (time.perf_counter_ns() - self._t0) * FREQUENCY // 1_000_000_000

    def server_info(self) -> ServerInfo:
        return ServerInfo("Motive", self.app_version, self.version, FREQUENCY, self.data_port, self.multicast, self.group)

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, source = self.command.recvfrom(70_000)
            except (TimeoutError, OSError):
                continue
            try:
                message = decode(data)
            except NatNetDecodeError:
                continue
            reply = self._reply(message, source)
            if reply is not None:
                self.command.sendto(reply, source)

    def _reply(self, message, source):
        if isinstance(message, Connect):  # Discovery too
            self.clients[source] = time.monotonic()
            return encode(self.server_info())
        if isinstance(message, KeepAlive):
            if source in self.clients:
                self.clients[source] = time.monotonic()
            return None
        if isinstance(message, RequestModelDef):
            with self._lock:
                return encode(self.models, self.version)
        if isinstance(message, EchoRequest):
            return encode(EchoResponse(message.timestamp, self.ticks()))
        if isinstance(message, Request):
            self.requests.append(message.command)
            return encode(self._command(message.command, source))
        return None

    def _command(self, text: str, source):
        name, _, args = text.partition(",")
        if name == "FrameRate":
            return Response.of_float(self.fps)
        if name == "Bitstream":
            if not args:
                return Response.of_text(f"Bitstream,{self.version.major}.{self.version.minor}")
            return Response.of_int(0 if not self.multicast else 1)
        if name in ("StartRecording", "StopRecording"):
            self.recording = name == "StartRecording"
            return Response.of_int(0)
        if name in ("CurrentMode",):
            return Response.of_int(0)
        if name in ("SetRecordTakeName", "LiveMode", "EditMode", "SetProperty", "SubscribeToData"):
            return Response.of_int(0)
        if name == "GetProperty":
            return Response.of_text(str(self.fps))
        if name == "Disconnect":
            self.clients.pop(source, None)
            return Response.of_int(0)
        return UnrecognizedRequest(b"\0" * 264)

    # ---------------------------------------------------------------- frames

    def make_frame(self) -> FrameOfData:
        n = self.frame_number
        with self._lock:
            models = self.models
            changed = self.models_changed_frames > 0
            self.models_changed_frames = max(0, self.models_changed_frames - 1)
        bones_n = len(models.skeletons[0].bones) if models.skeletons else 0
        bones = RigidBodies.from_columns(
            (1 << 16) | np.arange(1, bones_n + 1), np.full((bones_n, 3), 0.5), np.tile([0, 0, 0, 1.0], (bones_n, 1))
        )
        ticks = self.ticks()
        frame = FrameOfData(
            n,
            marker_sets=[MarkerSetData("Performer1", np.zeros((2, 3)))],
            skeletons=[SkeletonData(1, bones)],
            labeled_markers=LabeledMarkers.from_columns(LabeledMarkers.make_id(1, [1, 2]), np.ones((2, 3))),
            timestamp=n / self.fps,
            mid_exposure_ticks=ticks - 50_000,
            data_received_ticks=ticks - 9_000,
            transmit_ticks=ticks,
            params=(0x01 if self.recording else 0) | (0x02 if changed else 0),
        )
        return frame

    def _stream(self) -> None:
        period = 1.0 / self.fps
        next_at = time.perf_counter()
        while not self._stop.is_set():
            packet = encode(self.make_frame(), self.version)
            if self.multicast:
                self.data.sendto(packet, (self.group, self.data_port))
            else:
                now = time.monotonic()
                for endpoint, seen in list(self.clients.items()):
                    if now - seen > 5.0:
                        self.clients.pop(endpoint, None)
                        continue
                    self.data.sendto(packet, endpoint)
            self.frames_sent += 1
            self.frame_number += 1 + self.skip_next
            self.skip_next = 0
            next_at += period
            delay = next_at - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                next_at = time.perf_counter()
