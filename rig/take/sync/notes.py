"""What the sync-map computation finds on the way (warnings, gaps, segments, statistics, frames left unmapped),
and the columns its methods fill in."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..syncmap import Segment

# Per mocap frame (a row of the map), what the methods fill in: genlock time, audio sample position, audio part or
# stretch number.
MapColumns = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass
class SyncNotes:
    """What the computation found on the way: warnings, gaps, segments, stats."""

    warnings: list[str] = field(default_factory=list)
    gaps: list[dict] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    unmapped: dict[str, int] = field(default_factory=dict)  # reason → frames, for frames the evidence could not place
    # frames whose mid-exposure fell in samples the recording lost (a sized gap): nothing to place
    in_lost_audio: int = 0

    def warn(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)

    def leave_unmapped(self, reason: str, frames: int) -> None:
        if frames > 0:
            self.unmapped[reason] = self.unmapped.get(reason, 0) + int(frames)
