"""``python -m calibopt.cli``."""

import sys

from calibopt.cli import main

sys.exit(main())
