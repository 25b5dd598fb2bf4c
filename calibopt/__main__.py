"""``python -m calibopt``: the command line (:mod:`calibopt.cli`)."""

import sys

from calibopt.cli import main

sys.exit(main())
