"""The export's sidecar ``metadata.json``: what the BVH and WAV files cannot say.

::

    from rig.export.metadata import parse_protocol_step, build_metadata
    parse_protocol_step("conversation: conversation1 talk (topics: travel; food)")
    # {'kind': 'conversation', 'subsession': 'conversation1', 'phase': 'talk', 'topics': ['travel', 'food']}

Modelled on GENEA's ``metadata.csv`` and ``shared/reference/dataset-format.md`` §6.4, one JSON
object (``format`` :data:`METADATA_FORMAT`)::

    format, software {name, version}, exported_utc
    session, take, subsession, kind (conversation|retelling|... as the protocol names it),
    phase (talk, watch, tell, retell, ...), topics [..], protocol_step (verbatim)
    participants {PID: {asset, channel, deep: bool, has_fingers, bvh, bvh_alias, wav, wav_alias,
                        calibration: {profile version, sha256?, bone_lengths_m, offsets} or null}}
    timeline {fps, frame_time, frames, duration_s, frame0_genlock_s, frame0_frame_number,
              wav_sample_rate, wav_samples, wav_start_genlock_s, convention}
    sync {verdict, method, warnings, gaps, segments: [...]}
    events [{kind, label, genlock_s, frame}]  operator marks and other journal entries on the timeline
    files {name: {kind, duration_s, bytes, sha256}}
    warnings [..]

The ``protocol_step`` is what the session runner writes into the take's manifest,
``"<kind>: <subsession> <phase>"`` plus ``" (topics: a; b)"`` for a conversation; a take
recorded by hand (``rig record --step ...``) may carry anything, which is then kept verbatim
with ``subsession``/``phase`` null.
"""

from __future__ import annotations

import re
from typing import Any

__all__ = ["METADATA_FORMAT", "parse_protocol_step", "calibration_summary"]

METADATA_FORMAT = 1
_STEP = re.compile(
    r"^\s*(?P<kind>[A-Za-z0-9_-]+)\s*:\s*(?P<sub>[A-Za-z0-9_-]+)\s+(?P<phase>[A-Za-z0-9_-]+)"
    r"\s*(?:\(topics:\s*(?P<topics>.*)\))?\s*$"
)


def parse_protocol_step(step: str | None) -> dict[str, Any]:
    """``kind``, ``subsession``, ``phase`` and ``topics`` of a manifest's ``protocol_step`` (None-filled if not one)."""
    out: dict[str, Any] = {"kind": None, "subsession": None, "phase": None, "topics": []}
    if not step:
        return out
    m = _STEP.match(step)
    if m is None:
        return out
    out.update(kind=m["kind"], subsession=m["sub"], phase=m["phase"])
    if m["topics"] is not None:
        out["topics"] = [t.strip() for t in m["topics"].split(";") if t.strip()]
    return out


def calibration_summary(profile: dict | None) -> dict[str, Any] | None:
    """What the sidecar keeps of a calibration profile (the plain JSON of ``ParticipantProfile.to_json()``):
    its participant, version, creation time, method and the bone lengths (Motive's names, metres)."""
    if not profile:
        return None
    skeleton = profile.get("skeleton") or {}
    bones = skeleton.get("bones") or {}
    return {
        "participant": profile.get("participant"),
        "version": profile.get("version"),
        "created_utc": profile.get("created_utc"),
        "method": skeleton.get("method"),
        "bone_lengths_m": {b: e.get("length_m") for b, e in bones.items() if isinstance(e, dict)},
        "missing": dict(skeleton.get("missing") or {}),
        "has_skeleton": bool(bones),
    }
