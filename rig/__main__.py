"""``python3 -m rig`` = the ``rig`` command (works before the console script is on PATH)."""

import sys

from rig.cli import main

sys.exit(main())
