"""Whether each pulse recorder sees the pulse box at its nominal rate, for ``status.coordinator``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .config_model import Rates

__all__ = ["PULSE_RATE_PPM", "pulse_lock"]

# The box times pulses with its own crystal (tens of ppm); a generator at the wrong rate or a
# free-running camera is off by far more.
PULSE_RATE_PPM = 200.0


def pulse_lock(recorders: Mapping[str, Any], rates: Rates | None) -> dict[str, str]:
    """Per pulse recorder: ``locked`` (pulses at the nominal rate within :data:`PULSE_RATE_PPM`),
    ``off_rate ±N ppm``, ``no_pulses`` (none for a second), or ``unknown`` (no nominal rate).

    ``recorders`` maps a role to its last status (``None`` before the first); ``rates`` are the
    config's nominal rates.
    """
    nominal = rates.fps / (rates.pulse_divider or 1) if rates is not None and rates.fps else None
    out = {}
    for name, s in recorders.items():
        if s is None or s.get("kind") != "pulse":
            continue
        age, rate = s.get("last_pulse_age_s"), s.get("rate_hz")
        if age is None or age > 1.0 or rate is None:
            out[name] = "no_pulses"
        elif nominal is None:
            out[name] = "unknown"
        else:
            ppm = (rate / nominal - 1.0) * 1e6
            out[name] = "locked" if abs(ppm) <= PULSE_RATE_PPM else f"off_rate {ppm:+.0f} ppm"
    return out
