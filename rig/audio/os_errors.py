"""OSErrors that name the file they failed on, so a status line says which file and why."""

from __future__ import annotations

import errno
import os
from pathlib import Path

__all__ = ["ERRNO_BY_TEXT", "named_os_error"]

#: ``os.strerror`` text to its errno, to rebuild an OSError from a library's message.
ERRNO_BY_TEXT = {os.strerror(code): code for code in errno.errorcode}


def named_os_error(exc: OSError, path: Path) -> OSError:
    """``exc`` with ``path`` as its filename (``exc`` itself when it names a file already)."""
    if exc.filename is not None:
        return exc
    if exc.errno is None:
        return OSError(f"{path}: {exc}")
    return OSError(exc.errno, exc.strerror, str(path))
