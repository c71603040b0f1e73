"""Damage in a take's record files: what finalize records of each and what verify compares it with.

Every record of a record file has its own CRC, so a bad record costs that record. Finalize
keeps each record file's count and its bad regions (:func:`record_entry`); verify scans a
file whose checksum no longer matches and, when the damage is confined to whole records,
reports which records at which byte offsets (:func:`check_records`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rig.store.layout import MANIFEST
from rig.store.records import RecordFileError
from rig.store.record_scan import DamageScan, scan_damage

from .manifest import is_count

__all__ = ["check_records", "known_regions", "record_entry"]


def known_regions(entry: Any) -> dict[tuple[int, int], int | None]:
    """A manifest entry's ``bad_regions`` as ``{(offset, length): records}`` (0: a torn tail; None: not known)."""
    regions = entry.get("bad_regions") if isinstance(entry, dict) else None
    return {(r[0], r[1]): (r[2] if len(r) > 2 else None) for r in regions or [] if isinstance(r, list) and len(r) >= 2}


def record_entry(scan: DamageScan, before: Any = None) -> dict:
    """The manifest's extra fields for a record file at finalize: what verify localizes damage with later.

    ``records``: the valid records; ``bad_regions``: ``[[offset, length, records], ...]`` of
    what did not read back (finalize read around it), ``records`` being how many records a
    region held (``null``: not known) and ``0`` for a torn tail (a region at the end, which at a
    first finalize is what a writer that died leaves). ``before``: the file's entry in the
    manifest a re-finalize replaces: at the same size its count tells that a region at the end
    held complete records (damage, not a torn tail), and how many a region with unreadable
    headers held, when it is the only such region new since then.
    """
    out: dict[str, Any] = {"records": scan.valid_records}
    if not scan.regions:
        return out
    old = (
        before
        if isinstance(before, dict) and is_count(before.get("records")) and before.get("size") == scan.size
        else None
    )
    known = known_regions(old)
    counts = {r.offset: known.get((r.offset, r.length), r.records) for r in scan.regions}
    new = [r for r in scan.regions if (r.offset, r.length) not in known]
    if old is None:
        for r in new:
            if r.at_end:
                counts[r.offset] = 0
    else:
        untold = [r for r in new if r.records is None]
        rest = old["records"] - scan.valid_records - sum(r.records for r in new if r.records is not None)
        if len(untold) == 1 and rest >= 1:
            counts[untold[0].offset] = rest
    out["bad_regions"] = [[r.offset, r.length, counts[r.offset]] for r in scan.regions]
    return out


def _regions_as_damage(regions: list, counts: dict[int, int | None], since: dict[int, str]) -> list[dict]:
    """Damage entries for ``regions`` (by offset: how many records each held, since when), numbered in order."""
    out: list[dict] = []
    lost_before: int | None = 0
    for r in regions:
        n = counts.get(r.offset, r.records)
        out.append(
            {
                "offset": r.offset,
                "bytes": r.length,
                "records": n,
                "first_record": None if lost_before is None else r.valid_before + lost_before,
                "record_offsets": list(r.record_offsets) if n is not None and n == r.records else [],
                "since": since[r.offset],
            }
        )
        lost_before = None if lost_before is None or n is None else lost_before + n
    return out


def check_records(take_dir: Path, rel: str, entry: dict, same_bytes: bool) -> tuple[list[dict], list[str]]:
    """A listed record file with a record count: (its damage, its problems).

    ``same_bytes``: its sha256 matches the manifest, so it is as finalize saw it (any bad region
    was there then). Otherwise, at an unchanged size, the damage is confined to whole records
    when every other record checks out and the regions that no longer read back account for
    exactly the records lost since finalize (count from the manifest); a region whose headers
    no longer say how many records it held takes up the difference, if it is the only one.
    A torn tail finalize saw stays a problem (recover is for it).
    """
    path = take_dir / rel
    try:
        scan = scan_damage(path)
    except (RecordFileError, OSError) as exc:
        return [], [f"{rel}: unreadable: {exc}"]
    known = known_regions(entry)
    expected = entry["records"]
    problems: list[str] = []
    torn = [r for r in scan.regions if r.at_end and known.get((r.offset, r.length), -1) == 0]
    for r in torn:  # a writer that died before finalize: what recover is for
        problems.append(f"{rel}: torn tail at byte {r.offset} (run recover)")
    regions = [r for r in scan.regions if r not in torn]
    since = {r.offset: "at finalize" if (r.offset, r.length) in known else "after finalize" for r in regions}
    new = [r for r in regions if (r.offset, r.length) not in known]
    counts = {r.offset: known.get((r.offset, r.length), r.records) for r in regions}
    if same_bytes:
        if new or scan.valid_records != expected:
            problems.append(f"{rel}: {scan.valid_records} records read back, {MANIFEST} says {expected}")
    else:
        lost = expected - scan.valid_records
        told = sum(r.records for r in new if r.records is not None)
        untold = [r for r in new if r.records is None]
        confined = bool(new) and lost > 0 and (told == lost if not untold else lost - told >= len(untold))
        if not confined:
            why = f"{scan.valid_records} of {expected} records check out, {len(new)} new bad region(s)"
            return [], [*problems, f"{rel}: sha256 mismatch not confined to whole records ({why})"]
        if len(untold) == 1:
            counts[untold[0].offset] = lost - told
    return _regions_as_damage(regions, counts, since), problems
