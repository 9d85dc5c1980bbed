"""What every figure module draws with: matplotlib on its non-interactive backend, imported
on use, and long traces thinned to what a figure can show."""

from __future__ import annotations

import numpy as np


MAX_POINTS = 20000  # a line with more samples is drawn through the min and max of each bucket


def thin(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, v) reduced to the minimum and maximum of each of MAX_POINTS / 2 buckets, in time
    order: the envelope and the spikes stay, the figure is drawn in a fraction of the time."""
    N = len(t)
    if N <= MAX_POINTS:
        return t, v
    b = -(-N // (MAX_POINTS // 2))
    nb = N // b
    body = v[: nb * b].reshape(nb, b)
    base = np.arange(nb) * b
    idx = np.concatenate([base + np.argmin(body, axis=1), base + np.argmax(body, axis=1), np.arange(nb * b, N)])
    idx = np.unique(np.concatenate([[0, N - 1], idx]))
    return t[idx], v[idx]


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


__all__ = ["MAX_POINTS", "pyplot", "thin"]
