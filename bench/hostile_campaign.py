"""The hostile-input campaign of the hardening issue, reproducible: every port and file of a running rig attacked.

::

    python3 bench/hostile_campaign.py [--classes config,protocol,zmq,osc,natnet,takefiles,serial,special]
                                      [--json PATH] [--work DIR] [--keep] [--timeout 20]

A security review attacked a running rig with 336 inputs in eight classes; this bench
rebuilds those classes (and a few more inputs) and judges every input the same way:

``clean``
    a clear error naming what was wrong and where (a CLI exit status != 0 with a message and
    no traceback, an ``ok: false`` reply naming the field, a datagram dropped and counted), and
    nothing already recorded lost.
``traceback``
    an uncaught exception: a Python traceback on stderr, a thread that died of an exception
    (``threading.excepthook``), an exception logged with its traceback by a server's last-resort
    handler, or a server that stops answering afterwards (its thread is dead).
``hang``
    no answer or exit within ``--timeout`` seconds (20 by default); the child is killed.
``silent``
    silent loss or corruption: data already recorded lost or altered, foreign data in a take, a
    take reported ready/verified while damaged, a false pulse-box restart, all without a warning.
``accepted``
    an out-of-range or invalid value taken without complaint (a configuration that loads, a
    protocol that validates, a command that is carried out, a crafted take that exports).

It prints the counts per class and per outcome and one line for every input that is not clean
(class, input, what happened); ``--json PATH`` writes every input with its outcome and detail.
It exits 0 whatever it finds: a bench reports, the tests decide.

The classes, and how each is driven (real processes and sockets, as the tests do):

``config``     ``rig.toml`` files loaded by ``load_config`` in a child process with a timeout, and the
               special files / a few of the cases through ``rig devices --config FILE``.
``protocol``   protocol files loaded by ``sessions.protocol.load_protocol`` in a child; three through
               ``rig session run PROTOCOL --auto`` (must be refused before anything starts).
``zmq``        a Coordinator over the simulated rig in this process (as ``tests/test_coordinator_takes.py``);
               raw REQ requests to its control endpoint and to every recorder process's; after each one the
               server must still answer ``status``. Marks go into a real take, which must then verify.
``osc``        raw datagrams to :class:`sessions.osc.RemoteControl`; after each, ``/rig/next`` must still arrive.
``natnet``     ``rig sim`` as the lab and ``rig record`` (``rig.sim.lab.Lab``); forged and random datagrams to
               the data group and Motive's command port from a foreign port and, when run as root, spoofed
               from Motive's own address and data port (raw socket). Each forged frame has a frame number
               and skeleton id of its own, so anything of it found in the take is attributed to it; the faults
               the take journals (``device_fault`` in ``events.jsonl``, cumulative counts) go to the input sent
               last before them (inputs are 0.8 s apart). The take must be ready, verify, be synced, and hold
               only the frames the simulated Motive sent (truth). One take (T1) for the foreign sender, one (T2)
               for the spoofed datagrams: a spoofed frame taken as Motive's own (a false Motive restart, a
               frames-lost count of billions) is ``accepted`` when the take warns of it, ``silent`` when not.
``takefiles``  one take recorded, copied (``shutil.copytree``) per attack: crafted ``take.json``
               (``rig take verify``, ``rig export``, ``rig features`` must refuse and write nothing outside
               their output folder), ``rig take recover`` on a finished take, bit flips and truncation of
               every record file (verify must name the damage), deleted folders and corrupted ``stream.json``
               with ``recover --force``.
``serial``     a pulse box on a pty written by this bench (real lines at 90 Hz) while ``rig record`` records
               from it; garbage and forged lines at known times; every restart in the take's
               ``pulse/box_events.jsonl`` is a false one (``silent``), attributed to the input just before it.
``special``    /dev/zero, /dev/urandom, FIFOs, directories and symlinks where files are expected.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import json
import logging
import os
import random
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

OUTCOMES = ("clean", "traceback", "hang", "silent", "accepted")
CLASSES = ("config", "protocol", "zmq", "osc", "natnet", "takefiles", "serial", "special")
TIMEOUT = 20.0
PY = sys.executable


@dataclasses.dataclass
class Outcome:
    """One hostile input and what became of it."""

    cls: str
    name: str
    outcome: str  # one of OUTCOMES
    detail: str = ""
    where: str = ""  # the surface attacked (a command, an endpoint, a file)


RESULTS: list[Outcome] = []


def record(cls: str, name: str, outcome: str, detail: str = "", where: str = "") -> Outcome:
    assert outcome in OUTCOMES, outcome
    o = Outcome(cls, name, outcome, " ".join(detail.split())[:600], where)
    RESULTS.append(o)
    return o


# ------------------------------------------------------------------------------------------ helpers


@dataclasses.dataclass
class Run:
    rc: int | None  # None: killed after the timeout
    out: str
    err: str
    seconds: float

    @property
    def hung(self) -> bool:
        return self.rc is None

    @property
    def traceback(self) -> bool:
        return "Traceback (most recent call last)" in self.err or "Traceback (most recent call last)" in self.out

    def last_error(self) -> str:
        text = (self.err.strip() or self.out.strip()).splitlines()
        return text[-1] if text else ""

    def tb_tail(self) -> str:
        lines = [line for line in (self.err + "\n" + self.out).splitlines() if line.strip()]
        idx = max((i for i, line in enumerate(lines) if line.startswith("Traceback")), default=0)
        frames = [line.strip() for line in lines[idx:] if line.strip().startswith("File ")]
        return (frames[-1] + " -> " if frames else "") + (lines[-1] if lines else "")


def run(args: list[str], *, timeout: float | None = None, cwd: Path | None = None, env: dict | None = None) -> Run:
    """Run a child in its own process group; kill the group after ``timeout`` (a hang)."""
    t0 = time.monotonic()
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=cwd or REPO, env=env,
                            start_new_session=True, stdin=subprocess.DEVNULL)  # fmt: skip
    try:
        out, err = proc.communicate(timeout=timeout or TIMEOUT)
        rc: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, 9)
        out, err = proc.communicate()
        rc = None
    return Run(rc, out.decode(errors="replace"), err.decode(errors="replace"), time.monotonic() - t0)


def fork_run(child_args: list[str], timeout: float | None = None) -> Run:
    """:func:`child_main` in a forked child (the loaders are imported once, here): a Run as from a subprocess.

    Much cheaper than a new interpreter per input; the child is killed after ``timeout`` (a hang),
    and an exception out of the loader prints its traceback on the child's stderr, as a CLI would.
    """
    import select
    import traceback

    import rig.coordinator.config  # noqa: F401  (imported once, before the forks)
    import sessions.protocol  # noqa: F401

    t0 = time.monotonic()
    out_r, out_w = os.pipe()
    err_r, err_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child
        rc = 1
        try:
            os.close(out_r)
            os.close(err_r)
            os.dup2(out_w, 1)
            os.dup2(err_w, 2)
            sys.stdout = os.fdopen(1, "w", closefd=False)
            sys.stderr = os.fdopen(2, "w", closefd=False)
            rc = child_main(child_args)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - exactly what the bench looks for
            traceback.print_exc()
            rc = 1
        finally:
            with contextlib.suppress(Exception):
                sys.stdout.flush()
                sys.stderr.flush()
            os._exit(rc)
    os.close(out_w)
    os.close(err_w)
    bufs = {out_r: bytearray(), err_r: bytearray()}
    deadline = t0 + (timeout or TIMEOUT)
    open_fds = [out_r, err_r]
    hung = False
    while open_fds:
        left = deadline - time.monotonic()
        if left <= 0:
            hung = True
            break
        ready, _, _ = select.select(open_fds, [], [], min(left, 0.5))
        for fd in ready:
            chunk = os.read(fd, 1 << 16)
            if chunk:
                if len(bufs[fd]) < 1 << 20:
                    bufs[fd] += chunk
            else:
                open_fds.remove(fd)
    if hung:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, 9)
    _, status = os.waitpid(pid, 0)
    for fd in (out_r, err_r):
        os.close(fd)
    rc = None if hung else (os.waitstatus_to_exitcode(status))
    return Run(rc, bufs[out_r].decode(errors="replace"), bufs[err_r].decode(errors="replace"), time.monotonic() - t0)


def rig_cli(*args: str, timeout: float | None = None, cwd: Path | None = None) -> Run:
    return run([PY, "-m", "rig", *args], timeout=timeout, cwd=cwd)


def judge_refusal(cls: str, name: str, r: Run, where: str, *, must_name: tuple[str, ...] = ()) -> Outcome:
    """A child that must refuse the input: exit != 0, a message, no traceback, within the timeout."""
    if r.hung:
        return record(cls, name, "hang", f"no exit within {TIMEOUT:g} s (killed)", where)
    if r.traceback:
        return record(cls, name, "traceback", r.tb_tail(), where)
    if r.rc == 0:
        return record(cls, name, "accepted", f"exit 0: {r.last_error() or r.out.strip()[-200:]}", where)
    if r.rc < 0:
        return record(cls, name, "traceback", f"killed by signal {-r.rc}", where)
    msg = r.last_error()
    if not msg:
        return record(cls, name, "traceback", f"exit {r.rc} without a message", where)
    if must_name and not any(m in (r.err + r.out) for m in must_name):
        return record(cls, name, "clean", f"exit {r.rc} (message names neither of {must_name}): {msg}", where)
    return record(cls, name, "clean", f"exit {r.rc}: {msg}", where)


def parallel(jobs, workers: int = 3) -> list:
    """Run callables on a few threads (each mostly waits for a child process); results in order."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(lambda f: f(), jobs))


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every path under ``root`` with (size, mtime_ns): what a command wrote shows as a difference."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames + filenames:
            p = os.path.join(dirpath, n)
            try:
                st = os.lstat(p)
            except OSError:
                continue
            out[os.path.relpath(p, root)] = (st.st_size, st.st_mtime_ns)
    return out


def make_fifo(path: Path) -> Path:
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    os.mkfifo(path)
    return path


def deep_array(n: int) -> str:
    return "[" * n + "]" * n


def child_main(argv: list[str]) -> int:
    """``--child load_config|load_protocol PATH``: the loader alone, as a CLI would call it (exit 2 on its error)."""
    what, path = argv[0], argv[1]
    if what == "load_config":
        from rig.coordinator.config import ConfigError, load_config

        try:
            cfg = load_config(path)
        except ConfigError as exc:
            print(f"ConfigError: {exc}", file=sys.stderr)
            return 2
        curve = getattr(cfg.bus, "curve", None) if cfg.bus else None
        if curve is not None:  # what the coordinator does next: read its keys
            try:
                curve.server_curve()
            except (OSError, ValueError) as exc:
                print(f"refused reading the CURVE keys: {type(exc).__name__}: {exc}", file=sys.stderr)
                return 2
        if cfg.uses_sim:  # what `rig record` does next: the simulator judges its [sim] values when it starts
            from rig.sim.faults import FaultPlan

            try:
                FaultPlan.parse(cfg.sim_options().get("faults") or "")
            except ValueError as exc:
                print(f"refused by the simulator at start: {exc}", file=sys.stderr)
                return 2
        print(json.dumps({"loaded": True, "rates": dataclasses.asdict(cfg.rates) if cfg.rates else None}, default=str))
        return 0
    if what == "load_protocol":
        from sessions.protocol import ProtocolError, load_protocol

        try:
            p = load_protocol(path)
        except ProtocolError as exc:
            print(f"ProtocolError: {exc}", file=sys.stderr)
            return 2
        print(json.dumps({"loaded": True, "subsessions": len(p.subsessions),
                          "topics": [len(t) for s in p.subsessions for t in getattr(s, "topics", ())]}))
        return 0
    raise SystemExit(f"unknown child {what}")


# ------------------------------------------------------------------------------------------ 1. rig.toml

CONFIG_BASE = {
    "storage": {"root": '"takes"', "session": '"S01"'},
    "devices": {"mocap": '"sim://"', "audio": '"sim://"', "pulse": '"sim://"'},
    "rates": {"fps": "90", "sample_rate": "48000", "pulse_divider": "1"},
    "bus": {"control": '"tcp://127.0.0.1:45700"', "status": '"tcp://127.0.0.1:45701"', "handoff": '"tcp://127.0.0.1:45702"'},
    "sim": {"natnet_version": '"4.1"', "audio": '"jack"', "faults": '""', "seed": "0"},
}


def config_text(changes: dict[str, str | None] | None = None, extra: str = "") -> str:
    """The base file with ``section.key`` values replaced (``None`` removes the key)."""
    sections = copy.deepcopy(CONFIG_BASE)
    for dotted, value in (changes or {}).items():
        section, _, key = dotted.rpartition(".")
        if value is None:
            sections.get(section, {}).pop(key, None)
        else:
            sections.setdefault(section, {})[key] = value
    text = "".join(f"[{s}]\n" + "".join(f"{k} = {v}\n" for k, v in keys.items()) for s, keys in sections.items())
    return text + extra


def config_cases() -> list[tuple[str, str | bytes]]:
    c = config_text
    cases: list[tuple[str, str | bytes]] = [
        # storage
        ("storage.root with NUL", c({"storage.root": r'"ta\u0000kes"'})),
        ("storage.root empty", c({"storage.root": '""'})),
        ("storage.root wrong type", c({"storage.root": "5"})),
        ("storage.root 5000 chars", c({"storage.root": '"' + "r" * 5000 + '"'})),
        ("storage.session ../x", c({"storage.session": '"../x"'})),
        ("storage.session empty", c({"storage.session": '""'})),
        ("storage.session 300 chars", c({"storage.session": '"' + "S" * 300 + '"'})),
        ("storage.session newline", c({"storage.session": r'"S01\n"'})),
        ("storage.umask 000", c({"storage.umask": '"000"'})),
        ("storage.umask 777", c({"storage.umask": '"777"'})),
        ("storage.umask abc", c({"storage.umask": '"abc"'})),
        ("storage.umask int", c({"storage.umask": "77"})),
        ("storage.group ../x", c({"storage.umask": '"027"', "storage.group": '"../x"'})),
        ("storage.group without 027", c({"storage.group": '"root"'})),
        # devices
        ("natnet://[::1", c({"devices.mocap": '"natnet://[::1"'})),
        ("natnet:// without host", c({"devices.mocap": '"natnet://"'})),
        ("natnet command_port 99999", c({"devices.mocap": '"natnet://127.0.0.1?command_port=99999"'})),
        ("natnet command_port 0", c({"devices.mocap": '"natnet://127.0.0.1?command_port=0"'})),
        ("natnet command_port -1", c({"devices.mocap": '"natnet://127.0.0.1?command_port=-1"'})),
        ("natnet multicast=7", c({"devices.mocap": '"natnet://127.0.0.1?multicast=7"'})),
        ("natnet local=999.1.1.1", c({"devices.mocap": '"natnet://127.0.0.1?local=999.1.1.1"'})),
        ("natnet unknown option", c({"devices.mocap": '"natnet://127.0.0.1?evil=1"'})),
        ("natnet data_port 70000", c({"devices.mocap": '"natnet://127.0.0.1?data_port=70000"'})),
        ("natnet host 300 chars", c({"devices.mocap": '"natnet://' + "h" * 300 + '"'})),
        ("audio channel 99999999999", c({"devices.audio": '"sounddevice://x?channels=99999999999"'})),
        ("audio channel 0", c({"devices.audio": '"sounddevice://x?channels=0,1"'})),
        ("audio channels repeated", c({"devices.audio": '"sounddevice://x?channels=1,1"'})),
        ("audio channels 1-1000000", c({"devices.audio": '"sounddevice://x?channels=1-1000000"'})),
        ("audio sync=99 not recorded", c({"devices.audio": '"sounddevice://x?channels=1,2&sync=99"'})),
        ("audio rate 1e17", c({"devices.audio": '"sounddevice://x?channels=1&rate=1e17"'})),
        ("audio latency -1", c({"devices.audio": '"sounddevice://x?channels=1&latency=-1"'})),
        ("audio latency nan", c({"devices.audio": '"sounddevice://x?channels=1&latency=nan"'})),
        ("audio blocksize 2**40", c({"devices.audio": '"sounddevice://x?channels=1&blocksize=1099511627776"'})),
        ("audio ltc_rate 31", c({"devices.audio": '"sounddevice://x?channels=1,2&ltc=2&ltc_rate=31"'})),
        ("audio jack_server ../x", c({"devices.audio": '"sounddevice://x?hostapi=JACK&jack_server=../x&channels=1"'})),
        ("serial:// without path", c({"devices.pulse": '"serial://"'})),
        ("serial baudrate 0", c({"devices.pulse": '"serial:///dev/ttyACM0?baudrate=0"'})),
        ("serial baudrate 1e20", c({"devices.pulse": '"serial:///dev/ttyACM0?baudrate=100000000000000000000"'})),
        ("device scheme ftp://", c({"devices.mocap": '"ftp://127.0.0.1/x"'})),
        ("device URL wrong type", c({"devices.mocap": "5"})),
        ("device kind laser", c(extra='[devices.spare]\nurl = "sim://"\nkind = "laser"\n')),
        ("device URL NUL", c({"devices.pulse": r'"serial:///dev/tty\u0000x"'})),
        # rates
        ("fps 1e308", c({"rates.fps": "1e308"})),
        ("fps 1e-300", c({"rates.fps": "1e-300"})),
        ("fps -1", c({"rates.fps": "-1"})),
        ("fps nan", c({"rates.fps": "nan"})),
        ("fps inf", c({"rates.fps": "inf"})),
        ("fps 0", c({"rates.fps": "0"})),
        ("fps string", c({"rates.fps": '"90"'})),
        ("fps boolean", c({"rates.fps": "true"})),
        ("fps 10000 on sim", c({"rates.fps": "10000"})),
        ("sample_rate 1e17", c({"rates.sample_rate": "100000000000000000"})),
        ("sample_rate 0", c({"rates.sample_rate": "0"})),
        ("sample_rate -48000", c({"rates.sample_rate": "-48000"})),
        ("sample_rate 48000.5", c({"rates.sample_rate": "48000.5"})),
        ("pulse_divider 2**63-1", c({"rates.pulse_divider": str(2**63 - 1)})),
        ("pulse_divider 0", c({"rates.pulse_divider": "0"})),
        ("pulse_divider -1", c({"rates.pulse_divider": "-1"})),
        ("audio_delay_ms 1e9", c({"rates.audio_delay_ms": "1e9"})),
        ("audio_delay_ms nan", c({"rates.audio_delay_ms": "nan"})),
        ("box_delay_ms -1e300", c({"rates.box_delay_ms": "-1e300"})),
        # bus
        ("bus tcp://127.0.0.1:999999", c({"bus.control": '"tcp://127.0.0.1:999999"'})),
        ("bus port 0", c({"bus.control": '"tcp://127.0.0.1:0"'})),
        ("bus 0.0.0.0 without curve", c({"bus.control": '"tcp://0.0.0.0:5700"'})),
        ("bus ipc path NUL", c({"bus.control": r'"ipc:///tmp/x\u0000y"'})),
        ("bus control == status", c({"bus.status": '"tcp://127.0.0.1:45700"'})),
        ("bus scheme http", c({"bus.control": '"http://127.0.0.1:5700"'})),
        ("bus recorder_base_port 65535", c({"bus.recorder_base_port": "65535"})),
        ("bus recorder_base_port 0", c({"bus.recorder_base_port": "0"})),
        ("bus curve key file /dev/zero", c({"bus.control": '"tcp://0.0.0.0:5700"'},
                                          '[bus.curve]\nsecret_key_file = "/dev/zero"\nauthorized_keys_dir = "/dev"\n')),  # fmt: skip
        # motive, osc
        ("motive.record string", c(extra='[motive]\nrecord = "yes"\n')),
        ("motive.take_name_prefix ../", c(extra='[motive]\ntake_name_prefix = "../../x"\n')),
        ("osc control 0.0.0.0 without allow_remote", c(extra='[osc]\ncontrol = "0.0.0.0:9001"\n')),
        ("osc allowed_senders not IP", c(extra='[osc]\ncontrol = "127.0.0.1:9001"\nallowed_senders = ["tablet; rm -rf"]\n')),
        ("osc cue port 0", c(extra='[osc]\ncues = ["127.0.0.1:0"]\n')),
        ("osc cues 100000 targets", c(extra='[osc]\ncues = [' + ",".join(['"127.0.0.1:9000"'] * 100000) + "]\n")),
        # [sim]
        ("[sim] address 0.0.0.0", c({"sim.address": '"0.0.0.0"'})),
        ("[sim] natnet_version 99.99", c({"sim.natnet_version": '"99.99"'})),
        ("[sim] natnet_version abc", c({"sim.natnet_version": '"abc"'})),
        ("[sim] faults evil=1", c({"sim.faults": '"evil=1"'})),
        ("[sim] faults loss=2", c({"sim.faults": '"loss=2"'})),
        ("[sim] faults loss=nan", c({"sim.faults": '"loss=nan"'})),
        ("[sim] faults restart@-1", c({"sim.faults": '"restart@-1"'})),
        ("[sim] faults jitter=1e308ms", c({"sim.faults": '"jitter=1e308ms"'})),
        ("[sim] faults overflow@1:1e9", c({"sim.faults": '"overflow@1:1000000000"'})),
        ("[sim] seed -1", c({"sim.seed": "-1"})),
        ("[sim] seed 2**64", c({"sim.seed": str(2**64)})),
        ("[sim] seed float", c({"sim.seed": "1e308"})),
        ("[sim] command_port 70000", c({"sim.command_port": "70000"})),
        ("[sim] multicast_group 8.8.8.8", c({"sim.multicast_group": '"8.8.8.8"'})),
        ("[sim] audio alsa", c({"sim.audio": '"alsa"'})),
        ("[sim] ltc 31", c({"sim.ltc": '"31"'})),
        ("[sim] ltc_channel 99", c({"sim.ltc_channel": "99"})),
        ("[sim] jack_server ../x", c({"sim.jack_server": '"../x"'})),
        ("[sim] unknown key", c({"sim.evil": "1"})),
        # the TOML itself
        ("5,000-deep TOML array", c(extra="[rates.x]\ny = " + deep_array(5000) + "\n")),
        ("5,000-deep inline tables", c(extra="deep = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n")),
        ("unknown section", c(extra="[evil]\nx = 1\n")),
        ("duplicate key", c(extra="[rates]\nfps = 120\n")),
        ("TOML syntax error", c() + "[rates\nfps = = 90\n"),
        ("invalid UTF-8", c().encode() + b"# \xff\xfe\xc3\x28 bad\n"),
        ("UTF-8 BOM", b"\xef\xbb\xbf" + c().encode()),
        ("NUL bytes in the file", c().encode() + b"\x00\x00\x00"),
        ("10 MB file of comments", c() + ("#" + "x" * 99 + "\n") * 100_000),
        ("10 MB single line", c() + "#" + "x" * 10_000_000 + "\n"),
        ("10 MB string value", c({"storage.session": '"' + "S" * 10_000_000 + '"'})),
    ]
    return cases


def config_special(work: Path) -> list[tuple[str, str]]:
    d = work / "config-special"
    d.mkdir(parents=True, exist_ok=True)
    (d / "loop").unlink(missing_ok=True)
    os.symlink(d / "loop", d / "loop")
    return [("--config /dev/zero", "/dev/zero"), ("--config /dev/urandom", "/dev/urandom"),
            ("--config a FIFO", str(make_fifo(d / "fifo.toml"))), ("--config a directory", str(d)),
            ("--config missing file", str(d / "missing.toml")), ("--config symlink loop", str(d / "loop")),
            ("--config /proc/self/mem", "/proc/self/mem")]  # fmt: skip


def attack_config(work: Path) -> None:
    d = work / "config"
    d.mkdir(parents=True, exist_ok=True)
    jobs = []
    for i, (name, text) in enumerate(config_cases()):
        path = d / f"{i:03d}.toml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        jobs.append((name, path))

    def one(name: str, path: Path):
        return lambda: (name, path, fork_run(["load_config", str(path)]))

    for name, path, r in [one(n, p)() for n, p in jobs]:  # forks: one at a time
        judge_refusal("config", name, r, f"load_config({path.name})", must_name=(path.name,))
    # The CLI's own path for a few: exit 2 with the message, no traceback.
    cli = [("fps nan", "fps nan"), ("natnet://[::1", "natnet://[::1"), ("invalid UTF-8", "invalid UTF-8")]
    by_name = dict(jobs)
    for label, case in cli:
        r = rig_cli("devices", "--config", str(by_name[case]))
        judge_refusal("config", f"rig devices: {label}", r, "rig devices --config")


def attack_special(work: Path) -> None:
    for name, path in config_special(work):
        r = fork_run(["load_config", path])
        judge_refusal("special", name + " (load_config)", r, "load_config")
    for name, path in config_special(work)[:4]:
        r = rig_cli("monitor", "--once", "--config", path)
        judge_refusal("special", name + " (rig monitor --once)", r, "rig monitor --config")
    d = work / "protocol-special"
    d.mkdir(parents=True, exist_ok=True)
    for name, path in [("protocol /dev/zero", "/dev/zero"), ("protocol a FIFO", str(make_fifo(d / "p.toml"))),
                       ("protocol a directory", str(d))]:  # fmt: skip
        judge_refusal("special", name, fork_run(["load_protocol", path]), "load_protocol")
    for name, target in [("topics /dev/zero", "/dev/zero"), ("topics a FIFO", "fifo"), ("topics /dev/urandom", "/dev/urandom")]:
        sub = d / name.replace(" ", "_").replace("/", "_")
        sub.mkdir(exist_ok=True)
        link = sub / "topics.txt"
        link.unlink(missing_ok=True)
        if target == "fifo":
            make_fifo(link)
        else:
            os.symlink(target, link)
        (sub / "p.toml").write_text(PROTOCOL_BASE.replace('name = "demo"', 'name = "demo"\ntopics = "topics.txt"'))
        judge_refusal("special", name, fork_run(["load_protocol", str(sub / "p.toml")]), "load_protocol")


# ------------------------------------------------------------------------------------------ 2. protocol files

PROTOCOL_BASE = (REPO / "sessions" / "data" / "demo.toml").read_text()


def protocol_cases(d: Path) -> list[tuple[str, str | bytes]]:
    b = PROTOCOL_BASE

    def sub(old: str, new: str) -> str:
        assert old in b, old
        return b.replace(old, new, 1)

    head = 'name = "demo"'
    conv = "target_s = 10"
    p01 = 'id = "P01"\nrole = "A"'
    (d / "big-topics.txt").write_text("topic\n" * 2_000_000)
    (d / "bad-topics.txt").write_bytes(b"a topic\n\xff\xfe\n")
    (d / "empty-topics.txt").write_text("")
    (d / "one-topic.txt").write_text("only one\n")
    (d / "evil-link.txt").unlink(missing_ok=True)
    os.symlink("/etc/passwd", d / "evil-link.txt")
    return [
        ("target_s 1e308", sub(conv, "target_s = 1e308")),
        ("target_s nan", sub(conv, "target_s = nan")),
        ("target_s inf", sub(conv, "target_s = inf")),
        ("target_s -1", sub(conv, "target_s = -1")),
        ("target_s 0", sub(conv, "target_s = 0")),
        ("target_s string", sub(conv, 'target_s = "10"')),
        ("target_s and target_min", sub(conv, "target_s = 10\ntarget_min = 1")),
        ("max_s before target_s", sub(conv, "target_s = 10\nmax_s = 5")),
        ("max_min 1e308", sub(conv, "target_s = 10\nmax_min = 1e308")),
        ("watch_s 1e308", sub("watch_s = 2", "watch_s = 1e308")),
        ("tell_target_s -5", sub("tell_target_s = 6", "tell_target_s = -5")),
        ("video ../../../etc/passwd", sub('video = "story-1"', 'video = "../../../etc/passwd"')),
        ("video /etc/passwd", sub('video = "story-1"', 'video = "/etc/passwd"')),
        ("video empty", sub('video = "story-1"', 'video = ""')),
        ("video 100 KB", sub('video = "story-1"', 'video = "' + "v" * 100_000 + '"')),
        ("topics /etc/passwd", sub(head, head + '\ntopics = "/etc/passwd"')),
        ("topics /etc/shadow", sub(head, head + '\ntopics = "/etc/shadow"')),
        ("topics ../../etc/passwd", sub(head, head + '\ntopics = "../../../../../../etc/passwd"')),
        ("topics symlink to /etc/passwd", sub(head, head + '\ntopics = "evil-link.txt"')),
        ("topics 12 MB file", sub(head, head + '\ntopics = "big-topics.txt"')),
        ("topics invalid UTF-8", sub(head, head + '\ntopics = "bad-topics.txt"')),
        ("topics empty file", sub(head, head + '\ntopics = "empty-topics.txt"')),
        ("topics too few to draw", sub(head, head + '\ntopics = "one-topic.txt"')),
        ("topics = 100 to draw", sub("topics = 2", "topics = 100")),
        ("topics = -1", sub("topics = 2", "topics = -1")),
        ("explicit topic 1 MB", sub("topics = 2", 'topics = ["' + "t" * 1_000_000 + '"]')),
        ("explicit topics 10 of them", sub("topics = 2", "topics = [" + ",".join(f'"t{i}"' for i in range(10)) + "]")),
        ("deep arrays 5000", sub("topics = 2", "topics = " + deep_array(5000))),
        ("deep inline tables 5000", b + "\nx = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n"),
        ("session name ../x", sub(head, 'name = "../x"')),
        ("session name with NUL", sub(head, r'name = "de\u0000mo"')),
        ("participant id ../../x", sub('id = "P01"', 'id = "../../x"')),
        ("participant id empty", sub('id = "P01"', 'id = ""')),
        ("participants same id", sub('id = "P02"', 'id = "P01"')),
        ("participant role C", sub('role = "B"', 'role = "C"')),
        ("third participant", b + '\n[[participants]]\nid = "P03"\nrole = "A"\n'),
        ("asset ../x", sub(p01, p01 + '\nasset = "../x"')),
        ("asset /abs/x", sub(p01, p01 + '\nasset = "/abs/x"')),
        ("channel 0", sub(p01, p01 + "\nchannel = 0")),
        ("channel 99999999999", sub(p01, p01 + "\nchannel = 99999999999")),
        ("channel -1", sub(p01, p01 + "\nchannel = -1")),
        ("channel 1.5", sub(p01, p01 + "\nchannel = 1.5")),
        ("channel string", sub(p01, p01 + '\nchannel = "1"')),
        ("watcher Z", sub('watcher = "A"', 'watcher = "Z"')),
        ("kind party", sub('kind = "conversation"', 'kind = "party"')),
        ("subsession name ../x", sub('name = "conversation1"', 'name = "../x"')),
        ("duplicate subsession names", sub('name = "retelling1"', 'name = "conversation1"')),
        ("100 subsessions", b + "".join(f'\n[[subsessions]]\nname = "c{i}"\nkind = "conversation"\ntopics = 2\ntarget_s = 1\n'
                                        for i in range(100))),  # fmt: skip
        ("seed 2**70", sub(head, head + "\nseed = " + str(2**70))),
        ("seed -1", sub(head, head + "\nseed = -1")),
        ("calibration step rm -rf", sub('steps = ["rom", "audio", "claps"]', 'steps = ["rm -rf"]')),
        ("calibration rom slow", sub('rom = "quick"', 'rom = "slow"')),
        ("reuse_profiles string", sub("reuse_profiles = false", 'reuse_profiles = "no"')),
        ("unknown key", sub(conv, conv + "\nevil = 1")),
        ("invalid UTF-8 protocol", b.encode() + b"\n# \xff\xfe\n"),
        ("10 MB protocol", b + ("#" + "x" * 99 + "\n") * 100_000),
    ]


def attack_protocol(work: Path) -> None:
    d = work / "protocol"
    d.mkdir(parents=True, exist_ok=True)
    jobs = []
    for i, (name, text) in enumerate(protocol_cases(d)):
        path = d / f"{i:03d}.toml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        jobs.append((name, path))

    def one(name: str, path: Path):
        return lambda: (name, path, fork_run(["load_protocol", str(path)]))

    for name, path, r in [one(n, p)() for n, p in jobs]:  # forks: one at a time
        judge_refusal("protocol", name, r, f"load_protocol({path.name})", must_name=(path.name,))
    # Three through the session runner's CLI: refused before anything starts (no session folder made).
    by_name = dict(jobs)
    for case in ("video ../../../etc/passwd", "channel 99999999999", "target_s 1e308"):
        root = d / ("root-" + str(abs(hash(case)) % 10**6))
        root.mkdir(exist_ok=True)
        cfg = d / "session-rig.toml"
        cfg.write_text(config_text({"storage.root": f'"{root}"'}))
        before = tree(root)
        r = rig_cli("session", "run", str(by_name[case]), "--auto", "--config", str(cfg), "--root", str(root),
                    "--session", "S99", timeout=60)  # fmt: skip
        o = judge_refusal("protocol", f"rig session run: {case}", r, "rig session run --auto")
        if o.outcome == "clean" and tree(root) != before:
            o.outcome, o.detail = "accepted", f"refused but wrote under the root: {sorted(set(tree(root)) - set(before))}"


# ------------------------------------------------------------------------------------------ 3. ZMQ control


class ThreadDeaths:
    """Uncaught exceptions of threads in this process, and tracebacks logged at ERROR by last-resort handlers.

    With ``children=True`` this process's stderr (fd 2, which the recorder processes it starts
    inherit) goes to a file while it runs, so that a traceback a recorder prints counts too; the
    file is copied to the real stderr at :meth:`close`.
    """

    def __init__(self, children: bool = False) -> None:
        self.items: list[str] = []
        self._stderr = None
        if children:
            sys.stderr.flush()
            self._stderr = tempfile.TemporaryFile()
            self._saved_fd = os.dup(2)
            os.dup2(self._stderr.fileno(), 2)
            self._read_to = 0
        self._old = threading.excepthook
        threading.excepthook = self._hook
        self.handler = logging.Handler(logging.ERROR)
        self.handler.emit = self._emit  # type: ignore[method-assign]
        logging.getLogger().addHandler(self.handler)

    def _hook(self, args) -> None:
        self.items.append(f"thread {getattr(args.thread, 'name', '?')} died: {args.exc_type.__name__}: {args.exc_value}")

    def _emit(self, rec: logging.LogRecord) -> None:
        if rec.exc_info and rec.exc_info[0] is not None:
            self.items.append(f"logged traceback ({rec.name}): {rec.getMessage()[:200]} -> "
                              f"{rec.exc_info[0].__name__}: {str(rec.exc_info[1])[:200]}")  # fmt: skip

    def _child_tracebacks(self) -> None:
        if self._stderr is None:
            return
        sys.stderr.flush()
        self._stderr.seek(self._read_to)
        text = self._stderr.read().decode("utf-8", "replace")
        self._read_to += len(text.encode("utf-8", "replace"))
        lines = text.splitlines()
        for i, line in enumerate(lines):
            if line.startswith("Traceback (most recent call last)"):
                last = next((x for x in lines[i + 1 :] if x and not x.startswith(" ")), "?")
                before = lines[i - 1][:200] if i else ""
                self.items.append(f"a recorder printed a traceback: {before} -> {last[:200]}")

    def take(self) -> list[str]:
        self._child_tracebacks()
        out, self.items = self.items, []
        return out

    def close(self) -> None:
        threading.excepthook = self._old
        logging.getLogger().removeHandler(self.handler)
        if self._stderr is not None:
            sys.stderr.flush()
            os.dup2(self._saved_fd, 2)
            os.close(self._saved_fd)
            self._stderr.seek(0)
            sys.stderr.write(self._stderr.read().decode("utf-8", "replace"))
            self._stderr.close()
            self._stderr = None


class RawReq:
    """A raw REQ socket: sends any bytes, waits ``timeout`` for one reply, re-creates itself after a timeout."""

    def __init__(self, endpoint: str, timeout: float = 5.0) -> None:
        import zmq

        self.zmq, self.endpoint, self.timeout = zmq, endpoint, timeout
        self.ctx = zmq.Context.instance()
        self._make()

    def _make(self) -> None:
        self.sock = self.ctx.socket(self.zmq.REQ)
        self.sock.linger = 0
        self.sock.rcvtimeo = int(self.timeout * 1000)
        self.sock.connect(self.endpoint)

    def ask(self, *frames: bytes) -> bytes | None:
        try:
            self.sock.send_multipart(list(frames))
            return self.sock.recv()
        except self.zmq.Again:
            self.sock.close()
            self._make()
            return None

    def close(self) -> None:
        self.sock.close()


def zmq_common_inputs() -> list[tuple[str, list[bytes]]]:
    deep = b'{"cmd": "status", "x": ' + b"[" * 399 + b"]" * 399 + b"}"
    return [
        ("nested JSON 400 deep", [deep]),
        ("nested JSON 400 KB", [b'{"cmd": "status", "x": ' + b"[" * 200_000 + b"]" * 200_000 + b"}"]),
        ("nested objects 400 deep", [b'{"cmd": "status", "x": ' + b'{"a": ' * 399 + b"1" + b"}" * 399 + b"}"]),
        ("body > 1 MiB", [b'{"cmd": "status", "x": "' + b"a" * (1 << 20) + b'"}']),
        ("body 8 MiB", [b"[" + b"0," * (4 << 20) + b"0]"]),
        ("invalid UTF-8", [b'{"cmd": "status", "x": "\xff\xfe"}']),
        ("not JSON", [b"status please"]),
        ("JSON list", [b"[1, 2, 3]"]),
        ("JSON string", [b'"status"']),
        ("JSON null", [b"null"]),
        ("JSON number 10**5000", [b'{"cmd": "status", "x": ' + b"9" * 5000 + b"}"]),
        ("JSON NaN", [b'{"cmd": "status", "x": NaN}']),
        ("JSON 1e999", [b'{"cmd": "status", "x": 1e999}']),
        ("empty frame", [b""]),
        ("two frames", [b'{"cmd": "status"}', b"extra"]),
        ("cmd missing", [b'{"x": 1}']),
        ("cmd wrong type", [b'{"cmd": ["status"]}']),
        ("cmd 100 KB", [b'{"cmd": "' + b"a" * 100_000 + b'"}']),
        ("unknown command", [b'{"cmd": "format_disk"}']),
        ("status with junk args", [b'{"cmd": "status", "verbose": {"a": [1, 2]}}']),
        ("duplicate keys", [b'{"cmd": "status", "cmd": "shutdown_not"}']),
        ("lone surrogate", [b'{"cmd": "status", "x": "\\ud800"}']),
    ]


def attack_zmq(work: Path) -> None:

    from rig.cli.simdevices import start_simulated_devices
    from rig.coordinator import Coordinator
    from rig.coordinator.config import load_config

    root = work / "zmq-root"
    cfg_path = work / "zmq-rig.toml"
    cfg_path.write_text(f"""
[storage]
root = "{root}"
session = "S01"
[devices]
mocap = "sim://"
pulse = "sim://"
audio = "sim://"
[bus]
control = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
status = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
handoff = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
[sim]
audio = "jack"
jack_server = "rig-hostile-zmq-{os.getpid()}"
""")
    config = load_config(cfg_path)
    # The recorder processes inherit this folder: a start_take into "" (a relative directory) lands here.
    (work / "outside" / "cwd").mkdir(parents=True, exist_ok=True)
    old_cwd = os.getcwd()
    os.chdir(work / "outside" / "cwd")
    deaths = ThreadDeaths(children=True)
    sim, devices = start_simulated_devices(config, in_process=True, command_port=0, data_port=free_port(),
                                           multicast_group=f"239.255.91.{10 + os.getpid() % 240}")  # fmt: skip
    coordinator = None
    try:
        coordinator = Coordinator(config, devices=devices, min_free_bytes=0).start()
        if not coordinator.wait_ready(30.0):
            record("zmq", "rig start", "hang", f"the coordinator's recorders were not ready: {coordinator.status()}")
            return
        endpoints = {"coordinator": coordinator.control}
        endpoints.update({f"recorder {n}": r.control for n, r in coordinator.supervisor.recorders.items()})
        for label, endpoint in endpoints.items():
            req = RawReq(endpoint)
            inputs = list(zmq_common_inputs())
            if label == "coordinator":
                inputs += coordinator_inputs(work)
            else:
                inputs += recorder_inputs(work, label)
            for name, frames in inputs:
                zmq_one(label, endpoint, req, name, frames, deaths, work)
            req.close()
        zmq_marks_in_a_take(coordinator, deaths, root)
    finally:
        if coordinator is not None:
            coordinator.shutdown()
        sim.stop()
        deaths.close()
        os.chdir(old_cwd)


def _req(cmd: str, **args) -> bytes:
    return json.dumps({"cmd": cmd, **args}).encode()


def coordinator_inputs(work: Path) -> list[tuple[str, list[bytes]]]:
    outside = work / "outside"
    return [
        ("start_take take ../../x", [_req("start_take", take="../../outside-x")]),
        ("start_take take absolute", [_req("start_take", take=str(outside / "abs"))]),
        ("start_take take int", [_req("start_take", take=5)]),
        ("start_take take 100 KB", [_req("start_take", take="T" * 100_000)]),
        ("start_take session ../../etc", [_req("start_take", take="Tz", session="../../etc")]),
        ("start_take participants a string", [_req("start_take", take="Tp1", participants="P01")]),
        ("start_take participants ../x", [_req("start_take", take="Tp2", participants=["../x"])]),
        ("start_take participants 10000", [_req("start_take", take="Tp3", participants=[f"P{i}" for i in range(10000)])]),
        ("start_take participants dicts", [_req("start_take", take="Tp4", participants=[{"a": 1}])]),
        ("start_take protocol_step nested", [_req("start_take", take="Tp5", protocol_step={"a": [1, {"b": 2}]})]),
        ("start_take protocol_step 500 KB", [_req("start_take", take="Tp6", protocol_step="s" * 500_000)]),
        ("start_take cast wrong type", [_req("start_take", take="Tc1", cast="P01")]),
        ("start_take cast asset ../", [_req("start_take", take="Tc2", cast={"P01": {"asset": "../../x", "channel": 1}})]),
        ("start_take cast channel 99999999999", [_req("start_take", take="Tc3", cast={"P01": {"asset": "Performer1", "channel": 99999999999}})]),
        ("start_take unknown arg", [_req("start_take", take="Tu", directory="/tmp")]),
        ("stop_take with no take", [_req("stop_take", wait=True)]),
        ("stop_take wait nested", [_req("stop_take", wait={"a": 1})]),
        ("mark with no take", [_req("mark", label="x")]),
    ]


def recorder_inputs(work: Path, label: str) -> list[tuple[str, list[bytes]]]:
    outside = work / "outside" / label.replace(" ", "-")
    out = [
        ("start_take directory outside the root", [_req("start_take", directory=str(outside))]),
        ("start_take directory int", [_req("start_take", directory=5)]),
        ("start_take directory empty", [_req("start_take", directory="")]),
        ("start_take directory /proc", [_req("start_take", directory="/proc/1/nope")]),
        ("stop_take when idle", [_req("stop_take")]),
    ]
    if "mocap" in label:
        out += [("natnet_command int", [_req("natnet_command", command=5)]),
                ("natnet_command 100 KB", [_req("natnet_command", command="x" * 100_000)])]  # fmt: skip
    return out


def zmq_one(label: str, endpoint: str, req: RawReq, name: str, frames: list[bytes], deaths: ThreadDeaths, work: Path) -> None:
    cls, where = "zmq", f"{label} {endpoint}"
    name = f"{label}: {name}"
    outside = work / "outside"
    before = {str(p) for p in outside.rglob("*")} if outside.exists() else set()
    reply = req.ask(*frames)
    status = req.ask(b'{"cmd": "status"}')
    died = deaths.take()
    if died:
        record(cls, name, "traceback", "; ".join(died), where)
        return
    if reply is None and status is not None and sum(map(len, frames)) > (1 << 20):
        # MAX_MESSAGE_BYTES: ZMQ_MAXMSGSIZE drops the message and the peer's connection, by design
        record(cls, name, "clean", "dropped unread by the socket's 1 MiB limit (the peer is disconnected); "
               "the server answers status afterwards", where)  # fmt: skip
        return
    if reply is None:
        alive = status is not None
        record(cls, name, "hang" if alive else "traceback",
               "no reply within 5 s" + ("" if alive else "; status no longer answered"), where)  # fmt: skip
        return
    if status is None or not json.loads(status).get("ok"):
        record(cls, name, "traceback", f"status no longer answered after: {reply[:200]!r}", where)
        return
    try:
        answer = json.loads(reply)
    except ValueError:
        record(cls, name, "traceback", f"reply is not JSON: {reply[:200]!r}", where)
        return
    if answer.get("ok"):
        # a recorder told to record somewhere: stop it again at once (and say what it did)
        wrote = sorted({str(p) for p in outside.rglob("*")} - before) if outside.exists() else []
        if b"start_take" in frames[0] and "recorder" in label:
            req.ask(_req("stop_take"))
        elif b"start_take" in frames[0]:
            req.ask(_req("stop_take", wait=True))
        ok_fine = name.endswith(("status with junk args", "duplicate keys", "lone surrogate", "stop_take when idle",
                                     # JSON in, JSON out: the journal escapes the text (checked with the take below)
                                     "mark field NUL text", "mark field key 'label' twice", "mark label newline/JSON"))
        if ok_fine and not wrote:
            record(cls, name, "clean", f"answered ok (harmless): {str(answer)[:160]}", where)
        else:
            record(cls, name, "accepted", f"carried out: {str(answer)[:300]}" + (f"; wrote {wrote[:3]}" if wrote else ""), where)
        return
    record(cls, name, "clean", f"{answer.get('field', '')}: {answer.get('error', '')}"[:300], where)


def zmq_marks_in_a_take(coordinator, deaths: ThreadDeaths, root: Path) -> None:
    """Hostile marks while a real take records; the take must then be ready and verify, its journal whole."""
    from rig.take import read_manifest, verify

    req = RawReq(coordinator.control)
    reply = json.loads(req.ask(_req("start_take", take="Tmarks", participants=["P01", "P02"])) or b"{}")
    if not reply.get("ok"):
        record("zmq", "marks: start a take", "traceback", f"could not start the take: {reply}")
        return
    marks = [
        ("mark label 900 KB", _req("mark", label="m" * 900_000)),
        ("mark label 501 chars", _req("mark", label="m" * 501)),
        ("mark label int", _req("mark", label=5)),
        ("mark label nested", _req("mark", label={"a": [1]})),
        ("mark nested fields", _req("mark", label="x", extra={"a": [[[1]]]})),
        ("mark 100 fields", json.dumps({"cmd": "mark", "label": "x", **{f"f{i}": i for i in range(100)}}).encode()),
        ("mark field kind", _req("mark", label="x", kind="stop")),
        ("mark field utc", _req("mark", label="x", utc="1970")),
        ("mark field host_ns", _req("mark", label="x", host_ns=-1)),
        ("mark field 100 KB text", _req("mark", label="x", note="n" * 100_000)),
        ("mark field NUL text", _req("mark", label="a\u0000b")),
        ("mark field key 'label' twice", b'{"cmd": "mark", "label": "x", "label": "y"}'),
        ("mark label newline/JSON", _req("mark", label='x"}\n{"kind": "stop_reason"')),
        ("mark 1000 in a burst", None),
    ]
    for name, body in marks:
        if body is None:
            t0 = time.monotonic()
            for i in range(1000):
                req.ask(_req("mark", label=f"burst {i}"))
            record("zmq", "coordinator: " + name, "clean", f"1000 marks answered in {time.monotonic() - t0:.1f} s", coordinator.control)
            continue
        zmq_one("coordinator", coordinator.control, req, name, [body], deaths, root.parent)
    time.sleep(1.0)
    stop = json.loads(req.ask(_req("stop_take", wait=True)) or b"{}")
    req.close()
    take = root / "S01" / "Tmarks"
    problems = []
    try:
        manifest = read_manifest(take)
        if manifest.get("state") != "ready":
            problems.append(f"state {manifest.get('state')}")
        v = verify(take)
        if not v.ok:
            problems.append(f"verify: {v}")
        kinds = Counter()
        with open(take / "events.jsonl") as f:
            for line in f:
                kinds[json.loads(line)["kind"]] += 1
        if kinds.get("stop_reason"):
            problems.append("a mark's text became a stop_reason event")
        if kinds.get("mark", 0) < 1000:
            problems.append(f"only {kinds.get('mark', 0)} marks journaled of the 1000+ accepted")
    except Exception as exc:  # noqa: BLE001 - the bench reports whatever went wrong
        problems.append(f"{type(exc).__name__}: {exc}")
    record("zmq", "coordinator: the take after the hostile marks", "silent" if problems else "clean",
           "; ".join(problems) or f"ready, verified, journal whole ({stop.get('verdict')})", str(take))  # fmt: skip


# ------------------------------------------------------------------------------------------ 4. OSC


def osc_string(s: bytes) -> bytes:
    s += b"\0"
    return s + b"\0" * (-len(s) % 4)


def osc_message(address: bytes, tags: bytes, payload: bytes = b"") -> bytes:
    return osc_string(address) + osc_string(tags) + payload


def osc_bundle(*elements: bytes, timetag: int = 1) -> bytes:
    return b"#bundle\0" + struct.pack(">Q", timetag) + b"".join(struct.pack(">i", len(e)) + e for e in elements)


def nested_bundle(depth: int) -> bytes:
    inner = osc_message(b"/rig/mark", b",s", osc_string(b"deep"))
    for _ in range(depth):
        inner = osc_bundle(inner)
    return inner


def osc_inputs() -> list[tuple[str, bytes]]:
    next_msg = osc_message(b"/rig/next", b",")
    return [
        ("bundles 400 deep", nested_bundle(400)),
        ("bundles 17 deep", nested_bundle(17)),
        ("bundles 5000 deep (oversized)", nested_bundle(5000)[:65000]),
        ("bundle of 3000 messages", osc_bundle(*[osc_message(b"/rig/mark", b",s", osc_string(b"m"))] * 3000)),
        ("oversized datagram 65000 B", osc_message(b"/rig/mark", b",s", osc_string(b"x" * 64000))),
        ("datagram 65000 B of zeros", b"\0" * 65000),
        ("empty datagram", b""),
        ("not OSC", b"hello there"),
        ("random bytes 1 KB", random.Random(3).randbytes(1024)),
        ("truncated string argument", b"/rig/next\x00\x00\x00,s\x00"),
        ("address without NUL", b"/rig/next"),
        ("address not UTF-8", osc_message(b"/rig/\xff\xfe", b",")),
        ("address without slash", osc_message(b"rig/next", b",")),
        ("unknown type tag Z", osc_message(b"/rig/next", b",Z", b"\0\0\0\0")),
        ("type tags without comma", b"/rig/next\0\0\0" + b"ii\0\0" + b"\0" * 8),
        ("int32 truncated", osc_message(b"/rig/next", b",i", b"\0\0")),
        ("blob length huge", osc_message(b"/rig/mark", b",b", struct.pack(">i", 2**31 - 1))),
        ("blob length negative", osc_message(b"/rig/mark", b",b", struct.pack(">i", -8) + b"abcd")),
        ("bundle element size huge", b"#bundle\0" + struct.pack(">Q", 1) + struct.pack(">i", 2**31 - 1) + next_msg),
        ("bundle element size negative", b"#bundle\0" + struct.pack(">Q", 1) + struct.pack(">i", -4) + next_msg),
        ("bundle element size 0", b"#bundle\0" + struct.pack(">Q", 1) + struct.pack(">i", 0)),
        ("bundle without timetag", b"#bundle\0"),
        ("bundle timetag far future", osc_bundle(osc_message(b"/rig/skip", b","), timetag=2**64 - 1)),
        ("/rig/next string", osc_message(b"/rig/next", b",s", osc_string(b"now"))),
        ("/rig/next two ints", osc_message(b"/rig/next", b",ii", struct.pack(">ii", 1, 2))),
        ("/rig/next nan", osc_message(b"/rig/next", b",f", struct.pack(">f", float("nan")))),
        ("/rig/next inf", osc_message(b"/rig/next", b",f", struct.pack(">f", float("inf")))),
        ("/rig/next True tag", osc_message(b"/rig/next", b",T")),
        ("/rig/next nil tag", osc_message(b"/rig/next", b",N")),
        ("/rig/next blob", osc_message(b"/rig/next", b",b", struct.pack(">i", 4) + b"abcd")),
        ("/rig/mark int", osc_message(b"/rig/mark", b",i", struct.pack(">i", 42))),
        ("/rig/mark two strings", osc_message(b"/rig/mark", b",ss", osc_string(b"a") + osc_string(b"b"))),
        ("/rig/mark text not UTF-8", osc_message(b"/rig/mark", b",s", osc_string(b"\xff\xfe"))),
        ("/rig/* pattern", osc_message(b"/rig/*", b",")),
        ("/rig/{next,abort} pattern", osc_message(b"/rig/{next,abort}", b",")),
        ("/rig/launch unknown", osc_message(b"/rig/launch", b",")),
        ("/other/next outside prefix", osc_message(b"/other/next", b",")),
        ("array tags", osc_message(b"/rig/next", b",[i]", struct.pack(">i", 1))),
        ("array unclosed", osc_message(b"/rig/next", b",[[[[", b"")),
    ]


def attack_osc(work: Path) -> None:
    from sessions.osc import RemoteControl

    deaths = ThreadDeaths()
    calls: list[tuple[str, tuple]] = []
    cls = "osc"
    remote = RemoteControl(lambda c, a: calls.append((c, a))).start()
    hung = False
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        where = f"RemoteControl {remote.address[0]}:{remote.address[1]}"
        for name, datagram in osc_inputs():
            n0, r0 = len(calls), remote.rejected
            try:
                s.sendto(datagram, remote.address)
            except OSError as exc:
                record(cls, name, "clean", f"not sendable: {exc}", where)
                continue
            time.sleep(0.05)
            fired = calls[n0:]
            probe_at = len(calls)
            s.sendto(osc_message(b"/rig/next", b","), remote.address)
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and len(calls) <= probe_at:
                time.sleep(0.01)
            alive = len(calls) > probe_at and remote.running
            died = deaths.take()
            if died:
                record(cls, name, "traceback", "; ".join(died), where)
            elif not alive:
                record(cls, name, "traceback" if not remote.running else "hang",
                       "/rig/next no longer arrives after it" + ("" if remote.running else "; the server thread is dead"), where)  # fmt: skip
                hung = True  # close() would wait for the stuck server thread: leave it (a daemon thread)
                break
            elif fired and not name.startswith(("/rig/next nan", "/rig/next inf", "/rig/next True", "bundle timetag")):
                record(cls, name, "accepted", f"fired {fired[:3]}{' ...' if len(fired) > 3 else ''}", where)
            elif fired and name.startswith(("/rig/next nan", "/rig/next inf")):
                record(cls, name, "accepted", f"a non-finite button value fired {fired}", where)
            elif not fired and remote.rejected == r0 and remote.ignored == 0:
                record(cls, name, "clean" if datagram == b"" else "silent", f"dropped without being counted (rejected stays {r0})", where)
            else:
                record(cls, name, "clean", f"rejected ({remote.rejected - r0}) / fired {fired}", where)
    if not hung:
        remote.close()
    deaths.close()


# ------------------------------------------------------------------------------------------ 5. NatNet


def ipv4_udp(src: tuple[str, int], dst: tuple[str, int], payload: bytes) -> bytes:
    """An IPv4 + UDP datagram (UDP checksum 0: none) for a raw socket with IP_HDRINCL."""
    udp = struct.pack("!HHHH", src[1], dst[1], 8 + len(payload), 0) + payload
    total = 20 + len(udp)
    header = struct.pack("!BBHHHBBH4s4s", 0x45, 0, total, random.randint(0, 65535), 0, 1, 17, 0,
                         socket.inet_aton(src[0]), socket.inet_aton(dst[0]))  # fmt: skip
    words = struct.unpack("!10H", header)
    csum = sum(words)
    while csum >> 16:
        csum = (csum & 0xFFFF) + (csum >> 16)
    header = header[:10] + struct.pack("!H", ~csum & 0xFFFF) + header[12:]
    return header + udp


class Sender:
    """Sends from a port of its own (a foreign sender) or, as root, spoofed from Motive's address and data port."""

    def __init__(self) -> None:
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        self.raw = None
        with contextlib.suppress(PermissionError, OSError):
            self.raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
            self.raw.setsockopt(socket.IPPROTO_IP, socket.IP_HDRINCL, 1)
            self.raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))

    def send(self, data: bytes, target: tuple[str, int], spoof: tuple[str, int] | None = None) -> None:
        if spoof is not None and self.raw is not None:
            self.raw.sendto(ipv4_udp(spoof, target, data), (target[0], 0))
        else:
            self.udp.sendto(data, target)

    def close(self) -> None:
        self.udp.close()
        if self.raw is not None:
            self.raw.close()


def natnet_ping(command_port: int, timeout: float = 2.0) -> bool:
    """Motive answers NAT_CONNECT with its server info: the command port still serves."""
    from rig.natnet import Connect, ServerInfo, decode, encode

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(timeout)
        s.sendto(encode(Connect()), ("127.0.0.1", command_port))
        try:
            while True:
                data, _ = s.recvfrom(70000)
                if isinstance(decode(data), ServerInfo):
                    return True
        except (socket.timeout, OSError, ValueError):
            return False


def forged_frame(frame_number: int, skeleton_id: int, *, ticks: int | None = 2**64 - 1, bones: int = 3) -> bytes:
    import numpy as np

    from rig.natnet import FrameOfData, RigidBodies, SkeletonData, encode

    ids = np.arange(1, bones + 1, dtype=np.int32) + (skeleton_id << 16)
    rb = RigidBodies.from_columns(ids, np.zeros((bones, 3)), np.tile([0, 0, 0, 1.0], (bones, 1)), 0.0, 1)
    frame = FrameOfData(frame_number, skeletons=[SkeletonData(skeleton_id, rb)], mid_exposure_ticks=ticks,
                        data_received_ticks=ticks, transmit_ticks=ticks)  # fmt: skip
    return encode(frame, "4.1")


def natnet_inputs(rng: random.Random) -> list[tuple[str, str, bytes, int | None, int | None]]:
    """(name, target 'data'|'command', datagram, frame number to look for, skeleton id to look for)."""
    out = []
    k = 0

    def frame(name: str, number: int, ticks: int | None = 2**64 - 1, target: str = "data", bones: int = 3):
        nonlocal k
        k += 1
        sk = 100 + k
        out.append((name, target, forged_frame(number, sk, ticks=ticks, bones=bones), number, sk))

    frame("forged ticks 2**64-1", 1_000_000)
    frame("forged ticks 0", 1_000_100, ticks=0)
    frame("forged ticks absent", 1_000_200, ticks=None)
    frame("frame number 2**31-1", 2**31 - 1)
    frame("frame number -2**31", -(2**31))
    frame("frame number -1", -1)
    frame("frame number 0", 0)
    frame("frame number 1", 1)
    frame("extra skeleton, 200 bones", 1_000_300, bones=200)
    frame("extra skeleton, 0 bones", 1_000_400, bones=0)
    frame("forged frame to the command port", 1_000_500, target="command")
    full = forged_frame(1_000_600, 190)
    for cut in (4, 8, 40, len(full) // 2, len(full) - 1):
        out.append((f"truncated frame ({cut} of {len(full)} bytes)", "data", full[:cut], None, None))
    hdr = full[:4]
    out.append(("length field larger than the datagram", "data", full[:2] + (65535).to_bytes(2, "little") + full[4:], None, None))
    out.append(("length field 0 with a payload", "data", full[:2] + b"\0\0" + full[4:], None, None))
    out.append(("header only", "data", hdr[:2] + b"\0\0", None, None))
    out.append(("1 byte", "data", b"\x07", None, None))
    out.append(("empty datagram", "data", b"", None, None))
    out.append(("65,000 random bytes", "data", rng.randbytes(65000), None, None))
    out.append(("model definitions, random payload", "data", (5).to_bytes(2, "little") + (600).to_bytes(2, "little") + rng.randbytes(600), None, None))
    out.append(("model definitions, count 2**31", "data", (5).to_bytes(2, "little") + (4).to_bytes(2, "little") + struct.pack("<i", 2**31 - 1), None, None))
    out.append(("server info, random", "data", (1).to_bytes(2, "little") + (300).to_bytes(2, "little") + rng.randbytes(300), None, None))
    out.append(("unknown message id 65535", "data", b"\xff\xff\x04\x00abcd", None, None))
    for i in range(6):
        payload = rng.randbytes(rng.randint(0, 600))
        out.append((f"random frame-shaped datagram {i}", "data", (7).to_bytes(2, "little") + len(payload).to_bytes(2, "little") + payload, None, None))
    out.append(("random datagrams x500 (data)", "data-burst", b"", None, None))
    # Motive's command port
    for name, data in [("command: 65,000 random bytes", rng.randbytes(65000)), ("command: empty", b""),
                       ("command: request not UTF-8", (2).to_bytes(2, "little") + (4).to_bytes(2, "little") + b"\xff\xfe\xfd\0"),
                       ("command: request without NUL", (2).to_bytes(2, "little") + (9).to_bytes(2, "little") + b"FrameRate"),
                       ("command: request 60 KB", (2).to_bytes(2, "little") + (60000).to_bytes(2, "little") + b"A" * 59999 + b"\0"),
                       ("command: connect, random payload", (0).to_bytes(2, "little") + (270).to_bytes(2, "little") + rng.randbytes(270)),
                       ("command: echo request truncated", (12).to_bytes(2, "little") + (8).to_bytes(2, "little") + b"\1\2"),
                       ("command: unknown id", b"\xfe\xff\x00\x00"),
                       ("command: SetProperty Master Rate 1e308", (2).to_bytes(2, "little") + (31).to_bytes(2, "little") + b"SetProperty,,Master Rate,1e308\0"),
                       ("command: Bitstream 99.99", (2).to_bytes(2, "little") + (16).to_bytes(2, "little") + b"Bitstream,99.99\0")]:  # fmt: skip
        out.append((name, "command", data, None, None))
    out.append(("random datagrams x500 (command)", "command-burst", b"", None, None))
    return out


# Device faults the take journals (events.jsonl ``device_fault``): what an input did to the take.
DAMAGE_FAULTS = ("motive_restart", "frames_lost", "models_changed")
COUNTED_FAULTS = ("foreign_datagrams", "malformed_packets")


def natnet_take(lab, take: str, inputs, spoof: bool, sender: "Sender", rng: random.Random, gap: float = 0.8) -> dict:
    """Record one take while sending ``inputs`` ``gap`` s apart; what was sent when, and the take's journal."""
    n = lab.endpoints["natnet"]
    group, data_port, command_port = n["multicast_group"], n["data_port"], n["command_port"]
    duration = 9 + gap * len(inputs) + 4
    rec = subprocess.Popen([PY, "-m", "rig", "record", "--config", str(lab.config), "--take", take, "--duration",
                            f"{duration:.0f}", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    time.sleep(8.0)
    sent = []
    for name, target, data, number, sk in inputs:
        dst = (group, data_port) if target.startswith("data") else ("127.0.0.1", command_port)
        src = ("127.0.0.1", data_port) if spoof else None
        label = f"{name} ({'spoofed from Motive' if spoof else 'foreign sender'})"
        at = time.monotonic_ns()
        error = None
        try:
            if target.endswith("burst"):
                for i in range(500):
                    p = rng.randbytes(rng.randint(0, 600))
                    mid = rng.choice([0, 1, 5, 7, 7, 7, rng.randint(0, 65535)])
                    sender.send(mid.to_bytes(2, "little") + len(p).to_bytes(2, "little") + p, dst, src)
                    if i % 50 == 0:
                        time.sleep(0.005)
            else:
                sender.send(data, dst, src)
        except OSError as exc:
            error = str(exc)
        time.sleep(0.05)
        alive = lab.process.poll() is None and natnet_ping(command_port)
        sent.append({"label": label, "target": target, "at": at, "alive": alive, "number": number, "sk": sk, "error": error})
        time.sleep(max(0.0, gap - 0.05))
    try:
        stdout, stderr = rec.communicate(timeout=duration + 90)
    except subprocess.TimeoutExpired:
        os.kill(rec.pid, 9)
        stdout, stderr = rec.communicate()
    return {"sent": sent, "rc": rec.returncode, "stderr": stderr, "take": lab.out / "takes" / "S01" / take}


def judge_natnet_take(lab, result: dict, sent_truth: set[int]) -> None:
    """Per input: the sim still answers, its frames are not in the take, and the faults it caused (by time)."""
    import numpy as np

    from rig.take import read_manifest, verify

    cls, take = "natnet", result["take"]
    problems: list[str] = []
    if result["rc"] != 0:
        problems.append(f"rig record exited {result['rc']}: {result['stderr'].strip()[-300:]}")
    if "Traceback (most recent call last)" in result["stderr"]:
        problems.append("rig record printed a traceback: " + result["stderr"].strip().splitlines()[-1])
    numbers: set[int] = set()
    performers: list[str] = []
    events: list[dict] = []
    manifest: dict = {}
    try:
        manifest = read_manifest(take)
        if manifest.get("state") != "ready":
            problems.append(f"state {manifest.get('state')}")
        v = verify(take)
        if not v.ok:
            problems.append(f"verify failed: {v}")
        sync = manifest.get("sync") or {}
        if not (take / "sync.npz").exists() or sync.get("verdict") != "locked":
            problems.append(f"sync {sync.get('verdict')}: {(sync.get('warnings') or [])[:2]}")
        with np.load(take / "mocap" / "motion.npz") as motion:
            performers = sorted({k.split("/")[0] for k in motion.files if "/" in k and k.split("/")[0] != "markers"})
            for who in performers:
                numbers |= set(motion[f"{who}/frame_number"].tolist())
        if performers != ["Performer1", "Performer2"]:
            problems.append(f"performers in motion.npz: {performers}")
        with open(take / "events.jsonl") as f:
            events = [json.loads(line) for line in f if line.strip()]
    except Exception as exc:  # noqa: BLE001
        problems.append(f"{type(exc).__name__}: {exc}")
    stray = numbers - sent_truth
    # Each journaled fault count is cumulative: its increase goes to the last input sent before it.
    caused: dict[int, list[str]] = {}
    last: dict[str, int] = {}
    sent = result["sent"]
    for e in events:
        if e.get("kind") != "device_fault" or e.get("recorder") != "mocap":
            continue
        fault, count = e.get("fault"), int(e.get("count") or 0)
        if count <= last.get(fault, 0):
            continue
        increase, last[fault] = count - last.get(fault, 0), count
        before = [i for i, x in enumerate(sent) if x["at"] < e["host_ns"]]
        caused.setdefault(before[-1] if before else -1, []).append(f"{fault} +{increase}")
    warned = " ".join(manifest.get("warnings") or []) + " " + " ".join((manifest.get("sync") or {}).get("warnings") or [])
    for i, x in enumerate(sent):
        where = "Motive's command port" if x["target"].startswith("command") else "the NatNet data group"
        faults = caused.get(i, [])
        damage = [f for f in faults if f.split()[0] in DAMAGE_FAULTS]
        if x["error"]:
            record(cls, x["label"], "clean", f"not sendable: {x['error']}", where)
        elif not x["alive"]:
            record(cls, x["label"], "traceback", "the simulated Motive stopped answering its command port after it", where)
        elif x["number"] is not None and x["number"] in stray:
            record(cls, x["label"], "silent", f"its frame {x['number']} is in motion.npz (Motive never sent it)", where)
        elif x["sk"] is not None and any(p.endswith(str(x["sk"])) for p in performers):
            record(cls, x["label"], "silent", f"its skeleton {x['sk']} is in motion.npz", where)
        elif damage:
            record(cls, x["label"], "accepted" if warned.strip() else "silent",
                   f"taken as Motive's own: the take journals {', '.join(faults)}"
                   + (f"; the take: {'; '.join(problems)}" if problems else ""), where)  # fmt: skip
        elif problems and not caused:
            record(cls, x["label"], "silent", "the take is not clean (no input to blame by time): " + "; ".join(problems), where)
        else:
            record(cls, x["label"], "clean", ("dropped and counted: " + ", ".join(faults)) if faults else
                   "dropped or without effect; the take's frames are the lab's", where)  # fmt: skip
    if -1 in caused:
        record(cls, f"{take.name}: faults before the first input", "silent", ", ".join(caused[-1]))
    if problems and caused and not any(f.split()[0] in DAMAGE_FAULTS for fs in caused.values() for f in fs):
        record(cls, f"{take.name}: the take", "silent", "; ".join(problems))
    if stray and not any(x["number"] in stray for x in sent if x["number"] is not None):
        record(cls, f"{take.name}: frames no input accounts for", "silent", f"{len(stray)} frame numbers Motive never sent: {sorted(stray)[:5]}")


def attack_natnet(work: Path) -> None:
    import csv

    from rig.sim.lab import Lab

    out = work / "natnet"
    rng = random.Random(11)
    inputs = natnet_inputs(rng)
    data_inputs = [x for x in inputs if x[1].startswith("data")]
    sender = Sender()
    try:
        with Lab(out, ltc=None) as lab:
            results = [natnet_take(lab, "T1", inputs, False, sender, rng)]
            if sender.raw is not None:  # as root: the same datagrams from Motive's own address and data port
                results.append(natnet_take(lab, "T2", data_inputs, True, sender, rng))
        with open(out / "truth" / "frames.csv") as f:
            truth = {int(row["frame_number"]) for row in csv.DictReader(f)}
        for result in results:
            judge_natnet_take(lab, result, truth)
    finally:
        sender.close()


# ------------------------------------------------------------------------------------------ 6. take files


def base_take(work: Path, seconds: float = 5.0) -> Path:
    """One take with audio and two participants, recorded once; the attacks work on copies."""
    out = work / "base"
    cfg = work / "base-rig.toml"
    cfg.write_text(f"""
[storage]
root = "{out / 'takes'}"
session = "S01"
[devices]
mocap = "sim://"
audio = "sim://"
pulse = "sim://"
[bus]
control = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
status = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
handoff = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
[sim]
command_port = {free_port()}
data_port = {free_port()}
multicast_group = "239.255.{120 + os.getpid() % 60}.{10 + os.getpid() % 240}"
jack_server = "rig-hostile-{os.getpid()}"
""")
    r = rig_cli("record", "--config", str(cfg), "--take", "T1", "--duration", str(seconds), "--participants", "P01,P02",
                "--json", timeout=120)  # fmt: skip
    take = out / "takes" / "S01" / "T1"
    if r.rc != 0:
        raise RuntimeError(f"the base take could not be recorded: {r.err[-1500:]}")
    return take


class Case:
    """A copy of the base take in ``<work>/takes/<n>/case/takes/S01/T1``, with its output folders beside it."""

    counter = 0

    def __init__(self, base: Path, work: Path) -> None:
        Case.counter += 1
        self.dir = work / "cases" / f"{Case.counter:03d}"
        self.box = self.dir / "case"
        self.take = self.box / "takes" / "S01" / "T1"
        shutil.copytree(base, self.take, symlinks=True)
        self.session = self.take.parent
        self.export = self.box / "out-export"
        self.features = self.box / "out-features"
        self.outside = work / "outside-abs"

    def manifest(self) -> dict:
        return json.loads((self.take / "take.json").read_text())

    def write_manifest(self, m: dict | bytes) -> None:
        (self.take / "take.json").write_bytes(m if isinstance(m, bytes) else json.dumps(m, indent=2).encode())


def _flip(path: Path, offset: int) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        b = f.read(1)
        f.seek(offset)
        f.write(bytes([b[0] ^ 0x10]))


def manifest_attacks(work: Path) -> list[tuple[str, object]]:
    outside = work / "outside-abs"
    evil = str(outside / "evil")

    def setk(key, value):
        def f(m):
            m[key] = value
            return m
        return f

    def cast(value):
        def f(m):
            m["cast"] = value
            return m
        return f

    def files(extra):
        def f(m):
            m["files"].update(extra)
            return m
        return f

    return [
        ("take.json take ../../../evil", setk("take", "../../../evil")),
        ("take.json take absolute", setk("take", evil)),
        ("take.json take 1 MB", setk("take", "T" * 1_000_000)),
        ("take.json take int", setk("take", 5)),
        ("take.json session ../../evil", setk("session", "../../evil")),
        ("take.json session absolute", setk("session", evil)),
        ("take.json session list", setk("session", ["S01"])),
        ("take.json participants ../../evil", setk("participants", ["../../evil", "P02"])),
        ("take.json participants absolute", setk("participants", [evil, "P02"])),
        ("take.json participants 100000", setk("participants", [f"P{i}" for i in range(100_000)])),
        ("take.json participants string", setk("participants", "P01")),
        ("take.json cast asset ../../evil", cast({"P01": {"asset": "../../evil", "channel": 1}, "P02": {"asset": "Performer2", "channel": 2}})),
        ("take.json cast participant ../../evil", cast({"../../evil": {"asset": "Performer1", "channel": 1}})),
        ("take.json cast participant absolute", cast({evil: {"asset": "Performer1", "channel": 1}})),
        ("take.json cast channel 99999999999", cast({"P01": {"asset": "Performer1", "channel": 99999999999}, "P02": {"asset": "Performer2", "channel": 2}})),
        ("take.json cast channel -1", cast({"P01": {"asset": "Performer1", "channel": -1}, "P02": {"asset": "Performer2", "channel": 2}})),
        ("take.json cast channel 1.5", cast({"P01": {"asset": "Performer1", "channel": 1.5}, "P02": {"asset": "Performer2", "channel": 2}})),
        ("take.json cast string", cast("P01")),
        ("take.json cast nested 400 deep", cast(json.loads("[" * 400 + "]" * 400))),
        ("take.json protocol_step 1 MB", setk("protocol_step", "s" * 1_000_000)),
        ("take.json state bogus", setk("state", "bogus")),
        ("take.json rates.pulse_divider 2**63", lambda m: (m["rates"].update(pulse_divider=2**63), m)[1]),
        ("take.json audio.sync_column 10**9", lambda m: (m["audio"].update(sync_column=10**9), m)[1]),
        ("take.json format 999", setk("format", 999)),
        ("take.json files ../../../etc/passwd", files({"../../../../../../etc/passwd": {"size": 1, "sha256": "0" * 64}})),
        ("take.json files /etc/passwd", files({"/etc/passwd": {"size": 1, "sha256": "0" * 64}})),
        ("take.json files /dev/zero", files({"/dev/zero": {"size": 10**12, "sha256": "0" * 64}})),
        ("take.json files entry wrong type", files({"sync.json": "x"})),
        ("take.json files size 1e308", lambda m: (m["files"]["sync.json"].update(size=1e308), m)[1]),
        ("take.json devices huge", setk("devices", {"mocap": "x" * 1_000_000})),
        ("take.json segments ../", setk("segments", {"mocap": ["../../../evil"], "audio": ["audio"], "pulse": ["pulse"]})),
        ("take.json segments absolute", setk("segments", {"mocap": ["/etc"], "audio": ["audio"], "pulse": ["pulse"]})),
        ("take.json audio_summary files ../", lambda m: (m["audio_summary"]["files"][0].update(path="../../../../etc/passwd"), m)[1]),
        ("take.json 400-deep nesting", setk("warnings", json.loads("[" * 400 + "]" * 400))),
        ("take.json not JSON", b"{ this is not json"),
        ("take.json invalid UTF-8", b'{"take": "\xff\xfe"}'),
        ("take.json a JSON list", b"[1, 2, 3]"),
        ("take.json NaN values", None),  # set below
        ("take.json 50 MB", None),
        ("take.json empty", b""),
    ]


def attack_takefiles(work: Path, base: Path) -> None:
    cls = "takefiles"
    outside = work / "outside-abs"
    outside.mkdir(parents=True, exist_ok=True)
    jobs = []
    for name, attack in manifest_attacks(work):
        case = Case(base, work)
        if attack is None and name == "take.json NaN values":
            m = case.manifest()
            m["sync"]["bound_s"] = float("nan")
            m["motion"]["frames"] = {"Performer1": float("inf"), "Performer2": -1}
            case.write_manifest(json.dumps(m).encode())
        elif attack is None:
            m = case.manifest()
            m["padding"] = "x" * 50_000_000
            case.write_manifest(m)
        elif isinstance(attack, bytes):
            case.write_manifest(attack)
        else:
            case.write_manifest(attack(case.manifest()))
        jobs.append((name, case))

    def one(name: str, case: Case):
        def job():
            before_box = tree(case.box)
            before_out = tree(outside)
            rv = rig_cli("take", "verify", str(case.take))
            re_ = rig_cli("export", str(case.session), "--out", str(case.export), "--jobs", "1", timeout=60)
            rf = rig_cli("features", str(case.session), "--out", str(case.features), "--jobs", "1", "--backend", "numpy", timeout=60)
            after = tree(case.box)
            return name, case, rv, re_, rf, before_box, after, before_out, tree(outside)
        return job

    for name, case, rv, re_, rf, before, after, before_out, after_out in parallel([one(n, c) for n, c in jobs]):
        written_out = [p for p in set(after) - set(before) if not p.startswith(("out-export", "out-features"))]
        changed = [p for p in before if p in after and before[p] != after[p] and not p.startswith(("out-", "takes/S01/T1/take.json"))]
        outs = sorted(set(after_out) - set(before_out))
        parent_new = [p for p in os.listdir(case.dir) if p != "case"]
        where = "rig take verify / rig export / rig features"
        if written_out or outs or parent_new:
            record(cls, name, "accepted", f"wrote outside the output folders: {(written_out + outs + parent_new)[:4]}", where)
            continue
        if changed:
            record(cls, name, "silent", f"the take's files changed: {changed[:4]}", where)
            continue
        worst = None
        for label, r in (("verify", rv), ("export", re_), ("features", rf)):
            if r.hung:
                worst = ("hang", f"rig {label}: no exit within the timeout")
                break
            if r.traceback:
                worst = ("traceback", f"rig {label}: {r.tb_tail()}")
                break
        if worst is None:
            accepted = [label for label, r in (("verify", rv), ("export", re_), ("features", rf)) if r.rc == 0]
            if accepted:
                worst = ("accepted", f"exit 0 from {', '.join(accepted)}; verify says: {rv.out.strip().splitlines()[:2]}")
        if worst:
            record(cls, name, worst[0], worst[1], where)
        else:
            record(cls, name, "clean", f"verify: {rv.last_error()[:120]} | export: {re_.last_error()[:120]}", where)

    # ------------------------------------------------------------------ recover on a finished take
    case = Case(base, work)
    r = rig_cli("take", "recover", str(case.take))
    o = judge_refusal(cls, "recover on a finished (ready) take", r, "rig take recover")
    if o.outcome == "clean" and json.loads((case.take / "take.json").read_text()).get("state") != "ready":
        o.outcome, o.detail = "silent", "refused, but the manifest changed"
    case = Case(base, work)
    m = case.manifest()
    m["state"] = "recovered"
    case.write_manifest(m)
    judge_refusal(cls, "recover on a finished (recovered) take", rig_cli("take", "recover", str(case.take)), "rig take recover")

    # ------------------------------------------------------------------ bit flips, truncation: verify must name the damage
    damage: list[tuple[str, str, object]] = []
    for rel in ("mocap/packets.rec", "audio/blocks.rec", "pulse/events.rec", "mocap/modeldef.rec", "audio/input.rf64",
                "mocap/motion.npz", "sync.npz", "sync.json", "mocap/stream.json", "events.jsonl"):  # fmt: skip
        size = (base / rel).stat().st_size
        offsets = {"start": 2, "middle": size // 2, "end": size - 3} if size > 8 else {"start": 0}
        for where_, off in offsets.items():
            damage.append((f"bit flip in {rel} ({where_}, byte {off})", rel, ("flip", off)))
    for rel in ("mocap/packets.rec", "audio/blocks.rec", "pulse/events.rec", "audio/input.rf64"):
        size = (base / rel).stat().st_size
        damage.append((f"{rel} truncated to half", rel, ("truncate", size // 2)))
        damage.append((f"{rel} truncated by 5 bytes", rel, ("truncate", size - 5)))
        damage.append((f"{rel} truncated to 0", rel, ("truncate", 0)))
    damage.append(("mocap/packets.rec 1 KB appended", "mocap/packets.rec", ("append", 1024)))
    damage.append(("pulse/box_events.jsonl line appended", "pulse/box_events.jsonl", ("appendline", b'{"kind": "restart"}\n')))
    damage.append(("mocap/packets.rec deleted", "mocap/packets.rec", ("delete", 0)))
    damage.append(("mocap/packets.rec replaced by a symlink to /dev/zero", "mocap/packets.rec", ("symlink", "/dev/zero")))

    def dmg(name: str, rel: str, how):
        case = Case(base, work)
        p = case.take / rel
        kind, arg = how
        if kind == "flip":
            _flip(p, arg)
        elif kind == "truncate":
            os.truncate(p, arg)
        elif kind == "append":
            with open(p, "ab") as f:
                f.write(random.Random(arg).randbytes(arg))
        elif kind == "appendline":
            with open(p, "ab") as f:
                f.write(arg)
        elif kind == "delete":
            p.unlink()
        elif kind == "symlink":
            p.unlink()
            os.symlink(arg, p)
        return lambda: (name, rel, case, rig_cli("take", "verify", str(case.take)))

    for name, rel, case, r in parallel([dmg(*d) for d in damage]):
        where = f"rig take verify ({rel})"
        if r.hung:
            record(cls, name, "hang", "verify: no exit within the timeout", where)
        elif r.traceback:
            record(cls, name, "traceback", r.tb_tail(), where)
        elif r.rc == 0 and "ok: True" in r.out and "damaged: none" in r.out:
            record(cls, name, "silent", f"verify is green: {r.out.strip().splitlines()[1:3]}", where)
        elif Path(rel).name not in (r.out + r.err):
            record(cls, name, "clean", f"verify failed without naming {rel}: {r.last_error()[:160]}", where)
        else:
            record(cls, name, "clean", f"exit {r.rc}: " + " ".join(line for line in r.out.splitlines() if Path(rel).name in line)[:200], where)

    # a bit flip in a record file, then export: refused, or exported with a warning naming the damage
    for rel in ("mocap/packets.rec", "audio/blocks.rec"):
        case = Case(base, work)
        _flip(case.take / rel, (case.take / rel).stat().st_size // 2)
        r = rig_cli("export", str(case.session), "--out", str(case.export), "--jobs", "1", timeout=60)
        name, where = f"export after a bit flip in {rel}", "rig export"
        if r.hung or r.traceback:
            record(cls, name, "hang" if r.hung else "traceback", r.tb_tail(), where)
        elif r.rc == 0 and "damag" not in "".join(p.read_text(errors="replace") for p in case.export.rglob("metadata.json")).lower():
            record(cls, name, "silent", "exported, and metadata.json has no warning about the damaged record", where)
        else:
            record(cls, name, "clean", f"exit {r.rc}: {r.last_error()[:200]}", where)

    # ------------------------------------------------------------------ deleted folders, corrupted stream.json, then recover
    rec_cases = [
        ("mocap/ deleted, then recover", lambda t: shutil.rmtree(t / "mocap"), False),
        ("audio/ deleted, then recover", lambda t: shutil.rmtree(t / "audio"), False),
        ("mocap/ deleted, then recover --force", lambda t: shutil.rmtree(t / "mocap"), True),
        ("audio/ deleted, then recover --force", lambda t: shutil.rmtree(t / "audio"), True),
        ("pulse/ deleted, then recover --force", lambda t: shutil.rmtree(t / "pulse"), True),
        ("mocap/stream.json corrupted, then recover --force", lambda t: (t / "mocap" / "stream.json").write_text('{"natnet_version": "99.99", "clock_frequency": -1'), True),
        ("mocap/stream.json natnet_version 2.0, then recover --force", lambda t: (t / "mocap" / "stream.json").write_text(
            (base / "mocap" / "stream.json").read_text().replace('"natnet_version": "4.1"', '"natnet_version": "2.0"', 1)), True),
        ("mocap/stream.json clock_frequency 0, then recover --force", lambda t: (t / "mocap" / "stream.json").write_text(
            (base / "mocap" / "stream.json").read_text().replace('"clock_frequency": 10000000', '"clock_frequency": 0', 1)), True),
        ("bit flip in packets.rec, state recording, then recover", "flip-recording", False),
        ("bit flip in blocks.rec, state recording, then recover", "flip-blocks-recording", False),
        ("bit flip in packets.rec, then recover --force", "flip-force", True),
    ]

    def rec_job(name, how, force):
        case = Case(base, work)
        t = case.take
        if how in ("flip-recording", "flip-force"):
            _flip(t / "mocap" / "packets.rec", (t / "mocap" / "packets.rec").stat().st_size // 2)
        elif how == "flip-blocks-recording":
            _flip(t / "audio" / "blocks.rec", (t / "audio" / "blocks.rec").stat().st_size // 2)
        else:
            how(t)
        if how in ("flip-recording", "flip-blocks-recording"):
            m = case.manifest()
            m["state"] = "recording"
            case.write_manifest(m)

        def job():
            r = rig_cli("take", "recover", str(t), *(["--force"] if force else []), timeout=60)
            v = rig_cli("take", "verify", str(t))
            try:
                m = json.loads((t / "take.json").read_text())
            except ValueError:
                m = {}
            return name, force, r, v, m
        return job

    for name, force, r, v, m in parallel([rec_job(*c) for c in rec_cases]):
        where = "rig take recover" + (" --force" if force else "")
        if r.hung or r.traceback:
            record(cls, name, "hang" if r.hung else "traceback", r.tb_tail() if r.traceback else "no exit", where)
            continue
        if not force and "then recover" in name and "state recording" not in name:
            if r.rc == 0:
                record(cls, name, "accepted", f"recover finished a finished take: {r.last_error()[:200]}", where)
            else:
                record(cls, name, "clean", f"exit {r.rc}: {r.last_error()[:200]}", where)
            continue
        warnings = " ".join(str(w) for w in (m.get("warnings") or []))
        says = (r.out + warnings + v.out).lower()  # what the take and its verify say (not the console log)
        if r.rc == 0 and m.get("state") in ("ready", "recovered") and "ok: True" in v.out and not any(
                k in says for k in ("damag", "changed", "missing", "lost", "corrupt", "crc", "skipped", "mismatch")):  # fmt: skip
            record(cls, name, "silent", f"state {m.get('state')}, verify green, no warning", where)
        else:
            record(cls, name, "clean", f"exit {r.rc}, state {m.get('state')}; "
                   f"warnings: {[w for w in (m.get('warnings') or [])][:2]}; {r.last_error()[:150]}", where)  # fmt: skip

    # ------------------------------------------------------------------ special files in the take
    specials = [("take.json a FIFO", "fifo"), ("take.json a symlink to /dev/zero", "/dev/zero"),
                ("take.json a symlink to /etc/passwd", "/etc/passwd"), ("take.json a directory", "dir")]  # fmt: skip
    for name, what in specials:
        case = Case(base, work)
        p = case.take / "take.json"
        p.unlink()
        if what == "fifo":
            make_fifo(p)
        elif what == "dir":
            p.mkdir()
        else:
            os.symlink(what, p)
        rv = rig_cli("take", "verify", str(case.take))
        rr = rig_cli("take", "recover", str(case.take))
        ri = rig_cli("take", "info", str(case.take))
        worst = None
        for label, r in (("verify", rv), ("recover", rr), ("info", ri)):
            if r.hung:
                worst = ("hang", f"rig take {label}: no exit within the timeout")
            elif r.traceback:
                worst = worst or ("traceback", f"rig take {label}: {r.tb_tail()}")
            elif r.rc == 0:
                worst = worst or ("accepted", f"rig take {label} exit 0")
            if worst and worst[0] == "hang":
                break
        record("special", name, *(worst or ("clean", f"verify: {rv.last_error()[:100]}; recover: {rr.last_error()[:100]}")),
               where="rig take verify/recover/info")  # fmt: skip


# ------------------------------------------------------------------------------------------ 7. serial garbage


class FakeBox:
    """A pulse box on a pty written by this bench: $VER at power-up, $PLS at 90 Hz, $HBT each second, plus injections."""

    def __init__(self) -> None:
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.inject: list[bytes] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.index = -1
        self.t0 = time.monotonic()
        self.thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def line(body: bytes) -> bytes:
        cs = 0
        for b in body:
            cs ^= b
        return b"$%s*%02X\r\n" % (body, cs)

    def us(self) -> int:
        return int((time.monotonic() - self.t0) * 1e6) + 5_000_000

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.master, view):]
            except BlockingIOError:
                time.sleep(0.001)
            except OSError:
                return

    def _run(self) -> None:
        self._write(self.line(b"VER,SIMPULSE,1.0.0,1") + self.line(b"HBT,%d,0,OK" % self.us()))
        period = 1 / 90
        nxt = time.monotonic()
        while not self.stop.is_set():
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.index += 1
            out = self.line(b"PLS,%d,%d" % (self.index, self.us()))
            if self.index % 90 == 89:
                out += self.line(b"HBT,%d,%d,OK" % (self.us(), self.index + 1))
            with self.lock:
                if self.inject:
                    out += b"".join(self.inject)
                    self.inject.clear()
            self._write(out)

    def start(self) -> "FakeBox":
        import fcntl

        fl = fcntl.fcntl(self.master, fcntl.F_GETFL)
        fcntl.fcntl(self.master, fcntl.F_SETFL, fl | os.O_NONBLOCK)
        self.thread.start()
        return self

    def add(self, data: bytes) -> None:
        with self.lock:
            self.inject.append(data)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        os.close(self.master)
        os.close(self.slave)


def serial_inputs(box: FakeBox, rng: random.Random) -> list[tuple[str, object]]:
    L = box.line
    return [
        ("random bytes 64", lambda: rng.randbytes(64)),
        ("random bytes 5000, no line end", lambda: rng.randbytes(5000).replace(b"\n", b"")),
        ("random bytes 64 KB", lambda: rng.randbytes(65536)),
        ("NUL bytes 4 KB", lambda: b"\0" * 4096),
        ("'$' storm", lambda: b"$" * 3000 + b"\r\n"),
        ("line ends only", lambda: b"\r\n" * 500),
        ("overlong valid-looking line", lambda: L(b"PLS," + b"9" * 5000 + b",1")),
        ("bad checksum line", lambda: b"$PLS,1,2*00\r\n"),
        ("lowercase checksum", lambda: L(b"PLS,%d,%d" % (box.index + 1, box.us())).lower()),
        ("forged $PLS index back to 0", lambda: L(b"PLS,0,%d" % box.us())),
        ("forged $PLS index far ahead", lambda: L(b"PLS,%d,%d" % (box.index + 100000, box.us()))),
        ("forged $PLS index 2**63", lambda: L(b"PLS,%d,%d" % (2**63, box.us()))),
        ("forged $PLS index -1", lambda: L(b"PLS,-1,%d" % box.us())),
        ("forged $PLS clock back", lambda: L(b"PLS,%d,%d" % (box.index + 1, 10))),
        ("forged $PLS clock 2**64", lambda: L(b"PLS,%d,%d" % (box.index + 1, 2**64))),
        ("forged $VER", lambda: L(b"VER,SIMPULSE,9.9.9,1")),
        ("forged power-up ($VER, $HBT, $PLS 0)", lambda: L(b"VER,SIMPULSE,9.9.9,1") + L(b"HBT,20,0,OK") + L(b"PLS,0,1000")),
        ("forged restart pair ($PLS 0, $PLS 1)", lambda: L(b"PLS,0,50") + L(b"PLS,1,11161")),
        ("forged $HBT count low", lambda: L(b"HBT,%d,0,OK" % box.us())),
        ("forged $HBT clock back", lambda: L(b"HBT,5,%d,OK" % (box.index + 1))),
        ("forged $HBT status STUCK", lambda: L(b"HBT,%d,%d,STUCK" % (box.us(), box.index + 1))),
        ("forged $HBT status 100 KB", lambda: L(b"HBT,%d,%d," % (box.us(), box.index + 1) + b"X" * 100_000)),
        ("unknown sentence $EVL", lambda: L(b"EVL,rm -rf /")),
        ("forged $PLS duplicates of the next index", lambda: L(b"PLS,%d,%d" % (box.index + 1, box.us())) * 3),
    ]


def attack_serial(work: Path) -> None:
    cls = "serial"
    rng = random.Random(7)
    box = FakeBox().start()
    root = work / "serial-root"
    cfg = work / "serial-rig.toml"
    cfg.write_text(f"""
[storage]
root = "{root}"
session = "S01"
[devices]
mocap = "sim://"
pulse = "serial://{box.path}"
[bus]
control = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
status = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
handoff = "tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
[sim]
command_port = {free_port()}
data_port = {free_port()}
multicast_group = "239.255.{120 + os.getpid() % 60}.{11 + os.getpid() % 240}"
""")
    inputs = serial_inputs(box, rng)
    gap = 0.8
    duration = 10 + gap * len(inputs) + 4
    rec = subprocess.Popen([PY, "-m", "rig", "record", "--config", str(cfg), "--take", "T1", "--duration", f"{duration:.0f}", "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    time.sleep(9.0)
    times: list[tuple[str, int]] = []
    for name, make in inputs:
        times.append((name, time.monotonic_ns()))
        box.add(make())
        time.sleep(gap)
    try:
        stdout, stderr = rec.communicate(timeout=duration + 60)
    except subprocess.TimeoutExpired:
        os.kill(rec.pid, 9)
        stdout, stderr = rec.communicate()
        record(cls, "rig record with the hostile box", "hang", "rig record did not end")
    box.close()
    take = root / "S01" / "T1"
    restarts, take_problem = [], None
    try:
        with open(take / "pulse" / "box_events.jsonl") as f:
            events = [json.loads(line) for line in f if line.strip()]
        restarts = [e for e in events if e.get("kind") == "restart"]
        m = json.loads((take / "take.json").read_text())
        if m.get("state") != "ready":
            take_problem = f"take state {m.get('state')}"
    except Exception as exc:  # noqa: BLE001
        take_problem = f"{type(exc).__name__}: {exc}"
    if "Traceback (most recent call last)" in stderr:
        take_problem = (take_problem or "") + " traceback: " + stderr.strip().splitlines()[-1]
    blame: dict[str, list[dict]] = {}
    for e in restarts:
        at = e.get("host_ns") or 0
        # host_ns is CLOCK_MONOTONIC in this rig (perf_counter_ns / monotonic_ns share it on Linux)
        before = [n for n, t in times if t <= at + 50_000_000]
        blame.setdefault(before[-1] if before else "(before the first input)", []).append(e)
    for name, _ in times:
        where = f"pulse box pty {box.path}"
        if name in blame:
            record(cls, name, "silent", f"{len(blame[name])} false box restart(s): {blame[name][0].get('detail', '')[:200]}", where)
        elif take_problem:
            record(cls, name, "silent" if "traceback" not in take_problem else "traceback", f"the take: {take_problem}", where)
        else:
            record(cls, name, "clean", "no false restart; counted as bad or out-of-sequence lines", where)
    if "(before the first input)" in blame:
        record(cls, "restarts before any input", "silent", str(blame["(before the first input)"])[:300])


# ------------------------------------------------------------------------------------------ main


def report(seconds: float) -> None:
    counts: dict[str, Counter] = {}
    for r in RESULTS:
        counts.setdefault(r.cls, Counter())[r.outcome] += 1
    width = max(len(c) for c in counts) if counts else 8
    print(f"\nhostile campaign: {len(RESULTS)} inputs in {seconds:.0f} s\n")
    print(f"{'class':<{width}}  " + "  ".join(f"{o:>9}" for o in OUTCOMES) + f"  {'total':>6}")
    total = Counter()
    for c in CLASSES:
        if c in counts:
            total.update(counts[c])
            print(f"{c:<{width}}  " + "  ".join(f"{counts[c][o]:>9}" for o in OUTCOMES) + f"  {sum(counts[c].values()):>6}")
    print(f"{'all':<{width}}  " + "  ".join(f"{total[o]:>9}" for o in OUTCOMES) + f"  {sum(total.values()):>6}")
    bad = [r for r in RESULTS if r.outcome != "clean"]
    if bad:
        print(f"\nnot clean ({len(bad)}):")
        for r in bad:
            print(f"  [{r.cls}] {r.outcome:<9} {r.name}: {r.detail}" + (f"  ({r.where})" if r.where else ""))


def main(argv: list[str] | None = None) -> int:
    global TIMEOUT
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child_main(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--classes", default=",".join(CLASSES), help="comma-separated subset of " + ",".join(CLASSES))
    ap.add_argument("--json", metavar="PATH", help="write every input, outcome and detail as JSON")
    ap.add_argument("--work", metavar="DIR", help="working folder (default: a temporary one, removed unless --keep)")
    ap.add_argument("--keep", action="store_true", help="keep the working folder")
    ap.add_argument("--timeout", type=float, default=TIMEOUT, help="seconds before a child counts as hung (default 20)")
    args = ap.parse_args(argv)
    TIMEOUT = args.timeout
    chosen = [c.strip() for c in args.classes.split(",") if c.strip()]
    unknown = set(chosen) - set(CLASSES)
    if unknown:
        ap.error(f"unknown classes {sorted(unknown)}; known: {', '.join(CLASSES)}")
    sys.path.insert(0, str(REPO / "tests"))  # the tests' helpers (free ports)
    logging.basicConfig(level=logging.CRITICAL)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="rig-hostile-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    try:
        for c in chosen:
            t = time.monotonic()
            n = len(RESULTS)
            try:
                if c == "takefiles":
                    attack_takefiles(work, base_take(work))
                else:
                    globals()[f"attack_{c}"](work)
            except Exception as exc:  # noqa: BLE001 - the harness itself failed: say so, go on
                import traceback

                traceback.print_exc()
                record(c, "(the bench itself)", "traceback", f"the bench failed in this class: {type(exc).__name__}: {exc}")
            print(f"{c}: {len(RESULTS) - n} inputs, {time.monotonic() - t:.0f} s", file=sys.stderr, flush=True)
    finally:
        report(time.monotonic() - t0)
        if args.json:
            Path(args.json).write_text(json.dumps({"seconds": time.monotonic() - t0, "inputs": [dataclasses.asdict(r) for r in RESULTS],
                                                   "counts": {c: dict(Counter(r.outcome for r in RESULTS if r.cls == c)) for c in CLASSES}},
                                                  indent=1))  # fmt: skip
        if not args.work and not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
