"""Takes: the sync map (and, with the recorder issues, create, finalize, verify, recover).

``rig.take.syncmap`` holds the map and its storage; ``rig.take.sync`` computes it;
``rig.take.lifecycle`` creates, finalizes, verifies and recovers takes; ``rig.take.motion``
decodes the mocap (every recorder segment, :func:`rig.take.motion.segment_dirs`);
``rig.take.audio_files`` reads a take's audio by position across its segment files.
"""
