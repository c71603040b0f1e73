"""The live hand-off into the cluster: each take the rig hands off is processed as soon as it is ready.

::

    import threading
    from features.campaign_follow import follow_campaign

    stop = threading.Event()                      # set it (a signal handler, another thread) to end
    result = follow_campaign("/data/takes", endpoint="tcp://127.0.0.1:5702", scheduler="tcp://10.0.0.5:8786",
                             steps=("features", "export", "report"), stop=stop)
    result["takes"]                               # [{"name", "take_path", "state": "acked" | "pending", ...}]

``rig campaign follow ROOT`` runs it. A :class:`rig.handoff.TakeConsumer` named ``campaign``
(its own acknowledgements in ``<root>/spool/consumers/campaign/``) yields the spool's backlog,
then each ``take.ready`` as the coordinator announces it (CURVE when the endpoint is not on
this host, as the bus requires). Each take's steps are planned with the same keys as
:func:`features.campaign.run_campaign` — a take a run already processed costs no task — and
submitted to the scheduler; the entry is **acknowledged only when every task of the take has
finished**: done, or reported (a take that is not ready or fails verification, whose reason is
in the run manifest). A task the cluster lost beyond its retries, a take whose folder this
machine cannot see, or a follow stopped while tasks ran leave the entry pending: the next
follow (or run) does it. ``analyze`` is per session and is left to ``rig campaign run``.

The run manifest (``<root>/campaign/runs/<utc>-follow.json``) is rewritten as each take ends.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from .campaign import (
    CampaignError,
    ProgressCallback,
    Unit,
    check_placement,
    check_steps,
    cluster_info,
    connect,
    is_calibration,
    plan,
    record_done,
    step_version,
    submit,
    task_record,
    write_run_manifest,
)

__all__ = ["CONSUMER_NAME", "follow_campaign"]

log = logging.getLogger(__name__)

#: The hand-off consumer the campaign acknowledges as.
CONSUMER_NAME = "campaign"
_POLL_S = 0.2
_LISTEN_WAIT_S = 0.5  # the listener looks at `done` this often


@dataclass
class _Take:
    """A handed-off take with tasks on the cluster."""

    entry: dict[str, Any]
    futures: dict[Any, Unit]
    skipped: int
    records: list[dict[str, Any]] = field(default_factory=list)


def follow_campaign(
    root: str | os.PathLike[str],
    *,
    endpoint: str | None,
    scheduler: str = "local",
    workers: int = 2,
    steps: Iterable[str] = ("features", "export", "report"),
    retries: int = 2,
    path_map: dict[str, str] | None = None,
    curve: Any = None,
    stop: threading.Event | None = None,
    idle_exit_s: float | None = None,
    rescan_s: float = 5.0,
    on_start: Callable[[dict[str, Any]], None] | None = None,
    on_progress: ProgressCallback | None = None,
    on_take: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Follow the hand-off of the rig whose storage root is ``root`` (module docstring) until ``stop`` is set.

    ``endpoint`` is the coordinator's hand-off PUB (``None``: the spool only, listed every
    ``rescan_s``); ``curve`` a :class:`rig.bus.curve.ClientCurve` for an endpoint on another
    host. ``idle_exit_s``: also end once nothing has been in flight or new for that long.
    ``on_take`` is called with each take's line of the result as it ends.
    """
    from rig.handoff import TakeConsumer

    root = Path(root).resolve()
    steps = check_steps(steps)
    if "analyze" in steps:
        raise CampaignError("analyze is one task per session: run it with `rig campaign run ROOT --steps analyze`")
    if not root.is_dir():
        raise CampaignError(f"{root} is not a folder (the rig's storage root)")
    stop = stop or threading.Event()
    versions = {s: step_version(s) for s in steps}
    follower = _Follower(root, steps, versions, retries, path_map, on_progress, on_take)
    started = time.perf_counter()
    with connect(scheduler, workers, retries) as client:
        follower.info = cluster_info(client, scheduler)
        check_placement(client, root, [], path_map, versions)
        entries: queue.Queue = queue.Queue()
        done_listening = threading.Event()
        listener = threading.Thread(
            target=_listen,
            args=(TakeConsumer, root, endpoint, curve, rescan_s, entries, done_listening),
            name="rig.campaign.follow",
            daemon=True,
        )
        listener.start()
        if on_start is not None:
            on_start({**follower.info, "endpoint": endpoint, "consumer": CONSUMER_NAME})
        try:
            follower.loop(client, entries, stop, idle_exit_s)
        finally:
            done_listening.set()
            listener.join(timeout=5.0)
    return follower.finish(time.perf_counter() - started)


def _listen(consumer_class, root: Path, endpoint, curve, rescan_s: float, out: queue.Queue, done: threading.Event):
    """The listener thread: the consumer's backlog, each live take.ready, the spool again every ``rescan_s``."""
    try:
        with consumer_class(root, endpoint, name=CONSUMER_NAME, curve=curve, rescan_s=rescan_s) as consumer:
            next_scan = 0.0
            while not done.is_set():
                if time.monotonic() >= next_scan:  # what is still pending comes again: the follower keeps what it saw
                    for entry in consumer.pending():
                        out.put(entry)
                    next_scan = time.monotonic() + rescan_s
                for entry in consumer.receive(min(_LISTEN_WAIT_S, max(0.0, next_scan - time.monotonic()))):
                    out.put(entry)
    except Exception as exc:  # the subscription could not be made, the spool not read: the follower says so and ends
        out.put(exc)


class _Follower:
    """The main thread's side: plans and submits each entry, acknowledges it when its tasks end."""

    def __init__(self, root: Path, steps, versions, retries: int, path_map, on_progress, on_take) -> None:
        from rig.handoff import TakeConsumer

        self.root, self.steps, self.versions = root, steps, versions
        self.retries, self.path_map = retries, path_map
        self.on_progress, self.on_take = on_progress, on_take
        self.acks = TakeConsumer(root, None, name=CONSUMER_NAME)  # acknowledgements only: no socket
        self.info: dict[str, Any] = {}
        self.seen: set[tuple[str, Any]] = set()
        self.inflight: dict[str, _Take] = {}
        self.takes: list[dict[str, Any]] = []
        self.tasks: list[dict[str, Any]] = []
        self.skipped = 0
        self.manifest: Path | None = None
        self.started_utc = _dt.datetime.now(_dt.timezone.utc)

    def loop(self, client, entries: queue.Queue, stop: threading.Event, idle_exit_s: float | None) -> None:
        last_activity = time.monotonic()
        while not stop.is_set():
            try:
                got = entries.get(timeout=_POLL_S)
            except queue.Empty:
                got = None
            if isinstance(got, Exception):
                raise CampaignError(f"cannot follow the hand-off: {got}") from got
            if got is not None and self._new(got):
                self._start(client, got)
                last_activity = time.monotonic()
            if self._reap():
                last_activity = time.monotonic()
            if idle_exit_s is not None and not self.inflight and time.monotonic() - last_activity >= idle_exit_s:
                return

    def _new(self, entry: dict[str, Any]) -> bool:
        ident = (str(entry.get("name")), entry.get("t_wall_ns"))
        if ident in self.seen:
            return False
        self.seen.add(ident)
        return True

    def _start(self, client, entry: dict[str, Any]) -> None:
        from calibration.profile import newest_profiles

        name, path = entry.get("name"), entry.get("take_path")
        if is_calibration(entry.get("manifest")):
            self._ended(entry, "acked", note="calibration take: not processed")
            return
        take = Path(path) if isinstance(path, str) and path else None
        if take is None or not take.is_dir():
            self._ended(entry, "pending", note=f"take folder {path!r} not visible here")
            return
        profiles = newest_profiles(self.root)
        todo, skipped = plan(self.root, [(s, take) for s in self.steps], self.versions, profiles)
        self.skipped += len(skipped)
        if not todo:
            self._ended(entry, "acked", skipped=len(skipped), note="up to date")
            return
        futures = {submit(client, self.root, u, self.retries, self.path_map, profiles): u for u in todo}
        self.inflight[str(name)] = _Take(entry, futures, len(skipped))
        log.info("campaign follow: take %s handed off, %d task(s) submitted", name, len(futures))

    def _reap(self) -> bool:
        """Record the takes whose tasks have all ended; whether any did."""
        ended = [n for n, t in self.inflight.items() if all(f.done() for f in t.futures)]
        for name in ended:
            take = self.inflight.pop(name)
            for future, unit in take.futures.items():
                record = task_record(future, unit)
                take.records.append(record)
                self.tasks.append(record)
                if record["ok"]:
                    record_done(self.root, record)
                if self.on_progress is not None:
                    self.on_progress(len(self.tasks), len(self.tasks) + self._pending_tasks(), record)
            lost = [r for r in take.records if r.get("lost")]
            state = "pending" if lost else "acked"
            note = f"{len(lost)} task(s) lost by the cluster: left pending" if lost else None
            self._ended(take.entry, state, records=take.records, skipped=take.skipped, note=note)
        return bool(ended)

    def _pending_tasks(self) -> int:
        return sum(len(t.futures) for t in self.inflight.values())

    def _ended(self, entry, state: str, *, records=(), skipped: int = 0, note: str | None = None) -> None:
        name = str(entry.get("name"))
        if state == "acked":
            try:
                self.acks.ack(name)
            except KeyError:  # announced without a spool entry: nothing to acknowledge
                state = "done"
        line = {
            "name": name,
            "take_path": entry.get("take_path"),
            "state": state,
            "ran": sum(1 for r in records if r["ok"]),
            "failed": sum(1 for r in records if not r["ok"]),
            "skipped": skipped,
            "note": note,
        }
        self.takes.append(line)
        if note and state == "pending":
            log.warning("campaign follow: take %s: %s", name, note)
        self.manifest = write_run_manifest(self.root, self.summary(None), self.manifest_path())
        if self.on_take is not None:
            self.on_take(line)

    def manifest_path(self) -> Path:
        if self.manifest is None:
            stamp = self.started_utc.strftime("%Y%m%dT%H%M%S.%fZ")
            self.manifest = self.root / "campaign" / "runs" / f"{stamp}-follow.json"
        return self.manifest

    def summary(self, elapsed_s: float | None) -> dict[str, Any]:
        return {
            "kind": "follow",
            "root": str(self.root),
            **self.info,
            "steps": list(self.steps),
            "versions": self.versions,
            "ran": sum(1 for t in self.tasks if t["ok"]),
            "failed": sum(1 for t in self.tasks if not t["ok"]),
            "skipped": self.skipped,
            "interrupted": sorted(self.inflight),
            "elapsed_s": None if elapsed_s is None else round(elapsed_s, 3),
            "takes": self.takes,
            "tasks": self.tasks,
        }

    def finish(self, elapsed_s: float) -> dict[str, Any]:
        """The summary once the follow ends (takes still in flight are ``interrupted``: pending in the spool)."""
        result = self.summary(elapsed_s)
        result["manifest"] = str(write_run_manifest(self.root, result, self.manifest_path()))
        self.acks.close()
        return result
