"""The errors of :mod:`calibration`.

Every error a calibration step raises is a :class:`CalibrationError`, and also the built-in
exception its kind matches, so callers may catch either::

    >>> from calibration.errors import CalibrationError
    >>> from calibration.profile import ProfileError
    >>> issubclass(ProfileError, CalibrationError), issubclass(ProfileError, ValueError)
    (True, True)

The classes live beside the code that raises them: :class:`calibration.routine.CalibrationFailed`
(a step gave no usable result; a ``RuntimeError``), :class:`calibration.audio.AudioCalibrationError`,
:class:`calibration.latency.ClapCheckError` and :class:`calibration.profile.ProfileError`
(each a ``ValueError``).
"""

from __future__ import annotations

__all__ = ["CalibrationError"]


class CalibrationError(Exception):
    """Base class of every error raised by :mod:`calibration`."""
