"""The paper's Section IV examples through the shipped configurations."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from adaptid.apps.reproduce import PAPER_REPORTED, example_config, noise_free, run_example, run_variant, summary


def test_noisy_full_state_example_median_over_10_seeds():
    """sigma = 0.1, 200 s, the shipped pipeline: the median over 10 seeds of the
    max abs error of the time-averaged estimates is <= 0.15 (the paper: 0.56)."""
    base = example_config("full-state")
    errs = []
    for seed in range(10):
        cfg = replace(base, simulation=replace(base.simulation, seed=seed))
        errs.append(run_variant("noisy", cfg).fit.errors()["average"])
    assert np.median(errs) <= 0.15
    paper = PAPER_REPORTED["full-state"]["noisy"]
    paper_err = max(np.abs(np.array(paper["A"]) - base.truth_A).max(), np.abs(np.array(paper["B"]) - base.truth_B).max())
    assert paper_err == pytest.approx(0.561)
    assert np.median(errs) < paper_err / 3


def test_noise_free_full_state_example():
    v = run_variant("noise-free", noise_free(example_config("full-state")))
    assert v.fit.errors()["final"] <= 1e-3


def test_partial_state_example_matches_measured_bias():
    """The paper's design leaves A_2 x_2 in phi: noise-free at 200 s it gives
    A1* = -0.59, B1* = 0.75 (NOTES §4)."""
    v = run_variant("noise-free", noise_free(example_config("partial-state")))
    assert v.fit.A_hat[0, 0] == pytest.approx(-0.590, abs=2e-3)
    assert v.fit.B_hat[0, 0] == pytest.approx(0.750, abs=2e-3)


def test_reproduce_writes_results_and_the_papers_values(tmp_path):
    runs = run_example("full-state", tmp_path, plots=True)
    data = json.loads((tmp_path / "estimates.json").read_text())
    assert set(data["variants"]) == {"noisy", "noise-free", "noisy, default pipeline"}
    assert data["variants"]["noisy"]["paper_reported"]["A"][0][0] == -1.429
    assert data["variants"]["noisy"]["estimate"] == "average"  # the paper's observer alone
    dp = data["variants"]["noisy, default pipeline"]
    assert dp["estimate"] == "refined" and dp["truth"]["max_abs_error"]["estimate"] < 0.03
    assert data["variants"]["noise-free"]["truth"]["max_abs_error"]["final"] <= 1e-3
    for name in ("trajectories.csv", "fig1_states.png", "fig1_states_noise_free.png", "parameters_noisy.png"):
        assert (tmp_path / name).stat().st_size > 1000
    header = (tmp_path / "trajectories.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "x1_true", "x2_true"] and "A1_1" in header and "V" in header
    text = summary("full-state", runs)
    assert "paper's reported (noisy)" in text and "-1.4290" in text
    assert "adaptid noisy, default pipeline, refined" in text
