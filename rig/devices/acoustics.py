"""Acoustic facts the simulated headsets and the latency calibration share.

::

    >>> from rig.devices.acoustics import SPEED_OF_SOUND
    >>> round(0.5 / SPEED_OF_SOUND * 48000, 1)     # a clap 0.5 m from the mic, in samples at 48 kHz
    70.0
"""

from __future__ import annotations

__all__ = ["SPEED_OF_SOUND"]

#: Speed of sound in air at about 20 °C (m/s): a clap's travel from the hands to the mic.
SPEED_OF_SOUND = 343.0
