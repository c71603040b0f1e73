"""The errors of :mod:`features`.

Every error the feature extraction raises is a :class:`FeaturesError`, and also the built-in
exception its kind matches, so callers may catch either::

    >>> from features.errors import FeaturesError
    >>> from features.acoustic import FeatureError
    >>> issubclass(FeatureError, FeaturesError), issubclass(FeatureError, ValueError)
    (True, True)

The classes live beside the code that raises them: :class:`features.acoustic.FeatureError`
(acoustic features cannot be computed) and :class:`features.synthesis.SynthesisFormatError`
(a synthesis file off its layout), both ``ValueError``.
"""

from __future__ import annotations

__all__ = ["FeaturesError"]


class FeaturesError(Exception):
    """Base class of every error raised by :mod:`features`."""
