"""The coordinator (floor 4): supervises one recorder process per device and runs takes.

* :class:`~rig.coordinator.coordinator.Coordinator` — one per storage root (locked): the
  recorders, the take lifecycle, the control server and ``status.coordinator``, the disk
  guard, Motive's own recording.
* :class:`~rig.coordinator.supervisor.Supervisor` — starts ``python -m rig.recorders.process``
  per device, restarts a crashed one (the take records the gap).
* :mod:`~rig.coordinator.config` — ``rig.toml``, with the simulated rig as the embedded default.
"""

from .coordinator import Coordinator, CoordinatorError, RootLock, RootLockedError
from .supervisor import Supervisor

__all__ = ["Coordinator", "CoordinatorError", "RootLock", "RootLockedError", "Supervisor"]
