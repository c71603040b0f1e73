"""``rig monitor``: a live operator dashboard of a running coordinator.

::

    rig monitor [--config rig.toml] [--once] [--json] [--duration S] [--timeout S]

Subscribes to the coordinator's status endpoint (``[bus] status`` of the config; CURVE
when ``[bus.curve]`` names the server's public key) and redraws, once a second (four
times a second on a terminal, in place), what the operator needs to see::

    RECORDING  S01/T003  01:12.4                                       80.0 GiB free
    coordinator recording  root /data/takes
    ------------------------------------------------------------------------------
    mocap  mocap recording  pid 11  restarts 0
             90.0 fps  dropped 2  malformed 0  latency 5.6 ms (Motive 4.6 ms)  frame 1234
    audio  audio recording  pid 12  restarts 0
             48000 Hz  overflows 0
             in1       peak  -12.0  rms  -30.0 dBFS  [###############---------      ]
             in3 sync  peak   -6.0  rms  -16.0 dBFS  [######################-----   ]
    pulse  pulse recording  pid 13  restarts 0
             90.000 Hz  locked  last pulse 0.01 s ago  pulses 1110

What is wrong is written in capitals: ``STALE`` (no fresh status from that recorder, or
from the coordinator, for more than :data:`STALE_S`), ``DOWN`` (its process is not
running), ``FAILED`` and the error, ``CLIP`` (a channel's peak at or above
:data:`CLIP_DBFS`), ``XRUN`` (audio overflows), ``NO PULSES`` / ``OFF RATE`` (the pulse
lock), ``NOT CONNECTED``.

Where the numbers come from: the coordinator publishes ``status.coordinator`` at 2 Hz,
holding each recorder's latest ``status.<kind>`` as the supervisor received it. A
recorder's age is the age the coordinator saw at publishing (the two ``t_wall_ns``
stamps, taken on the same host) plus the time since the message arrived here, so even
``--once`` can tell a stalled recorder. When the config fixes the recorder ports
(``[bus] recorder_base_port``) and the coordinator is local, the monitor also subscribes
to each recorder's own 4 Hz status (status ``base + 2i + 1``, ``i`` the device's place in
``[devices]``), whichever is fresher wins.

``--once`` waits for one ``status.coordinator`` (``--timeout``, default 5 s; none: exit 1
naming the endpoint) and prints one screen; ``--json`` prints the merged status as one JSON
object per line instead (the coordinator's status with ``recorders`` replaced by the
freshest payload of each, plus ``monitor``: endpoint, ages, which are stale). Ctrl-C (or
SIGTERM) exits 0; ``--duration`` ends after S seconds, with exit 1 if no coordinator was
heard at all. A bad config exits 2.

:func:`render` is the pure function that draws one screen.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any

from .common import bus_client_curve, stop_on_sigterm

__all__ = ["register", "monitor_command", "render", "Dashboard", "STALE_S", "CLIP_DBFS", "main"]

#: A recorder (or the coordinator) without a fresh status for longer than this is STALE.
#: Recorders publish at 4 Hz and the coordinator at 2 Hz, so 2 s is several missed messages
#: (and twice the supervisor's own silence timeout, after which it restarts a recorder and
#: relays no status for it until the new process reports).
STALE_S = 2.0
#: A peak at or above this reads CLIP: 0 dBFS is full scale, and a converter driven into
#: it reads a hair under (a 24-bit full-scale sample is -1e-6 dBFS).
CLIP_DBFS = -0.1
#: What a silent channel reads in status (``rig.recorders.audio.SILENCE_DBFS``, kept equal
#: by a test: importing that module would load PortAudio, which a monitor does not need).
SILENCE_DBFS = -150.0
#: The meters' range: the floor of a speech meter is well under a headset's noise floor.
METER_FLOOR_DBFS = -60.0
ONCE_TIMEOUT = 5.0  # s
REFRESH_TTY = 0.25  # s
REFRESH_PLAIN = 1.0  # s
GIB = float(1 << 30)
#: The recorders' status counters a take counts for itself (rig.coordinator.take_faults.COUNTERS, whose import
#: would load the coordinator): in a take the dashboard shows the take's counts of these, never the recorder's.
TAKE_COUNTERS = frozenset(
    {
        "dropped",
        "restarts",
        "malformed",
        "foreign",
        "queue_overflows",
        "out_of_sequence",
        "overflows",
        "disconnects",
        "bad_lines",
    }
)

#: The coordinator's pulse_lock verdicts as the dashboard says them (problems in capitals).
_LOCK_WORDS = {"no_pulses": "NO PULSES", "locked": "locked", "unknown": "lock unknown"}
_HOME, _CLEAR, _ERASE_LINE, _ERASE_BELOW = "\x1b[H", "\x1b[2J", "\x1b[K", "\x1b[J"


# ---------------------------------------------------------------------------- rendering


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "--:--.-"
    seconds = max(0.0, float(seconds))
    hours, rest = divmod(seconds, 3600.0)
    if hours >= 1:
        return f"{int(hours)}:{int(rest // 60):02d}:{rest % 60:04.1f}"
    return f"{int(rest // 60):02d}:{rest % 60:04.1f}"


def _take_name(path: str | None) -> str:
    """``<root>/<session>/<take>`` as ``session/take``."""
    if not path:
        return "?"
    p = Path(path)
    return f"{p.parent.name}/{p.name}" if p.parent.name else p.name


def _gib(free: Any) -> str | None:
    return None if free is None else f"{free / GIB:.1f} GiB"


def _db(value: Any) -> str:
    if value is None:
        return "     -"
    if value <= SILENCE_DBFS:
        return "  -inf"
    return f"{value:6.1f}"


def meter(peak: float | None, rms: float | None, width: int = 24) -> str:
    """A text level meter over :data:`METER_FLOOR_DBFS` .. 0 dBFS: ``#`` up to the RMS, ``-`` on to the peak."""

    def cells(value: float | None) -> int:
        if value is None or value <= METER_FLOOR_DBFS:
            return 0
        return max(0, min(width, round((value - METER_FLOOR_DBFS) / -METER_FLOOR_DBFS * width)))

    n_rms, n_peak = cells(rms), cells(peak)
    n_peak = max(n_peak, n_rms)
    return "[" + "#" * n_rms + "-" * (n_peak - n_rms) + " " * (width - n_peak) + "]"


def _age(entry: dict | None, now: float) -> float | None:
    if not entry or entry.get("received_at") is None:
        return None
    return max(0.0, now - entry["received_at"])


def _pack(parts: list[str], pad: str, width: int) -> list[str]:
    """``parts`` joined by two spaces, wrapped onto as many ``pad``-indented lines as ``width`` needs."""
    lines: list[str] = []
    line = ""
    for part in parts:
        if line and len(pad) + len(line) + 2 + len(part) > width:
            lines.append(pad + line)
            line = part
        else:
            line = f"{line}  {part}" if line else part
    if line:
        lines.append(pad + line)
    return lines


def _recorder_lines(name: str, s: dict | None, status: dict, now: float, bar: int, width: int) -> list[str]:
    if s is None:
        return [f"{name:<6} no status yet (starting, or restarting after a crash)"]
    kind = s.get("kind") or "?"
    sup = s.get("supervisor") or {}
    restarts = (status.get("restarts") or {}).get(name, sup.get("restarts"))
    head = f"{name:<6} {kind:<5} {s.get('state') or '?'}"
    if s.get("pid") is not None:
        head += f"  pid {s['pid']}"
    if restarts is not None:
        head += f"  restarts {restarts}"
    flags = []
    if sup and sup.get("alive") is False:
        flags.append("DOWN")
    if s.get("state") == "failed":
        flags.append("FAILED")
    age = _age(s, now)
    if age is not None and age > STALE_S:
        flags.append(f"STALE (no status for {age:.1f} s)")
    if flags:
        head += "  " + "  ".join(flags)
    lines = [head]
    pad = " " * 9
    # A recorder's own disk figure only when it tells something the header does not
    # (the take on another file system than the root).
    disk = None
    free, root_free = s.get("disk_free_bytes"), status.get("disk_free_bytes")
    if free is not None and (root_free is None or abs(free - root_free) > GIB / 2):
        disk = _gib(free)
    # While a take records, its own counts (from 0 at its start); between takes, the recorder's.
    counts = dict(s)
    if status.get("take"):  # never a count from before the take (none of the take's yet: 0)
        counts = {k: v for k, v in counts.items() if k not in TAKE_COUNTERS}
    counts.update(((status.get("take_faults") or {}).get(name) or {}).get("counts") or {})
    if kind == "mocap":
        parts = [
            f"{s.get('fps') or 0.0:.1f} fps",
            f"dropped {counts.get('dropped', 0)}",
            f"malformed {counts.get('malformed', 0)}",
        ]
        if counts.get("foreign"):  # datagrams from someone other than Motive: dropped, but an operator should know
            parts.append(f"FOREIGN {counts['foreign']}")
        latency = s.get("latency_ms")
        if latency is not None or s.get("server_latency_ms") is not None:
            text = f"latency {latency:.1f} ms" if latency is not None else "latency -"
            if s.get("server_latency_ms") is not None:
                text += f" (Motive {s['server_latency_ms']:.1f} ms)"
            parts.append(text)
        if s.get("frame_number") is not None:
            parts.append(f"frame {s['frame_number']}")
        if s.get("performers") is not None:
            parts.append(f"performers {s['performers']}")
        if s.get("motive_recording") is not None:
            parts.append(f"Motive recording {'on' if s['motive_recording'] else 'off'}")
        if counts.get("queue_overflows"):
            parts.append(f"QUEUE OVERFLOWS {counts['queue_overflows']}")
        if counts.get("restarts"):
            parts.append(f"server restarts {counts['restarts']}")
        if disk:
            parts.append(f"disk {disk}")
        lines += _pack(parts, pad, width)
    elif kind == "audio":
        overflows = counts.get("overflows") or 0
        parts = [f"{s['sample_rate']} Hz" if s.get("sample_rate") else "? Hz", f"overflows {overflows}"]
        if overflows:
            parts[-1] += " XRUN"
        if s.get("running") is False:
            parts.append("STREAM STOPPED")
        if disk:
            parts.append(f"disk {disk}")
        lines += _pack(parts, pad, width)
        peaks = list(s.get("peak_dbfs") or [])
        rmss = list(s.get("rms_dbfs") or [])
        channels = list(s.get("channels") or range(1, max(len(peaks), len(rmss)) + 1))
        for i, ch in enumerate(channels):
            peak = peaks[i] if i < len(peaks) else None
            rms = rmss[i] if i < len(rmss) else None
            label = f"in{ch}" + (" sync" if ch == s.get("sync_channel") else "")
            line = f"{pad}{label:<9} peak {_db(peak)}  rms {_db(rms)} dBFS  {meter(peak, rms, bar)}"
            if peak is not None and peak >= CLIP_DBFS:
                line += "  CLIP"
            lines.append(line)
    elif kind == "pulse":
        rate = s.get("rate_hz")
        lock = (status.get("pulse_lock") or {}).get(name)
        parts = [f"{rate:.3f} Hz" if rate is not None else "- Hz"]
        if lock:
            parts.append(_LOCK_WORDS.get(lock, lock.replace("off_rate", "OFF RATE")))
        age_pulse = s.get("last_pulse_age_s")
        parts.append(f"last pulse {age_pulse:.2f} s ago" if age_pulse is not None else "no pulse yet")
        parts.append(f"pulses {s.get('pulses', 0)}")
        if s.get("bad_lines"):
            parts.append(f"bad lines {s['bad_lines']}")
        if s.get("connected") is False:
            parts.append("NOT CONNECTED")
        if disk:
            parts.append(f"disk {disk}")
        lines += _pack(parts, pad, width)
    if s.get("error"):
        lines.append(f"{pad}error: {s['error']}")
    return lines


def render(status: dict, recorders: dict[str, dict], now: float, width: int = 100) -> str:
    """One screen of the dashboard, as text (no ANSI codes), every line at most ``width`` long.

    ``status`` is the coordinator's ``status.coordinator`` payload (``{}`` while none has
    arrived), optionally with ``received_at``: when it arrived, on the clock of ``now``
    (``time.monotonic()`` in the monitor). ``recorders`` maps each role to its freshest
    recorder status (``None`` while it has none), each with ``received_at``: when that
    status was fresh, on the same clock (see :class:`Dashboard`). An entry without
    ``received_at`` is shown without a staleness verdict. Roles are listed in the
    coordinator's order, then any others.
    """
    if not status:
        return "coordinator: no status yet"
    width = max(40, int(width))
    bar = max(10, min(30, width - 62))
    state = status.get("state") or "?"
    take = status.get("take")
    if take:
        word = "RECORDING" if state == "recording" else state.upper()
        title = f"{word}  {_take_name(take)}  {_clock(status.get('elapsed_s'))}"
    elif state in ("stopping", "finalizing"):
        # the take being finalized, not the one before it (last_take is that one until this finishes)
        current = status.get("finalizing")
        title = f"{state.upper()}  {_take_name(current)}" if current else state.upper()
    else:
        title = "IDLE  (no take)" if state == "idle" else state.upper()
        last = status.get("last_take") or {}
        if last.get("path"):
            title += f"  last take {_take_name(last['path'])}: {last.get('state')}"
            if last.get("verdict"):
                title += f", sync {last['verdict']}"
    disk = _gib(status.get("disk_free_bytes"))
    if disk:
        gap = max(2, width - len(title) - len(disk) - len(" free"))
        title += " " * gap + f"{disk} free"
    second = f"coordinator {state}"
    if status.get("root"):
        second += f"  root {status['root']}"
    age = _age(status, now)
    if age is not None and age > STALE_S:
        second += f"  STALE (no coordinator status for {age:.1f} s)"
    lines = [title, second, "-" * min(width, 100)]
    names = list(status.get("recorders") or {})
    names += [n for n in recorders if n not in names]
    for name in names:
        lines += _recorder_lines(name, recorders.get(name), status, now, bar, width)
    problems = []
    if status.get("last_error"):
        problems.append(f"error: {status['last_error']}")
    last = status.get("last_take") or {}
    if last.get("error") and last.get("error") != status.get("last_error"):
        problems.append(f"last take {_take_name(last.get('path'))}: {last['error']}")
    for path in status.get("abandoned_takes") or ():
        problems.append(f"abandoned take {path}: `rig take recover {path}` finalizes it")
    if problems:
        lines.append("-" * min(width, 100))
        lines += problems
    return "\n".join(line if len(line) <= width else line[: width - 1] + "~" for line in lines)


# ---------------------------------------------------------------------------- merging


class Dashboard:
    """The monitor's view: the latest coordinator status and each recorder's freshest status.

    Feed it every message with :meth:`update`; times are on one monotonic clock (``now``).
    A recorder's status reaches it two ways: inside ``status.coordinator`` (the
    supervisor's latest copy; its freshness is the coordinator's ``t_wall_ns`` minus the
    recorder's, both stamped on the coordinator's host, before the coordinator's message
    arrived) or directly on ``status.<kind>`` (fresh on arrival). The fresher copy wins;
    the supervisor's view (``supervisor``: alive, pid, restarts) is kept from the
    coordinator's.
    """

    def __init__(self) -> None:
        self.coordinator: dict = {}
        self.recorders: dict[str, dict | None] = {}
        self.heard_coordinator = False

    def update(self, topic: str, payload: dict, now: float, *, role: str | None = None) -> None:
        if topic == "status.coordinator":
            self._coordinator(payload, now)
        elif topic.startswith("status."):
            name = role or self._role_for(topic, payload)
            self._offer(name, dict(payload), now)

    def _coordinator(self, payload: dict, now: float) -> None:
        self.heard_coordinator = True
        self.coordinator = {**payload, "received_at": now}
        published = payload.get("t_wall_ns")
        for name, s in (payload.get("recorders") or {}).items():
            if s is None:
                self.recorders[name] = None
                continue
            stamp = s.get("t_wall_ns")
            lag = max(0.0, (published - stamp) / 1e9) if published is not None and stamp is not None else 0.0
            self._offer(name, dict(s), now - lag)

    def _offer(self, name: str, payload: dict, fresh_at: float) -> None:
        old = self.recorders.get(name)
        if old is not None and (old.get("received_at") or -math.inf) > fresh_at:
            if "supervisor" in payload:  # an older copy of the status, but the supervisor's view is current
                old["supervisor"] = payload["supervisor"]
            return
        if "supervisor" not in payload and old is not None and "supervisor" in old:
            payload["supervisor"] = old["supervisor"]
        payload["received_at"] = fresh_at
        self.recorders[name] = payload

    def _role_for(self, topic: str, payload: dict) -> str:
        kind = topic.split(".", 1)[1]
        known = {n: s for n, s in self.recorders.items() if s is not None}
        by_pid = [n for n, s in known.items() if payload.get("pid") is not None and s.get("pid") == payload.get("pid")]
        if len(by_pid) == 1:
            return by_pid[0]
        by_kind = [n for n, s in known.items() if s.get("kind") == kind]
        return by_kind[0] if len(by_kind) == 1 else kind

    def snapshot(self, now: float, endpoint: str) -> dict:
        """The merged status as plain JSON data (``received_at`` replaced by ages in ``monitor``)."""
        out = {k: v for k, v in self.coordinator.items() if k != "received_at"}
        recorders: dict[str, dict | None] = {}
        ages: dict[str, float | None] = {}
        for name, s in self.recorders.items():
            recorders[name] = None if s is None else {k: v for k, v in s.items() if k != "received_at"}
            age = _age(s, now)
            ages[name] = None if age is None else round(age, 3)
        out["recorders"] = recorders
        coordinator_age = _age(self.coordinator, now)
        stale = [n for n, a in ages.items() if a is not None and a > STALE_S]
        if coordinator_age is not None and coordinator_age > STALE_S:
            stale.append("coordinator")
        out["monitor"] = {
            "endpoint": endpoint,
            "t_wall_ns": time.time_ns(),
            "coordinator_age_s": None if coordinator_age is None else round(coordinator_age, 3),
            "recorder_age_s": ages,
            "stale": sorted(stale),
        }
        return out


# ---------------------------------------------------------------------------- the command


def _waiting_message(endpoint: str) -> str:
    return f"no coordinator publishing on {endpoint}: is `rig record`/`rig session run` running?"


def _subscribers(config: Any) -> tuple[str, list[tuple[str | None, Any]]]:
    """The coordinator's status endpoint and the subscribers to poll: ``[(role or None, subscriber)]``."""
    from rig.bus import StatusSubscriber, is_loopback

    endpoint = config.bus.status
    curve = bus_client_curve(config, endpoint)
    subs: list[tuple[str | None, Any]] = [(None, StatusSubscriber(endpoint, ("status.",), curve=curve))]
    base = config.bus.recorder_base_port
    if base is not None and is_loopback(endpoint):
        # The supervisor's fixed port plan: recorder i publishes on base + 2i + 1, on loopback.
        for i, (role, device) in enumerate(config.devices.items()):
            subs.append((role, StatusSubscriber(f"tcp://127.0.0.1:{base + 2 * i + 1}", (f"status.{device.kind}",))))
    return endpoint, subs


def _pump(subs: list[tuple[str | None, Any]], dash: Dashboard) -> int:
    n = 0
    for role, sub in subs:
        while (msg := sub.receive(timeout=0)) is not None:
            dash.update(msg[0], msg[1], time.monotonic(), role=role)
            n += 1
    return n


def _screen(dash: Dashboard, endpoint: str, now: float, width: int) -> str:
    head = f"rig monitor  {endpoint}  {time.strftime('%H:%M:%S')}"
    if not dash.heard_coordinator:
        return f"{head}\nwaiting: {_waiting_message(endpoint)}"
    return head + "\n" + render(dash.coordinator, dash.recorders, now, width)


def monitor_command(args: argparse.Namespace) -> int:
    """``rig monitor``: see the module docstring.

    Exit 0 (Ctrl-C, --duration, --once), 1 no coordinator, 2 bad config.
    """
    from rig.bus import BusError, CurveKeyError
    from rig.coordinator.config import ConfigError, load_config

    try:
        config = load_config(args.config)
        endpoint, subs = _subscribers(config)
    except (ConfigError, CurveKeyError, BusError, ValueError, OSError) as exc:
        print(f"rig monitor: {exc}", file=sys.stderr)
        return 2
    timeout = ONCE_TIMEOUT if args.timeout is None else args.timeout
    dash = Dashboard()
    tty = sys.stdout.isatty() and not args.json
    try:
        previous = signal.signal(signal.SIGTERM, stop_on_sigterm)
    except ValueError:  # not the main thread (called from a test's thread): Ctrl-C still works
        previous = None
    try:
        if args.once:
            deadline = time.monotonic() + timeout
            while not dash.heard_coordinator:
                if time.monotonic() > deadline:
                    print(f"rig monitor: {_waiting_message(endpoint)} (waited {timeout:g} s)", file=sys.stderr)
                    return 1
                if not _pump(subs, dash):
                    time.sleep(0.02)
            _pump(subs, dash)
            now = time.monotonic()
            screen = json.dumps(dash.snapshot(now, endpoint)) if args.json else _screen(dash, endpoint, now, 100)
            print(screen, flush=True)
            return 0
        started = time.monotonic()
        period = REFRESH_TTY if tty else REFRESH_PLAIN
        next_draw = started + (0.0 if tty else period)
        warned = drawn = shown_status = False
        while args.duration is None or time.monotonic() - started < args.duration:
            if not _pump(subs, dash):
                time.sleep(0.02)
            now = time.monotonic()
            first_status = dash.heard_coordinator and not shown_status  # show it at once, not a second later
            if now < next_draw and not first_status:
                continue
            shown_status = dash.heard_coordinator
            next_draw = max(next_draw + period, now + period / 2) if not first_status else now + period
            if args.json:
                if dash.heard_coordinator:
                    print(json.dumps(dash.snapshot(now, endpoint)), flush=True)
                elif not warned and now - started > timeout:
                    warned = True
                    print(f"rig monitor: {_waiting_message(endpoint)} (still waiting)", file=sys.stderr, flush=True)
                continue
            width = shutil.get_terminal_size((100, 24)).columns if tty else 100
            text = _screen(dash, endpoint, now, width)
            if tty:  # home, overwrite line by line, clear the rest: no flicker from a full clear
                body = "".join(line + _ERASE_LINE + "\n" for line in text.splitlines())
                sys.stdout.write(("" if drawn else _CLEAR) + _HOME + body + _ERASE_BELOW)
                sys.stdout.flush()
                drawn = True
            else:
                print(text + "\n", flush=True)
    except KeyboardInterrupt:
        return 0
    finally:
        for _, sub in subs:
            sub.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    if not dash.heard_coordinator:
        print(f"rig monitor: {_waiting_message(endpoint)} (waited {args.duration:g} s)", file=sys.stderr)
        return 1
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig monitor`` to the ``rig`` parser's commands."""
    p = commands.add_parser(
        "monitor",
        help="live dashboard of a running coordinator (levels, fps, pulse lock, disk)",
        description="Show the status of a running coordinator and its recorders.",
    )
    p.add_argument(
        "--config", metavar="rig.toml", help="the rig configuration, for [bus] status (default: the embedded one)"
    )
    p.add_argument("--once", action="store_true", help="wait for one coordinator status, print it, exit (1 if none)")
    p.add_argument("--json", action="store_true", help="print the merged status as JSON lines instead of the dashboard")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument(
        "--timeout", type=float, metavar="S", help=f"--once: seconds to wait for a status (default {ONCE_TIMEOUT:g})"
    )
    p.set_defaults(run=monitor_command)


def main(argv: list[str] | None = None) -> int:
    """``python -m rig.cli.monitor ...``: the command on its own (same arguments as ``rig monitor``)."""
    parser = argparse.ArgumentParser(prog="rig")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["monitor", *(sys.argv[1:] if argv is None else argv)])
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
