"""python -m adaptid: the command line (apps/cli.py)."""

import sys

from .apps.cli import main

sys.exit(main())
