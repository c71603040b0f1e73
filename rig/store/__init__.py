"""Floor-1 storage building blocks: append-only record files, crash-safe audio files, take names.

Use::

    from rig.store import RecordWriter, RecordReader, recover, read_index
    from rig.store import AudioFileWriter, create_take_dir, validate_name

Imports only numpy, soundfile and the standard library (ARCHITECTURE floors).
"""

from rig.store.audio_file import AudioFileError, AudioFileWriter
from rig.store.errors import StoreError
from rig.store.names import InvalidNameError, TakeExistsError, create_take_dir, validate_name
from rig.store.records import (
    Record,
    RecordFileError,
    RecordIndex,
    RecordReader,
    RecordWriter,
    RecoveryReport,
    recover,
)
from rig.store.record_scan import read_index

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
