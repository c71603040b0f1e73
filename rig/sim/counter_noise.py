"""Counter-based random numbers for the simulated performers: draws that are pure functions of their keys.

A frame's noise is a hash of ``(seed, frame number)`` and an occlusion burst a hash of
``(seed, performer, marker, time slot)``, so frames can be made in any order and give the
same numbers::

    >>> key = hash_key(3, 0x401CE)
    >>> float(uniform(np.array([key]))[0]) == float(uniform(np.array([hash_key(3, 0x401CE)]))[0])
    True
"""

from __future__ import annotations

import numpy as np

__all__ = ["GOLDEN", "LOW16", "NORMALS", "hash_key", "mix64", "uniform"]

#: The 64-bit golden ratio (Weyl sequence increment): spreads consecutive counters over the keys.
GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijective, well-mixed hash of uint64s."""
    x = x ^ (x >> np.uint64(30))
    x = x * np.uint64(0xBF58476D1CE4E5B9)
    x = x ^ (x >> np.uint64(27))
    x = x * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def uniform(key: np.ndarray) -> np.ndarray:
    """Uniform [0, 1) doubles from uint64 keys."""
    return (mix64(key) >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


#: Standard normal draws, picked by hashed counters (a lookup is much cheaper than Box-Muller per frame).
NORMALS = np.random.default_rng(0x4E4F524D).standard_normal(1 << 16)
LOW16 = np.uint64(0xFFFF)


def hash_key(*parts: int) -> np.uint64:
    """One uint64 key from integers (a seed and what the draws are for), each mixed in turn."""
    h = np.array([0x9E3779B97F4A7C15], dtype=np.uint64)
    for p in parts:
        h = mix64(h ^ np.array([p & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))
    return h[0]
