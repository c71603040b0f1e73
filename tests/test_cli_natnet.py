"""``rig natnet decode`` and ``rig natnet listen`` as an operator runs them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from rig.cli import main

from natnet_server import LoopbackServer


def run_rig(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_decode_prints_one_json_object_per_file_and_takes_the_version_from_server_info(fixtures_dir):
    files = [fixtures_dir / f"frame-motive-1.9.0-00{k}.bin" for k in range(3)]
    result = run_rig("natnet", "decode", *map(str, files))
    assert result.returncode == 0, result.stderr
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert [line["message"] for line in lines] == ["server_info", "frame", "frame"]
    assert lines[0]["natnet_version"] == "2.9"
    assert [line["frame_number"] for line in lines[1:]] == [11823217, 11823218]
    marker = lines[1]["labeled_markers"][0]
    assert (marker["model_id"], marker["marker_id"], marker["params"]) == (2, 1, 10)


def test_decode_with_explicit_version(capsys, fixtures_dir):
    assert main(["natnet", "decode", "--version", "3.0", str(fixtures_dir / "modeldef_packet_v3_2.bin")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["message"] == "model_definitions"
    cameras = [d for d in out["descriptions"] if d["type"] == "camera"]
    assert [c["name"] for c in cameras][0] == "Prime 13 #28108"
    assert {"type", "name", "id"} <= set(out["descriptions"][0])


def test_decode_reports_bad_files_with_the_byte_offset_and_goes_on(tmp_path, capsys, fixtures_dir):
    good = fixtures_dir / "mocapframe_packet_v2.bin"
    bad = tmp_path / "truncated.bin"
    data = good.read_bytes()
    bad.write_bytes(data[:2000])
    assert main(["natnet", "decode", "--version", "2.10", str(bad), str(good), str(tmp_path / "missing.bin")]) == 1
    captured = capsys.readouterr()
    assert "truncated.bin: " in captured.err and "at byte" in captured.err
    assert "missing.bin: cannot read" in captured.err
    assert json.loads(captured.out)["frame_number"] == 109238


def test_decode_without_a_version_says_what_is_missing(capsys, fixtures_dir):
    assert main(["natnet", "decode", str(fixtures_dir / "mocapframe_packet_v2.bin")]) == 1
    assert "needs the stream's NatNet version" in capsys.readouterr().err


def test_bad_version_argument_is_rejected():
    result = run_rig("natnet", "decode", "--version", "four", "x.bin")
    assert result.returncode == 2 and "not a NatNet version" in result.stderr


@pytest.mark.network
@pytest.mark.parametrize("multicast", [False, True], ids=["unicast", "multicast"])
def test_listen_prints_a_live_summary(multicast):
    server = LoopbackServer(multicast=multicast).start()
    try:
        mode = "--multicast" if multicast else "--unicast"
        result = run_rig("natnet", "listen", "--command-port", str(server.command_port), mode, "--duration", "2.5")
    finally:
        server.stop()
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("connected to Motive 3.1") and ("multicast" if multicast else "unicast") in lines[0]
    summary = lines[-1]
    assert "fps" in summary and "dropped 0" in summary and "malformed 0" in summary
    fps = float(summary.split(" fps")[0].split()[-1])
    assert 60 < fps < 180
    assert "latency 5.00 ms" in summary  # the server stamps mid-exposure 50,000 ticks (10 MHz) before transmit


def test_listen_without_a_server_fails_clearly():
    result = run_rig("natnet", "listen", "--command-port", "9", "--timeout", "0.5")
    assert result.returncode == 1 and "no server info" in result.stderr
