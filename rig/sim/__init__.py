"""Simulated devices of the capture rig, speaking the real protocols over real transports.

* :mod:`rig.sim.motive` — a NatNet server faithful to Motive (UDP, unicast and multicast);
* :mod:`rig.sim.performers` — two conversing people: skeletons with fingers, markers;
* :mod:`rig.sim.headsets` — their headset audio and the genlock sync channel, in process
  or through a JACK server that PortAudio records from;
* :mod:`rig.sim.pulsebox` — a serial pulse box on a pseudo-terminal;
* :mod:`rig.sim.conversation`, :mod:`rig.sim.timeline` — the shared script and clock;
* :mod:`rig.sim.faults`, :mod:`rig.sim.truth` — what goes wrong, and what really happened.

Floors: this package uses :mod:`rig.natnet` and nothing else of ``rig``; production code
imports it only where a device URL says ``sim://``.
"""
