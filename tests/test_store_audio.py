"""rig.store.audio_file: exclusive create, exact PCM_24 round trip, readable after kill -9."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from rig.store.audio_file import AudioFileWriter


def _ramp(start: int, frames: int, channels: int) -> np.ndarray:
    # int32 with the low byte zero is exactly representable in PCM_24
    i = np.arange(start, start + frames, dtype=np.int64)[:, None] * channels + np.arange(channels)
    return (((i % (1 << 23)) - (1 << 22)) << 8).astype(np.int32)


def test_round_trip_exclusive_and_header_valid_while_open(tmp_path: Path) -> None:
    path = tmp_path / "input.rf64"
    w = AudioFileWriter(path, 48000, 3)
    assert w.header_auto
    w.write(_ramp(0, 4800, 3))
    info = sf.info(str(path))  # still open: the header already says 4800 frames
    assert info.frames == 4800 and info.format == "RF64" and info.subtype == "PCM_24"
    w.write(_ramp(4800, 1000, 3))
    w.close()
    data, rate = sf.read(str(path), dtype="int32")
    assert rate == 48000 and np.array_equal(data, _ramp(0, 5800, 3))
    with pytest.raises(FileExistsError):
        AudioFileWriter(path, 48000, 3)
    assert sf.info(str(path)).frames == 5800  # untouched
    with pytest.raises(ValueError, match="channel"):
        with AudioFileWriter(tmp_path / "b.rf64", 48000, 2) as w2:
            w2.write(np.zeros((10, 3), np.float32))


_CHILD = r"""
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[2])
from test_store_audio import _ramp
from rig.store.audio_file import AudioFileWriter
w = AudioFileWriter(sys.argv[1], 48000, 3, flush_interval=0.25)
n = 0
while True:
    w.write(_ramp(n, 480, 3))
    n += 480
    print(n, flush=True)   # frames fully written so far
    time.sleep(0.002)
"""


@pytest.mark.parametrize("fmt", ["RF64"])
def test_kill_9_mid_recording(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / "input.rf64"
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path), str(Path(__file__).parent)], stdout=subprocess.PIPE
    )
    assert proc.stdout is not None
    reported = 0
    try:
        while reported < 48000 * 0.6:
            reported = int(proc.stdout.readline())
        os.kill(proc.pid, signal.SIGKILL)
        for line in proc.stdout:  # lines already in the pipe when the kill landed
            reported = int(line)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    info = sf.info(str(path))
    assert info.format == fmt
    # Every frame whose write() returned is there (header auto-update: nothing lost on kill -9);
    # at most the block in flight is beyond it.
    assert reported <= info.frames <= reported + 480
    data, _ = sf.read(str(path), dtype="int32")
    assert np.array_equal(data, _ramp(0, info.frames, 3))
