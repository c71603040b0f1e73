"""The take lifecycle: create → recording → stop → finalize → ready; verify; recover; info.

::

    from rig.take.lifecycle import create_take, finalize, verify, recover, info

    take = create_take("/data/rig", "S01", "T003", participants=("P01", "P02"),
                       devices={"mocap": "natnet://10.0.0.5", "audio": "sounddevice://OctaMic?channels=1,2,3&sync=3"},
                       rates={"fps": 90, "sample_rate": 48_000})
    take.event("mark", label="topic 2")          # one JSON line in events.jsonl, flushed
    ...                                          # the recorders write take.path/mocap, audio, pulse
    take.stop()                                  # state "stopped", stop times
    manifest = finalize(take.path)               # motion.npz, sync.npz/json, checksums → "ready"
    verify(take.path).ok                         # every listed file as finalize saw it
    verify(take.path).status                     # "ok" | "damaged" (bad records cost only themselves) | "failed"
    recover(path)                                # after kill -9 / power loss → "recovered", finalized
    read_audio(take.path, a, b)                  # audio positions a..b (sync map's audio_sample), any segment

``take.json`` (the manifest; written atomically: tmp + fsync + ``os.replace``)::

    format              1
    session, take       the validated names
    participants        list of validated names
    protocol_step       free text or null
    devices             {role: URL}, e.g. {"mocap": "natnet://…", "audio": "sounddevice://…"}
    rates               {"fps": …, "sample_rate": …, "pulse_divider": …} as configured
    audio               {"sync_column": int | null, "ltc_column": int | null, "ltc_rate": str | null}:
                        0-based columns of input.rf64 holding the genlock pulse and the SMPTE LTC,
                        and the LTC's rate ("24", "25", "29.97df", "30"; null: detected); from the
                        ``audio`` argument, else the audio URL's ``sync=``, ``ltc=``, ``ltc_rate=``
    state               recording | stopped | ready | recovered | failed
    started_utc, started_utc_ns, started_host_ns        (host_ns: time.perf_counter_ns)
    stopped_utc, stopped_utc_ns, stopped_host_ns        (set by stop, null before)
    software            {"name": "talking-hands-rig", "version": rig.__version__}
    --- written by finalize:
    finalized_utc
    files               {relative path: {"size": bytes, "sha256": hex}} of every file but take.json; a record file
                        (``*.rec``) also has ``"records"``: its valid records, and ``"bad_regions"``:
                        [[offset, length, records or null], ...] if some of it did not read back (finalize
                        read around it):
                        what :func:`verify` localizes later damage with
    motion              {"frames": {performer: n}, "performers": [...], "malformed": n} or null
    mocap               {"datagrams": n, "frames": n, "fps": f, "fps_source": ...} or null
    audio_summary       {"sample_rate", "channels", "frames", "seconds", "blocks", "overflows", "sync_edges",
                        "ltc_frames",
                        "files": [{"path": "audio/input.rf64", "first_position": 0, "frames": n}, ...]} or null
                        (``frames`` is the total over ``files``; ``overflows`` counts the interface's flags;
                        ``ltc_frames``: LTC frames decoded on the LTC column, null without one)
    sync                {"method", "verdict", "frames", "mapped_frames", "warnings"} or null
    segments            {role: [segment dirs]}, e.g. {"mocap": ["mocap", "mocap/segment-1"], "audio": ["audio"],
                        "pulse": []}: every recorder segment found (see below)
    warnings            what went wrong in a part (no audio, no mocap, a recorder restart, ...): finalize
                        never raises for those, never deletes data
    recovery            (recover only) {"at_utc", "previous_state", "records": {file: {...}}, "audio": {...}}

Every reader of ``take.json`` (:func:`read_manifest`: verify, finalize, recover, info and the
consumers' :func:`rig.take.aligned.open_aligned`) holds it to the rules its values are made with
(:func:`check_manifest`, the same checks :func:`create_take` applies to its arguments): at most
16 MiB (a bounded read) and 32 levels deep, finite numbers only, no unknown top-level key, names
by :func:`rig.store.validate_name`, at most 16 participants, a protocol step of at most 4000
characters, the cast's assets names and channels 1 to 256, ``devices`` roles names and URLs of
at most 8192 characters, rates in rig.toml's ranges, the audio columns within the audio's
channels, and every path (``segments``, ``audio_summary.files``, ``files``) relative, normalised,
inside the take. A violation is a :class:`TakeError` naming take.json, the key path and the
problem (``take.json: cast.P01.channel: 99999999999 is not an audio input (1 to 256)``).

``events.jsonl`` is an append-only journal: one JSON object a line, ``{"utc", "host_ns",
"kind", ...}``, flushed per line. It is checksummed as of finalize; :func:`verify` accepts
later appended lines (the listed prefix must still match), any other file must match exactly.

Damage (a flipped bit on a disk, a bad copy): every record of a record file has its own CRC,
so a bad record costs that record. :func:`verify` scans a record file whose checksum no
longer matches and, when the damage is confined to whole records (the count finalize kept
is accounted for), reports it as ``damaged`` (which records, at which byte offsets) instead of
failing; the take stays usable with a warning (:func:`rig.take.aligned.open_aligned`).
Readers skip bad records (``resync``). A lost or unreadable ``mocap/stream.json`` is
re-derived from the datagrams at finalize (:func:`rig.take.motion.read_stream_info`), with a
warning saying what.

Recorder segments: a recorder that crashes during a take is restarted by the supervisor
into ``<role>/segment-1/``, ``segment-2/`` ... (segment 0 is ``<role>/`` itself; order by the
numeric N: :func:`rig.store.layout.segment_dirs`). Finalize reads every segment of every role
in order: the mocap segments into one ``motion.npz`` and one frame log (Motive's frame
numbers run on across a recorder restart: the restart is a gap of missing frames), the pulse
segments concatenated (the box's index runs on), the audio segments as below. Each restart
is a warning (``"mocap: recorder restarted 1 time(s): 2 segments"``).

Finalize's work is spread over the machine's two cores (it runs after the take, when the
recorders are idle): the recorders' files are hashed and the sync channel's edges found (and
the LTC decoded) on worker threads while the motion decodes, and motion.npz is written (and hashed) by a thread
while the sync map is computed. Each result is used only if it still describes the file on
disk (inode, size, mtime), so the manifest is the one a serial run would write.

Audio positions (the sync map's ``audio_sample``, ``audio_summary.files``, :func:`read_audio`)
index the **concatenation** of the segments' ``input.rf64`` files in order, segment 0 first
(:func:`rig.take.audio_files.audio_segments`). Within one file a position is the block log's
``first_sample`` minus that of the file's first block (overflowed blocks are not counted by
the capture, so the two agree) plus the frames of the earlier files: each restarted
recorder's PortAudio stream counts from its own origin. The first block of every later
segment is marked like an overflow (``AudioLog.block_overflow``): samples were lost there,
and the sync map measures how many from the pulse train (``sync.json`` ``gaps``).
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import rig
from rig.store import RecordFileError, create_take_dir, validate_name
from rig.store import recover as recover_records
from rig.store.atomic import sha256_file, write_json_atomic
from rig.store.layout import AUDIO_DIR, AUDIO_FILE, JOURNAL, MANIFEST, data_files, segment_dirs
from rig.store.records import RecordReader
from rig.store.record_scan import scan_damage

from .damage import check_records, known_regions
from .errors import TakeError
from .pipeline import finalize
from .journal import append_event, utc_text
from .manifest import (
    FORMAT,
    MAX_PARTICIPANTS,
    Manifest,
    check_take_fields,
    is_count,
    path_problem,
    read_manifest,
    validate_cast,
)

log = logging.getLogger(__name__)

__all__ = [
    "Take",
    "TakeError",
    "UNFINISHED",
    "VerifyReport",
    "create_take",
    "info",
    "open_take",
    "recover",
    "verify",
]


class Take:
    """A take being recorded: its directory, its manifest, its event journal."""

    def __init__(self, path: Path, manifest: dict):
        self.path = Path(path)
        self.manifest = manifest
        self._events = open(self.path / JOURNAL, "a", encoding="utf-8")
        #: ``listener(entry)`` after each journaled event (the coordinator's live LSL markers); one that raises
        #: is dropped, the journal goes on.
        self.listener: Callable[[dict], None] | None = None

    def event(self, kind: str, **fields: Any) -> dict:
        """Append one event (``{"utc", "host_ns", "kind", **fields}``) to events.jsonl, flushed."""
        entry = {"utc": utc_text(time.time_ns()), "host_ns": time.perf_counter_ns(), "kind": str(kind), **fields}
        self._events.write(json.dumps(entry, default=str) + "\n")
        self._events.flush()
        if self.listener is not None:
            try:
                self.listener(entry)
            except Exception:
                self.listener = None
                log.exception("%s: the event listener failed: it gets no more events", self.path)
        return entry

    def stop(self) -> dict:
        """Mark the take stopped (stop times in UTC and host monotonic); returns the manifest."""
        utc_ns, host_ns = time.time_ns(), time.perf_counter_ns()
        self.manifest.update(
            state="stopped", stopped_utc=utc_text(utc_ns), stopped_utc_ns=utc_ns, stopped_host_ns=host_ns
        )
        write_json_atomic(self.path / MANIFEST, self.manifest)
        self.event("stop")
        return self.manifest

    def close(self) -> None:
        if not self._events.closed:
            self._events.close()

    def __enter__(self) -> "Take":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Take({str(self.path)!r}, state={self.manifest.get('state')!r})"


def create_take(
    root: str | os.PathLike[str],
    session: str,
    take: str,
    *,
    participants=(),
    protocol_step: str | None = None,
    devices: dict[str, str] | None = None,
    rates: dict | None = None,
    audio: dict | None = None,
    cast: dict[str, dict] | None = None,
) -> Take:
    """Create ``<root>/<session>/<take>/`` exclusively, write its manifest (state "recording"), open its journal.

    Names (session, take, every participant) must match ``[A-Za-z0-9_-]{1,64}``
    (:class:`rig.store.InvalidNameError`); an existing take raises :class:`rig.store.TakeExistsError`.
    ``audio`` may give ``{"sync_column": k, "ltc_column": m, "ltc_rate": "30"}`` (0-based
    columns of input.rf64); otherwise the audio URL's ``sync=``, ``ltc=`` and ``ltc_rate=`` say.
    ``cast`` says who is who:
    ``{participant: {"asset": "Performer1", "channel": 1}}`` (the Motive skeleton asset and the
    1-based audio column of the participant's headset), for the consumers of the take.
    """
    participants = [validate_name("participant", p) for p in participants]
    if len(participants) > MAX_PARTICIPANTS:
        raise ValueError(f"participants: at most {MAX_PARTICIPANTS} in one take, not {len(participants)}")
    cast = validate_cast(cast or {}, participants)
    # the rules read_manifest holds take.json to (check_manifest)
    check_take_fields(protocol_step=protocol_step, devices=devices, rates=rates, audio=audio)
    path = create_take_dir(root, session, take)  # validates session and take first
    utc_ns, host_ns = time.time_ns(), time.perf_counter_ns()
    manifest = {
        "format": FORMAT,
        "session": session,
        "take": take,
        "participants": participants,
        "protocol_step": protocol_step,
        "devices": dict(devices or {}),
        "rates": dict(rates or {}),
        "audio": dict(audio or {}),
        "state": "recording",
        "started_utc": utc_text(utc_ns),
        "started_utc_ns": utc_ns,
        "started_host_ns": host_ns,
        "stopped_utc": None,
        "stopped_utc_ns": None,
        "stopped_host_ns": None,
        "software": {"name": "talking-hands-rig", "version": rig.__version__},
        "cast": cast,
    }
    view = Manifest(manifest)
    manifest["audio"].setdefault("sync_column", view.sync_column)
    manifest["audio"].setdefault("ltc_column", view.ltc_column)
    if manifest["audio"]["ltc_column"] is not None:
        manifest["audio"].setdefault("ltc_rate", view.ltc_rate)
    write_json_atomic(path / MANIFEST, manifest)
    t = Take(path, manifest)
    t.event("create", session=session, take=take)
    return t


def open_take(take_dir: str | os.PathLike[str]) -> Take:
    """An existing take (to add events or stop it)."""
    return Take(Path(take_dir), read_manifest(take_dir))


# ---------------------------------------------------------------------------- verify


@dataclass
class VerifyReport:
    """What :func:`verify` found: ``status`` is ``"ok"``, ``"damaged"`` or ``"failed"``.

    * ``ok``: every listed file is as finalize saw it and every record reads back;
    * ``usable`` (``status == "damaged"`` when not ``ok``): no problem but ``damaged``
      records: bad records in record files that cost those records only (each record has
      its own CRC; the rest of the file checks out and the count the manifest kept at
      finalize is accounted for). The take is used as it is, with a warning;
    * otherwise ``problems`` says what failed: a missing or resized file, a checksum the
      record CRCs cannot explain (audio samples, motion.npz, sync files, JSON), a torn tail,
      an unreadable file header, a malformed take.json.

    ``damaged``: ``{file: [{"offset", "bytes", "records", "first_record", "record_offsets", "since"}, ...]}``,
    one entry a damaged region: its byte offset and length, how many records it held
    (``None``: at least one, the headers no longer say), the 0-based number of the first
    (``None`` when an earlier region's count is not known), their byte offsets when known,
    and ``since``: ``"at finalize"`` (finalize already read around it) or ``"after finalize"``.
    """

    ok: bool
    problems: list[str] = field(default_factory=list)
    checked: int = 0  # files checked against the manifest
    damaged: dict[str, list[dict]] = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.ok

    @property
    def usable(self) -> bool:
        """No problem: intact, or damaged in whole records only."""
        return not self.problems

    @property
    def status(self) -> str:
        return "ok" if self.ok else "damaged" if self.usable else "failed"

    @property
    def damaged_records(self) -> int:
        """Records lost to damage (a region whose count is unknown counts as one: at least that many)."""
        return sum(r["records"] or 1 for regions in self.damaged.values() for r in regions)

    def damage_lines(self) -> list[str]:
        """One line a damaged region, e.g.

        ``"mocap/packets.rec: record 93 at byte 991234 (10748 bytes) damaged after finalize"``.
        """
        out = []
        for rel, regions in self.damaged.items():
            for r in regions:
                n = r["records"]
                what = (
                    f"record {r['first_record']}"
                    if n == 1 and r["first_record"] is not None
                    else f"records {r['first_record']}-{r['first_record'] + n - 1}"
                    if n and r["first_record"] is not None
                    else f"{n} records"
                    if n
                    else "at least 1 record"
                )
                out.append(f"{rel}: {what} at byte {r['offset']} ({r['bytes']} bytes) damaged {r['since']}")
        return out

    def summary(self) -> str:
        """``"ok"``, ``"usable: 1 damaged record in 1 file (mocap/packets.rec)"`` or ``"failed: N problem(s)"``."""
        if self.ok:
            return f"ok: {self.checked} files as finalized"
        if self.usable:
            n = self.damaged_records
            plural = "s" if n != 1 else ""
            return f"usable: {n} damaged record{plural} in {len(self.damaged)} file(s) ({', '.join(self.damaged)})"
        return f"failed: {len(self.problems)} problem(s)"

    def __str__(self) -> str:
        return "\n".join(
            [self.summary()]
            + [f"  damaged: {line}" for line in self.damage_lines()]
            + [f"  problem: {p}" for p in self.problems]
        )


_SHA256_HEX = frozenset("0123456789abcdef")


def _entry_problem(take_dir: Path, rel: Any, entry: Any) -> str | None:
    """What is wrong with one ``files`` entry of a manifest (a crafted one must not reach outside the take), or None."""
    where = f"{MANIFEST}: files[{rel!r}]"
    bad = path_problem(rel)
    if bad is not None:
        return f"{where}: {bad}"
    if rel == MANIFEST:
        return f"{where}: the manifest cannot list itself"
    if not isinstance(entry, dict):
        return f"{where}: not an object"
    if not is_count(entry.get("size")):
        return f"{where}: size {entry.get('size')!r} is not a byte count"
    sha = entry.get("sha256")
    if not isinstance(sha, str) or len(sha) != 64 or not set(sha) <= _SHA256_HEX:
        return f"{where}: sha256 {sha!r} is not 64 lowercase hex digits"
    if "records" in entry and not is_count(entry["records"]):
        return f"{where}: records {entry['records']!r} is not a count"
    regions = entry.get("bad_regions", [])
    if not isinstance(regions, list) or not all(
        isinstance(r, list)
        and len(r) in (2, 3)
        and is_count(r[0])
        and is_count(r[1])
        and (len(r) == 2 or r[2] is None or is_count(r[2]))
        for r in regions
    ):
        return f"{where}: bad_regions {regions!r} is not a list of [offset, length, records or null]"
    try:  # a symlink (or a crafted path) that leads out of the take
        (take_dir / rel).resolve().relative_to(take_dir.resolve())
    except ValueError:
        return f"{where}: leads outside the take directory"
    except OSError as exc:
        return f"{where}: {exc}"
    return None


def verify(take_dir: str | os.PathLike[str]) -> VerifyReport:
    """Check a finalized take: take.json itself, every listed file with its size and sha256, record files readable.

    A record file whose checksum no longer matches at its finalized size is scanned record by
    record: damage confined to whole records is reported in ``damaged`` (the take stays
    usable), anything else is a problem; see :class:`VerifyReport`. Manifests written before
    finalize kept record counts are checked as before (any difference is a problem). Never
    raises for what is on disk: a missing or malformed take.json is a problem too.
    """
    take_dir = Path(take_dir)
    problems: list[str] = []
    try:
        manifest = read_manifest(take_dir)
    except TakeError as exc:
        return VerifyReport(False, [str(exc)])
    files = manifest.get("files")
    if files is None:
        return VerifyReport(False, [f"{MANIFEST}: no file list (state {manifest['state']!r}: not finalized)"])
    if not isinstance(files, dict):
        return VerifyReport(False, [f"{MANIFEST}: files is a JSON {type(files).__name__}, not an object"])
    damaged: dict[str, list[dict]] = {}
    counted: set[str] = set()  # record files checked with the counts finalize kept
    for rel, entry in files.items():
        bad = _entry_problem(take_dir, rel, entry)
        if bad is not None:
            problems.append(bad)
            continue
        path = take_dir / rel
        if not path.is_file():
            problems.append(f"{rel}: missing")
            continue
        size = path.stat().st_size
        if rel == JOURNAL:  # an append-only journal: the listed prefix must be unchanged
            if size < entry["size"] or sha256_file(path, entry["size"]) != entry["sha256"]:
                problems.append(f"{rel}: changed (its first {entry['size']} bytes differ from the manifest)")
            continue
        if size != entry["size"]:
            problems.append(f"{rel}: size {size}, manifest says {entry['size']}")
            continue
        same = sha256_file(path) == entry["sha256"]
        if rel.endswith(".rec") and "records" in entry:
            counted.add(rel)
            regions, found = check_records(take_dir, rel, entry, same)
            problems += found
            if regions:
                damaged[rel] = regions
        elif not same:
            problems.append(f"{rel}: sha256 mismatch")
    for rel in data_files(take_dir):
        if rel not in files:
            problems.append(f"{rel}: not in the manifest")
    for path in sorted(take_dir.rglob("*.rec")):
        rel = path.relative_to(take_dir).as_posix()
        if rel in counted:
            continue
        try:
            with RecordReader(path) as reader:
                for _ in reader:
                    pass
                if reader.truncated_at is not None:
                    problems.append(f"{rel}: torn tail at byte {reader.truncated_at} (run recover)")
        except (RecordFileError, OSError) as exc:
            problems.append(f"{rel}: unreadable: {exc}")
    for directory in segment_dirs(take_dir / AUDIO_DIR):
        rf64 = directory / AUDIO_FILE
        if rf64.exists():
            import soundfile as sf

            try:
                sf.info(rf64)
            except Exception as exc:
                problems.append(f"{rf64.relative_to(take_dir).as_posix()}: unreadable: {exc}")
    for rel, regions in damaged.items():
        for line in VerifyReport(False, damaged={rel: regions}).damage_lines():
            log.warning("%s: %s", take_dir, line)
    return VerifyReport(not problems and not damaged, problems, len(files), damaged)


# ---------------------------------------------------------------------------- recover


#: States of a take that did not finish: recover is for these.
UNFINISHED = ("recording", "stopped", "failed")


def recover(take_dir: str | os.PathLike[str], *, force: bool = False) -> dict:
    """After ``kill -9`` or power loss: cut torn tails (keeping every complete record), check the audio, finalize.

    The take is marked "recovered" with what was dropped (manifest ``recovery`` and the journal).
    A record file corrupt in the middle is left as it is (finalize reads around the damage), and
    so is one of a finished take that finalize counted whole at its present size: a bad region
    at its end is then damage to complete records, not a torn tail.

    Only a take that did not finish (:data:`UNFINISHED`) is recovered: a finished one has its
    files' hashes in the manifest, and finalizing it again would make whatever changed since
    look intact. :class:`TakeError` says so; ``force=True`` re-finalizes it anyway and keeps
    every mismatch against the old hashes (``recovery.mismatches`` and the take's warnings).
    """
    take_dir = Path(take_dir)
    manifest = read_manifest(take_dir)
    mismatches: list[str] = []
    if manifest["state"] not in UNFINISHED:
        if not force:
            raise TakeError(
                f"{take_dir}: the take finished ({manifest['state']}): recover is for takes that did not finish; "
                "`rig take verify` checks this one (recover --force re-finalizes it and reports every file that "
                "changed since)"
            )
        report = verify(take_dir)
        mismatches = report.problems + [f"damaged: {line}" for line in report.damage_lines()]
    records: dict[str, dict] = {}
    problems: list[str] = []
    finished = manifest["state"] not in UNFINISHED
    listed = manifest.get("files") if finished and isinstance(manifest.get("files"), dict) else {}
    for path in sorted(take_dir.rglob("*.rec")):
        rel = path.relative_to(take_dir).as_posix()
        entry = listed.get(rel)
        try:
            if _finalized_whole(path, entry):
                # Finalize saw this file whole at this size: a bad region at its end is damage to complete records
                # (kept, like any other bad record), not a torn tail to cut.
                scanned = scan_damage(path)
                records[rel] = {
                    "records_kept": scanned.valid_records,
                    "bytes_dropped": 0,
                    "original_size": scanned.size,
                }
                continue
            report = recover_records(path)
            records[rel] = {
                "records_kept": report.complete_records,
                "bytes_dropped": report.bytes_dropped,
                "original_size": report.original_size,
            }
        except (RecordFileError, OSError) as exc:
            records[rel] = {"error": str(exc)}
            problems.append(f"{rel}: {exc}")
    audio_files: dict[str, dict] = {}
    for directory in segment_dirs(take_dir / AUDIO_DIR):
        rf64 = directory / AUDIO_FILE
        if not rf64.exists():
            continue
        import soundfile as sf

        rel = rf64.relative_to(take_dir).as_posix()
        try:
            with sf.SoundFile(rf64) as f:
                f.seek(max(0, f.frames - 1))
                f.read(1)
                audio_files[rel] = {
                    "frames": f.frames,
                    "samplerate": f.samplerate,
                    "channels": f.channels,
                    "readable": True,
                }
        except Exception as exc:
            audio_files[rel] = {"readable": False, "error": str(exc)}
            problems.append(f"{rel}: {exc}")
    audio = audio_files.get(f"{AUDIO_DIR}/{AUDIO_FILE}")  # segment 0 (the first recorder process)
    manifest["recovery"] = {
        "at_utc": utc_text(time.time_ns()),
        "previous_state": manifest["state"],
        "records": records,
        "audio": audio,
        "audio_files": audio_files,
        "problems": problems,
        "mismatches": mismatches,
    }
    if mismatches:  # kept in the take's own warnings too: finalize re-hashes, this is what the old hashes said
        manifest["recovery_warnings"] = [f"re-finalized after it had finished; then: {m}" for m in mismatches]
    manifest["state"] = "recovered"
    write_json_atomic(take_dir / MANIFEST, manifest)
    dropped = {rel: r["bytes_dropped"] for rel, r in records.items() if r.get("bytes_dropped")}
    append_event(take_dir, "recovered", bytes_dropped=dropped, problems=problems)
    return finalize(take_dir)


def _finalized_whole(path: Path, entry: Any) -> bool:
    """Whether a manifest entry says finalize counted this record file's records at its size, with no torn tail."""
    if not isinstance(entry, dict) or not is_count(entry.get("records")) or entry.get("size") != path.stat().st_size:
        return False
    return not any(count == 0 for count in known_regions(entry).values())


# ---------------------------------------------------------------------------- info


def info(take_dir: str | os.PathLike[str]) -> dict:
    """A summary: ids, state, duration, frames, audio seconds, sync verdict, warnings."""
    take_dir = Path(take_dir)
    m = read_manifest(take_dir)
    duration = None
    if m.get("stopped_host_ns") and m.get("started_host_ns"):
        duration = (m["stopped_host_ns"] - m["started_host_ns"]) / 1e9
    audio = m.get("audio_summary") or {}
    mocap = m.get("mocap") or {}
    sync = m.get("sync") or {}
    files = m.get("files") if isinstance(m.get("files"), dict) else {}
    return {
        "path": str(take_dir),
        "session": m.get("session"),
        "take": m.get("take"),
        "state": m["state"],
        "participants": m.get("participants", []),
        "protocol_step": m.get("protocol_step"),
        "started_utc": m.get("started_utc"),
        "stopped_utc": m.get("stopped_utc"),
        "duration_s": duration,
        "frames": mocap.get("frames"),
        "fps": mocap.get("fps"),
        "audio_seconds": audio.get("seconds"),
        "sync_method": sync.get("method"),
        "verdict": sync.get("verdict"),
        "bound_s": sync.get("bound_s"),
        "mapped_frames": sync.get("mapped_frames"),
        "audio_gaps": sync.get("audio_gaps"),
        "samples_lost": sync.get("samples_lost"),
        "files": len(files),
        "bytes": sum(f["size"] for f in files.values() if isinstance(f, dict) and is_count(f.get("size"))),
        "damaged_records": _damaged_records(take_dir, files),
        "warnings": list(m.get("warnings") or []) + [f"sync: {w}" for w in sync.get("warnings") or []],
        "recovered": m.get("recovery") is not None,
        "recorder_restarts": {role: len(dirs) - 1 for role, dirs in (m.get("segments") or {}).items() if dirs},
    }


def _damaged_records(take_dir: Path, files: dict) -> dict[str, int]:
    """``{record file: records that do not read back}`` (a CRC pass over the record files, no sha256: that is verify).

    Counted against the manifest's record count where finalize kept one (a region whose
    headers are unreadable counts as the records it costs); otherwise the bad regions found.
    """
    out: dict[str, int] = {}
    for path in sorted(take_dir.rglob("*.rec")):
        rel = path.relative_to(take_dir).as_posix()
        entry = files.get(rel) if isinstance(files.get(rel), dict) else {}
        try:
            scan = scan_damage(path)
        except (RecordFileError, OSError):
            continue  # unreadable: verify says so
        expected = entry.get("records")
        mid = [
            r for r in scan.regions if not r.at_end
        ]  # a region at the end without a count to hold it to: a torn tail
        if is_count(expected):  # lost since finalize, and what finalize already read around (but a torn tail)
            known = known_regions(entry)
            n = max(0, expected - scan.valid_records) + sum(
                known[k] or r.records or 1 for r in scan.regions if known.get(k := (r.offset, r.length), 0) != 0
            )
        else:
            n = sum(r.records or 1 for r in mid)
        if n:
            out[rel] = n
    return out
