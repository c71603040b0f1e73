"""``python3 -m rig`` = the ``rig`` command (works before the console script is on PATH)."""

import sys

from rig.cli import main

if __name__ == "__main__":  # not when a spawned worker process imports this module as its parent's main
    sys.exit(main())
