"""Floor-1 facts about the lab's devices that the recorders and the simulator share.

The simulated devices (``rig.sim``) import these instead of restating them, so that the
simulator and the software it tests cannot drift apart: the device URLs, the pulse box's
line protocol, Motive's skeleton and marker layout, and the simulator's configuration keys.
Imports only the standard library and numpy (ARCHITECTURE floors).
"""
