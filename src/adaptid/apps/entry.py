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
    """The SIGINT handler of the command: raise KeyboardInterrupt, and remember it. ``written``
    is set by outputs.files once a complete result is in place: a later Ctrl-C says so."""

    def __init__(self) -> None:
        self.interrupted = False
        self.written = False

    def message(self) -> str:
        return MESSAGE.replace("nothing was written", "the complete result was written first") if self.written else MESSAGE

    def __call__(self, signum, frame) -> None:
        self.interrupted = True
        if frame is not None and frame.f_code.co_name == "cb" and frame.f_code.co_filename.startswith("<frozen importlib"):
            # the weak-reference callback of an import lock: an exception raised there is
            # printed as "Exception ignored" and dropped, so the signal comes again a moment later
            import _thread

            _thread.start_new_thread(_again, (signum,))
            return
        raise KeyboardInterrupt


def _again(signum: int) -> None:
    import os
    import time

    time.sleep(0.002)
    os.kill(os.getpid(), signum)


def main(argv: list[str] | None = None, *, last: bool = False) -> int:
    """The command line with its Ctrl-C handler. ``last``: the command ends when this returns
    (run), so SIGINT is ignored from then on instead of restored. Otherwise a Ctrl-C in the
    interpreter's shutdown would end a finished command by SIGINT (status -2, no message)."""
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
            print(handler.message(), file=sys.stderr)
            return INTERRUPTED
        except Exception:
            if not handler.interrupted:
                raise
            # the interrupt broke a module while it was imported (pandas under pyarrow): what
            # follows from that is the interrupt's doing, not a fault of the input
            print(handler.message(), file=sys.stderr)
            return INTERRUPTED
        if handler.interrupted and code != INTERRUPTED:  # an interrupt swallowed on the way
            if code == 0:
                print(handler.message() if handler.written else MESSAGE.replace("nothing was written", "a library held the interrupt; the command may have finished"), file=sys.stderr)
            return INTERRUPTED
        return code
    finally:
        if previous is not None:
            _signal.signal(_signal.SIGINT, _signal.SIG_IGN if last else previous)


def run() -> None:
    """The console script and ``python -m adaptid``: main, then exit with its status. After an
    interrupt the process ends at once with 130 (os._exit, the output flushed): CPython marks an
    interrupt that passed through a nested evaluation as unhandled even when it was handled,
    and would then end the process by SIGINT instead of the status."""
    try:
        code = main(last=True)
    except KeyboardInterrupt:  # a Ctrl-C in the moment between the command's end and SIG_IGN
        _signal.signal(_signal.SIGINT, _signal.SIG_IGN)
        print(MESSAGE.replace("nothing was written", "the command had ended"), file=sys.stderr)
        code = INTERRUPTED
    if code == INTERRUPTED:
        import os

        for f in (sys.stdout, sys.stderr):
            try:
                f.flush()
            except (OSError, ValueError):
                pass
        os._exit(INTERRUPTED)
    sys.exit(code)
