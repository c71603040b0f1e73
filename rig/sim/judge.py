"""The judge: where every mocap frame truly lies in a recording, from the simulator's truth and the audio alone.

A sync map is a promise about where each mocap frame's mid-exposure lies in the recorded
audio. The judge checks that promise without reading how it was made: not the sync map's
models, not the recorder's block log, not the sync channel. It finds every audio block the
simulated headsets played in the recorded files by its content (the ``fingerprint`` of
``audio_blocks.csv``: the first samples of the first channel, bit-exact up to the 24-bit
quantisation of the file), which gives the true file position of every signal sample that
was recorded; ``frames.csv`` gives the true signal sample of every frame's mid-exposure::

    >>> judge = Judge.load(truth_dir, take_dir)                            # doctest: +SKIP
    >>> verdict = judge.check(sm.frame_number, sm.mocap_segment, sm.audio_sample)
    >>> verdict.max_error_s, verdict.mapped, verdict.rows
    (4.1e-10, 2254, 2260)

A frame whose mid-exposure sample was never recorded (it fell in a dropped block, a gap
between recorder segments, before or after the recording) has no true position: a sync map
that gives it one is wrong by definition, and :class:`Check` counts it in ``phantom``.

Mocap rows are matched to the truth by frame number within a run of frame numbers (the
simulated Motive numbers again from a low value after a restart); the runs of a take are
the truth's runs whose frames were sent while the take was recording (``take.json``'s
``started_host_ns``/``stopped_host_ns``, on the same host clock as ``sent_host_ns``).
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf

from rig.store.layout import AUDIO_DIR, AUDIO_FILE, TakeLayout

__all__ = ["Check", "Judge", "Piece", "locate_blocks"]

log = logging.getLogger(__name__)

#: Recorded samples match the played ones within this (24-bit files: 1 LSB = 1.2e-7, plus PortAudio's conversions).
MATCH_TOLERANCE = 4e-7


@dataclass(frozen=True)
class Piece:
    """``length`` recorded samples from ``position`` hold signal samples from ``signal``.

    ``position`` counts samples in the concatenation of the take's files.
    """

    position: int
    signal: int
    length: int


@dataclass(frozen=True)
class Check:
    """How a sync map's audio positions compare with the truth.

    ``errors_s`` (computed − true, seconds) for each mapped row that has a true position
    (``rows_checked`` says which rows); ``phantom`` rows were mapped although their audio
    was never recorded; ``unmatched`` rows are not in the truth at all (should be 0).
    """

    rows: int
    mapped: int
    recordable: int  # rows whose mid-exposure was recorded: the most a map could place
    errors_s: np.ndarray
    rows_checked: np.ndarray
    phantom: int
    unmatched: int

    @property
    def max_error_s(self) -> float:
        return float(np.max(np.abs(self.errors_s))) if len(self.errors_s) else 0.0

    def outside(self, bound_s: float) -> int:
        """Mapped rows wrong by more than ``bound_s`` (phantoms count: they are wrong by more than any bound)."""
        return int(np.count_nonzero(np.abs(self.errors_s) > bound_s)) + self.phantom


def _read_blocks(truth_dir: Path) -> list[dict]:
    rows = []
    with open(truth_dir / "audio_blocks.csv", newline="") as f:
        for row in csv.DictReader(f):
            prints = row.get("fingerprint") or ""
            rows.append(
                {
                    "first_sample": int(row["first_sample"]),
                    "frames": int(row["frames"]),
                    "dropped": row["dropped"] == "1",
                    "fingerprint": np.array([float(v) for v in prints.split()]) if prints else None,
                }
            )
    if rows and all(r["fingerprint"] is None for r in rows if not r["dropped"]):
        raise ValueError(f"{truth_dir / 'audio_blocks.csv'} has no fingerprints (written by an older simulator?)")
    return rows


def _matches(x: np.ndarray, at: int, fp: np.ndarray) -> bool:
    seg = x[at : at + len(fp)]
    return len(seg) == len(fp) and bool(np.all(np.abs(seg - fp) <= MATCH_TOLERANCE))


def locate_blocks(recording: np.ndarray, played: list[dict], position: int = 0) -> list[Piece]:
    """The pieces of ``recording`` (the first channel of one file) that are played blocks, in file order.

    ``played`` are the rows of ``audio_blocks.csv`` that were not dropped, in play order.
    The first block is found by a search of the file's opening samples; each next one is
    expected right after the previous, else searched among the next played blocks (the
    recorder missed some) and, failing that, anywhere in the next stretch of the file.
    """
    if not played or len(recording) == 0:
        return []
    width = len(played[0]["fingerprint"])
    pieces: list[Piece] = []
    firsts = np.array([b["fingerprint"][0] for b in played])
    order = np.argsort(firsts)
    sorted_firsts = firsts[order]

    def search(start: int, span: int) -> tuple[int, int] | None:
        """(file offset, played index) of the first block starting in recording[start:start+span]."""
        for at in range(start, min(start + span, len(recording) - width + 1)):
            v = recording[at]
            lo, hi = np.searchsorted(sorted_firsts, [v - MATCH_TOLERANCE, v + MATCH_TOLERANCE])
            for i in order[lo:hi]:
                if _matches(recording, at, played[int(i)]["fingerprint"]):
                    return at, int(i)
        return None

    frames = played[0]["frames"]
    found = search(0, frames + width)
    if found is None:
        log.warning("no played block found in the first %d samples of a recording", frames + width)
        return []
    at, i = found
    if at > 0 and i > 0 and played[i - 1]["first_sample"] + played[i - 1]["frames"] == played[i]["first_sample"]:
        # the file began inside the block before
        pieces.append(Piece(position, played[i]["first_sample"] - at, at))
    while at < len(recording):
        b = played[i]
        length = min(b["frames"], len(recording) - at)
        pieces.append(Piece(position + at, b["first_sample"], length))
        at += b["frames"]
        if at >= len(recording) - width:
            if at < len(recording) and i + 1 < len(played):  # a short tail: trust the next block's order
                nxt = played[i + 1]
                pieces.append(Piece(position + at, nxt["first_sample"], len(recording) - at))
            break
        nxt = next(
            (k for k in range(i + 1, min(i + 200, len(played))) if _matches(recording, at, played[k]["fingerprint"])),
            None,
        )
        if nxt is None:
            found = search(at, 4 * frames)
            if found is None:
                log.warning("recording lost track of the played blocks at sample %d", position + at)
                break
            at, nxt = found
        i = nxt
    return _merge(pieces)


def _merge(pieces: list[Piece]) -> list[Piece]:
    out: list[Piece] = []
    for p in pieces:
        if out and out[-1].position + out[-1].length == p.position and out[-1].signal + out[-1].length == p.signal:
            last = out.pop()
            p = Piece(last.position, last.signal, last.length + p.length)
        out.append(p)
    return out


def _audio_files(take_dir: Path) -> list[Path]:
    return [d / AUDIO_FILE for d in TakeLayout(take_dir).segments(AUDIO_DIR, AUDIO_FILE)]


class Judge:
    """True file positions of a take's frames; :meth:`load` it, then :meth:`check` a sync map's columns."""

    def __init__(self, pieces: list[Piece], frames: dict[int, dict[int, tuple[float, float]]], sample_rate: int):
        self.pieces = pieces
        self.frames = frames  # take run → frame number → (true signal sample of mid-exposure, genlock time)
        self.sample_rate = sample_rate
        self._signal = np.array([p.signal for p in pieces], dtype=np.int64)
        self._order = np.argsort(self._signal)

    @classmethod
    def load(cls, truth_dir: str | Path, take_dir: str | Path, column: int = 0) -> "Judge":
        truth_dir, take_dir = Path(truth_dir), Path(take_dir)
        played = [b for b in _read_blocks(truth_dir) if not b["dropped"]]
        pieces: list[Piece] = []
        position = 0
        for path in _audio_files(take_dir):
            data, rate = sf.read(path, dtype="float64", always_2d=True)
            pieces += locate_blocks(data[:, column], played, position)
            position += len(data)
        manifest = json.loads(TakeLayout(take_dir).manifest.read_text())
        meta = json.loads((truth_dir / "meta.json").read_text())
        frames = _take_runs(truth_dir, manifest)
        return cls(pieces, frames, int(meta["sample_rate"]))

    def true_position(self, signal_sample: float) -> float:
        """The recorded position of a (fractional) signal sample, NaN if it was not recorded."""
        if not np.isfinite(signal_sample):
            return float("nan")
        k = int(np.searchsorted(self._signal[self._order], np.floor(signal_sample), side="right")) - 1
        if k < 0:
            return float("nan")
        p = self.pieces[int(self._order[k])]
        offset = signal_sample - p.signal
        return p.position + offset if 0 <= offset < p.length else float("nan")

    def check(self, frame_number: np.ndarray, mocap_segment: np.ndarray, audio_sample: np.ndarray) -> Check:
        """Compare a sync map's ``audio_sample`` per (run, frame number) row with the truth."""
        errors, checked = [], []
        phantom = unmatched = recordable = 0
        for row, (run, number, claimed) in enumerate(
            zip(
                np.asarray(mocap_segment).tolist(),
                np.asarray(frame_number).tolist(),
                np.asarray(audio_sample, dtype=np.float64).tolist(),
            )
        ):
            truth = self.frames.get(int(run), {}).get(int(number))
            if truth is None:
                unmatched += 1
                continue
            true = self.true_position(truth[0])
            recordable += bool(np.isfinite(true))
            if not np.isfinite(claimed):
                continue
            if not np.isfinite(true):
                phantom += 1
                continue
            errors.append((claimed - true) / self.sample_rate)
            checked.append(row)
        mapped = int(np.count_nonzero(np.isfinite(np.asarray(audio_sample, dtype=np.float64))))
        return Check(
            len(frame_number),
            mapped,
            recordable,
            np.array(errors),
            np.array(checked, dtype=np.int64),
            phantom,
            unmatched,
        )

    def genlock_of(self, frame_number: np.ndarray, mocap_segment: np.ndarray) -> np.ndarray:
        """The true genlock time of every row (NaN for a row the truth does not have)."""
        return np.array(
            [
                self.frames.get(int(r), {}).get(int(n), (np.nan, np.nan))[1]
                for r, n in zip(np.asarray(mocap_segment).tolist(), np.asarray(frame_number).tolist())
            ]
        )

    def recordable(self, frame_number: np.ndarray, mocap_segment: np.ndarray) -> np.ndarray:
        """Whether every row's mid-exposure was recorded (only those can be mapped)."""
        return np.array(
            [
                np.isfinite(self.true_position(self.frames.get(int(r), {}).get(int(n), (np.nan, np.nan))[0]))
                if int(n) in self.frames.get(int(r), {})
                else False
                for r, n in zip(np.asarray(mocap_segment).tolist(), np.asarray(frame_number).tolist())
            ]
        )


def _take_runs(truth_dir: Path, manifest: dict) -> dict[int, dict[int, tuple[float, float]]]:
    """The truth's runs of frame numbers sent while the take recorded, numbered 0, 1, … as a sync map numbers them."""
    numbers, samples, sent = [], [], []
    with open(truth_dir / "frames.csv", newline="") as f:
        for row in csv.DictReader(f):
            numbers.append(int(row["frame_number"]))
            samples.append((float(row["audio_sample"]), float(row["genlock_time_s"])))
            sent.append(int(row["sent_host_ns"]) if row["sent_host_ns"] else -1)
    numbers_a, sent_a = np.array(numbers, dtype=np.int64), np.array(sent, dtype=np.int64)
    run = np.r_[0, np.cumsum(np.diff(numbers_a) < -32)] if len(numbers_a) else np.zeros(0, np.int64)
    start = manifest.get("started_host_ns") or 0
    stop = manifest.get("stopped_host_ns") or np.iinfo(np.int64).max
    slack = 2_000_000_000
    during = (sent_a >= start - slack) & (sent_a <= stop + slack) & (sent_a >= 0)
    runs: dict[int, dict[int, tuple[float, float]]] = {}
    for number, r in enumerate(sorted(set(run[during].tolist()))):
        rows = np.flatnonzero(run == r)
        runs[number] = {int(numbers_a[i]): samples[i] for i in rows}
    return runs
