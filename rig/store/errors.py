"""The errors of rig.store: one base, :class:`StoreError`, for every problem with files on disk.

Each concrete error also derives from the builtin a caller would catch without knowing the
rig (``ValueError`` for a bad name, ``FileExistsError`` for a take that exists)::

    try:
        create_take_dir(root, session, take)
    except StoreError as exc:          # any of them
        ...
"""

from __future__ import annotations

__all__ = ["StoreError"]


class StoreError(Exception):
    """Base of the errors of the storage building blocks (record files, audio files, names)."""
