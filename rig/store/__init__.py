"""Floor-1 storage building blocks: append-only record files, crash-safe audio files, take names.

Use::

    from rig.store import RecordWriter, RecordReader, recover, read_index
    from rig.store import AudioFileWriter, create_take_dir, validate_name

Imports only numpy, soundfile and the standard library (ARCHITECTURE floors).
"""

from __future__ import annotations


import importlib
from typing import Any

#: Each public name and the module it lives in; a name loads its module when first used, so that
#: importing rig.store (the layout, the access policy) does not load soundfile and numpy.
_HOMES = {
    "AudioFileError": "rig.store.audio_file",
    "AudioFileWriter": "rig.store.audio_file",
    "InvalidNameError": "rig.store.names",
    "Record": "rig.store.records",
    "RecordFileError": "rig.store.records",
    "RecordIndex": "rig.store.records",
    "RecordReader": "rig.store.records",
    "RecordWriter": "rig.store.records",
    "RecoveryReport": "rig.store.records",
    "StoreError": "rig.store.errors",
    "TakeExistsError": "rig.store.names",
    "create_take_dir": "rig.store.names",
    "read_index": "rig.store.record_scan",
    "recover": "rig.store.records",
    "validate_name": "rig.store.names",
}


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'rig.store' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOMES))


__all__ = [
    "AudioFileError",
    "AudioFileWriter",
    "InvalidNameError",
    "Record",
    "RecordFileError",
    "RecordIndex",
    "RecordReader",
    "RecordWriter",
    "RecoveryReport",
    "StoreError",
    "TakeExistsError",
    "create_take_dir",
    "read_index",
    "recover",
    "validate_name",
]
