"""Finalize speed on one take: the whole of finalize, its parts, and the old per-record path in the same run.

::

    python bench/finalize_speed.py [TAKE] [--scratch DIR] [--skip-old]

TAKE defaults to the 20-minute take ``bench/record_soak.py`` caches
(``/tmp/rig-record-soak/cache/finalize/F1200s-seed0-v1``). It is finalized in a scratch copy
(recorder files hard-linked: finalize only reads them; the files it writes or appends copied),
so the cached take is left as it is. Printed: finalize's wall time, then each part alone (the
one-pass mocap read, the motion arrays, writing motion.npz, the timing log, the sync edges,
checksums), then the same parts the old way (every datagram through ``RecordReader`` and
``decode``; the mocap log reading the packets again; all audio channels read as float32;
serial sha256) and the ratio.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DEFAULT = Path("/tmp/rig-record-soak/cache/finalize/F1200s-seed0-v1")
WRITTEN = {"events.jsonl", "take.json"}  # appended / rewritten in place: copied, not linked


def scratch_copy(take: Path, scratch: Path) -> Path:
    dst = scratch / take.parent.name / take.name
    if dst.exists():
        shutil.rmtree(dst)
    for src in take.rglob("*"):
        rel = src.relative_to(take)
        out = dst / rel
        if src.is_dir():
            out.mkdir(parents=True, exist_ok=True)
            continue
        out.parent.mkdir(parents=True, exist_ok=True)
        if rel.as_posix() in WRITTEN:
            shutil.copy2(src, out)
        else:
            try:
                os.link(src, out)
            except OSError:
                shutil.copy2(src, out)
    return dst


def timed(results: dict, name: str, fn, *a, **kw):
    t = time.perf_counter()
    r = fn(*a, **kw)
    results[name] = time.perf_counter() - t
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("take", nargs="?", default=str(DEFAULT))
    ap.add_argument("--scratch", help="where the copy goes (default: a temporary directory, removed after)")
    ap.add_argument("--skip-old", action="store_true", help="do not time the old per-record path")
    args = ap.parse_args()

    import numpy as np

    from rig.store.atomic import sha256_file
    from rig.store.layout import MOCAP_DIR, PACKETS, TakeLayout, data_files
    from rig.take import Manifest, finalize, scan_mocap
    from rig.take.audio_files import scan_audio
    from rig.take.logs import CHUNK_S, all_sync_edges, read_mocap_log
    from rig.take.motion import motion_arrays, write_motion

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from motion_oracle import finalize_motion_per_record  # the per-record reference decoder, kept with the tests

    own = args.scratch is None
    scratch = Path(args.scratch or tempfile.mkdtemp(prefix="finalize-speed-"))
    try:
        take = scratch_copy(Path(args.take), scratch)
        new: dict[str, float] = {}
        old: dict[str, float] = {}
        manifest = timed(new, "finalize (total)", finalize, take)
        segs = TakeLayout(take).segments(MOCAP_DIR, PACKETS)
        mocap = take / "mocap"
        scan = timed(new, "mocap read (scan_mocap: index + CRC)", scan_mocap, mocap, segs)
        out, _ = timed(new, "motion arrays (bulk walk + copy)", motion_arrays, mocap, scan)
        timed(new, "motion.npz write (+ sha256 on the way)", write_motion, mocap, out)
        del out
        timed(new, "mocap log (from the scan)", read_mocap_log, segs, manifest, [], scan=scan)
        scan.close()
        files, _ = scan_audio(take)
        column = Manifest(manifest).sync_column
        timed(new, "sync edges (sync column only)", all_sync_edges, files, column)
        rels = data_files(take)
        timed(new, "checksums (serial)", lambda: [sha256_file(take / r) for r in rels])
        if not args.skip_old:
            timed(old, "finalize_motion (per record: RecordReader + decode)", finalize_motion_per_record, mocap, segs)
            timed(old, "mocap log (reads packets.rec again)", read_mocap_log, segs, manifest, [])

            def old_edges():
                import soundfile as sf

                from rig.pulse.edges import EdgeDetector

                found = []
                for f in files:
                    det, pos, step = EdgeDetector(f.sample_rate), f.first_position, int(CHUNK_S * f.sample_rate)
                    with sf.SoundFile(f.path) as sfile:
                        while True:
                            chunk = sfile.read(step, dtype="float32", always_2d=True)
                            if not len(chunk):
                                break
                            found.append(det.feed(chunk[:, column], pos))
                            pos += len(chunk)
                    found.append(det.flush())
                return np.concatenate(found)

            timed(old, "sync edges (every channel as float32)", old_edges)
        frames = (manifest.get("mocap") or {}).get("frames")
        print(f"take {args.take}: {frames} frames, state {manifest.get('state')}, warnings {manifest.get('warnings')}")
        for name, s in new.items():
            print(f"  new  {name:52s} {s:6.2f} s")
        for name, s in old.items():
            print(f"  old  {name:52s} {s:6.2f} s")
        if old:
            was = old["finalize_motion (per record: RecordReader + decode)"]
            now = new["mocap read (scan_mocap: index + CRC)"] + new["motion arrays (bulk walk + copy)"] + new["motion.npz write (+ sha256 on the way)"]
            print(f"  finalize_motion: {was:.2f} s per record -> {now:.2f} s one pass (x{was / now:.1f}); "
                  f"mocap log {old['mocap log (reads packets.rec again)']:.2f} -> {new['mocap log (from the scan)']:.2f} s; "
                  f"sync edges {old['sync edges (every channel as float32)']:.2f} -> {new['sync edges (sync column only)']:.2f} s")
    finally:
        if own:
            shutil.rmtree(scratch, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
