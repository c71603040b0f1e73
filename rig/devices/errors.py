"""The errors of rig.devices: one base, :class:`DeviceError`, each error also the builtin callers catch."""

from __future__ import annotations

__all__ = ["DeviceError"]


class DeviceError(Exception):
    """Base of the errors about a device's URL or its wire format."""
