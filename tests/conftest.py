"""Shared fixtures: the paper's Section IV system and small helpers."""

from __future__ import annotations

import numpy as np
import pytest

from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate

A_PAPER = np.array([[-1.0, 1.0], [-4.0, -2.0]])
B_PAPER = np.array([[1.0], [2.0]])
PAPER_INPUT = [{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}]


def paper_simulation(duration=200.0, rate=50.0, noise=0.0, seed=0, p=2, t=None):
    if t is None:
        t = np.arange(int(round(duration * rate)) + 1) / rate
    comps = make_components(PAPER_INPUT, 1, float(t[0]), float(t[-1]))
    return simulate(A_PAPER, B_PAPER, comps, t, [1.0, 5.0], p=p, measurement_noise=noise, seed=seed)


def full_state_config(**observer) -> dict:
    """The paper's full-state example as a config dict (noise-free setting)."""
    ob = {"A_H": -10.0, "Q": 20.0, "gamma_A": 40.0, "gamma_B": 1.0, "robust": False, "x0_hat": [0.0, 0.0]}
    ob.update(observer)
    return {
        "model": {"n": 2, "m": 1, "p": 2, "A": [[0.0, 0.0], [0.0, 0.0]], "B": [[0.0], [0.0]], "sigma_A": 4.5},
        "observer": ob,
        "data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]},
        "truth": {"A": A_PAPER.tolist(), "B": B_PAPER.tolist()},
        "prefilter": {"method": "none"},
        "passes": {"count": 1},
    }


def partial_state_config(**observer) -> dict:
    ob = {"L1": -5.0, "Q": 1.0, "gamma_A": 10.0, "gamma_B": 1.0, "robust": False, "projection": {"theta_max": 10.0, "epsilon": 1.0}}
    ob.update(observer)
    return {
        "model": {
            "n": 2, "m": 1, "p": 1, "A": [[0.0, 1.0], [-4.0, -2.0]], "B": [[0.0], [2.0]],
            "unknown_A": [[1, 0], [0, 0]], "unknown_B": [[1], [0]],
        },
        "observer": ob,
        "data": {"time": "t", "inputs": ["u"], "outputs": ["x1"]},
        "truth": {"A": A_PAPER.tolist(), "B": B_PAPER.tolist()},
        "prefilter": {"method": "none"},
        "passes": {"count": 1},
    }


@pytest.fixture(scope="session")
def paper_noise_free():
    return paper_simulation()
