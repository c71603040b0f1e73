"""Monitoring levels: peak and RMS per channel over the last few hundred milliseconds of a stream."""

from __future__ import annotations

import numpy as np

__all__ = ["LevelMeter"]


class LevelMeter:
    """Peak and RMS per channel over the last ``window`` frames, kept in a preallocated ring."""

    def __init__(self, window: int, channels: int) -> None:
        self.window = window
        self._ring = np.zeros((window, channels), np.float64)
        self._pos = 0
        self._fill = 0

    def add(self, x: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Take in the block ``x`` (frames × channels, full scale 1.0); the levels over the window since."""
        w = self.window
        if len(x) >= w:
            self._ring[:] = x[-w:]
            self._pos, self._fill = 0, w
        else:
            end = self._pos + len(x)
            if end <= w:
                self._ring[self._pos : end] = x
            else:
                k = w - self._pos
                self._ring[self._pos :] = x[:k]
                self._ring[: end - w] = x[k:]
            self._pos = end % w
            self._fill = min(w, self._fill + len(x))
        r = self._ring[: self._fill] if self._fill < w else self._ring
        peak = tuple(float(v) for v in np.abs(r).max(axis=0))
        rms = tuple(float(v) for v in np.sqrt(np.mean(r * r, axis=0)))
        return peak, rms
