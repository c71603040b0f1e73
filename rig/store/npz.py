"""``np.savez`` written one array at a time: big derived arrays (``motion.npz``) written while being made.

Use::

    with StreamingNpzWriter(path) as w:      # <path>.tmp, renamed into place at the end
        w.add("positions", positions)
        w.add("valid", valid)
    w.sha256                                 # of the bytes on disk, hashed while writing

An exception inside the block removes the partial file and leaves the old one.
"""

from __future__ import annotations

import hashlib
import os
import queue
import threading
import zipfile
from pathlib import Path

import numpy as np
import numpy.typing

__all__ = ["StreamingNpzWriter"]


class StreamingNpzWriter:
    """``np.savez(path, **arrays)`` one array at a time, atomically, with the file's sha256 on the way.

    The very bytes of ``np.savez`` (its loop: one stored zip64 member per array, written by
    ``numpy.lib.format.write_array``), so that arrays can be written while the next are still
    being made. Written to ``<path>.tmp``, fsync'ed, renamed into place at :meth:`close`. The
    sha256 is of the bytes as they end up on disk: a member's bytes are final once it is closed
    (zipfile patches its local header then), so they are hashed from the file behind the writing.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.sha256: str | None = None
        self.stat_key: tuple | None = None
        self._f = open(self.tmp, "wb")
        self._zip = zipfile.ZipFile(self._f, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True)
        self._rf = open(self.tmp, "rb", buffering=0)
        self._hash = hashlib.sha256()
        self._hashed = 0
        # The hashing follows the writing in its own thread (hashlib releases the GIL): the bytes
        # up to the end of the last closed member are final, read back from the page cache.
        self._ends: queue.SimpleQueue = queue.SimpleQueue()
        self._hash_error: BaseException | None = None
        self._hasher = threading.Thread(target=self._hash_loop, name="npz-sha256", daemon=True)
        self._hasher.start()

    def add(self, key: str, value: np.typing.ArrayLike) -> None:
        """Write one array as the member ``<key>.npy`` (as ``np.savez`` names it)."""
        with self._zip.open(key + ".npy", "w", force_zip64=True) as fid:
            np.lib.format.write_array(fid, np.asanyarray(value), allow_pickle=True, pickle_kwargs=None)
        self._f.flush()
        self._ends.put(self._f.tell())

    def _hash_loop(self) -> None:
        while (end := self._ends.get()) is not None:
            if self._hash_error is not None:
                continue
            try:
                while self._hashed < end:  # pread: exactly these bytes, nothing read ahead and kept (it may change)
                    chunk = os.pread(self._rf.fileno(), min(8 << 20, end - self._hashed), self._hashed)
                    if not chunk:
                        raise OSError(f"{self.tmp}: shorter than written ({self._hashed} of {end} bytes)")
                    self._hash.update(chunk)
                    self._hashed += len(chunk)
            except BaseException as exc:
                self._hash_error = exc

    def _stop_hashing(self) -> None:
        if self._hasher.is_alive():
            self._ends.put(None)
            self._hasher.join()

    def close(self) -> Path:
        """Finish the file, fsync it and rename it into place; sets :attr:`sha256` and :attr:`stat_key`."""
        try:
            self._zip.close()
            self._f.flush()
            os.fsync(self._f.fileno())
            self._ends.put(os.fstat(self._f.fileno()).st_size)
            self._stop_hashing()
            if self._hash_error is not None:
                raise self._hash_error
        finally:
            self._stop_hashing()
            self._f.close()
            self._rf.close()
        os.replace(self.tmp, self.path)
        st = self.path.stat()
        self.stat_key = (st.st_ino, st.st_size, st.st_mtime_ns)
        self.sha256 = self._hash.hexdigest()
        return self.path

    def abort(self) -> None:
        """Stop and remove the partial ``.tmp`` (the previous file at ``path``, if any, stays)."""
        self._stop_hashing()
        try:
            self._zip.close()  # else its __del__ would, on a closed file
        except Exception:
            self._zip.fp = None
        for f in (self._f, self._rf):
            try:
                f.close()
            except Exception:
                pass
        try:
            self.tmp.unlink()
        except OSError:
            pass

    def __enter__(self) -> "StreamingNpzWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
