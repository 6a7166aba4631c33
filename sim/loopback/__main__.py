"""``python -m sim.loopback``: the ``daa-sim`` command."""

import sys

from sim.loopback.cli import main

sys.exit(main())
