"""talking-hands-rig: acquisition and sync runtime of a two-person conversational mocap lab.

See ``README.md`` and ``../shared/ARCHITECTURE.md`` for the parts and their floors.
"""

__version__ = "0.1.0"
