"""The simulated pulse box, read through a real pseudo-terminal with pyserial.

Each test powers a box on a fresh :class:`HostClock` (genlock T ≈ seconds since the
clock was made), opens ``box.path`` (or the stable link) with ``serial.Serial`` before
the box powers up, reads for about a second, and checks what a recorder would see
against the box's ground truth. The lines are parsed with the protocol's codec
(:mod:`rig.devices.pulsebox`), as dicts (``Message.as_dict``) for short assertions.
"""

from __future__ import annotations

import csv
import functools
import json
import operator
import os
import time

import pytest

from rig.devices.pulsebox import PulseLineError, build_line
from rig.devices.pulsebox import parse_line as parse_message
from rig.sim.pulsebox import PulseBox, PulseBoxFaults
from rig.sim.timeline import HostClock, Timeline

serial = pytest.importorskip("serial")

FPS = 90
PERIOD_US = 1e6 / FPS  # 11111.1 µs between reference pulses
BOOT_DELAY = 0.15  # the box powers up this long after start(): time to open the port


def parse_line(line: bytes) -> dict:
    """One line as a dict: ``{"type": "PLS", "index", "box_us"}`` and so on."""
    return parse_message(line).as_dict()


def _box(faults: PulseBoxFaults | None = None, **kw) -> PulseBox:
    kw.setdefault("power_up_delay", BOOT_DELAY)
    return PulseBox(Timeline(fps=FPS), HostClock(), faults=faults, **kw).start()


def _read(port, seconds: float) -> list[tuple[int, bytes]]:
    """Every line read for ``seconds``, with its receive time (perf_counter_ns)."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        line = port.readline()
        if line:
            out.append((time.perf_counter_ns(), line))
    return out


def _parsed(lines) -> list[tuple[int, dict]]:
    out = []
    for t, line in lines:
        try:
            out.append((t, parse_line(line)))
        except PulseLineError:
            pass
    return out


def _pls(lines) -> list[dict]:
    return [m for _, m in _parsed(lines) if m["type"] == "PLS"]


def _settled(box: PulseBox, until_ns: int) -> list:
    """Truth records whose edge came well before the reader stopped (so their lines were read)."""
    return [r for r in box.truth if r.due_ns < until_ns - 100_000_000]


# ------------------------------------------------------------------------- protocol


def test_line_build_parse_and_checksum():
    line = build_line("PLS", 12, 133_333)
    body = b"PLS,12,133333"
    assert line == b"$" + body + b"*%02X\r\n" % functools.reduce(operator.xor, body, 0)
    assert parse_line(line) == {"type": "PLS", "index": 12, "box_us": 133_333}
    assert parse_line(line.rstrip()) == parse_line(line)  # the terminator is optional
    assert parse_line(build_line("HBT", 6_000_000, 90, "STUCK")) == {
        "type": "HBT", "box_us": 6_000_000, "count": 90, "status": "STUCK"}  # fmt: skip
    assert parse_line(build_line("VER", "SIMPULSE", "1.0.0", 1))["protocol"] == 1
    assert parse_line(build_line("XYZ", 1, "a")) == {"type": "XYZ", "fields": ["1", "a"]}
    assert parse_line(b"\x00\xff$\r" + line) == parse_line(line)  # resync on the last '$'
    with pytest.raises(PulseLineError, match="checksum"):
        parse_line(line.replace(b"133333", b"133334"))
    for bad in (b"", b"PLS,1,2*00\r\n", b"$PLS,1,2\r\n", b"$PLS,1*%02X\r\n" % functools.reduce(operator.xor, b"PLS,1", 0),
                b"$PLS,-1,2*%02X\r\n" % functools.reduce(operator.xor, b"PLS,-1,2", 0)):  # fmt: skip
        with pytest.raises(PulseLineError):
            parse_line(bad)
    with pytest.raises(ValueError):
        build_line("PLS", "a*b")


def test_faults_are_validated():
    with pytest.raises(ValueError, match="flagged, silent"):
        PulseBoxFaults(stuck_mode="frozen")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        PulseBoxFaults(miss_probability=1.5)
    with pytest.raises(ValueError, match="overlap"):
        PulseBoxFaults(disconnect=[(1.0, 2.0), (2.5, 1.0)])
    with pytest.raises(ValueError, match="accepted: .*miss_probability"):
        PulseBoxFaults.from_dict({"miss_prob": 0.1})
    f = PulseBoxFaults.from_dict({"stuck": [[5, None]], "missing": [3, 4]})
    assert f.stuck == ((5.0, None),) and f.missing == {3, 4} and f.is_stuck(100.0) and not f.is_stuck(4.9)


# --------------------------------------------------------------------------- stream


def test_clean_stream_read_with_pyserial(tmp_path):
    drift_ppm, offset_us = 200.0, 5_000_000
    box = _box(drift_ppm=drift_ppm, clock_offset_us=offset_us, link=tmp_path / "pulsebox")
    try:
        assert box.path.startswith("/dev/pts/") and os.readlink(tmp_path / "pulsebox") == box.path
        assert box.url == f"serial://{tmp_path / 'pulsebox'}"
        port = serial.Serial(box.path, 115200, timeout=0.1)
        t0, cpu0 = time.perf_counter(), box.cpu_seconds
        lines = _read(port, 1.5)
        elapsed, cpu = time.perf_counter() - t0, box.cpu_seconds - cpu0
        stop_ns = time.perf_counter_ns()
        port.close()
    finally:
        path = box.path
        box.stop()
    assert not box.running and box.error is None
    assert not os.path.lexists(tmp_path / "pulsebox") and not os.path.exists(path)
    box.stop()  # idempotent

    msgs = [m for _, m in _parsed(lines)]
    assert len(msgs) == len(lines), "every line of a clean box parses, checksum included"
    assert all(line.endswith(b"\r\n") for _, line in lines)
    assert msgs[0] == {"type": "VER", "device": "SIMPULSE", "firmware": "1.0.0", "protocol": 1}
    assert msgs[1]["type"] == "HBT" and msgs[1]["count"] == 0 and msgs[1]["status"] == "OK"

    pls = [m for m in msgs if m["type"] == "PLS"]
    assert 120 <= len(pls) <= 140  # ~1.35 s of 90 Hz
    assert [m["index"] for m in pls] == list(range(len(pls)))
    us = [m["box_us"] for m in pls]
    steps = {b - a for a, b in zip(us, us[1:])}
    expected = PERIOD_US * (1 + drift_ppm * 1e-6)  # 11113.3 µs: the box's crystal runs fast
    assert steps <= {int(expected), int(expected) + 1}  # 1 µs quantisation, nothing else
    assert abs((us[-1] - us[0]) / (len(us) - 1) - expected) < 0.01
    assert offset_us + 0.1e6 < us[0] < offset_us + 0.4e6  # offset_us at genlock 0, powered at ~0.15 s

    hbt = [m for m in msgs if m["type"] == "HBT"]
    assert len(hbt) >= 2 and {m["status"] for m in hbt} == {"OK"}
    for m in hbt[1:]:  # a heartbeat's count is the next pulse's index
        nxt = next((p for p in pls if p["box_us"] > m["box_us"]), None)
        assert nxt is None or nxt["index"] == m["count"]
        assert abs(m["box_us"] - hbt[0]["box_us"] - 1e6 * (1 + drift_ppm * 1e-6)) < 2

    # Ground truth: every line read is in it, with the same index and clock.
    truth = [r for r in box.truth if r.host_ns > 0]
    assert all(r.fault == "" and r.kind == "pulse" and r.boot == 0 for r in box.truth)
    by_line = {r.line: r for r in truth}
    for m, (_, raw) in zip(pls, [x for x in lines if x[1].startswith(b"$PLS")]):
        r = by_line[raw.rstrip(b"\r\n").decode()]
        assert (r.box_index, r.box_us) == (m["index"], m["box_us"])
        assert r.genlock_time == pytest.approx(Timeline(fps=FPS).pulse_time(r.genlock_index))
        assert r.due_ns <= r.host_ns < r.due_ns + 50_000_000
    assert len(_settled(box, stop_ns)) <= len(pls)
    box.write_truth(tmp_path / "truth.csv")
    box.write_truth(tmp_path / "truth.jsonl")
    box.write_events(tmp_path / "events.jsonl")
    rows = list(csv.DictReader((tmp_path / "truth.csv").open()))
    objs = [json.loads(x) for x in (tmp_path / "truth.jsonl").read_text().splitlines()]
    assert len(rows) == len(objs) == len(box.truth)
    for row, obj, r in zip(rows, objs, box.truth):
        assert obj == r.as_dict()
        assert int(row["box_index"]) == r.box_index and int(row["box_us"]) == r.box_us
        assert float(row["genlock_time"]) == r.genlock_time and row["line"] == r.line
    events = [json.loads(x)["event"] for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert events[0] == "boot" and events[-1] == "stop" and "heartbeat" in events
    with pytest.raises(ValueError):
        box.write_truth(tmp_path / "truth.txt")

    assert cpu < 0.1 * elapsed, f"box thread used {cpu:.3f} s of CPU in {elapsed:.2f} s"


def _grid_ref(pls: list[dict]) -> dict:
    """A PLS on the pulse grid: the one most others sit a whole number of periods from."""
    def on_grid(ref):
        return sum(1 for m in pls if abs((d := (m["box_us"] - ref["box_us"]) / PERIOD_US) - round(d)) * PERIOD_US < 3)
    return max(pls[:10], key=on_grid)


def test_missing_missed_and_extra_pulses():
    faults = PulseBoxFaults(miss_probability=0.08, missed_edges=(60, 100), extra_probability=0.05)
    box = _box(faults, seed=11)
    try:
        port = serial.Serial(box.path, 115200, timeout=0.1)
        lines = _read(port, 1.5)
        stop_ns = time.perf_counter_ns()
        port.close()
    finally:
        box.stop()
    assert len(_parsed(lines)) == len(lines)
    pls = _pls(lines)
    truth = _settled(box, stop_ns)
    assert {"missing", "missed_edge"} <= {r.fault for r in truth} and "extra" in {r.kind for r in truth}

    # Missing: gaps in the indices, exactly at the pulses whose lines were lost.
    got = {m["index"] for m in pls}
    last = max(got)
    gaps = set(range(last)) - got
    assert gaps and gaps == {r.box_index for r in truth if r.fault == "missing" and r.box_index < last}

    # Extra: a well-formed line whose clock is off the pulse grid.
    ref = _grid_ref(pls)
    slot = {m["index"]: (m["box_us"] - ref["box_us"]) / PERIOD_US for m in pls}
    off_grid = {i for i, d in slot.items() if abs(d - round(d)) * PERIOD_US > 3}
    true_extras = {r.box_index for r in truth if r.kind == "extra"}
    assert true_extras and off_grid == true_extras & got

    # Missed edge: the clock skips a period that the index does not count.
    on_grid = sorted((i, round(d)) for i, d in slot.items() if i not in off_grid)
    missed_seen = sum(s1 - s0 - (i1 - i0) + sum(1 for i in off_grid if i0 < i < i1)
                      for (i0, s0), (i1, s1) in zip(on_grid, on_grid[1:]))  # fmt: skip
    j_ref = next(r.genlock_index for r in box.truth if r.box_index == ref["index"] and r.boot == 0)
    in_range = [r for r in truth if r.fault == "missed_edge" and on_grid[0][1] < r.genlock_index - j_ref < on_grid[-1][1]]
    assert {60, 100} <= {r.genlock_index for r in in_range} and missed_seen == len(in_range)


def test_serial_noise_fails_checksums_or_needs_resync():
    box = _box(PulseBoxFaults(noise_probability=0.15, noise_kind="mixed"), seed=5)
    try:
        port = serial.Serial(box.path, 115200, timeout=0.1)
        lines = _read(port, 1.2)
        stop_ns = time.perf_counter_ns()
        port.close()
    finally:
        box.stop()
    truth = [r for r in _settled(box, stop_ns) if r.host_ns > 0]
    kinds = {r.fault for r in truth}
    assert {"", "corrupt", "garbage"} <= kinds
    raw = [x for _, x in lines]
    for r in truth:
        if r.fault == "corrupt":  # the flipped line arrives whole and fails its checksum
            hit = [x for x in raw if x.endswith(r.line.encode() + b"\r\n")]
            assert hit
            with pytest.raises(PulseLineError, match="checksum"):
                parse_line(hit[0])
    pls = {m["index"] for m in _pls(lines)}
    intact = {r.box_index for r in truth if r.fault in ("", "garbage")}
    assert intact <= pls and not ({r.box_index for r in truth if r.fault == "corrupt"} & pls)
    resynced = [x for x in raw if not x.startswith(b"$") and b"$PLS" in x]
    assert resynced, "some lines came after garbage and were recovered by resynchronising on '$'"
    failed = sum(1 for x in raw if _try(x) is None)
    assert failed >= sum(1 for r in truth if r.fault == "corrupt")


def _try(line: bytes):
    try:
        return parse_line(line)
    except PulseLineError:
        return None


# ---------------------------------------------------------------------------- stuck


def test_stuck_flagged_heartbeats_say_stuck():
    box = _box(PulseBoxFaults(stuck=[(0.6, None)]), heartbeat_s=0.2)
    try:
        port = serial.Serial(box.path, 115200, timeout=0.1)
        lines = _read(port, 1.3)
        port.close()
    finally:
        box.stop()
    msgs = [m for _, m in _parsed(lines)]
    first_stuck = next(i for i, m in enumerate(msgs) if m["type"] == "HBT" and m["status"] == "STUCK")
    before, after = msgs[:first_stuck], msgs[first_stuck:]
    pls = [m for m in before if m["type"] == "PLS"]
    assert len(pls) > 20 and [m["index"] for m in pls] == list(range(len(pls)))
    assert not [m for m in after if m["type"] == "PLS"], "no pulses while stuck"
    stuck_hbt = [m for m in after if m["type"] == "HBT"]
    assert len(stuck_hbt) >= 3 and all(m["status"] == "STUCK" for m in stuck_hbt)
    assert {m["count"] for m in stuck_hbt} == {len(pls)}, "the count is frozen"
    assert {r.fault for r in box.truth if r.genlock_time > 0.61} == {"stuck"}
    assert all(r.box_index == -1 for r in box.truth if r.fault == "stuck")


def test_stuck_silent_then_watchdog_reboot():
    box = _box(PulseBoxFaults(stuck=[(0.6, 0.5)], stuck_mode="silent"))
    try:
        port = serial.Serial(box.path, 115200, timeout=0.05)
        lines = _read(port, 1.5)
        port.close()
    finally:
        box.stop()
    times = [t for t, _ in lines]
    gap_at = max(range(1, len(times)), key=lambda i: times[i] - times[i - 1])
    assert times[gap_at] - times[gap_at - 1] > 0.4e9, "nothing at all while hung"
    before = [m for _, m in _parsed(lines[:gap_at])]
    after = [m for _, m in _parsed(lines[gap_at:])]
    assert before[-1]["type"] == "PLS" and before[-1]["index"] > 30
    assert after[0]["type"] == "VER" and after[1] == {**after[1], "type": "HBT", "count": 0}
    pls = [m for m in after if m["type"] == "PLS"]
    assert [m["index"] for m in pls] == list(range(len(pls))) and len(pls) > 20
    assert pls[0]["box_us"] < PERIOD_US * 1.01, "the box clock restarts at the reboot"
    assert {r.fault for r in box.truth if 0.61 < r.genlock_time < 1.09} == {"hung"}
    assert {r.boot for r in box.truth if r.genlock_time > 1.11} == {1}


# ------------------------------------------------------------------------ disconnect


@pytest.mark.parametrize("resets", [False, True], ids=["counter-continues", "counter-resets"])
def test_disconnect_and_reconnect_at_the_link(tmp_path, resets):
    link = tmp_path / "ttyPULSE"
    box = _box(PulseBoxFaults(disconnect=[(0.6, 0.5)], reconnect_resets=resets), link=link)
    try:
        port = serial.Serial(str(link), 115200, timeout=0.1)
        first_path = box.path
        lines = []
        with pytest.raises(serial.SerialException):
            end = time.monotonic() + 2.0
            while time.monotonic() < end:  # read until the device goes away
                line = port.readline()
                if line:
                    lines.append((time.perf_counter_ns(), line))
        port.close()
        assert not os.path.lexists(link) and box.path is None and not os.path.exists(first_path)
        end = time.monotonic() + 2.0
        while not os.path.lexists(link) and time.monotonic() < end:
            time.sleep(0.01)
        assert os.path.islink(link) and os.readlink(link) == box.path
        port = serial.Serial(str(link), 115200, timeout=0.1)  # the same stable path
        again = _read(port, 0.4)
        port.close()
    finally:
        box.stop()
    assert not os.path.lexists(link)
    before, after = _pls(lines), _pls(again)
    assert len(before) > 30 and [m["index"] for m in before] == list(range(len(before)))
    assert len(after) > 25
    assert [m["index"] for m in after] == list(range(after[0]["index"], after[0]["index"] + len(after)))
    events = [e["event"] for e in box.events]
    assert events.index("disconnect") < events.index("reconnect")
    if not resets:  # the box kept counting while its link was down
        slots = (after[0]["box_us"] - before[-1]["box_us"]) / PERIOD_US
        assert after[0]["index"] - before[-1]["index"] == round(slots) and slots > 0.5 * FPS - 2
        assert {r.fault for r in box.truth if 0.61 < r.genlock_time < 1.09} == {"down"}
        assert {r.boot for r in box.truth} == {0}
    else:  # the box was off: power-up again, index and clock from 0
        assert after[0]["index"] < 0.4 * FPS and after[0]["box_us"] < 0.4e6
        assert {r.fault for r in box.truth if 0.61 < r.genlock_time < 1.09} == {"off"}
        assert events.count("boot") == 2
        r0 = next(r for r in box.truth if r.boot == 1 and r.box_index == after[0]["index"])
        assert r0.box_us == after[0]["box_us"]
