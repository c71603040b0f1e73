"""Counter-based randomness: values that are a pure function of (key, counter).

The simulated headsets draw every noise sample, phase and dropped block from a hash of
what it is for and where it sits (a sample index, a block index), never from a generator's
state, so any block renders the same whatever order, size or thread asks for it::

    >>> import numpy as np
    >>> key = stream_key(1, 0x4E, 7)
    >>> bool(np.array_equal(uniform(key, np.arange(10))[4:], uniform(key, np.arange(4, 10))))
    True
"""

from __future__ import annotations

import numpy as np

__all__ = ["mix64", "stream_key", "uniform", "gaussian"]


def mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijective avalanche of uint64 values (wraps mod 2**64)."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def stream_key(*parts: int) -> np.uint64:
    """The key of one random stream, from integer parts (a seed, a tag, an index …)."""
    k = np.zeros(1, np.uint64)
    for p in parts:
        k = mix64(k ^ np.array([p & 0xFFFFFFFFFFFFFFFF], np.uint64))
    return k[0]


def uniform(key: np.uint64, counter: np.ndarray) -> np.ndarray:
    """Uniform (0, 1) values, a pure function of (key, counter)."""
    x = mix64(counter.astype(np.int64).view(np.uint64) ^ key)
    return ((x >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


def gaussian(key: np.uint64, counter: np.ndarray) -> np.ndarray:
    """Standard normal values, a pure function of (key, counter) (Box–Muller)."""
    u1 = uniform(key, counter)
    u2 = uniform(key ^ np.uint64(0x5851F42D4C957F2D), counter)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
