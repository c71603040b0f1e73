"""Participant profiles: the calibration results, versioned, never overwritten.

::

    from calibration.profile import ParticipantProfile, ProfileStore

    store = ProfileStore("/data/rig")                      # profiles live under <root>/profiles/
    profile = ParticipantProfile.new("P01", skeleton=..., audio=..., latency=..., takes=[...])
    path = store.save(profile)                             # <root>/profiles/P01/v0003.json (next version)
    store.load("P01").version                              # 3: the newest
    store.load("P01", version=1)                           # an older one, still there
    store.reference("P01")                                 # for take manifests: participant, version, sha256, path

A profile is one JSON object (``format`` :data:`PROFILE_FORMAT`)::

    participant     validated name ([A-Za-z0-9_-]{1,64})
    version         1, 2, …: assigned by ProfileStore.save, one file per version
    created_utc     ISO 8601
    software        {"name", "version"}
    supersedes      the version this one replaces (null for the first)
    skeleton        {"method", "take", "asset", "bones": {bone: {"length_m", "offset_m": [x,y,z],
                    "confidence": 0..1, "frames_used"}}, "missing": {bone: reason}} or null
    audio           {"take", "channel", "noise_floor_dbfs", "speech_dbfs", "peak_dbfs", "clipped_samples",
                    "gain_db", "bleed_db", "channel_check"} or null
    latency         {"take", "claps", "offsets_ms", "mean_offset_ms", "spread_ms", "flags"} or null
    takes           the calibration takes it was computed from (paths relative to the root)
    notes           free text

Saving is exclusive (``O_EXCL``) and atomic (write, fsync, link into place), so two
calibrations saved at once get two versions and a crash never leaves half a profile.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import os
import re
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import rig
from rig.store import validate_name
from rig.store.access import match_umask

from .errors import CalibrationError

log = logging.getLogger(__name__)

__all__ = ["PROFILE_FORMAT", "ParticipantProfile", "ProfileError", "ProfileStore", "newest_profiles"]

PROFILE_FORMAT = 1
PROFILES_DIR = "profiles"
_VERSION_FILE = re.compile(r"^v(\d{4,})\.json$")


class ProfileError(CalibrationError, ValueError):
    """A profile that cannot be read or saved; the message names the file and the field."""


@dataclass
class ParticipantProfile:
    participant: str
    version: int = 0  # 0 until saved
    created_utc: str = ""
    software: dict = field(default_factory=dict)
    supersedes: int | None = None
    skeleton: dict | None = None
    audio: dict | None = None
    latency: dict | None = None
    takes: list[str] = field(default_factory=list)
    notes: str = ""

    @classmethod
    def new(cls, participant: str, **parts: Any) -> "ParticipantProfile":
        validate_name("participant", participant)
        return cls(
            participant=participant,
            created_utc=_dt.datetime.now(_dt.timezone.utc).isoformat(),
            software={"name": "talking-hands-rig", "version": rig.__version__},
            **parts,
        )

    def to_json(self) -> dict:
        return {"format": PROFILE_FORMAT, **asdict(self)}

    @classmethod
    def from_json(cls, obj: Any, where: str = "<profile>") -> "ParticipantProfile":
        if not isinstance(obj, dict):
            raise ProfileError(f"{where}: not a JSON object")
        if obj.get("format") != PROFILE_FORMAT:
            raise ProfileError(f"{where}: format: {obj.get('format')!r} is not {PROFILE_FORMAT}")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(obj) - known - {"format"})
        if unknown:
            raise ProfileError(f"{where}: unknown field(s) {', '.join(unknown)}")
        try:
            validate_name("participant", obj.get("participant"))
        except ValueError as exc:
            raise ProfileError(f"{where}: participant: {exc}") from None
        if not isinstance(obj.get("version"), int) or obj["version"] < 1:
            raise ProfileError(f"{where}: version: {obj.get('version')!r} is not a positive integer")
        skeleton = obj.get("skeleton")
        if skeleton is not None:
            for bone, entry in (skeleton.get("bones") or {}).items():
                length = entry.get("length_m") if isinstance(entry, dict) else None
                if not isinstance(length, (int, float)) or not 0.0 < length < 1.5:
                    raise ProfileError(f"{where}: skeleton.bones.{bone}.length_m: {length!r} is not a length in metres")
        return cls(**{k: v for k, v in obj.items() if k != "format"})

    def bone_lengths(self) -> dict[str, float]:
        """``{bone: length_m}`` of the calibrated skeleton (empty without one)."""
        return {b: float(e["length_m"]) for b, e in ((self.skeleton or {}).get("bones") or {}).items()}


class ProfileStore:
    """The profiles under ``<root>/profiles/<participant>/v<NNNN>.json``."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.directory = self.root / PROFILES_DIR

    def _dir(self, participant: str) -> Path:
        return self.directory / validate_name("participant", participant)

    def versions(self, participant: str) -> list[int]:
        d = self._dir(participant)
        if not d.is_dir():
            return []
        return sorted(int(m.group(1)) for p in d.iterdir() if (m := _VERSION_FILE.match(p.name)))

    def participants(self) -> list[str]:
        if not self.directory.is_dir():
            return []
        return sorted(p.name for p in self.directory.iterdir() if p.is_dir() and self.versions(p.name))

    def path(self, participant: str, version: int) -> Path:
        return self._dir(participant) / f"v{version:04d}.json"

    def save(self, profile: ParticipantProfile) -> Path:
        """Write ``profile`` as the next version (set on it); returns the file."""
        d = self._dir(profile.participant)
        d.mkdir(parents=True, exist_ok=True)
        while True:
            existing = self.versions(profile.participant)
            version = (existing[-1] if existing else 0) + 1
            profile.version = version
            profile.supersedes = existing[-1] if existing else None
            target = self.path(profile.participant, version)
            fd, name = tempfile.mkstemp(prefix=f".v{version:04d}.", suffix=".tmp", dir=d)
            match_umask(fd)  # mkstemp makes it 0600: the access policy (rig.store.access) decides
            tmp = Path(name)
            with open(fd, "w", encoding="utf-8") as f:
                json.dump(profile.to_json(), f, indent=2, allow_nan=False)
                f.write("\n")
                f.flush()
                os.fsync(f.fileno())
            try:
                os.link(tmp, target)  # fails if another save took this version: try the next
            except FileExistsError:
                continue
            finally:
                tmp.unlink(missing_ok=True)
            return target

    def load(self, participant: str, version: int | None = None) -> ParticipantProfile:
        """The newest profile of ``participant`` (or ``version``); :class:`ProfileError` if there is none."""
        versions = self.versions(participant)
        if not versions:
            raise ProfileError(
                f"no calibration profile for participant {participant!r} under {self.directory} "
                f"(run: rig calibrate --participant {participant})"
            )
        if version is None:
            version = versions[-1]
        elif version not in versions:
            raise ProfileError(
                f"participant {participant!r} has no profile version {version} (has {', '.join(map(str, versions))})"
            )
        path = self.path(participant, version)
        try:
            obj = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ProfileError(f"{path}: unreadable: {exc}") from None
        return ParticipantProfile.from_json(obj, str(path))

    def reference(self, participant: str, version: int | None = None) -> dict:
        """What a take records about the profile it used: participant, version, file and its sha256."""
        profile = self.load(participant, version)
        path = self.path(participant, profile.version)
        return {
            "participant": participant,
            "version": profile.version,
            "path": str(path.relative_to(self.root)),
            "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        }


def newest_profiles(root: str | os.PathLike[str]) -> dict[str, dict]:
    """Every participant's newest calibration profile under ``root/profiles``, as JSON data.

    A profile that cannot be read is left out with a warning: the takes are then processed
    with the default skeleton.
    """
    store = ProfileStore(root)
    out = {}
    for participant in store.participants():
        try:
            out[participant] = store.load(participant).to_json()
        except ProfileError as exc:
            log.warning("not using the profile of %s: %s", participant, exc)
    return out
