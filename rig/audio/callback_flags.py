"""The PortAudio callback's status flags as the raw ``PaStreamCallbackFlags`` integer."""

from __future__ import annotations

from typing import Any

__all__ = ["flags_of"]


def flags_of(status: Any) -> int:
    """``status`` (a :class:`sounddevice.CallbackFlags` or a stand-in with its attributes) as an int."""
    flags = getattr(status, "_flags", None)  # sounddevice.CallbackFlags keeps the raw int here
    if flags is not None:
        return int(flags)
    return sum(
        bit
        for bit, name in (
            (1, "input_underflow"),
            (2, "input_overflow"),
            (4, "output_underflow"),
            (8, "output_overflow"),
            (16, "priming_output"),
        )
        if getattr(status, name, False)
    )
