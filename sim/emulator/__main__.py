"""`python -m sim.emulator --count N ...`."""

import sys

from .cli import main

sys.exit(main())
