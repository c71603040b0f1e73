"""rig.bus control: a REP server and REQ client over real ZMQ sockets (loopback TCP and ipc)."""

from __future__ import annotations

import json
import time

import pytest
import zmq

from rig.bus import BusMessageError, BusTimeout, ControlClient, ControlServer

pytestmark = pytest.mark.network


def _handlers(log: list) -> dict:
    def start_take(name: str) -> dict:
        log.append(name)
        return {"take": name}

    def fail() -> dict:
        raise RuntimeError("disk full")

    return {"start_take": start_take, "status": lambda: {"state": "idle"}, "fail": fail, "bad": lambda: 42}


@pytest.fixture(params=["tcp", "ipc"])
def endpoint(request, tmp_path) -> str:
    return "tcp://127.0.0.1:*" if request.param == "tcp" else f"ipc://{tmp_path}/control"


def test_round_trip(endpoint):
    calls: list = []
    with ControlServer(endpoint, _handlers(calls)) as server, ControlClient(server.endpoint, timeout=2.0) as client:
        assert client.request("status") == {"ok": True, "state": "idle"}
        assert client.request("start_take", name="s01_t001") == {"ok": True, "take": "s01_t001"}
    assert calls == ["s01_t001"]
    assert not server.running


def test_handler_errors_become_ok_false():
    with ControlServer("tcp://127.0.0.1:*", _handlers([])) as server, ControlClient(server.endpoint, timeout=2.0) as client:
        reply = client.request("fail")
        assert reply["ok"] is False and "RuntimeError: disk full" in reply["error"]
        reply = client.request("start_take", nme="x")  # wrong argument name
        assert reply["ok"] is False and "TypeError" in reply["error"] and "nme" in reply["error"]
        reply = client.request("bad")
        assert reply["ok"] is False and "not a dict" in reply["error"]
        assert client.request("status")["ok"] is True


def test_unknown_command_lists_known():
    with ControlServer("tcp://127.0.0.1:*", _handlers([])) as server, ControlClient(server.endpoint, timeout=2.0) as client:
        reply = client.request("launch")
        assert reply["ok"] is False and reply["field"] == "cmd"
        assert "unknown command 'launch'" in reply["error"]
        assert reply["known"] == ["bad", "fail", "start_take", "status"]


@pytest.mark.parametrize(
    ("body", "field", "text"),
    [
        (b"\xff\xfe not text", "body", "not UTF-8"),
        (b"start_take please", "body", "not JSON"),
        (b"[1, 2]", "body", "not a list"),
        (b'{"name": "x"}', "cmd", "missing"),
        (b'{"cmd": 7}', "cmd", "must be a string"),
        (b'{"cmd": "status", "x": NaN}', "body", "NaN"),
        (b'{"cmd": "status", "x": ' + b"9" * 5000 + b"}", "body", "not JSON the rig reads"),
        (b'{"cmd": "nope"}', "cmd", "unknown command"),
        (b'{"cmd": "status", "x": ' + b"[" * 200_000 + b"]" * 200_000 + b"}", "body", "nests 200001 levels deep"),
    ],
)
def test_malformed_requests_answered_and_server_keeps_serving(body, field, text):
    with ControlServer("tcp://127.0.0.1:*", _handlers([])) as server:
        ctx = zmq.Context()
        try:
            raw = ctx.socket(zmq.REQ)
            raw.linger = 0
            raw.rcvtimeo = 2000
            raw.connect(server.endpoint)
            raw.send(body)
            reply = json.loads(raw.recv())
            assert reply["ok"] is False and reply["field"] == field and text in reply["error"], reply
            raw.send_multipart([b'{"cmd": "status"}', b"extra"])
            reply = json.loads(raw.recv())
            assert reply["ok"] is False and "one frame" in reply["error"]
            raw.send(b'{"cmd": "status"}')
            assert json.loads(raw.recv()) == {"ok": True, "state": "idle"}
            raw.close()
        finally:
            ctx.term()
        assert server.running


def test_json_depth_counts_nesting_not_brackets_in_strings():
    from rig.bus.messages import MAX_DEPTH, json_depth, parse_request

    assert json_depth(b'{"a": [1, {"b": []}]}') == 4 and json_depth(b"7") == 0
    assert json_depth(b'{"a": "[[[[\\"[[", "b": "}}}"}') == 1  # brackets (and escaped quotes) inside strings are text
    assert parse_request(b'{"cmd": "status", "x": "' + b"[" * 1000 + b'"}') == ("status", {"x": "[" * 1000})
    deep = b'{"cmd": "status", "x": ' + b"[" * (MAX_DEPTH - 1) + b"]" * (MAX_DEPTH - 1) + b"}"
    assert parse_request(deep)[0] == "status"  # MAX_DEPTH levels, the object included, are fine


def test_client_times_out_then_recovers_when_server_returns():
    first = ControlServer("tcp://127.0.0.1:*", _handlers([])).start()
    endpoint = first.endpoint
    first.stop()
    with ControlClient(endpoint, timeout=0.2) as client:
        t0 = time.monotonic()
        with pytest.raises(BusTimeout, match="no reply to 'status'"):
            client.request("status")
        assert time.monotonic() - t0 < 1.0
        with pytest.raises(BusTimeout):  # the re-created socket is usable and times out again
            client.request("status")
        with ControlServer(endpoint, _handlers([])):
            client.timeout = 2.0
            assert client.request("status") == {"ok": True, "state": "idle"}


def test_stop_is_prompt_and_safe_from_a_handler():
    holder: dict = {}
    server = ControlServer("tcp://127.0.0.1:*", {"shutdown": lambda: holder["s"].stop() or {"bye": True}}, poll_interval=0.02)
    holder["s"] = server
    server.start()
    with ControlClient(server.endpoint, timeout=2.0) as client:
        assert client.request("shutdown") == {"ok": True, "bye": True}
    t0 = time.monotonic()
    server.stop()
    assert time.monotonic() - t0 < 0.5 and not server.running


def test_bind_errors_raise_from_start():
    with ControlServer("tcp://127.0.0.1:*", {}) as server:
        with pytest.raises(zmq.ZMQError):
            ControlServer(server.endpoint, {}).start()


def test_client_rejects_unencodable_arguments():
    with ControlServer("tcp://127.0.0.1:*", _handlers([])) as server, ControlClient(server.endpoint, timeout=2.0) as client:
        with pytest.raises(BusMessageError) as info:
            client.request("start_take", name=object())
        assert info.value.field == "args"
        with pytest.raises(BusMessageError):
            client.request("Not A Command")
        assert client.request("status")["ok"] is True


def test_handler_names_are_validated():
    with pytest.raises(ValueError, match="not a command name"):
        ControlServer("tcp://127.0.0.1:*", {"Start Take": lambda: {}})
    with pytest.raises(TypeError, match="not callable"):
        ControlServer("tcp://127.0.0.1:*", {"status": "idle"})
