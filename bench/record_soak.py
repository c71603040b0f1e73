"""Recording soak on the simulated rig: loss, audio overflows, memory, CPU, finalize time.

    python bench/record_soak.py [--minutes 10] [--fps 360] [--cpu90-minutes 1] [--finalize-minutes 20]
                                [--skip-soak] [--skip-finalize] [--root DIR] [--json PATH] [--keep]

Three phases (the issue's performance clause):

1. **CPU at 90 fps** (``--cpu90-minutes``): the simulated rig (``sim://`` mocap, audio through
   a real JACK server, pulse box on a pty; free ports, a unique multicast group and JACK server
   name) and an in-process :class:`rig.coordinator.Coordinator`, as ``rig record`` runs them;
   one take. The mocap recorder process's CPU (utime+stime from ``/proc/PID/stat`` over wall
   time, % of one core) is measured over the take, the first 5 s left out.
2. **Soak at** ``--fps`` (``--minutes``): the same, one take; every 5 s each recorder's RSS
   (``VmRSS``) and CPU. Before the stop: the kernel's drop counter of the mocap recorder's
   UDP sockets (their inodes from ``/proc/PID/fd``, matched in ``/proc/PID/net/udp``) and its
   status; after: the manifest (frames, audio overflows, sync verdict), the mocap recorder's
   ``stop_take`` summary (captured by wrapping the supervisor's ``request``: the supervisor
   itself discards the reply) and the frame numbers actually on disk.
3. **Finalize of a 20-minute take** (``--finalize-minutes``): a realistic take written without
   real time (real two-performer NatNet 4.1 frames at 90 fps through
   :class:`rig.recorders.mocap.MocapWriter`, host times from :mod:`rig.sim.synthetic` with
   network jitter; 3-channel 48 kHz PCM_24 RF64 with the sync pulse channel from
   :class:`rig.sim.headsets.HeadsetSignal` plus the block log exactly as
   :mod:`rig.audio.capture` writes it; the pulse box log through :mod:`rig.pulse.log`; the
   manifest through :func:`rig.take.lifecycle.create_take`). Generated once and cached under
   ``--root``. Then :func:`rig.take.finalize` is timed, and its parts one by one.

Loss accounting ("frames lost by the recorder" = datagrams that reached its socket but are
not on disk)::

    missing on disk = Motive/network side + kernel socket drops + client queue overflows + lost in the recorder
    lost by the recorder = missing on disk - Motive/network side
                         = frame numbers missing on disk between the first and the last frame written
                           - (client_dropped_frames - kernel socket drops during the take)

``client_dropped_frames`` (the client's frame-number gaps, from the ``stop_take`` summary) holds
everything that never reached the client: the kernel's socket drops (``/proc/net/udp``
"drops", delta over the take) and what Motive or the network lost; the sim's network faults
are off, so that Motive side should be 0. The counter view of the same thing, kernel drops +
queue overflows + (client frames - frames written), is printed too but is not exact: the
summary reads the client's counters when the recorder thread closes the take, and frames the
client received after the stop time while the recorder thread was catching up are counted by
the client but (rightly) not written. So the counter view over-counts by the recorder thread's
lag at the stop (a few frames at 360 fps); the frame numbers on disk do not.

Every figure is printed as ``name: value (target ...)``, then a PASS/FAIL table. The exit
status is 0 unless the bench itself fails (a bench reports, tests assert).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import multiprocessing
import os
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's rig, not an installed one

TARGETS = {
    "frames_lost_by_recorder": 0,
    "audio_overflows": 0,
    "rss_growth_mb": 10.0,
    "mocap_cpu_90fps_pct": 5.0,
    "mocap_cpu_360fps_pct": 15.0,
    "finalize_20min_s": 10.0,
}
SAMPLE_EVERY_S = 5.0
CPU_SKIP_S = 5.0  # start-up of the take (model definitions, first flushes) is left out of the CPU figure
RSS_BASELINE_S = 60.0  # "flat after the first minute"
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
GEN_VERSION = 1  # bump when the generated finalize take changes, so the cache is rebuilt


# ---------------------------------------------------------------------------- /proc


def cpu_seconds(pid: int) -> float:
    return cpu_seconds_of(f"/proc/{pid}/stat")


def rss_bytes(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def socket_inodes(pid: int) -> set[int]:
    out = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def udp_sockets(pid: int) -> list[dict]:
    """The UDP sockets of ``pid``: local address, rx queue bytes and the kernel's drop counter."""
    inodes = socket_inodes(pid)
    out = []
    for table in ("udp", "udp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) < 13 or int(f[9]) not in inodes:
                continue
            address = f[1]
            if table == "udp":
                ip, port = address.split(":")
                address = f"{socket.inet_ntoa(bytes.fromhex(ip)[::-1])}:{int(port, 16)}"
            out.append({"local": address, "inode": int(f[9]), "rx_queue": int(f[4].split(":")[1], 16), "drops": int(f[12])})
    return out


def udp_drops(pid: int) -> int:
    return sum(s["drops"] for s in udp_sockets(pid))


class CpuTimeline:
    """Every second, the CPU seconds of every process of the rig (and of this process's threads).

    ``processes``: name → pid (changed with :meth:`watch`); this process is split into its threads
    (the simulated Motive, the headsets' JACK client and its render thread, the coordinator ...),
    named by their Python thread names. Rows are ``(perf_counter_ns, {name: cpu_s})``.
    """

    def __init__(self, processes: dict[str, int], every_s: float = 1.0) -> None:
        import threading

        self.processes = dict(processes)
        self.every_s = every_s
        self.rows: list[tuple[int, dict[str, float]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cpu-timeline", daemon=True)

    def start(self) -> CpuTimeline:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def watch(self, name: str, pid: int) -> None:
        self.processes[name] = pid

    def _sample(self) -> dict[str, float]:
        import threading

        row: dict[str, float] = {}
        for name, pid in list(self.processes.items()):
            try:
                row[name] = cpu_seconds(pid)
            except (OSError, IndexError, ValueError):
                pass
        names = {t.native_id: t.name for t in threading.enumerate()}
        me = os.getpid()
        for tid in os.listdir(f"/proc/{me}/task"):
            try:
                cpu = cpu_seconds_of(f"/proc/{me}/task/{tid}/stat")
            except (OSError, IndexError, ValueError):
                continue
            name = names.get(int(tid), "other threads")
            key = f"bench:{name}"
            row[key] = row.get(key, 0.0) + cpu
        return row

    def _run(self) -> None:
        while not self._stop.is_set():
            self.rows.append((time.perf_counter_ns(), self._sample()))
            self._stop.wait(self.every_s)

    def around(self, at_ns: int, before_s: float = 5.0, after_s: float = 2.0) -> list[dict]:
        """CPU % of one core, per name, per interval from ``before_s`` before ``at_ns`` to ``after_s`` after."""
        out = []
        for (t0, a), (t1, b) in zip(self.rows, self.rows[1:]):
            if t1 < at_ns - before_s * 1e9 or t0 > at_ns + after_s * 1e9:
                continue
            dt = (t1 - t0) / 1e9
            pct = {n: round(100.0 * (b[n] - a[n]) / dt, 1) for n in b if n in a and b[n] - a[n] > 0.005 * dt}
            out.append({"t_s": round((t0 - at_ns) / 1e9, 2), "cpu_pct": pct})
        return out

    def busiest(self, top: int = 8) -> dict[str, float]:
        """Mean CPU % per name over the whole timeline, the ``top`` busiest."""
        if len(self.rows) < 2:
            return {}
        (t0, a), (t1, b) = self.rows[0], self.rows[-1]
        dt = (t1 - t0) / 1e9
        pct = {n: 100.0 * (b[n] - a[n]) / dt for n in b if n in a}
        return dict(sorted(((n, round(v, 2)) for n, v in pct.items()), key=lambda kv: -kv[1])[:top])


class GcPauses:
    """Every garbage collection of this process (the simulated rig's): generation, start, length.

    A collection holds the GIL for its whole length, so the headsets' JACK callback in this
    process waits for it; a long one is a late cycle (a JACK xrun) for every client.
    """

    def __init__(self) -> None:
        self.rows: list[tuple[int, int, int]] = []  # (generation, start perf_counter_ns, ns)
        self._start = 0

    def __enter__(self) -> GcPauses:
        import gc

        gc.callbacks.append(self._callback)
        return self

    def __exit__(self, *exc) -> None:
        import gc

        gc.callbacks.remove(self._callback)

    def _callback(self, phase: str, info: dict) -> None:
        now = time.perf_counter_ns()
        if phase == "start":
            self._start = now
        elif self._start:
            self.rows.append((int(info.get("generation", -1)), self._start, now - self._start))

    def summary(self) -> dict:
        out = {}
        for gen in (0, 1, 2):
            ns = [d for g, _, d in self.rows if g == gen]
            if ns:
                out[f"gen{gen}"] = {"count": len(ns), "max_ms": round(max(ns) / 1e6, 2), "total_s": round(sum(ns) / 1e9, 2)}
        return out

    def near(self, at_ns: int, before_s: float = 1.0) -> list[dict]:
        return [{"gen": g, "t_s": round((t - at_ns) / 1e9, 3), "ms": round(d / 1e6, 2)}
                for g, t, d in self.rows if at_ns - before_s * 1e9 <= t <= at_ns and d > 1e6]  # fmt: skip


def cpu_seconds_of(stat_path: str) -> float:
    with open(stat_path) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def audio_flags(take: Path) -> list[dict]:
    """The take's audio blocks with a PortAudio or ring flag: host time, stream sample, flags."""
    from rig.audio.blocklog import BLOCK_STRUCT, INPUT_OVERFLOW
    from rig.store.layout import BLOCK_LOG as BLOCK_LOG_NAME
    from rig.audio.ring import RING_OVERRUN
    from rig.store import RecordReader

    out = []
    for path in sorted(take.glob(f"audio*/**/{BLOCK_LOG_NAME}")):
        with RecordReader(path) as reader:
            for record in reader:
                row = np.frombuffer(record.payload, BLOCK_STRUCT)[0]
                if int(row["status"]) & (INPUT_OVERFLOW | RING_OVERRUN):
                    out.append({"host_ns": int(record.recv_ns), "first_sample": int(row["first_sample"]),
                                "status": int(row["status"]), "file": str(path.relative_to(take))})  # fmt: skip
    return out


def xrun_lines(output: str) -> list[str]:
    """jackd's reports of xruns and late clients."""
    keys = ("xrun", "not finished", "Process error", "timeout")
    return [line.strip() for line in output.splitlines() if any(k.lower() in line.lower() for k in keys)]


# ---------------------------------------------------------------------------- the live rig


@contextlib.contextmanager
def stderr_to(path: Path):
    """fd 2 into ``path`` (appending): the recorder processes inherit it, so their logs land there."""
    sys.stderr.flush()
    saved = os.dup(2)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 2)
    os.close(fd)
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rig_config(root: Path, fps: float, tag: str, faults: str = "", truth: Path | None = None):
    from rig.coordinator.config import parse_config

    text = f"""
[storage]
root = "{root}"
session = "soak"

[devices]
mocap = "sim://"
audio = "sim://"
pulse = "sim://"

[rates]
fps = {fps:g}
sample_rate = 48000
pulse_divider = 1

[sim]
natnet_version = "4.1"
audio = "jack"
jack_server = "rig-soak-{tag}"
seed = 0
faults = "{faults}"
""" + (f'truth = "{truth}"\n' if truth is not None else "")
    return parse_config(text, source="<record_soak>")


def disk_frames(packets: Path) -> dict:
    """Frame numbers of the frame datagrams in ``packets.rec``: count, span, missing, duplicates."""
    from rig.natnet.decode import frame_number_of
    from rig.store import RecordReader

    numbers = []
    with RecordReader(packets) as reader:
        for record in reader:
            n = frame_number_of(record.payload)
            if n is not None:
                numbers.append(n)
    if not numbers:
        return {"frames": 0, "first": None, "last": None, "missing": None, "duplicates": 0, "out_of_order": 0}
    a = np.asarray(numbers, np.int64)
    unique = np.unique(a)
    return {"frames": int(len(a)), "first": int(unique[0]), "last": int(unique[-1]),
            "missing": int(unique[-1] - unique[0] + 1 - len(unique)), "duplicates": int(len(a) - len(unique)),
            "out_of_order": int(np.count_nonzero(np.diff(a) < 0))}  # fmt: skip


def _request_or_error(request, name: str) -> dict:
    try:
        return request(name, "status")
    except Exception as exc:  # noqa: BLE001 - a bench reports
        return {"error": str(exc)}


def _sent(sim) -> int | None:
    """Frames the simulated Motive sent so far (None when it runs as its own process, as rig record runs it)."""
    motive = getattr(sim, "motive", None)
    return None if motive is None else motive.stats.frames


def record_live(root: Path, fps: float, seconds: float, label: str, *, keep: bool, with_parts: bool = False,
                faults: str = "") -> dict:  # fmt: skip
    """One take of ``seconds`` on the simulated rig at ``fps``; the figures of the take (and the judge's, from the truth)."""
    from rig.cli.simdevices import start_simulated_devices
    from rig.coordinator import Coordinator

    tag = f"{os.getpid()}-{label}"
    group = f"239.255.{80 + os.getpid() % 16}.{10 + (os.getpid() + int(fps)) % 240}"
    truth = root / f"truth-{label}-{time.strftime('%Y%m%d-%H%M%S')}"
    config = rig_config(root, fps, tag, faults, truth)
    print(f"[{label}] simulated rig at {fps:g} fps, two performers, 3-channel 48 kHz JACK audio, pulse box; "
          f"one take of {seconds:g} s", flush=True)  # fmt: skip
    sim, devices = start_simulated_devices(config, command_port=0, data_port=free_udp_port(), multicast_group=group)
    out: dict = {"fps": fps, "seconds": seconds}
    try:
        coordinator = Coordinator(config, devices=devices, control="tcp://127.0.0.1:*", status="tcp://127.0.0.1:*",
                                  min_free_bytes=0, recorder_log_level="WARNING").start()  # fmt: skip
        try:
            if not coordinator.wait_ready(30.0):
                raise RuntimeError(f"recorders did not come up: {coordinator.supervisor.status()}")
            sup = coordinator.supervisor
            replies: dict[str, dict] = {}
            original = sup.request

            def request(name, cmd, **kw):  # the supervisor drops stop_take's reply: keep it here
                reply = original(name, cmd, **kw)
                if cmd == "stop_take":
                    replies[name] = reply
                return reply

            sup.request = request
            time.sleep(2.0)  # the recorders stream for a moment before the take, as on a capture day
            pids = {name: rec.pid for name, rec in sup.recorders.items()}
            mocap_pid = pids["mocap"]
            jack_pid = getattr(getattr(sim, "jack_server", None), "pid", None)
            timeline = CpuTimeline({**pids, **({"jackd": jack_pid} if jack_pid else {})}).start()
            gc_pauses = GcPauses().__enter__()
            sockets_at_start = udp_sockets(mocap_pid)
            drops0 = sum(s["drops"] for s in sockets_at_start)
            motive0 = _sent(sim)
            take = coordinator.start_take(f"{label}-{time.strftime('%Y%m%d-%H%M%S')}", participants=("P01", "P02"))
            t0 = time.monotonic()
            t0_ns = time.perf_counter_ns()
            samples: list[dict] = []
            cpu_mark: dict[str, tuple[float, float]] = {}
            next_sample = 0.0
            last_print = 0.0
            while True:
                now = time.monotonic() - t0
                if coordinator.take is None:
                    out["stopped_early"] = coordinator.last_error
                    break
                if now >= next_sample:
                    row = {"t": round(now, 3)}
                    for name, rec in sup.recorders.items():
                        if rec.pid != pids[name]:
                            out.setdefault("pid_changed", []).append(name)
                            pids[name] = rec.pid
                            timeline.watch(name, rec.pid)
                        try:
                            row[name] = {"rss": rss_bytes(rec.pid), "cpu_s": cpu_seconds(rec.pid)}
                        except OSError:
                            row[name] = None
                    samples.append(row)
                    if now >= CPU_SKIP_S and not cpu_mark:
                        cpu_mark = {n: (now, row[n]["cpu_s"]) for n in sup.recorders if row.get(n)}
                    next_sample += SAMPLE_EVERY_S
                    if now - last_print >= 60.0 or not last_print:
                        st = (coordinator.status().get("recorders") or {}).get("mocap") or {}
                        print(f"[{label}] {now:6.0f} s  mocap fps {st.get('fps')} written {st.get('written')} "
                              f"rss " + " ".join(f"{n} {row[n]['rss'] / 1e6:.1f} MB" for n in sup.recorders if row.get(n)),
                              flush=True)  # fmt: skip
                        last_print = now or 1e-9
                if now >= seconds:
                    break
                time.sleep(min(0.2, max(0.0, next_sample - now), max(0.0, seconds - now)))
            end = time.monotonic() - t0
            final = {"t": round(end, 3)}
            for name, rec in sup.recorders.items():
                try:
                    final[name] = {"rss": rss_bytes(rec.pid), "cpu_s": cpu_seconds(rec.pid)}
                except OSError:
                    final[name] = None
            samples.append(final)
            sockets_at_stop = udp_sockets(mocap_pid)
            drops1 = sum(s["drops"] for s in sockets_at_stop)
            try:
                status = original("mocap", "status")
            except Exception as exc:  # noqa: BLE001 - a bench reports
                status = {"error": str(exc)}
            motive1 = _sent(sim)
            timeline.stop()
            gc_pauses.__exit__()
            headsets = getattr(sim, "headsets", None)
            if headsets is not None:
                out["headsets"] = {"xruns": headsets.xruns, "render_misses": headsets.render_misses,
                                   "late_max_ms": headsets.late_max_ns / 1e6, "callback_max_ms": headsets.callback_max_ns / 1e6,
                                   "xrun_log": headsets.xrun_log}  # fmt: skip
            server = getattr(sim, "jack_server", None)
            out["jackd_xrun_lines"] = xrun_lines(server.output_so_far()) if server is not None else []
            out["audio_status_at_stop"] = {k: v for k, v in (_request_or_error(original, "audio")).items()
                                           if k in ("overflows", "ring_overruns", "queue_depth", "timing")}  # fmt: skip
            f0 = time.monotonic()
            if coordinator.take is not None:
                manifest = coordinator.stop_take(wait=True)
            else:  # the coordinator stopped it (a write error, a full disk) and finalizes it
                manifest = coordinator.wait_finalized(120) or {}
            out["finalize_s"] = time.monotonic() - f0
            take_path = Path(take.path)
        finally:
            coordinator.shutdown()
    finally:
        sim.stop()

    # ---- figures
    summary = (replies.get("mocap") or {}).get("summary") or {}
    out["take"] = str(take_path)
    out["duration_s"] = end
    out["motive_frames_sent"] = None if motive0 is None or motive1 is None else motive1 - motive0
    out["kernel_drops"] = drops1 - drops0
    out["kernel_drops_total"] = drops1
    out["udp_sockets"] = sockets_at_stop
    keys = ("fps", "dropped", "queue_overflows", "written", "datagrams", "frames", "malformed")
    out["mocap_status"] = {k: status.get(k) for k in keys}
    out["stop_summary"] = summary
    out["stop_replies_ok"] = {n: bool(r.get("ok")) for n, r in replies.items()}
    client_frames = summary.get("client_frames")
    written_frames = summary.get("frames")
    overflows = summary.get("client_queue_overflows") or 0
    excess = None if client_frames is None or written_frames is None else client_frames - written_frames
    out["client_minus_written"] = excess
    out["counter_view_lost"] = (out["kernel_drops"] + overflows + max(0, excess or 0)) if summary else None
    out["motive_side_drops"] = None if not summary else (summary.get("client_dropped_frames") or 0) - out["kernel_drops"]
    out["disk"] = disk_frames(take_path / "mocap" / "packets.rec")
    out["frames_lost_by_recorder"] = None
    if out["disk"]["missing"] is not None and summary:
        # missing on disk = Motive/network side + kernel drops + queue overflows + lost inside the recorder
        out["frames_lost_by_recorder"] = out["disk"]["missing"] - max(0, out["motive_side_drops"])
    if with_parts:
        out["finalize_parts"] = time_finalize(take_path)
    audio = manifest.get("audio_summary") or {}
    sync = manifest.get("sync") or {}
    out["manifest"] = {"state": manifest.get("state"), "frames": (manifest.get("mocap") or {}).get("frames"),
                       "datagrams": (manifest.get("mocap") or {}).get("datagrams"), "audio_seconds": audio.get("seconds"),
                       "audio_overflows": audio.get("overflows"), "audio_blocks": audio.get("blocks"),
                       "sync_edges": audio.get("sync_edges"), "sync_verdict": sync.get("verdict"),
                       "sync_method": sync.get("method"), "mapped_frames": sync.get("mapped_frames"),
                       "warnings": manifest.get("warnings")}  # fmt: skip
    events = []
    try:
        for line in (take_path / "events.jsonl").read_text().splitlines():
            e = json.loads(line)
            if e.get("kind") not in ("create", "stop", "finalize"):
                events.append(e)
    except OSError:
        pass
    out["events"] = events
    out["judged"] = judge_take(truth, take_path, sync)
    out["audio_timing"] = ((replies.get("audio") or {}).get("summary") or {}).get("timing")
    out["cpu_busiest_pct"] = timeline.busiest()
    flagged = audio_flags(take_path)
    for f in flagged:
        f["t_s"] = round((f["host_ns"] - t0_ns) / 1e9, 3)
        f["cpu_around"] = timeline.around(f["host_ns"])
        f["gc_before"] = gc_pauses.near(f["host_ns"], before_s=1.0)
        for at_ns, delay_us in (out.get("headsets") or {}).get("xrun_log") or []:
            if f["host_ns"] - 1e9 <= at_ns <= f["host_ns"]:
                f.setdefault("headsets_xruns_before", []).append({"t_s": round((at_ns - f["host_ns"]) / 1e9, 3),
                                                                  "delay_us": delay_us})  # fmt: skip
    out["gc_pauses_bench_process"] = gc_pauses.summary()
    out["audio_flagged_blocks"] = flagged
    # CPU over the take past its first seconds; RSS at the baseline and the growth after it
    names = [n for n in samples[0] if n != "t"]
    cpu = {}
    for n in names:
        if n in cpu_mark and final.get(n) and end > cpu_mark[n][0]:
            cpu[n] = 100.0 * (final[n]["cpu_s"] - cpu_mark[n][1]) / (end - cpu_mark[n][0])
    out["cpu_pct"] = cpu
    windows = {n: [] for n in names}
    for a, b in zip(samples, samples[1:]):
        for n in names:
            if a.get(n) and b.get(n) and b["t"] > a["t"] and a["t"] >= CPU_SKIP_S:
                windows[n].append(100.0 * (b[n]["cpu_s"] - a[n]["cpu_s"]) / (b["t"] - a["t"]))
    out["cpu_pct_max_5s"] = {n: max(v) for n, v in windows.items() if v}
    baseline_t = min(RSS_BASELINE_S, end / 2)
    out["rss_baseline_t"] = baseline_t
    rss = {}
    for n in names:
        rows = [(s["t"], s[n]["rss"]) for s in samples if s.get(n)]
        base = next((r for t, r in rows if t >= baseline_t), rows[-1][1])
        after = [r for t, r in rows if t >= baseline_t]
        rss[n] = {"start_mb": rows[0][1] / 1e6, "baseline_mb": base / 1e6, "max_after_mb": max(after) / 1e6,
                  "end_mb": rows[-1][1] / 1e6, "growth_mb": (max(after) - base) / 1e6}  # fmt: skip
    out["rss"] = rss
    out["samples"] = samples
    if not keep:
        shutil.rmtree(take_path, ignore_errors=True)
    return out


# ---------------------------------------------------------------------------- the finalize take

_GEN: dict = {}
CR = "\r" if sys.stdout.isatty() else ""


def progress(text: str) -> None:
    """A progress line: redrawn in place on a terminal, only every 20th on a pipe."""
    if CR:
        print(CR + text, end="", flush=True)
    else:
        _GEN["progress"] = _GEN.get("progress", 0) + 1
        if _GEN["progress"] % 20 == 1:
            print(text, flush=True)


def _gen_init(seed: int, fps: float) -> None:
    from rig.sim.conversation import Conversation
    from rig.sim.headsets import HeadsetSignal
    from rig.sim.motive import MotiveConfig, SimMotive
    from rig.sim.performers import Performers
    from rig.sim.timeline import HostClock, Timeline

    timeline = Timeline(fps=fps, sample_rate=48_000)
    performers = Performers(Conversation(seed=seed), seed=seed)
    # A Motive that is never started: only its frame builder (performers, timecode, params) is used.
    clock = HostClock(48_000, origin_ns=time.perf_counter_ns())
    _GEN["motive"] = SimMotive(MotiveConfig(fps=fps, seed=seed), performers, clock, timeline)
    _GEN["signal"] = HeadsetSignal(Conversation(seed=seed), timeline, seed=seed)
    _GEN["fps"] = fps


def _gen_frames(job) -> list[bytes]:
    """Encoded NatNet 4.1 frames of genlock indices ``k`` with the synthetic take's Motive clock ticks."""
    from rig.natnet import Version
    from rig.natnet.encode import encode

    k, mid, transmit = job
    motive, fps = _GEN["motive"], _GEN["fps"]
    out = []
    for kk, m, tx in zip(k.tolist(), mid.tolist(), transmit.tolist()):
        frame = motive._make_frame(kk, kk / fps, 0)
        frame.mid_exposure_ticks = m
        frame.data_received_ticks = m + int(0.0046 * 10_000_000)
        frame.transmit_ticks = max(tx, frame.data_received_ticks + 1)
        out.append(encode(frame, Version(4, 1)))
    return out


def _gen_audio(job) -> np.ndarray:
    first_true, frames = job
    return _GEN["signal"].render(int(first_true), int(frames))


def build_finalize_take(cache: Path, minutes: float, seed: int = 0) -> Path:
    """A realistic ``minutes``-long 90 fps take under ``cache`` (built once; reused when complete)."""
    from rig.audio.capture import BLOCK_LOG_KIND, BLOCK_STRUCT
    from rig.store.layout import AUDIO_FILE as AUDIO_FILE_NAME, BLOCK_LOG as BLOCK_LOG_NAME
    from rig.cli.simdevices import SIM_AUDIO_URL
    from rig.natnet import Version
    from rig.natnet.encode import encode
    from rig.pulse.log import KIND, encode_pulse
    from rig.store.layout import BOX_EVENTS, PULSE_LOG
    from rig.recorders.mocap import MocapWriter
    from rig.sim.synthetic import SyntheticSpec, synthesize
    from rig.store import AudioFileWriter, RecordWriter
    from rig.take import create_take

    fps, fs = 90.0, 48_000
    name = f"F{int(round(minutes * 60))}s-seed{seed}-v{GEN_VERSION}"
    session_dir = cache / "finalize"
    take_dir = session_dir / name
    marker = cache / f"{name}.complete"
    if marker.exists() and take_dir.is_dir():
        print(f"[finalize] reusing the cached {minutes:g}-minute take {take_dir}", flush=True)
        return take_dir
    if take_dir.exists():
        shutil.rmtree(take_dir)
    t_gen = time.monotonic()
    print(f"[finalize] generating a {minutes:g}-minute take in {take_dir} (once; cached) ...", flush=True)
    spec = SyntheticSpec(duration_s=minutes * 60.0, fps=fps, sample_rate=fs, seed=seed)  # no faults, 0-2 ms network jitter
    syn = synthesize(spec)
    t = create_take(cache, "finalize", name, participants=("P01", "P02"),
                    devices={"mocap": "natnet://127.0.0.1?command_port=1510&multicast=1&local=127.0.0.1",
                             "audio": SIM_AUDIO_URL.format(rate=fs), "pulse": "serial:///dev/pts/0"},
                    rates={"fps": fps, "sample_rate": fs, "pulse_divider": 1})  # fmt: skip
    # Host times: the synthetic take's, moved so that it ended a second before the manifest was made.
    host_end = max(int(syn.recv_ns[-1]), int(syn.block_host_ns[-1]), int(syn.pulse_host_ns[-1]))
    shift = t.manifest["started_host_ns"] - 1_000_000_000 - host_end
    wall = time.time_ns() - time.perf_counter_ns()
    recv = syn.recv_ns + shift
    block_host = syn.block_host_ns + shift
    pulse_host = syn.pulse_host_ns + shift
    start_host = int(min(recv[0], block_host[0], pulse_host[0])) - 200_000_000
    t.manifest.update(started_host_ns=start_host, started_utc_ns=start_host + wall)

    workers = max(1, min(2, os.cpu_count() or 1))
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(workers, initializer=_gen_init, initargs=(seed, fps)) as pool:
        # ---- mocap: through MocapWriter, so stream.json and modeldef.rec are what the recorder writes
        _gen_init(seed, fps)
        motive = _GEN["motive"]
        version = Version(4, 1)
        writer = MocapWriter(take_dir / "mocap", server_info=motive.server_info(), version=version, server="127.0.0.1")
        defs = encode(motive.model_definitions(), version)
        writer.append_model_definitions(defs, int(recv[0]) - 50_000_000, int(recv[0]) - 50_000_000 + wall)
        chunk = 900
        jobs = [(syn.genlock_index[i:i + chunk], syn.mid_exposure_ticks[i:i + chunk], syn.transmit_ticks[i:i + chunk])
                for i in range(0, len(recv), chunk)]  # fmt: skip
        i = 0
        for n, payloads in enumerate(pool.imap(_gen_frames, jobs)):
            for data in payloads:
                writer.append(data, int(recv[i]), int(recv[i]) + wall, version)
                i += 1
            if n % 20 == 0:
                progress(f"[finalize]   mocap {i}/{len(recv)} frames")
        writer.close()
        size = (take_dir / "mocap" / "packets.rec").stat().st_size
        print(f"{CR}[finalize]   mocap {i} frames, {size / 1e6:.0f} MB", flush=True)
        # ---- audio: RF64 PCM_24 + the block log, record for record what rig.audio.capture writes
        audio_dir = take_dir / "audio"
        audio_dir.mkdir(exist_ok=True)
        audio = AudioFileWriter(audio_dir / AUDIO_FILE_NAME, fs, 3, "PCM_24", "RF64")
        blocks = RecordWriter(audio_dir / BLOCK_LOG_NAME, BLOCK_LOG_KIND)
        per = 470  # blocks per render job (~10 s)
        n_blocks = len(syn.block_first_sample)
        bf = syn.block_frames.astype(np.int64)
        ajobs = []
        for b0 in range(0, n_blocks, per):
            b1 = min(n_blocks, b0 + per)
            # no overflow: the blocks are contiguous in true samples too
            first = int(syn.block_true_first[b0])
            ajobs.append((first, int(syn.block_true_first[b1 - 1] + bf[b1 - 1]) - first))
        b = 0
        for n, samples in enumerate(pool.imap(_gen_audio, ajobs)):
            audio.write(samples)
            for _ in range(min(per, n_blocks - b)):
                first, frames = int(syn.block_first_sample[b]), int(bf[b])
                adc = int(syn.block_true_first[b]) / fs  # JACK's stream clock: frames since it started, in s
                payload = np.array([(first, frames, adc, adc + frames / fs, 0)], BLOCK_STRUCT).tobytes()
                blocks.append(payload, int(block_host[b]), int(block_host[b]) + wall)
                b += 1
            if n % 10 == 0:
                progress(f"[finalize]   audio {b}/{n_blocks} blocks")
        audio.close()
        blocks.close()
        print(f"{CR}[finalize]   audio {b} blocks, {audio.frames_written / fs:.0f} s, "
              f"{(audio_dir / AUDIO_FILE_NAME).stat().st_size / 1e6:.0f} MB", flush=True)  # fmt: skip
    # ---- pulse box
    pulse_dir = take_dir / "pulse"
    pulse_dir.mkdir(exist_ok=True)
    with RecordWriter(pulse_dir / PULSE_LOG, KIND) as pw:
        for j, us, h in zip(syn.pulse_index.tolist(), syn.pulse_box_us.tolist(), pulse_host.tolist()):
            pw.append(encode_pulse(j, us, 0), h, h + wall)
    (pulse_dir / BOX_EVENTS).write_text("")
    t.stop()
    t.close()
    marker.write_text(json.dumps({"minutes": minutes, "seed": seed, "generated_s": time.monotonic() - t_gen}) + "\n")
    print(f"[finalize] generated in {time.monotonic() - t_gen:.0f} s", flush=True)
    return take_dir


def judge_take(truth: Path, take_dir: Path, sync: dict) -> dict | None:
    """The take's sync map against the simulator's truth (rig.sim.judge: by the recorded audio's content)."""
    from rig.sim.judge import Judge
    from rig.take.syncmap import SyncMap

    try:
        judge = Judge.load(truth, take_dir)
        sm = SyncMap.load(take_dir)
    except (OSError, ValueError) as exc:
        return {"error": str(exc)}
    check = judge.check(sm.frame_number, sm.mocap_segment, sm.audio_sample)
    return {"verdict": sm.verdict, "bound_s": sm.bound_s, "max_error_s": check.max_error_s, "outside": check.outside(sm.bound_s),
            "mapped": check.mapped, "recordable": check.recordable, "rows": check.rows,
            "audio_gaps": sync.get("audio_gaps"), "samples_lost": sync.get("samples_lost")}  # fmt: skip


def time_finalize(take_dir: Path) -> dict:
    """Wall time of ``finalize(take)``, then of its parts called one by one (same order, same inputs)."""
    from rig.store.atomic import sha256_file
    from rig.store.layout import MOCAP_DIR, PACKETS, PULSE_DIR, PULSE_LOG, TakeLayout, data_files
    from rig.take import Manifest, finalize, finalize_motion, read_manifest
    from rig.take.logs import read_audio_log, read_mocap_log, read_pulse_log, sync_edges
    from rig.take.sync import SyncInputs, compute_sync_map

    out: dict = {"bytes": sum(p.stat().st_size for p in take_dir.rglob("*") if p.is_file())}
    t0 = time.perf_counter()
    manifest = finalize(take_dir)
    out["finalize_s"] = time.perf_counter() - t0
    out["state"] = manifest.get("state")
    out["frames"] = (manifest.get("mocap") or {}).get("frames")
    out["audio_overflows"] = (manifest.get("audio_summary") or {}).get("overflows")
    out["sync_edges"] = (manifest.get("audio_summary") or {}).get("sync_edges")
    out["sync_verdict"] = (manifest.get("sync") or {}).get("verdict")
    out["sync_method"] = (manifest.get("sync") or {}).get("method")
    out["warnings"] = manifest.get("warnings")

    parts: dict[str, float] = {}
    m = read_manifest(take_dir)
    warnings: list[str] = []
    segs = TakeLayout(take_dir).segments(MOCAP_DIR, PACKETS)

    def timed(name, fn, *a, **kw):
        s = time.perf_counter()
        r = fn(*a, **kw)
        parts[name] = time.perf_counter() - s
        return r

    timed("motion (finalize_motion)", finalize_motion, take_dir / "mocap", segments=segs)
    mocap_log, _ = timed("mocap log (read_mocap_log)", read_mocap_log, segs, m, warnings)
    column = Manifest(m).sync_column
    from rig.take.audio_files import scan_audio

    files, _ = scan_audio(take_dir)
    timed("  of audio: sync edges (_sync_edges)",
          lambda: [sync_edges(f.path, column, f.sample_rate, f.first_position) for f in files])
    audio_log, _ = timed("audio log (read_audio_log, incl. edges)", read_audio_log, take_dir, m, warnings)
    pulses = timed("pulse log (read_pulse_log)", read_pulse_log, TakeLayout(take_dir).segments(PULSE_DIR, PULSE_LOG), warnings)
    sm = timed("sync map (compute_sync_map)", compute_sync_map, SyncInputs(mocap_log, audio_log, pulses, pulse_divider=1))
    timed("sync map save", sm.save, take_dir)
    timed("checksums (sha256 of every file)", lambda: {r: sha256_file(take_dir / r) for r in data_files(take_dir)})
    out["parts_s"] = parts
    return out


# ---------------------------------------------------------------------------- report


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="length of the soak take (60 for the long soak)")
    parser.add_argument("--fps", type=float, default=360.0)
    parser.add_argument("--cpu90-minutes", type=float, default=1.0, help="length of the 90 fps CPU take (0: skip)")
    parser.add_argument("--finalize-minutes", type=float, default=20.0)
    parser.add_argument("--skip-soak", action="store_true", help="skip phases 1 and 2 (the live rig)")
    parser.add_argument("--skip-finalize", action="store_true")
    parser.add_argument("--root", help="storage root and cache of the generated finalize take")
    parser.add_argument("--json", help="also write the figures here")
    parser.add_argument("--keep", action="store_true", help="keep the live takes (they are deleted after measuring)")
    parser.add_argument("--faults", default="", help="faults of the soak take (rig.sim.faults), e.g. xrun@60,overflow@120:2")
    args = parser.parse_args()
    root = Path(args.root or Path(tempfile.gettempdir()) / "rig-record-soak").resolve()
    root.mkdir(parents=True, exist_ok=True)
    log_path = root / "record_soak.log"
    # The library's warnings (overflows, sync-map notes) go to the log file, not between the figures.
    handler = logging.FileHandler(log_path)
    handler.setFormatter(logging.Formatter("%(asctime)s bench[%(process)d] %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=logging.INFO, handlers=[handler])
    figures: dict = {"args": vars(args), "root": str(root), "log": str(log_path)}
    print(f"record_soak: root {root}; logs of the bench and the recorder processes in {log_path}", flush=True)
    checks: list[tuple[str, bool | None, str]] = []

    def line(name: str, value, target: str = "") -> None:
        print(f"{name}: {value}" + (f" (target {target})" if target else ""), flush=True)

    if not args.skip_soak:
        live = root / "live"
        if args.cpu90_minutes > 0:
            with stderr_to(log_path):
                r = record_live(live, 90.0, args.cpu90_minutes * 60.0, "cpu90", keep=args.keep)
            figures["cpu90"] = r
            cpu = r["cpu_pct"].get("mocap")
            print()
            line("cpu90.take", f"{r['duration_s']:.1f} s, {r['manifest']['frames']} frames, sync {r['manifest']['sync_verdict']}")
            line("cpu90.mocap_recorder_cpu_pct", f"{cpu:.2f}" if cpu is not None else None,
                 f"<= {TARGETS['mocap_cpu_90fps_pct']:g} % of one core")
            for n, v in r["cpu_pct"].items():
                if n != "mocap":
                    line(f"cpu90.{n}_recorder_cpu_pct", f"{v:.2f}")
            line("cpu90.frames_lost_by_recorder", r["frames_lost_by_recorder"])
            line("cpu90.audio_overflows", r["manifest"]["audio_overflows"])
            line("cpu90.finalize_s", f"{r['finalize_s']:.2f}")
            checks.append(("mocap CPU at 90 fps <= 5 %", None if cpu is None else cpu <= TARGETS["mocap_cpu_90fps_pct"],
                           f"{cpu:.2f} %" if cpu is not None else "n/a"))  # fmt: skip
            print()
        soak_log_offset = log_path.stat().st_size
        with stderr_to(log_path):
            r = record_live(live, args.fps, args.minutes * 60.0, f"soak{int(args.fps)}", keep=args.keep, with_parts=True,
                            faults=args.faults)  # fmt: skip
        figures["soak"] = r
        s, mf = r["stop_summary"], r["manifest"]
        print()
        p = f"soak{args.fps:g}"
        line(f"{p}.take", f"{r['duration_s']:.1f} s at {args.fps:g} fps; state {mf['state']}" +
             (f"; STOPPED EARLY: {r['stopped_early']}" if r.get("stopped_early") else ""))  # fmt: skip
        line(f"{p}.motive_frames_sent", r["motive_frames_sent"])
        line(f"{p}.client_frames", s.get("client_frames"))
        line(f"{p}.frames_written", s.get("frames"))
        line(f"{p}.manifest_frames", mf["frames"])
        line(f"{p}.kernel_socket_drops", f"{r['kernel_drops']} (since socket open {r['kernel_drops_total']}; "
             + ", ".join(f"{x['local']} rxq {x['rx_queue']}" for x in r["udp_sockets"]) + ")", "0")  # fmt: skip
        line(f"{p}.client_queue_overflows", s.get("client_queue_overflows"), "0")
        line(f"{p}.client_frames_minus_written", r["client_minus_written"],
             "small: frames the client got after the stop time while the recorder thread caught up")
        line(f"{p}.counter_view_lost", r["counter_view_lost"], "kernel + overflows + client-written; over-counts by that lag")
        line(f"{p}.motive_side_drops", r["motive_side_drops"], "0 (sim network faults off)")
        d = r["disk"]
        line(f"{p}.disk_frame_numbers", f"{d['frames']} frames {d['first']}..{d['last']}, missing {d['missing']}, "
             f"duplicates {d['duplicates']}, out of order {d['out_of_order']}")  # fmt: skip
        line(f"{p}.frames_lost_by_recorder", r["frames_lost_by_recorder"], "0 (missing on disk - Motive side)")
        line(f"{p}.status_at_stop", r["mocap_status"])
        line(f"{p}.audio_overflows", mf["audio_overflows"], "0")
        timing = r.get("audio_timing") or {}
        if timing:
            line(f"{p}.audio_callback_max_us", timing.get("callback_max_us"), "a copy: well under a period")
            line(f"{p}.audio_callback_us_histogram", timing.get("callback_us_histogram"))
            line(f"{p}.audio_callback_lateness_max_ms", timing.get("lateness_max_ms"), "below the JACK period")
            line(f"{p}.audio_ring_high_water", f"{timing.get('ring_high_water_blocks')} blocks, {timing.get('ring_high_water_s')} s")
            line(f"{p}.audio_to_disk_max_ms", timing.get("to_disk_max_ms"))
        st = r.get("audio_status_at_stop") or {}
        line(f"{p}.audio_ring_overruns", st.get("ring_overruns"), "0")
        hs = r.get("headsets") or {}
        if hs:
            line(f"{p}.sim_headsets", f"xruns seen by the client {hs['xruns']}, late start max {hs['late_max_ms']:.2f} ms, "
                 f"callback max {hs['callback_max_ms']:.2f} ms, render misses {hs['render_misses']}")  # fmt: skip
        if r.get("jackd_xrun_lines"):
            line(f"{p}.jackd_xrun_reports", r["jackd_xrun_lines"][:20])
        line(f"{p}.cpu_busiest_pct", r.get("cpu_busiest_pct"))
        line(f"{p}.gc_pauses_of_the_bench_process", r.get("gc_pauses_bench_process"))
        with log_path.open("rb") as f:  # the simulator's log of this run (it logs to the bench's stderr)
            f.seek(soak_log_offset)
            long_gc = [x.split("WARNING", 1)[-1].strip() for x in f.read().decode(errors="replace").splitlines()
                       if "held the GIL" in x]  # fmt: skip
        line(f"{p}.long_gc_in_the_simulator", long_gc[-10:] or "none logged (> 10 ms)")
        for f in r.get("audio_flagged_blocks") or []:
            line(f"{p}.audio_flag_at_{f['t_s']:.1f}s", f"status 0x{f['status']:x} before stream sample {f['first_sample']}; "
                 f"GC of the sim process in the second before: {f.get('gc_before')}; headsets' xruns: "
                 f"{f.get('headsets_xruns_before')}")  # fmt: skip
            for row in f["cpu_around"]:
                print(f"    {row['t_s']:+6.1f} s  " + ", ".join(f"{n} {v:g}" for n, v in
                      sorted(row["cpu_pct"].items(), key=lambda kv: -kv[1])[:8]), flush=True)  # fmt: skip
        line(f"{p}.audio", f"{mf['audio_seconds']} s, {mf['audio_blocks']} blocks, {mf['sync_edges']} sync edges")
        line(f"{p}.sync_verdict", f"{mf['sync_verdict']} by {mf['sync_method']}, {mf['mapped_frames']} frames mapped")
        jd = r.get("judged") or {}
        if "max_error_s" in jd:
            share = jd["mapped"] / jd["recordable"] if jd["recordable"] else float("nan")
            line(f"{p}.sync_against_truth", f"bound {jd['bound_s'] * 1e6:g} µs, max error {jd['max_error_s'] * 1e6:.4f} µs, "
                 f"{jd['outside']} outside the bound, {jd['mapped']} of {jd['recordable']} recordable frames mapped ({share:.2%}); "
                 f"audio gaps {jd['audio_gaps']} ({jd['samples_lost']} samples lost)", "0 outside, >= 99 % mapped")  # fmt: skip
            checks.append(("sync within its bound against the truth", jd["outside"] == 0 and share >= 0.99,
                           f"{jd['outside']} outside, {share:.2%} mapped"))  # fmt: skip
        elif jd:
            line(f"{p}.sync_against_truth", jd.get("error"))
        if mf["warnings"]:
            line(f"{p}.warnings", mf["warnings"])
        if r["events"]:
            line(f"{p}.events", [e.get("kind") + ":" + str(e.get("name", e.get("message", ""))) for e in r["events"]])
        line(f"{p}.finalize_s", f"{r['finalize_s']:.2f} (again, timed here: {r['finalize_parts']['finalize_s']:.2f}; parts: "
             + ", ".join(f"{k.split(' (')[0].strip()} {v:.2f}" for k, v in r["finalize_parts"]["parts_s"].items()) + ")")
        for n, v in r["rss"].items():
            line(f"{p}.{n}.rss_mb", f"start {v['start_mb']:.1f}, at {r['rss_baseline_t']:.0f} s {v['baseline_mb']:.1f}, "
                 f"end {v['end_mb']:.1f}, max growth after {v['growth_mb']:+.2f}",
                 f"growth < {TARGETS['rss_growth_mb']:g} MB")  # fmt: skip
        for n, v in r["cpu_pct"].items():
            tgt = f"<= {TARGETS['mocap_cpu_360fps_pct']:g} % of one core" if n == "mocap" and args.fps == 360 else ""
            line(f"{p}.{n}.cpu_pct", f"{v:.2f} (max 5-s window {r['cpu_pct_max_5s'].get(n, float('nan')):.2f})", tgt)
        lost = r["frames_lost_by_recorder"]
        checks.append((f"frames lost by the recorder = 0 ({args.fps:g} fps)", None if lost is None else lost == 0, str(lost)))
        xruns = mf["audio_overflows"]
        checks.append(("audio overflows = 0", None if xruns is None else xruns == 0, str(xruns)))
        growth = max(v["growth_mb"] for v in r["rss"].values())
        checks.append((f"recorder RSS growth after {r['rss_baseline_t']:.0f} s < 10 MB", growth < TARGETS["rss_growth_mb"],
                       ", ".join(f"{n} {v['growth_mb']:+.2f} MB" for n, v in r["rss"].items())))  # fmt: skip
        if args.fps == 360:
            cpu = r["cpu_pct"].get("mocap")
            checks.append(("mocap CPU at 360 fps <= 15 %", None if cpu is None else cpu <= TARGETS["mocap_cpu_360fps_pct"],
                           f"{cpu:.2f} %" if cpu is not None else "n/a"))  # fmt: skip
        checks.append(("sync verdict of the soak take", None, str(mf["sync_verdict"])))
        if args.minutes < 10:
            checks.append((f"soak length ({args.minutes:g} min; the clause asks 10, 60 for the long soak)", None, "short run"))
        print()

    if not args.skip_finalize:
        (root / "cache").mkdir(exist_ok=True)
        take_dir = build_finalize_take(root / "cache", args.finalize_minutes)
        r = time_finalize(take_dir)
        figures["finalize"] = r
        print()
        p = f"finalize{args.finalize_minutes:g}min"
        line(f"{p}.take", f"{take_dir} ({r['bytes'] / 1e6:.0f} MB, {r['frames']} frames, {r['sync_edges']} sync edges)")
        line(f"{p}.result", f"state {r['state']}, sync {r['sync_verdict']} by {r['sync_method']}, "
             f"audio overflows {r['audio_overflows']}")
        if r["warnings"]:
            line(f"{p}.warnings", r["warnings"])
        line(f"{p}.finalize_s", f"{r['finalize_s']:.2f}", f"<= {TARGETS['finalize_20min_s']:g} s for 20 minutes")
        for name, v in r["parts_s"].items():
            line(f"{p}.part {name}", f"{v:.2f} s")
        ok = r["finalize_s"] <= TARGETS["finalize_20min_s"] if args.finalize_minutes >= 20 else None
        checks.append((f"finalize of a {args.finalize_minutes:g}-minute take <= 10 s", ok, f"{r['finalize_s']:.2f} s"))
        print()

    print("result  check")
    for name, ok, value in checks:
        print(f"{'PASS' if ok else 'FAIL' if ok is not None else 'info':6}  {name}: {value}")
    figures["checks"] = [{"check": n, "pass": ok, "value": v} for n, ok, v in checks]
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
