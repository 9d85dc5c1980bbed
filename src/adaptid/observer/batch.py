"""Many independent runs at once: seeds, gain variants, recordings.

:func:`run_many` feeds R recordings to R observers in one call. With the C
core each run releases the GIL, so the runs spread over all cores through a
thread pool; the observers are copies of one set-up core per distinct
configuration (a memory copy, no re-validation).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .spec import EngineSpec, ObserverResult
from .observer import Observer
from ..errors import ConfigError, DataError, RunStopped


@dataclass(frozen=True, eq=False)
class Run:
    """One recording for :func:`run_many`: t (N,), y (N, p), u (N, m), optional y_f (N, p).

    Attributes
    ----------
    theta_start
        start deviation of theta (a later pass)
    x_start
        (n,) the initial state estimate, when not x^ = [y; 0]
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    y_f: np.ndarray | None = None
    theta_start: np.ndarray | None = None
    x_start: np.ndarray | None = None


def run_many(
    specs: EngineSpec | Sequence[EngineSpec],
    runs: Sequence[Run],
    *,
    workers: int | None = None,
    backend: str = "c",
) -> list[ObserverResult]:
    """Run observers over many recordings; result i belongs to runs[i].

    ``specs`` is one configuration for all runs, or one per run (gain
    variants). ``workers`` defaults to the number of CPUs.
    """
    if isinstance(specs, EngineSpec):
        specs = [specs] * len(runs)
    specs = list(specs)
    if len(specs) != len(runs):
        raise DataError(f"run_many: {len(specs)} configurations for {len(runs)} recordings")
    prototypes: dict[int, Observer] = {}
    for s in specs:
        if id(s) not in prototypes:
            prototypes[id(s)] = Observer(s, backend=backend)

    def one(i: int) -> ObserverResult:
        obs = prototypes[id(specs[i])].copy()
        r = runs[i]
        try:
            return obs.run(r.t, r.y, r.u, y_f=r.y_f, theta_start=r.theta_start, x_start=r.x_start)
        except RunStopped as e:
            e.run = i  # which run stopped (the first to stop is raised)
            raise

    if workers is not None and (not isinstance(workers, (int, np.integer)) or workers < 1):
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    workers = workers or os.cpu_count() or 1
    if workers == 1 or len(runs) == 1:
        return [one(i) for i in range(len(runs))]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one, range(len(runs))))
