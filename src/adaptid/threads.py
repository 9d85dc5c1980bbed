"""One BLAS thread while a fit runs (threadpoolctl).

A fit's linear algebra is on small matrices: the discretizations (n + 4 m square), the
initial-state least squares, the Jacobian of the output-error search (N p x q). On them a
BLAS thread pool costs more than it gives: its threads wake for each small product and
compete with the fit's own thread (on a 2-core machine a default fit of a 1,250-sample
record ran at about half the speed; compare OPENBLAS_NUM_THREADS=1 and 2 with the limit
taken out). The limit holds only inside the ``with``; ``adaptid.fit``, every command of the
command line and each recording of a fleet run inside it.
"""

from __future__ import annotations

import contextlib
from functools import cache


@cache
def _controller():
    """threadpoolctl's view of the loaded BLAS libraries (numpy's and scipy's), found once: the
    search through the loaded libraries takes about a millisecond."""
    import numpy  # noqa: F401  the libraries must be loaded before they are found
    import scipy.linalg  # noqa: F401
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextlib.contextmanager
def one_blas_thread():
    """Run the body with every loaded BLAS library limited to one thread, restored after."""
    with _controller().limit(limits=1, user_api="blas"):
        yield


__all__ = ["one_blas_thread"]
