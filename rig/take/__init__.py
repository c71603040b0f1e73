"""Takes: the sync map (and, with the recorder issues, create, finalize, verify, recover).

``rig.take.syncmap`` holds the map and its storage; ``rig.take.sync`` computes it.
"""
