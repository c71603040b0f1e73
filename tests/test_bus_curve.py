"""rig.bus CURVE: key files, and authenticated sockets on loopback TCP."""

from __future__ import annotations

import logging
import os
import stat
import time

import pytest

from rig.bus import (
    BusTimeout,
    ClientCurve,
    ControlClient,
    ControlServer,
    CurveKeyError,
    KeyPair,
    ServerCurve,
    StatusPublisher,
    StatusSubscriber,
    generate_keypair,
    load_keypair,
    load_public_key,
    save_keypair,
)

pytestmark = pytest.mark.network


def test_keypair_files_round_trip_private(tmp_path, caplog):
    pair = generate_keypair()
    with caplog.at_level(logging.DEBUG, logger="rig.bus"):
        public_path, secret_path = save_keypair(pair, tmp_path / "keys" / "coordinator")
    assert pair.secret.decode() not in caplog.text and pair.secret.decode() not in repr(pair)
    assert stat.S_IMODE(secret_path.stat().st_mode) == 0o600 and stat.S_IMODE(public_path.stat().st_mode) == 0o600
    assert load_keypair(secret_path) == pair
    assert load_public_key(public_path) == pair.public
    assert pair.secret not in public_path.read_bytes()
    with pytest.raises(CurveKeyError, match="no secret"):
        load_keypair(public_path)
    os.chmod(secret_path, 0o644)
    with pytest.raises(CurveKeyError, match="chmod 600"):
        load_keypair(secret_path)
    with pytest.raises(CurveKeyError, match="no such"):
        load_keypair(tmp_path / "missing.key_secret")
    with pytest.raises(CurveKeyError):
        KeyPair(b"too short")
    with pytest.raises(CurveKeyError, match="secret"):
        ServerCurve(KeyPair(pair.public), [])


def test_curve_control_allows_only_listed_clients():
    server_keys, allowed, stranger = generate_keypair(), generate_keypair(), generate_keypair()
    curve = ServerCurve(server_keys, allowed_clients=[allowed.public])
    with ControlServer("tcp://127.0.0.1:*", {"status": lambda: {"state": "idle"}}, curve=curve) as server:
        with ControlClient(server.endpoint, timeout=2.0, curve=ClientCurve(allowed, server_keys.public)) as client:
            assert client.request("status") == {"ok": True, "state": "idle"}
        with ControlClient(server.endpoint, timeout=0.3, curve=ClientCurve(stranger, server_keys.public)) as client:
            with pytest.raises(BusTimeout):
                client.request("status")
        with ControlClient(server.endpoint, timeout=0.3) as plain:  # no CURVE at all
            with pytest.raises(BusTimeout):
                plain.request("status")
        assert server.requests_served == 1


def test_curve_allows_non_loopback_bind_and_status():
    server_keys, client_keys = generate_keypair(), generate_keypair()
    curve = ServerCurve(server_keys, [client_keys.public])
    # 0.0.0.0 is allowed with CURVE; the test still talks to it through loopback.
    with StatusPublisher("tcp://0.0.0.0:*", curve=curve) as pub:
        port = pub.endpoint.rsplit(":", 1)[1]
        with StatusSubscriber(f"tcp://127.0.0.1:{port}", curve=ClientCurve(client_keys, server_keys.public)) as sub:
            deadline, got = time.monotonic() + 3, None
            while got is None and time.monotonic() < deadline:
                pub.publish("status.coordinator", {"state": "recording"})
                got = sub.receive(timeout=0.05)
            assert got is not None and got[1]["state"] == "recording"
