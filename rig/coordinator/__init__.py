"""The coordinator (floor 4): supervises one recorder process per device and runs takes.

:class:`~rig.coordinator.supervisor.Supervisor` starts ``python -m rig.recorders.process``
per device, restarts a crashed one (the take records the gap) and drives the take lifecycle.
"""

from .supervisor import Supervisor

__all__ = ["Supervisor"]
