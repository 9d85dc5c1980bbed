"""Monte Carlo studies: the configured observer over many noise seeds.

Each run simulates the [truth] system of the configuration with its own seed
(measurement and process noise), then fits it; the observer runs spread over
all cores (fit.fit_many). The result holds the observer's final and
time-averaged estimates of every run and their errors against the truth: a
study of the observer, so the output-error refinement of a fit (identify/refine.py)
is not run.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..inputs.config import Config
from ..inputs.recording import Recording
from ..errors import ConfigError
from ..identify.pipeline import fit_many
from ..simulation.truth import measurement_noise_only, run_simulation


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """Estimates of R runs; rows follow ``seeds``."""

    names: list[str]
    truth: np.ndarray  # (q,)
    seeds: np.ndarray  # (R,)
    theta_final: np.ndarray  # (R, q)
    theta_avg: np.ndarray  # (R, q)

    @property
    def error_final(self) -> np.ndarray:
        """(R,) max abs error of the final estimates."""
        return np.abs(self.theta_final - self.truth).max(axis=1)

    @property
    def error_avg(self) -> np.ndarray:
        """(R,) max abs error of the time-averaged estimates."""
        return np.abs(self.theta_avg - self.truth).max(axis=1)

    def summary(self) -> dict:
        def stats(v: np.ndarray) -> dict:
            return {
                "median": float(np.median(v)),
                "p05": float(np.percentile(v, 5)),
                "p95": float(np.percentile(v, 95)),
                "max": float(np.max(v)),
            }

        return {
            "runs": int(len(self.seeds)),
            "max_abs_error_final": stats(self.error_final),
            "max_abs_error_average": stats(self.error_avg),
            "parameters": {
                n: {"true": float(self.truth[k]), "average_median": float(np.median(self.theta_avg[:, k])),
                    "average_std": float(np.std(self.theta_avg[:, k]))}
                for k, n in enumerate(self.names)
            },
        }


CHUNK = 256  # runs simulated and fitted together at most ...
CHUNK_BYTES = 1 << 30  # ... and as many as keep the records and trajectories of a chunk within this
MAX_RUNS = 10_000_000  # a study's seeds are held in memory: more is a typing error
MAX_SEED = 2**63 - 1


def chunk_size(config: Config) -> int:
    """Runs per chunk: CHUNK, fewer for long records (the memory of one run's record, its
    prefiltered copy and the observer's trajectories: about 8 (3 (n + m + p) + n + q) bytes a sample)."""
    mdl = config.model
    N = len(config.simulation.times)
    per_run = 8 * N * (3 * (mdl.n + mdl.m + mdl.p) + mdl.n + mdl.q)
    return int(max(1, min(CHUNK, CHUNK_BYTES // max(per_run, 1))))


def _short(v) -> str:
    text = str(v)
    return text if len(text) <= 24 else text[:20] + "…"


def montecarlo(config: Config, runs: int, *, seed0: int = 0, workers: int | None = None, backend: str = "c",
               engine: str = "threads", client=None, scheduler: str | None = None) -> MonteCarloResult:
    """Simulate and fit ``runs`` seeds, seed0 .. seed0 + runs - 1. ``engine``: "threads" (the
    cores of this machine, fit_many) or "dask" (the seeds in chunks, each simulated and fitted by
    a Dask worker: a LocalCluster of ``workers`` processes, the cluster of ``scheduler`` or
    ``client``; only seeds go out and estimates come back). Each seed's estimates are the same
    on either engine."""
    if config.simulation is None or not config.has_truth:
        raise ConfigError("a Monte Carlo study needs [truth] and [simulation] in the configuration")
    if not 1 <= runs <= MAX_RUNS:
        raise ConfigError(f"--runs must be between 1 and {MAX_RUNS:,}, got {_short(runs)}")
    if not 0 <= seed0 <= MAX_SEED - runs + 1:
        raise ConfigError(f"--seed must be between 0 and {MAX_SEED - runs + 1} (the last seed at most 2^63 - 1), got {_short(seed0)}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if engine not in ("threads", "dask"):
        raise ConfigError(f"engine must be threads or dask, got {engine!r}")
    if engine != "dask" and (client is not None or scheduler is not None):
        raise ConfigError("a Dask scheduler or client needs engine dask")
    mdl = config.model
    seeds = np.arange(seed0, seed0 + runs)
    size = chunk_size(config)
    if engine == "dask":
        final, avg = _on_dask(config, seeds, size, backend, client, scheduler, workers)
    else:
        final, avg = [], []
        for chunk in np.array_split(seeds, -(-runs // size)):  # bounded memory: only the estimates are kept
            f, a = study_chunk(config, chunk, backend, workers)
            final.append(f)
            avg.append(a)
    return MonteCarloResult(
        names=mdl.parameter_names(),
        truth=mdl.theta_of(config.truth_A, config.truth_B),
        seeds=seeds,
        theta_final=np.vstack(final),
        theta_avg=np.vstack(avg),
    )


def study_chunk(config: Config, seeds: np.ndarray, backend: str = "c", workers: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(final, time-averaged) estimates (len(seeds), q) of the seeds: each simulated (measurement
    and process noise of its own) and fitted by the observer, the runs over ``workers`` threads."""
    mdl = config.model
    sim_spec = config.simulation
    clean = None
    if not np.any(np.asarray(sim_spec.process_noise, dtype=float)):
        # without process noise the states are the same for every seed: simulate them
        # once and add each seed's measurement noise (the same numbers simulate draws)
        clean = run_simulation(replace(sim_spec, measurement_noise=0.0), config.truth_A, config.truth_B, mdl.p, bias=mdl.bias)
    recs = []
    for s in seeds:
        if clean is not None:
            sim = measurement_noise_only(clean, sim_spec.measurement_noise, int(s))
        else:
            sim = run_simulation(sim_spec, config.truth_A, config.truth_B, mdl.p, seed=int(s), bias=mdl.bias)
        recs.append(Recording(sim.t, sim.u, sim.y, source=f"simulation seed {s}"))
    fits = fit_many(config, recs, workers=workers, backend=backend, refine_output_error=False)
    return (np.array([mdl.theta_of(f.A_hat, f.B_hat) for f in fits]).reshape(len(seeds), mdl.q),
            np.array([mdl.theta_of(f.A_hat_avg, f.B_hat_avg) for f in fits]).reshape(len(seeds), mdl.q))


def _on_dask(config, seeds, size, backend, client, scheduler, workers):
    """study_chunk over the seeds on Dask: chunks of at most ``size`` seeds, about four per
    worker so that the workers finish together; the estimates in the seeds' order."""
    from .engine import dask_session, worker_count

    with dask_session(client, scheduler, workers) as client:
        per = max(1, min(size, -(-len(seeds) // (4 * worker_count(client)))))
        chunks = np.array_split(seeds, -(-len(seeds) // per))
        cfg = client.scatter(config, broadcast=True)
        futures = [client.submit(study_chunk, cfg, c, backend, 1, pure=False) for c in chunks]
        try:
            done = client.gather(futures)
        finally:
            client.cancel(futures)
    return [f for f, _ in done], [a for _, a in done]
