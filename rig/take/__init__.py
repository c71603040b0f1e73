"""Takes on disk: create, record, finalize, verify, recover, and read them aligned.

::

    from rig.take import create_take, finalize, verify, open_aligned

    with create_take(root, "S01", "T001", participants=["P01", "P02"], devices=urls) as take:
        ...                                  # the recorders write into take.path
        take.stop()
    manifest = finalize(take.path)           # a Manifest: state "ready", warnings, sync verdict
    report = verify(take.path)               # every file against its checksum, damage localized
    aligned = open_aligned(take.path)        # motion and audio on one timeline, for consumers

The modules: :mod:`~rig.take.lifecycle` (create, stop, verify, recover, info),
:mod:`~rig.take.pipeline` (:func:`finalize`: the pipeline and its stages), :mod:`~rig.take.manifest`
(``take.json``, typed), :mod:`~rig.take.logs` (what the recorders logged, as the sync map reads
it), :mod:`~rig.take.sync` and :mod:`~rig.take.syncmap` (the sync map), :mod:`~rig.take.motion`
(decoding the mocap), :mod:`~rig.take.audio_files` (the audio across segments),
:mod:`~rig.take.aligned` (consumers' reads), :mod:`~rig.take.damage`, :mod:`~rig.take.journal`.
Where each file lives is :mod:`rig.store.layout`. Names load their module when first used, so
importing :mod:`rig.take` costs nothing.
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "Take": "lifecycle",
    "create_take": "lifecycle",
    "open_take": "lifecycle",
    "verify": "lifecycle",
    "recover": "lifecycle",
    "info": "lifecycle",
    "VerifyReport": "lifecycle",
    "UNFINISHED": "lifecycle",
    "finalize": "pipeline",
    "FinalizeRun": "pipeline",
    "STAGES": "pipeline",
    "sync_summary": "pipeline",
    "Manifest": "manifest",
    "Rates": "manifest",
    "read_manifest": "manifest",
    "check_manifest": "manifest",
    "FORMAT": "manifest",
    "STATES": "manifest",
    "TakeError": "errors",
    "sync_inputs": "logs",
    "AudioSegment": "audio_files",
    "audio_segments": "audio_files",
    "read_audio": "audio_files",
    "finalize_motion": "motion",
    "frame_runs": "motion",
    "scan_mocap": "mocap_scan",
    "MocapScan": "mocap_scan",
    "StreamInfo": "stream_info",
    "read_stream_info": "stream_info",
    "SyncMap": "syncmap",
    "compute_sync_map": "sync",
    "SyncInputs": "sync",
    "open_aligned": "aligned",
    "TakeNotReadyError": "aligned",
    "AlignedTake": "aligned",
    "read_events": "journal",
    "append_event": "journal",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'rig.take' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"rig.take.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOMES))
