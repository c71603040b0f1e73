"""The pulse box's line protocol (rig.devices.pulsebox) and the reader (rig.pulse.serial_box).

The parser is checked line by line (every kind of error names its reason) and against the
encoder the simulated box writes with. The reader is checked on real pseudo-terminals: first one this
test writes to (exact content, exact expectations), then the simulated pulse box
(:class:`rig.sim.pulsebox.PulseBox`) with its faults, against the box's ground truth.
"""

from __future__ import annotations

import doctest
import functools
import operator
import os
import random
import time
import tty

import numpy as np
import pytest

import rig.devices.pulsebox as pulsebox_codec
import rig.pulse.box_sequence as box_sequence_module
import rig.pulse.serial_box as serial_box_module
from rig.devices.pulsebox import Heartbeat, Pulse, PulseLineError, Unknown, VersionInfo, build_line, parse_line
from rig.devices.url import device_path
from rig.pulse.serial_box import BoxEvent, PulseBoxReader, PulseEvent
from rig.pulse.train import check_pulse_train
from rig.sim.pulsebox import PulseBox, PulseBoxFaults
from rig.sim.timeline import HostClock, Timeline

FPS = 90
PERIOD_US = 1e6 / FPS


def _cs(body: bytes) -> int:
    return functools.reduce(operator.xor, body, 0)


def _line(body: bytes, checksum: int | None = None, end: bytes = b"\r\n") -> bytes:
    return b"$%s*%02X%s" % (body, _cs(body) if checksum is None else checksum, end)


def _wait(cond, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def _kinds(events: list[BoxEvent], skip=("bad_line",)) -> list[str]:
    return [e.kind for e in events if e.kind not in skip]


# --------------------------------------------------------------------------- parser


def test_docstrings_run():
    for module in (pulsebox_codec, serial_box_module, box_sequence_module):
        assert doctest.testmod(module, raise_on_error=False).failed == 0


def test_valid_lines():
    assert parse_line(b"$PLS,0,5011111*4B\r\n") == Pulse(0, 5011111)
    assert parse_line(b"$PLS,0,5011111*4B") == Pulse(0, 5011111)  # the terminator is optional
    assert parse_line(b"$PLS,0,5011111*4b\n") == Pulse(0, 5011111)  # either case of hex, LF alone
    assert parse_line(_line(b"HBT,6000000,90,OK")) == Heartbeat(6000000, 90, "OK")
    hb = parse_line(_line(b"HBT,1,2,STUCK"))
    assert hb == Heartbeat(1, 2, "STUCK") and hb.stuck
    assert parse_line(_line(b"HBT,1,2,LOW_BATT_3")).status == "LOW_BATT_3"  # unknown tokens accepted
    assert parse_line(_line(b"VER,SIMPULSE,1.0.0,1")) == VersionInfo("SIMPULSE", "1.0.0", 1)
    assert parse_line(_line(b"VER,my-box_2,10.2,7")) == VersionInfo("my-box_2", "10.2", 7)
    assert parse_line(_line(b"XYZ,1,a b,,")) == Unknown("XYZ", ("1", "a b", "", ""))  # reserved for later versions
    assert parse_line(_line(b"Abc")) == Unknown("Abc", ())
    assert parse_line(_line(b"PLS,%d,0" % (2**63 - 1))) == Pulse(2**63 - 1, 0)
    assert parse_line(bytearray(b"$PLS,0,5011111*4B\r\n")) == Pulse(0, 5011111)


def test_resync_on_the_last_dollar():
    good = _line(b"PLS,7,123")
    for noise in (b"\x00\xff", b"$PL", b"*3$", b"garbage$$", b"\r"):
        assert parse_line(noise + good) == Pulse(7, 123)


@pytest.mark.parametrize(
    "line, reason, field",
    [
        (b"", "framing", None),
        (b"\r\n", "framing", None),
        (b"PLS,1,2*00\r\n", "framing", None),  # no '$'
        (b"$PLS,1,2\r\n", "framing", None),  # no checksum
        (b"$PLS,1,2*0\r\n", "framing", None),  # one hex digit
        (b"$PLS,1,2*0G\r\n", "framing", None),
        (b"$PLS,1,2*00 \r\n", "framing", None),  # trailing junk
        (b"$PLS,1*2*00\r\n", "framing", None),  # two '*'
        (_line(b"PLS,1,2", 0x00), "checksum", None),
        (_line(b"PLS,1,\x012"), "encoding", None),
        (_line(b"PLS,1,\xe92"), "encoding", None),
        (_line(b"PLS,1"), "shape", None),
        (_line(b"PLS,1,2,3"), "shape", None),
        (_line(b"HBT,1,2"), "shape", None),
        (_line(b"VER,A,1"), "shape", None),
        (_line(b"PL"), "shape", None),
        (_line(b"P1S,1,2"), "shape", None),
        (_line(b"PLSX,1,2"), "shape", None),
        (_line(b",1,2"), "shape", None),
        (_line(b"PLS,-1,2"), "field", "index"),
        (_line(b"PLS,01,2"), "field", "index"),  # no leading zeros
        (_line(b"PLS,,2"), "field", "index"),
        (_line(b"PLS,1, 2"), "field", "box_us"),
        (_line(b"PLS,1,%d" % 2**63), "field", "box_us"),
        (_line(b"PLS,1,2.0"), "field", "box_us"),
        (_line(b"HBT,1,x,OK"), "field", "count"),
        (_line(b"HBT,1,2,"), "field", "status"),
        (_line(b"HBT,1,2,O K"), "field", "status"),
        (_line(b"VER,SIM PULSE,1.0,1"), "field", "device"),
        (_line(b"VER,SIM,1.0a,1"), "field", "firmware"),
        (_line(b"VER,SIM,1.0,v1"), "field", "protocol"),
    ],
)
def test_invalid_lines_name_what_is_wrong(line, reason, field):
    with pytest.raises(PulseLineError) as info:
        parse_line(line)
    e = info.value
    assert e.reason == reason and e.field == field and e.line == line
    assert str(e).startswith(reason + ":")
    if field:
        assert field in str(e)
    assert isinstance(e, ValueError)


def test_checksum_error_message_gives_both_values():
    with pytest.raises(PulseLineError, match=r"checksum: 48 computed, 4B sent"):
        parse_line(b"$PLS,0,5011112*4B\r\n")
    with pytest.raises(TypeError):
        parse_line("$PLS,0,5011111*4B")  # text, not bytes


def test_parses_what_the_encoder_builds():
    rng = random.Random(5)
    for _ in range(2000):
        kind = rng.choice(["PLS", "HBT", "VER", "QRS"])
        if kind == "PLS":
            fields = (rng.randrange(2**63), rng.randrange(2**40))
        elif kind == "HBT":
            fields = (rng.randrange(2**40), rng.randrange(10**6), rng.choice(["OK", "STUCK", "X_1"]))
        elif kind == "VER":
            fields = ("SIMPULSE", rng.choice(["1.0.0", "2", "0.9.13"]), rng.randrange(5))
        else:
            fields = (rng.randrange(100), "a-b")
        line = build_line(kind, *fields)
        ours = parse_line(line)
        if kind == "PLS":
            assert ours == Pulse(*fields)
        elif kind == "HBT":
            assert ours == Heartbeat(*fields)
        elif kind == "VER":
            assert ours == VersionInfo(*fields)
        else:
            assert ours == Unknown(kind, tuple(map(str, fields)))
        assert ours.as_dict()["type"] == kind
        # One flipped byte of the body (never a delimiter) always fails, as a checksum error.
        pos = rng.randrange(1, line.index(b"*"))
        if line[pos : pos + 1] in b",":
            continue
        flipped = (
            line[:pos]
            + bytes([rng.choice([c for c in range(0x21, 0x7F) if c not in b"$*," and c != line[pos]])])
            + line[pos + 1 :]
        )
        with pytest.raises(PulseLineError) as info:
            parse_line(flipped)
        assert info.value.reason == "checksum"


def test_device_urls():
    assert device_path("serial:///dev/ttyACM0") == "/dev/ttyACM0"
    assert device_path("serial:///tmp/x%20y/ttyPULSE?baudrate=9600") == "/tmp/x y/ttyPULSE"
    assert device_path("/dev/pts/5") == "/dev/pts/5"
    assert device_path("socket://localhost:7000") == "socket://localhost:7000"
    with pytest.raises(ValueError, match="no device path"):
        device_path("serial://")
    assert PulseBoxReader("serial:///dev/null?baudrate=9600").baudrate == 9600
    with pytest.raises(ValueError, match="unknown option"):
        PulseBoxReader("serial:///dev/null?parity=E")
    with pytest.raises(ValueError, match="baudrate"):
        PulseBoxReader("/dev/null", baudrate=0)


# --------------------------------------------------------------------------- the reader on a plain pty


class _Pty:
    """A pseudo-terminal this test writes to (the reader opens its slave by path)."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)

    def write(self, *lines: bytes) -> None:
        os.write(self.master, b"".join(lines))

    def close_master(self) -> None:
        if self.master is not None:
            os.close(self.master)
            self.master = None

    def close(self) -> None:
        self.close_master()
        os.close(self.slave)


@pytest.fixture
def pty_():
    p = _Pty()
    yield p
    p.close()


def _pls(i: int, us: int) -> bytes:
    return _line(b"PLS,%d,%d" % (i, us))


def _hbt(us: int, count: int, status: bytes = b"OK") -> bytes:
    return _line(b"HBT,%d,%d,%s" % (us, count, status))


def test_reader_sequence_of_faults(pty_):
    with PulseBoxReader(pty_.path, silence_timeout=5.0) as reader:
        assert reader.wait_connected(2.0)
        t_before = time.perf_counter_ns()
        pty_.write(_line(b"VER,SIMPULSE,1.0.0,1"), _hbt(0, 0))
        pty_.write(*(_pls(i, 1000 + 11111 * i) for i in range(5)))
        pty_.write(_pls(7, 1000 + 11111 * 7))  # 5 and 6 lost
        pty_.write(b"\x8f\x00$PLS,8,9*00\r\n")  # noise, and a bad checksum
        pty_.write(b"\x03\x7f" + _pls(9, 1000 + 11111 * 9))  # noise before a good line: resynchronised
        pty_.write(_line(b"ZZZ,1"))  # unknown type: ignored, not bad
        pty_.write(_pls(0, 50), _pls(1, 11161))  # the index went back: a restart without $VER
        pty_.write(_hbt(1_000_050, 2), _hbt(2_000_050, 2))  # count frozen while the box says OK
        pty_.write(_pls(2, 2_011_161))  # and counting again
        pty_.write(_line(b"VER,SIMPULSE,1.0.1,2"), _pls(0, 7))  # a power-up, announced; protocol 2
        assert _wait(lambda: reader.stats.lines >= 18)
        t_after = time.perf_counter_ns()
    assert not reader.running
    pulses = reader.drain()
    assert [(p.index, p.boot) for p in pulses] == [(0, 0), (1, 0), (2, 0), (3, 0), (4, 0), (7, 0), (9, 0),
                                                    (0, 1), (1, 1), (2, 1), (0, 2)]  # fmt: skip
    assert all(isinstance(p, PulseEvent) and t_before <= p.host_ns <= t_after for p in pulses)
    assert all(abs(p.wall_ns - time.time_ns()) < 60e9 for p in pulses)
    assert [p.host_ns for p in pulses] == sorted(p.host_ns for p in pulses)
    ev = reader.box_events
    assert _kinds(ev) == ["connected", "version", "gap", "gap", "restart", "stuck", "unstuck", "version", "restart"]
    details = {e.kind: e.detail for e in ev}
    gaps = [e.detail for e in ev if e.kind == "gap"]
    assert gaps == ["2 pulse lines missing (index 5..6)", "1 pulse line missing (index 8)"]
    assert "went back from 9 to 0" in next(e.detail for e in ev if e.kind == "restart")
    assert "count frozen at 2" in details["stuck"] and "reports OK" in details["stuck"]
    assert "protocol 2" in [e.detail for e in ev if e.kind == "version"][1]
    assert "$VER" in [e.detail for e in ev if e.kind == "restart"][1]
    bad = [e for e in ev if e.kind == "bad_line"]
    assert len(bad) == 1 and bad[0].detail.startswith("checksum:")
    st = reader.stats
    assert st.bad_lines == 1 and st.bad_by_reason == {"checksum": 1} and st.resynced == 1
    assert st.unknown == 1 and st.missing == 3 and st.restarts == 2 and st.stuck == 1 and st.pulses == 11
    assert reader.version == VersionInfo("SIMPULSE", "1.0.1", 2)


def test_reader_stuck_flag_box_clock_back_and_silence(pty_):
    with PulseBoxReader(pty_.path, silence_timeout=0.3) as reader:
        assert reader.wait_connected(2.0)
        pty_.write(_pls(10, 5_000_000), _pls(11, 5_011_111))
        pty_.write(_hbt(5_020_000, 12, b"STUCK"), _hbt(6_020_000, 12, b"STUCK"))  # one stuck event, not two
        pty_.write(_pls(12, 6_500_000))
        pty_.write(_pls(13, 400))  # index on, clock back: the box restarted (and counted on?) -> restart
        pty_.write(_hbt(1_000_000, 14, b"WARM"))  # an unknown status is reported
        assert _wait(lambda: reader.stats.lines >= 7)
        assert _wait(lambda: "silent" in _kinds(reader.box_events), 2.0)
        pty_.write(_pls(14, 11_511))
        assert _wait(lambda: "resumed" in _kinds(reader.box_events))
    kinds = _kinds(reader.box_events)
    assert kinds == ["connected", "stuck", "unstuck", "restart", "status", "silent", "resumed"]
    assert "the box reports its edge input stuck" in reader.box_events[1].detail
    assert "clock went back" in reader.box_events[3].detail
    assert [p.boot for p in reader.drain()] == [0, 0, 0, 1, 1]


def test_reader_disconnect_without_reconnect_stops(pty_):
    reader = PulseBoxReader(pty_.path, reconnect=False).start()
    try:
        assert reader.wait_connected(2.0)
        pty_.write(_pls(0, 1), b"$PLS,1,")  # a line cut by the disconnect
        assert _wait(lambda: reader.stats.pulses == 1)
        pty_.close_master()
        assert _wait(lambda: not reader.running)
    finally:
        reader.close()
    kinds = _kinds(reader.box_events, skip=())
    assert kinds == ["connected", "bad_line", "disconnect"]
    assert "cut by the disconnect" in reader.box_events[1].detail
    assert reader.stats.disconnects == 1 and reader.error is None
    assert [p.index for p in reader] == [0]  # iteration ends: closed, queue empty


def test_reader_open_failure():
    reader = PulseBoxReader("/nonexistent/ttyPULSE", reconnect=False).start()
    assert _wait(lambda: not reader.running)
    reader.close()
    assert _kinds(reader.box_events) == ["open_failed"] and not reader.connected
    assert reader.get(timeout=0.01) is None and list(reader) == []


# --------------------------------------------------------------------------- out-of-sequence lines
# A security review wrote garbage and forged (checksum-valid) lines onto the box's pty during a
# take; each forged line used to make a box "restart". The streams below are written by the test,
# so every count is exact: every real pulse once, in order, every forged line a "sequence" bad line.


def _write_all(p: _Pty, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(p.master, view) :]


class _Stream:
    """A box stream written by hand: real lines, forged lines and garbage, with what the reader must make of it."""

    def __init__(self, rng: random.Random):
        self.rng = rng
        self.chunks: list[bytes] = []
        self.real: list[tuple[int, int, int]] = []  # (index, box_us, boot)
        self.forged = 0
        self.heartbeats = 0
        self.lines = 0  # every line end written (the reader's stats.lines, once all is read)
        self.boot = 0
        self.index = -1
        self.us = 0

    def add(self, *lines: bytes, forged: bool = False) -> None:
        self.chunks.extend(lines)
        self.lines += sum(x.count(b"\n") for x in lines)
        if forged:
            self.forged += len(lines)

    def power_up(self, us: int) -> None:
        """$VER and the first heartbeat, as the box sends them; the next pulse is index 0 at about ``us``."""
        self.add(_line(b"VER,SIMPULSE,1.0.0,1"), _hbt(us, 0))
        self.heartbeats += 1
        self.index, self.us = -1, us

    def pulses(self, n: int, *, first_us: int | None = None, noise: bool = True) -> None:
        """``n`` real pulses 90 Hz apart (a heartbeat each 90), with garbage and forged lines between them."""
        rng = self.rng
        for k in range(n):
            self.index += 1
            self.us = first_us if (k == 0 and first_us is not None) else self.us + 11111
            self.real.append((self.index, self.us, self.boot))
            if noise and rng.random() < 0.2:  # garbage before a real line: resynchronised on its '$'
                self.add(rng.randbytes(rng.randint(1, 24)))  # its line ends end bad lines of their own
            self.add(_pls(self.index, self.us))
            if self.index % 90 == 89:
                self.add(_hbt(self.us + 3000, self.index + 1))
                self.heartbeats += 1
            if noise and k < n - 1 and rng.random() < 0.12:  # never the last line: a real pulse must follow
                self.forge()

    def forge(self) -> None:
        """A forged line, or a short forged group, each contradicting the sequence as it stands."""
        rng, i, us = self.rng, self.index, self.us
        kind = rng.choice(["index_back", "clock_back", "ver", "hbt_low", "hbt_clock_back", "power_up", "pair"])
        if kind == "index_back":  # a small index; the clock anywhere
            self.add(_pls(rng.randint(0, i), rng.choice([rng.randrange(us + 1), us + rng.randrange(1, 10**7)])), forged=True)
        elif kind == "clock_back":  # index on, clock back
            self.add(_pls(i + rng.randint(1, 3), rng.randrange(us)), forged=True)
        elif kind == "ver":
            self.add(_line(b"VER,SIMPULSE,9.9.9,1"), forged=True)
        elif kind == "hbt_low":
            self.add(_hbt(us + rng.randrange(1, 10**6), rng.randint(0, i)), forged=True)
        elif kind == "hbt_clock_back":
            self.add(_hbt(rng.randrange(us), i + 1), forged=True)
        elif kind == "power_up":  # a whole fake power-up with its first pulse: still one pulse short
            self.add(_line(b"VER,SIMPULSE,9.9.9,1"), _hbt(20, 0), _pls(0, 1000), forged=True)
        else:  # two lines that agree with each other (a restart's first two pulses, one short)
            self.add(_pls(0, 50), _pls(1, 11161), forged=True)

    def big_garbage(self) -> None:
        """Kilobytes without a line end (random bytes, '$' among them), then a real line."""
        junk = self.rng.randbytes(5000).replace(b"\n", b"")
        self.add(junk)

    def data(self) -> bytes:
        return b"".join(self.chunks)


def _run_stream(p: _Pty, st: _Stream, **kw) -> PulseBoxReader:
    kw.setdefault("max_bad_line_events", 100_000)
    with PulseBoxReader(p.path, **kw) as reader:
        assert reader.wait_connected(2.0)
        data = st.data()
        for k in range(0, len(data), 4096):
            _write_all(p, data[k : k + 4096])
        assert _wait(lambda: reader.stats.lines >= st.lines), (reader.stats.lines, st.lines)
    return reader


def _sequence_events(reader: PulseBoxReader) -> list[BoxEvent]:
    return [e for e in reader.box_events if e.kind == "bad_line" and e.detail.startswith("sequence:")]


def test_forged_lines_and_garbage_make_no_restart(pty_):
    st = _Stream(random.Random(1))
    st.power_up(4_990_000)
    st.pulses(150, first_us=5_000_000)
    st.big_garbage()
    st.pulses(250)
    assert st.forged >= 36  # a few dozen forged lines (seeded)
    reader = _run_stream(pty_, st)
    pulses = reader.drain()
    assert [(p.index, p.box_us, p.boot) for p in pulses] == st.real, "every real pulse once, in order"
    stats = reader.stats
    assert stats.restarts == 0 and "restart" not in _kinds(reader.box_events)
    assert stats.bad_by_reason["sequence"] == stats.out_of_sequence == st.forged
    assert len(_sequence_events(reader)) == st.forged
    assert stats.pulses == len(st.real) and stats.heartbeats == st.heartbeats and stats.versions == 1
    assert stats.missing == 0 and "gap" not in _kinds(reader.box_events)
    assert reader.version == VersionInfo("SIMPULSE", "1.0.0", 1), "a forged $VER changes nothing"
    assert stats.bad_lines > stats.out_of_sequence  # the garbage, under its own reasons


@pytest.mark.parametrize("announced", [True, False], ids=["with-VER", "without-VER"])
def test_a_real_restart_among_forged_lines_is_one_restart(pty_, announced):
    st = _Stream(random.Random(2))
    st.power_up(4_990_000)
    st.pulses(200, first_us=5_000_000)
    # The box restarts: index and clock from 0, with forged lines inside its first pulses, none of
    # them agreeing with the old sequence or the new one.
    st.boot = 1
    if announced:
        st.power_up(20)
    else:
        st.index = -1
    st.pulses(1, first_us=1000, noise=False)
    st.add(_pls(0, 5), _line(b"VER,SIMPULSE,9.9.9,1"), forged=True)
    st.pulses(1, noise=False)
    st.add(_hbt(2_000_000, 1), _pls(150, 10), forged=True)
    st.pulses(150)
    reader = _run_stream(pty_, st)
    pulses = reader.drain()
    assert [(p.index, p.box_us, p.boot) for p in pulses] == st.real, "no real pulse lost, boot 1 from the restart"
    stats = reader.stats
    assert stats.restarts == 1 and stats.bad_by_reason["sequence"] == stats.out_of_sequence == st.forged
    restarts = [e for e in reader.box_events if e.kind == "restart"]
    assert len(restarts) == 1 and "(boot 1)" in restarts[0].detail
    assert ("$VER" if announced else "went back from 199 to 0") in restarts[0].detail
    assert "confirmed by the 2 pulses" in restarts[0].detail
    versions = [e for e in reader.box_events if e.kind == "version"]
    assert len(versions) == 1 + announced and all("9.9.9" not in e.detail for e in versions)
    # The restart is stamped with the arrival of its first line, held pulses keep their own stamps.
    first_new = next(p for p in pulses if p.boot == 1)
    assert restarts[0].host_ns <= first_new.host_ns
    assert [p.host_ns for p in pulses] == sorted(p.host_ns for p in pulses)


@pytest.mark.parametrize("what", ["restart", "lone-line"])
def test_what_is_pending_when_the_reader_stops(pty_, what):
    st = _Stream(random.Random(3))
    st.power_up(4_990_000)
    st.pulses(60, first_us=5_000_000, noise=False)
    if what == "restart":  # two agreeing pulses, one short of a confirmation: delivered at close
        st.boot, st.index = 1, -1
        st.pulses(2, first_us=1000, noise=False)
    else:  # one forged line, nothing after it: not a restart
        st.add(_pls(3, 5), forged=True)
    reader = _run_stream(pty_, st)
    assert [(p.index, p.box_us, p.boot) for p in reader.drain()] == st.real
    stats = reader.stats
    restarts = [e.detail for e in reader.box_events if e.kind == "restart"]
    if what == "restart":
        assert stats.restarts == 1 and len(restarts) == 1 and "reader stopped" in restarts[0]
        assert stats.out_of_sequence == 0 and "sequence" not in stats.bad_by_reason
    else:
        assert stats.restarts == 0 and not restarts
        assert stats.out_of_sequence == stats.bad_by_reason["sequence"] == 1


def test_a_restart_followed_by_nothing_is_decided_by_the_timeout(pty_):
    st = _Stream(random.Random(4))
    st.pulses(30, first_us=5_000_000, noise=False)
    st.boot, st.index = 1, -1
    st.pulses(2, first_us=1000, noise=False)  # and then the box says nothing more
    with PulseBoxReader(pty_.path, restart_timeout=0.2) as reader:
        assert reader.wait_connected(2.0)
        t0 = time.monotonic()
        _write_all(pty_, st.data())
        got = [reader.get(timeout=2.0) for _ in st.real]
        waited = time.monotonic() - t0
        assert reader.running, "delivered while reading, not only when the reader stops"
    assert [(p.index, p.box_us, p.boot) for p in got] == st.real
    assert 0.19 <= waited < 1.5
    restarts = [e.detail for e in reader.box_events if e.kind == "restart"]
    assert len(restarts) == 1 and "nothing contradicted it for 0.2 s" in restarts[0]


def test_long_garbage_stays_cheap_and_a_line_begun_after_it_is_kept(pty_):
    rng = random.Random(5)
    with PulseBoxReader(pty_.path, max_bad_line_events=10) as reader:
        assert reader.wait_connected(2.0)
        noise = rng.randbytes(1 << 20) + b"\n"  # 1 MiB of noise, '$' and line ends among it
        t0 = time.monotonic()
        _write_all(pty_, noise)
        line = _pls(0, 5_000_000)
        _write_all(pty_, b"\xaa" * 5000 + line[:8])  # a line begun after 5 kB without a line end...
        time.sleep(0.1)
        _write_all(pty_, line[8:])  # ...and finished in a later read
        ev = reader.get(timeout=5.0)
        elapsed = time.monotonic() - t0
    assert ev is not None and (ev.index, ev.box_us) == (0, 5_000_000)
    assert elapsed < 3.0, f"1 MiB of garbage took {elapsed:.1f} s"
    st = reader.stats
    assert st.pulses == 1 and st.restarts == 0 and st.bad_lines > 1000 and st.bad_by_reason["framing"] >= 1
    assert sum(1 for e in reader.box_events if e.kind == "bad_line") == 11  # 10, then "counting only"
    with pytest.raises(PulseLineError, match="more than 1024 bytes after the '\\$'"):
        parse_line(b"$PLS," + b"1" * 100_000 + b",2*00\r\n")  # refused before its checksum is walked


# --------------------------------------------------------------------------- the reader on the simulated box


def _box(faults: PulseBoxFaults | None = None, **kw) -> PulseBox:
    kw.setdefault("power_up_delay", 0.15)
    return PulseBox(Timeline(fps=FPS), HostClock(), faults=faults, **kw).start()


def _read_box(box: PulseBox, seconds: float, **kw) -> tuple[PulseBoxReader, list[PulseEvent], int]:
    with PulseBoxReader(box.url or box.path, **kw) as reader:
        assert reader.wait_connected(2.0)
        time.sleep(seconds)
        stop_ns = time.perf_counter_ns()
        time.sleep(0.05)
    box.stop()
    return reader, reader.drain(), stop_ns


def test_sim_box_missing_noise_and_extra_pulses(tmp_path):
    faults = PulseBoxFaults(miss_probability=0.05, extra_probability=0.04, noise_probability=0.1, noise_kind="mixed")
    box = _box(faults, seed=11, link=tmp_path / "ttyPULSE", clock_offset_us=3_000_000)
    reader, pulses, stop_ns = _read_box(box, 1.6)
    truth = [r for r in box.truth if r.host_ns > 0 and r.host_ns < stop_ns - 50_000_000]
    assert {"", "missing", "corrupt", "garbage"} <= {r.fault for r in box.truth}
    got = {(p.index, p.box_us) for p in pulses}
    intact = {(r.box_index, r.box_us) for r in truth if r.fault in ("", "garbage")}
    assert intact <= got, "every intact line, garbage before it or not, becomes a pulse"
    assert not {(r.box_index, r.box_us) for r in box.truth if r.fault == "corrupt"} & got
    # Every pulse arrived after its edge and soon after the box wrote it (the box stamps just after
    # its write returns, so the reader's thread may get there first when the box thread is preempted).
    rec = {(r.box_index, r.box_us): r for r in box.truth if r.host_ns > 0}
    since_edge = np.array([p.host_ns - rec[(p.index, p.box_us)].due_ns for p in pulses])
    since_write = np.array([p.host_ns - rec[(p.index, p.box_us)].host_ns for p in pulses])
    assert since_edge.min() > 0 and since_write.min() > -20e6 and np.median(since_write) < 20e6
    # Gaps: exactly the indices whose lines were lost or corrupted (inside the read).
    missing_idx = sorted({r.box_index for r in box.truth if r.fault in ("missing", "corrupt")}
                         & set(range(min(p.index for p in pulses), max(p.index for p in pulses))))  # fmt: skip
    assert reader.stats.missing == len(missing_idx) > 0
    assert sum(1 for e in reader.box_events if e.kind == "gap") >= 1
    st = reader.stats
    assert st.bad_lines >= sum(1 for r in truth if r.fault == "corrupt") and st.resynced >= 1
    assert st.bad_by_reason.get("checksum", 0) >= sum(1 for r in truth if r.fault == "corrupt")
    assert st.restarts == 0 and st.disconnects == 0 and st.pulses == len(pulses)
    # Extra edges: well-formed lines, found only by their clock being off the pulse grid.
    us = np.array([p.box_us for p in pulses], dtype=np.float64)
    rep = check_pulse_train(us, PERIOD_US)
    true_extra = {r.box_us for r in box.truth if r.kind == "extra" and (r.box_index, r.box_us) in got}
    found = set(rep.extra.astype(np.int64).tolist())
    far = {u for u in true_extra if abs(((u - us[0]) / PERIOD_US) % 1 - 0.5) < 0.45}  # > 2 % off the grid
    assert true_extra and far <= found <= true_extra


def test_sim_box_stuck_flagged_then_link_drop(tmp_path):
    faults = PulseBoxFaults(stuck=[(0.5, 0.5)], disconnect=[(1.4, 0.4)], reconnect_resets=False)
    box = _box(faults, link=tmp_path / "ttyPULSE", heartbeat_s=0.2)
    reader, pulses, _ = _read_box(box, 2.4)
    kinds = _kinds(reader.box_events)
    assert kinds[0] == "connected" and kinds.count("stuck") == 1 and kinds.count("unstuck") == 1
    i = kinds.index
    assert i("stuck") < i("unstuck") < i("disconnect") < i("reconnect") < i("gap")
    assert "restart" not in kinds, "the self-powered box kept counting"
    # The gap holds the pulses counted while the link was down (and those written before the reader
    # had the new port open: opening a port discards what is pending).
    gap = next(e for e in reader.box_events if e.kind == "gap")
    down = sorted(r.box_index for r in box.truth if r.fault == "down")
    lo, hi = (int(x) for x in gap.detail.split("index ")[1].rstrip(")").split(".."))
    assert down and lo <= down[0] and down[-1] <= hi and hi - lo + 1 < len(down) + 0.35 * FPS
    assert [p.index for p in pulses] == sorted(p.index for p in pulses) and {p.boot for p in pulses} == {0}
    stuck = [r for r in box.truth if r.fault == "stuck"]
    assert stuck and not {r.genlock_index for r in stuck} & {r.genlock_index for r in box.truth if r.box_index in
                                                               {p.index for p in pulses}}  # fmt: skip
    st = reader.stats
    assert st.disconnects == 1 and st.reconnects == 1 and st.stuck == 1


def test_sim_box_hung_and_rebooted_then_powered_off_link(tmp_path):
    faults = PulseBoxFaults(stuck=[(0.5, 0.7)], stuck_mode="silent", disconnect=[(1.8, 0.3)], reconnect_resets=True)
    box = _box(faults, link=tmp_path / "ttyPULSE")
    reader, pulses, _ = _read_box(box, 2.7, silence_timeout=0.4)
    kinds = _kinds(reader.box_events)
    i = kinds.index
    assert i("silent") < i("resumed") < i("restart") < i("disconnect") < i("reconnect")
    assert kinds.count("restart") == 2, "the watchdog reboot, and the power-up after the link came back"
    boots = [p.boot for p in pulses]
    assert boots == sorted(boots) and set(boots) == {0, 1, 2}
    for b in (0, 1, 2):
        idx = [p.index for p in pulses if p.boot == b]
        assert idx == sorted(idx) and len(idx) > 10
    first_after_reboot = next(p for p in pulses if p.boot == 1)
    assert first_after_reboot.index == 0 and first_after_reboot.box_us < 1.01 * PERIOD_US
    assert reader.stats.restarts == 2 and reader.stats.reconnects == 1
