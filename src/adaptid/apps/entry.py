"""The command's entry point: Ctrl-C is taken over before anything heavy loads.

Every SIGINT ends the command with status 130 and leaves an older result in
--out intact. The handler raises KeyboardInterrupt and remembers that it fired
(``interrupted``): a library that swallows the exception (pyarrow's lazy import
of pandas, a Cython function that cannot raise) does not make the command
carry on as if nothing happened, since outputs.files.OutputDir asks the
handler before it swaps a result in, and the command asks it when it ends.
"""

from __future__ import annotations

import _signal  # the C module: the signal module's enums take long to build, and Ctrl-C comes early too
import sys

INTERRUPTED = 130
MESSAGE = "adaptid: error: interrupted; nothing was written"


class Interrupt:
    """The SIGINT handler of the command: raise KeyboardInterrupt, and remember it."""

    def __init__(self) -> None:
        self.interrupted = False

    def __call__(self, signum, frame) -> None:
        self.interrupted = True
        raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    handler = Interrupt()
    try:
        previous = _signal.signal(_signal.SIGINT, handler)
    except ValueError:  # not the main thread
        previous = None
    try:
        try:
            from .cli import main as cli_main

            code = cli_main(argv)
        except KeyboardInterrupt:
            print(MESSAGE, file=sys.stderr)
            return INTERRUPTED
        except Exception:
            if not handler.interrupted:
                raise
            # the interrupt broke a module while it was imported (pandas under pyarrow): what
            # follows from that is the interrupt's doing, not a fault of the input
            print(MESSAGE, file=sys.stderr)
            return INTERRUPTED
        if handler.interrupted and code != INTERRUPTED:  # an interrupt swallowed on the way
            if code == 0:
                print(MESSAGE.replace("nothing was written", "a library held the interrupt; the command may have finished"), file=sys.stderr)
            return INTERRUPTED
        return code
    finally:
        if previous is not None:
            _signal.signal(_signal.SIGINT, previous)


def run() -> None:
    """The console script and ``python -m adaptid``: main, then exit with its status. After an
    interrupt the process ends at once with 130 (os._exit, the output flushed): CPython marks an
    interrupt that passed through a nested evaluation as unhandled even when it was handled,
    and would then end the process by SIGINT instead of the status."""
    code = main()
    if code == INTERRUPTED:
        import os

        for f in (sys.stdout, sys.stderr):
            try:
                f.flush()
            except (OSError, ValueError):
                pass
        os._exit(INTERRUPTED)
    sys.exit(code)
