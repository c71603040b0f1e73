"""How steadily the simulated Motive streams, and what it costs.

    python bench/sim_rate.py [--fps 360] [--seconds 60] [--check]

Runs ``rig sim`` (two performers, NatNet 4.1, multicast on loopback, no audio)
as its own process, joins its multicast group, and measures for ``--seconds``:

* the frame-period jitter: each frame's arrival time (the kernel's receive
  timestamp, so this reader's own wake-ups do not count) against the ideal
  1/fps grid (after removing the constant latency), p50 / p99 / max;
* the same on the sender side from the frames' own TransmitTimestamp ticks
  (scheduling jitter of the sim, free of this receiver's jitter);
* frames lost on the way (frame-number gaps);
* the sim process's CPU use as a fraction of one core (from /proc, after start-up).

Targets (issue 3): p99 jitter below 0.5 ms at 360 fps with two performers, less
than half of one core.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import time

import numpy as np

from rig.natnet import decode

P99_TARGET_MS = 0.5
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
CPU_TARGET = 0.5


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def join(group: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)  # the kernel's arrival time, free of this reader's wake-ups
    sock.bind((group, port))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + socket.inet_aton("127.0.0.1"))
    sock.settimeout(2.0)
    return sock


def kernel_ns(ancillary) -> int:
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            seconds, nanoseconds = struct.unpack("@qq", payload[:16])
            return seconds * 1_000_000_000 + nanoseconds
    return time.time_ns()


def drain(sock: socket.socket) -> None:
    sock.setblocking(False)
    try:
        while True:
            sock.recv(70_000)
    except BlockingIOError:
        pass
    sock.setblocking(True)
    sock.settimeout(2.0)


def grid_jitter_ms(times_s: np.ndarray, numbers: np.ndarray, fps: float) -> np.ndarray:
    """|deviation| of each time from the best grid ``t0 + n/fps`` (median offset), in ms."""
    ideal = numbers / fps
    offset = np.median(times_s - ideal)
    return np.abs(times_s - ideal - offset) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fps", type=float, default=360.0)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--check", action="store_true", help="exit 1 when a target is missed")
    args = parser.parse_args()

    group, data_port, command_port = "239.255.44.1", free_port(), free_port()
    command = [sys.executable, "-m", "rig.cli", "sim", "--fps", str(args.fps), "--audio", "none", "--no-pulse-box",
               "--multicast", "--json", "--command-port", str(command_port), "--data-port", str(data_port),
               "--duration", str(args.seconds + 5)]  # fmt: skip
    env = dict(os.environ)
    sim = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, env=env)
    try:
        ready = sim.stdout.readline()
        if not ready.startswith("ready "):
            print(f"rig sim did not start: {ready!r}", file=sys.stderr)
            return 1
        endpoints = json.loads(ready[len("ready "):])
        group = endpoints["natnet"]["multicast_group"]
        sock = join(group, data_port)
        time.sleep(2.0)  # past start-up (the performers' first frame calibrates the occlusions)
        drain(sock)  # what queued meanwhile arrived in the past: not an arrival time to measure
        cpu0, wall0 = cpu_seconds(sim.pid), time.monotonic()
        arrivals, numbers, transmit = [], [], []
        deadline = time.monotonic() + args.seconds
        while time.monotonic() < deadline:
            data, ancillary, _flags, _source = sock.recvmsg(70_000, 64)
            t = kernel_ns(ancillary)
            frame = decode(data, "4.1")
            arrivals.append(t)
            numbers.append(frame.frame_number)
            transmit.append(frame.transmit_ticks)
        cpu = (cpu_seconds(sim.pid) - cpu0) / (time.monotonic() - wall0)
    finally:
        sim.terminate()
        sim.wait(10)

    numbers = np.array(numbers, dtype=np.int64)
    arrival_s = (np.array(arrivals, dtype=np.int64) - arrivals[0]) / 1e9
    transmit_s = (np.array(transmit, dtype=np.int64) - transmit[0]) / 1e7
    lost = int(numbers[-1] - numbers[0] + 1 - len(numbers))
    received = grid_jitter_ms(arrival_s, numbers - numbers[0], args.fps)
    sent = grid_jitter_ms(transmit_s, numbers - numbers[0], args.fps)
    print(f"simulated Motive, two performers, NatNet 4.1 multicast, {args.fps:g} fps, {args.seconds:g} s, {len(numbers)} frames")
    print(f"{'':24}{'p50 ms':>9}{'p99 ms':>9}{'max ms':>9}")
    for name, values in (("period jitter (arrival)", received), ("period jitter (transmit)", sent)):
        print(f"{name:24}{np.percentile(values, 50):9.3f}{np.percentile(values, 99):9.3f}{values.max():9.3f}")
    print(f"frames lost: {lost}")
    print(f"sim CPU: {cpu * 100:.1f} % of one core")
    p99 = float(np.percentile(received, 99))
    results = [(p99 < P99_TARGET_MS, f"p99 period jitter {p99:.3f} ms < {P99_TARGET_MS} ms"),
               (cpu < CPU_TARGET, f"CPU {cpu * 100:.1f} % < {CPU_TARGET * 100:.0f} % of one core")]
    for ok, text in results:
        print(f"  {'PASS' if ok else 'FAIL'}  {text}")
    return 1 if args.check and not all(ok for ok, _ in results) else 0


if __name__ == "__main__":
    sys.exit(main())
