"""`rig sim` against a NatNet client that does not share a line with it.

The client below is written from ``../shared/reference/natnet-protocol.md`` (section numbers
in the comments) and imports nothing of ``rig.natnet``: where the simulator and the project's
own client agree by construction (one team wrote both), this one follows the official
clients' conventions instead:

* unicast (NatNetLib, the SDK samples): one socket for commands and data, bound to port 0;
  frames are taken only from the server's data port, as NatNetLib does (it drops frames
  that come from the command port, §1 "Source port");
* multicast: a data socket bound to the group's port and joined to the group (§1);
* the bitstream is the NatNetVersion of SERVERINFO (§3.2, §8), as the SDK 4.3 Python sample
  decodes even after it asked for 4.2 in its NAT_CONNECT (§3.1).

It parses SERVERINFO, every data description and every frame completely (each must end
exactly where its length says), at NatNet 3.0, 3.1, 4.0, 4.1 and 4.2.
"""

from __future__ import annotations

import json
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest

# ---------------------------------------------------------------------------- the reference client

HDR = struct.Struct("<HH")  # §2
NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST, NAT_RESPONSE, NAT_REQUEST_MODELDEF, NAT_MODELDEF = 0, 1, 2, 3, 4, 5
NAT_FRAMEOFDATA, NAT_KEEPALIVE, NAT_UNRECOGNIZED = 7, 10, 100


class Reader:
    """Little-endian fields from a payload; every read is bounded by it."""

    def __init__(self, data: bytes) -> None:
        self.data, self.at = data, 0

    def take(self, fmt: str):
        s = struct.Struct("<" + fmt)
        if self.at + s.size > len(self.data):
            raise ValueError(f"{fmt!r} at byte {self.at} runs past the payload ({len(self.data)} bytes)")
        out = s.unpack_from(self.data, self.at)
        self.at += s.size
        return out if len(out) > 1 else out[0]

    def cstr(self) -> str:
        end = self.data.index(b"\0", self.at)
        text, self.at = self.data[self.at:end].decode("utf-8", "replace"), end + 1
        return text


def connect_packet(bitstream: tuple[int, int]) -> bytes:
    """Variant d of §3.1 (SDK 4.x PacketClient): zero sSender, options, the requested bitstream."""
    payload = bytes(264) + b"\0" + bytes((*bitstream, 0, 0)) + bytes(4)
    return HDR.pack(NAT_CONNECT, len(payload)) + payload


def request(command: str) -> bytes:
    body = command.encode() + b"\0"
    return HDR.pack(NAT_REQUEST, len(body)) + body


def parse_server_info(payload: bytes) -> dict:
    """§3.2: sSender, and the 15-byte tail from NatNet 3.0."""
    r = Reader(payload)
    name = r.take("256s").split(b"\0", 1)[0].decode()
    app, natnet = r.take("4B"), r.take("4B")
    info = {"name": name, "app": app, "natnet": natnet[:2]}
    if natnet[:2] >= (3, 0):
        info.update(zip(("frequency", "data_port", "multicast"), r.take("QH?")))
        info["group"] = ".".join(map(str, r.take("4B")))
    assert r.at == len(payload), f"server info: {len(payload) - r.at} bytes left"
    return info


def _rigid_body_description(r: Reader, v: tuple[int, int]) -> dict:
    # §6 "RigidBody description"
    name = r.cstr()
    rb_id, parent = r.take("ii")
    r.take("3f")
    if v >= (4, 2):
        r.take("4f")
    n = r.take("i") if v >= (3, 0) else 0
    for _ in range(n):
        r.take("3f")
    for _ in range(n):
        r.take("i")
    if v >= (4, 0):
        for _ in range(n):
            r.cstr()
    return {"name": name, "id": rb_id, "parent": parent}


def parse_model_definitions(payload: bytes, v: tuple[int, int]) -> list[dict]:
    """§6, every type; a 4.1+ description must end where its own size says."""
    r = Reader(payload)
    out = []
    for _ in range(r.take("i")):
        kind = r.take("i")
        size = r.take("i") if v >= (4, 1) else None
        start = r.at
        if kind == 0:  # marker set
            name = r.cstr()
            names = [r.cstr() for _ in range(r.take("i"))]
            out.append({"type": "markerset", "name": name, "markers": len(names)})
        elif kind == 1:
            out.append({"type": "rigidbody", **_rigid_body_description(r, v)})
        elif kind == 2:  # skeleton
            name = r.cstr()
            skeleton_id = r.take("i")
            bones = [_rigid_body_description(r, v) for _ in range(r.take("i"))]
            out.append({"type": "skeleton", "name": name, "id": skeleton_id, "bones": bones})
        elif kind == 3:  # force plate
            r.take("i")
            r.cstr()
            r.take("2f3f144f12fii")
            channels = [r.cstr() for _ in range(r.take("i"))]
            out.append({"type": "forceplate", "channels": len(channels)})
        elif kind == 4:  # device
            r.take("i")
            name = r.cstr()
            r.cstr()
            r.take("ii")
            channels = [r.cstr() for _ in range(r.take("i"))]
            out.append({"type": "device", "name": name, "channels": len(channels)})
        elif kind == 5:  # camera
            out.append({"type": "camera", "name": r.cstr()})
            r.take("3f4f")
        elif kind == 6:  # asset
            name = r.cstr()
            r.take("ii")
            for _ in range(r.take("i")):
                _rigid_body_description(r, v)
            for _ in range(r.take("i")):
                r.cstr()
                r.take("i3ffh")
            out.append({"type": "asset", "name": name})
        else:
            raise ValueError(f"description type {kind} at byte {start}")
        if size is not None:
            assert r.at - start == size, f"{out[-1]}: {r.at - start} bytes read, its size says {size}"
    assert r.at == len(payload), f"model definitions: {len(payload) - r.at} bytes left"
    return out


def parse_frame(payload: bytes, v: tuple[int, int]) -> dict:
    """§5: every section in order (4.1+: each ends where its size says), the suffix, EndOfData."""
    r = Reader(payload)
    frame = {"number": r.take("i")}

    def section(name, item):
        count = r.take("i")
        size = r.take("i") if v >= (4, 1) else None
        start = r.at
        items = [item() for _ in range(count)]
        if size is not None:
            assert r.at - start == size, f"{name}: {r.at - start} bytes read, its size says {size}"
        frame[name] = items

    def marker_set():
        name = r.cstr()
        return name, [r.take("3f") for _ in range(r.take("i"))]

    def rigid_body():
        return r.take("i3f4ffh")  # ≥3.0, §5.2

    def skeleton():
        skeleton_id = r.take("i")
        return skeleton_id, [rigid_body() for _ in range(r.take("i"))]

    def asset():
        r.take("i")
        bodies = [r.take("i3f4ffh") for _ in range(r.take("i"))]
        markers = [r.take("i3ffhf") for _ in range(r.take("i"))]
        return bodies, markers

    def analog():
        r.take("i")
        return [[r.take("f") for _ in range(r.take("i"))] for _ in range(r.take("i"))]

    section("markersets", marker_set)
    section("other_markers", lambda: r.take("3f"))
    section("rigid_bodies", rigid_body)
    section("skeletons", skeleton)
    if v >= (4, 1):
        section("assets", asset)
    section("labeled_markers", lambda: r.take("i3ffhf"))
    section("force_plates", analog)
    section("devices", analog)
    suffix = "IIdQQQIIh" if v >= (4, 1) else "IIdQQQh"  # §5.4
    fields = r.take(suffix)
    frame["timestamp"], frame["mid_exposure"], frame["transmit"] = fields[2], fields[3], fields[5]
    assert r.take("i") == 0, "EndOfData is not 0"
    assert r.at == len(payload), f"frame: {len(payload) - r.at} bytes left"
    return frame


class ReferenceClient:
    """The minimal client: connect, read SERVERINFO, ask for the descriptions, collect frames."""

    def __init__(self, server: tuple[str, int], *, multicast: bool, bitstream: tuple[int, int] = (0, 0)) -> None:
        self.server = server
        self.multicast = multicast
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # as NatNet clients do
        self.command.bind(("127.0.0.1", 0))
        self.command.settimeout(0.2)
        self.data: socket.socket | None = None
        self.info: dict | None = None
        self.frames_from_command_port = 0
        self.command.sendto(connect_packet(bitstream), server)
        self.info = self._wait(NAT_SERVERINFO, parse_server_info)
        self.version = self.info["natnet"]
        if multicast:
            self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.data.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            self.data.bind(("", self.info["data_port"]))
            group = socket.inet_aton(self.info["group"]) + socket.inet_aton("127.0.0.1")
            self.data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, group)
            self.data.settimeout(0.2)

    def close(self) -> None:
        for s in (self.command, self.data):
            if s is not None:
                s.close()

    def _wait(self, message_id: int, parse, timeout: float = 5.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data, source = self.command.recvfrom(70_000)
            except socket.timeout:
                continue
            got, n = HDR.unpack_from(data)
            if got == NAT_FRAMEOFDATA:
                continue  # frames before the answer: skipped here, counted in frames()
            if got == message_id:
                return parse(data[4:4 + n])
        raise AssertionError(f"no message {message_id} from {self.server} within {timeout} s")

    def ask(self, command: str) -> bytes:
        self.command.sendto(request(command), self.server)
        return self._wait(NAT_RESPONSE, bytes)

    def model_definitions(self) -> list[dict]:
        self.command.sendto(HDR.pack(NAT_REQUEST_MODELDEF, 0), self.server)
        return self._wait(NAT_MODELDEF, lambda p: parse_model_definitions(p, self.version))

    def frames(self, n: int, timeout: float = 10.0) -> list[dict]:
        """``n`` frames (parsed once all are in: receiving keeps up with the stream on a busy host)."""
        sock = self.data if self.multicast else self.command
        raw: list[tuple[bytes, int]] = []
        deadline = time.monotonic() + timeout
        last_keepalive = 0.0
        while len(raw) < n and time.monotonic() < deadline:
            if not self.multicast and time.monotonic() - last_keepalive > 1.0:
                self.command.sendto(HDR.pack(NAT_KEEPALIVE, 0), self.server)
                last_keepalive = time.monotonic()
            try:
                data, source = sock.recvfrom(70_000)
            except socket.timeout:
                continue
            got, size = HDR.unpack_from(data)
            if got != NAT_FRAMEOFDATA:
                continue
            if not self.multicast and source[1] == self.server[1]:
                self.frames_from_command_port += 1  # NatNetLib drops these
                continue
            raw.append((data[4:4 + size], source[1]))
        return [parse_frame(payload, self.version) | {"source_port": port} for payload, port in raw]


# ---------------------------------------------------------------------------- the simulator as "the lab"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_sim(version: str, multicast: bool):
    command_port, data_port = _free_port(), _free_port()
    group = f"239.255.{90 + command_port % 8}.{10 + command_port % 200}"
    args = [sys.executable, "-m", "rig.cli", "sim", "--json", "--audio", "none", "--no-pulse-box", "--fps", "120",
            "--natnet-version", version, "--command-port", str(command_port), "--data-port", str(data_port),
            "--multicast" if multicast else "--unicast", "--options", json.dumps({"multicast_group": group})]
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stdout.readline()
    if not line.startswith("ready "):
        process.kill()
        raise AssertionError(f"rig sim did not start: {line!r} {process.stderr.read()}")
    return process, json.loads(line[len("ready "):])["natnet"]


def stop_sim(process) -> None:
    process.send_signal(signal.SIGINT)
    try:
        process.wait(10)
    finally:
        if process.poll() is None:
            process.kill()


@pytest.mark.parametrize("version", ["3.0", "3.1", "4.0", "4.1", "4.2"])
@pytest.mark.parametrize("mode", ["unicast", "multicast"])
def test_a_client_written_from_the_protocol_notes_reads_everything(version, mode):
    process, natnet = start_sim(version, mode == "multicast")
    client = None
    try:
        server = ("127.0.0.1", natnet["command_port"])
        client = ReferenceClient(server, multicast=mode == "multicast")
        info = client.info
        assert info["name"] == "Motive" and info["natnet"] == tuple(map(int, version.split(".")))
        assert info["multicast"] == (mode == "multicast") and info["data_port"] == natnet["data_port"]
        models = client.model_definitions()
        skeletons = [m for m in models if m["type"] == "skeleton"]
        assert [s["name"] for s in skeletons] == ["Performer1", "Performer2"]
        assert all(len(s["bones"]) == 51 for s in skeletons)
        frames = client.frames(60)
        assert len(frames) == 60, f"{len(frames)} frames; {client.frames_from_command_port} came from the command port"
        numbers = [f["number"] for f in frames]
        assert numbers == list(range(numbers[0], numbers[0] + 60))  # loopback: none lost
        assert all(len(f["skeletons"]) == 2 and all(len(b) == 51 for _, b in f["skeletons"]) for f in frames)
        assert all(0 < f["mid_exposure"] < f["transmit"] for f in frames)
        # every frame from the data port, as Motive sends them (NatNetLib drops the others)
        assert {f["source_port"] for f in frames} == {natnet["data_port"]} and client.frames_from_command_port == 0
    finally:
        if client is not None:
            client.close()
        stop_sim(process)


def test_a_requested_bitstream_newer_than_motive_is_not_honoured():
    """The SDK 4.3 Python sample asks for 4.2 and decodes with SERVERINFO's 4.1: everything must parse as 4.1."""
    process, natnet = start_sim("4.1", multicast=False)
    clients = []
    try:
        server = ("127.0.0.1", natnet["command_port"])
        newer = ReferenceClient(server, multicast=False, bitstream=(4, 2))
        clients.append(newer)
        assert newer.info["natnet"] == (4, 1)
        assert newer.ask("Bitstream").rstrip(b"\0") == b"Bitstream,4.1"
        assert len([m for m in newer.model_definitions() if m["type"] == "skeleton"]) == 2  # 4.1 layout
        assert len(newer.frames(10)) == 10
        assert struct.unpack("<i", newer.ask("Bitstream,4.2"))[0] != 0  # refused: Motive cannot stream it
        # an older one is honoured (in unicast): SERVERINFO still says Motive's own, the rest follows the request
        older = ReferenceClient(server, multicast=False, bitstream=(3, 1))
        clients.append(older)
        assert older.info["natnet"] == (4, 1)
        assert older.ask("Bitstream").rstrip(b"\0") == b"Bitstream,3.1"
        older.version = (3, 1)
        assert len([m for m in older.model_definitions() if m["type"] == "skeleton"]) == 2
        assert len(older.frames(10)) == 10
    finally:
        for c in clients:
            c.close()
        stop_sim(process)
