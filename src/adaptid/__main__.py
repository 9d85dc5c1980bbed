"""python -m adaptid: the command line (apps/entry.py, apps/cli.py)."""

from .apps.entry import run

run()
