"""``python -m rig.cli`` = ``rig``."""

import sys

from . import main

sys.exit(main())
