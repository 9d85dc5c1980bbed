"""Configuration validation: adaptid.parse_config (dicts) and adaptid.load_config (files).

Every invalid configuration must raise an AdaptidError subclass whose one-line
message names the problem and the key (or entry) at fault.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, PAPER_INPUT, full_state_config, partial_state_config

import adaptid
from adaptid import AdaptidError, ConfigError, DesignError, load_config, parse_config
from adaptid.identify.configure import make_design

EXAMPLES = Path(adaptid.__file__).parent / "examples"


def esc(s: str) -> str:
    return re.escape(s)


def with_(cfg: dict, path: str, value) -> dict:
    """A deep copy of cfg with the dotted key path set to value."""
    out = copy.deepcopy(cfg)
    *parents, last = path.split(".")
    d = out
    for k in parents:
        d = d.setdefault(k, {})
    d[last] = value
    return out


def without(cfg: dict, path: str) -> dict:
    out = copy.deepcopy(cfg)
    *parents, last = path.split(".")
    d = out
    for k in parents:
        d = d[k]
    del d[last]
    return out


def small_simulation(**kw) -> dict:
    sim = {"duration": 10.0, "rate_hz": 50.0, "x0": [1.0, 5.0], "input": copy.deepcopy(PAPER_INPUT)}
    sim.update(kw)
    return sim


# ---------------------------------------------------------------------------
# positive cases


def test_conftest_configs_parse():
    cfg = parse_config(full_state_config())
    assert cfg.model.full_state and cfg.model.q == 6
    cfg = parse_config(partial_state_config())
    assert not cfg.model.full_state and cfg.model.q == 2
    assert cfg.observer.projection == (10.0, 1.0)


@pytest.mark.parametrize("name", ["full_state.toml", "partial_state.toml"])
def test_example_configs_load(name):
    cfg = load_config(EXAMPLES / name)
    assert cfg.source == str(EXAMPLES / name)
    assert cfg.has_truth
    np.testing.assert_array_equal(cfg.truth_A, A_PAPER)
    np.testing.assert_array_equal(cfg.truth_B, B_PAPER)
    assert cfg.simulation is not None and cfg.simulation.duration == 200.0 and cfg.simulation.rate_hz == 50.0
    assert cfg.prefilter.method == "butterworth"
    assert cfg.data is not None and cfg.data.inputs == ("u",)
    d = make_design(cfg)
    assert d.ok


def test_example_full_state_values():
    cfg = load_config(EXAMPLES / "full_state.toml")
    assert (cfg.model.n, cfg.model.m, cfg.model.p) == (2, 1, 2)
    assert cfg.sigma_A == 4.5
    assert cfg.observer.robust is True
    assert cfg.model.unknown_A.all() and cfg.model.unknown_B.all()
    d = make_design(cfg)
    np.testing.assert_allclose(d.P_tilde, np.eye(2), atol=1e-12)  # Q = 20 I, A_H = -10 I => P = I


def test_example_partial_state_values():
    cfg = load_config(EXAMPLES / "partial_state.toml")
    assert (cfg.model.n, cfg.model.m, cfg.model.p) == (2, 1, 1)
    assert cfg.model.parameter_names() == ["A[1,1]", "B[1,1]"]
    assert cfg.observer.projection == (10.0, 1.0)
    d = make_design(cfg)
    np.testing.assert_allclose(d.L, [[-5.0], [4.0]])
    np.testing.assert_allclose(d.A_H, np.diag([-5.0, -2.0]))


def test_mask_all():
    cfg = parse_config(with_(with_(full_state_config(), "model.unknown_A", "all"), "model.unknown_B", "all"))
    assert cfg.model.unknown_A.dtype == bool and cfg.model.unknown_A.all()
    assert cfg.model.unknown_B.all()
    assert cfg.model.q == 6
    assert cfg.model.parameter_names() == ["A[1,1]", "A[1,2]", "B[1,1]", "A[2,1]", "A[2,2]", "B[2,1]"]  # row-major over [A B]


def test_mask_default_is_all():
    cfg = parse_config(full_state_config())
    assert cfg.model.unknown_A.all() and cfg.model.unknown_B.all()


def test_mask_none():
    cfg = parse_config(with_(full_state_config(), "model.unknown_B", "none"))
    assert not cfg.model.unknown_B.any()
    assert cfg.model.q == 4
    assert cfg.model.parameter_names() == ["A[1,1]", "A[1,2]", "A[2,1]", "A[2,2]"]
    cfg = parse_config(with_(full_state_config(), "model.unknown_A", "none"))
    assert cfg.model.q == 2 and cfg.model.q_A == 0
    assert cfg.model.parameter_names() == ["B[1,1]", "B[2,1]"]


def test_mask_zero_one_matrix():
    d = with_(full_state_config(), "model.unknown_A", [[0, 1], [1, 0]])
    d = with_(d, "model.unknown_B", [[0], [1]])
    cfg = parse_config(d)
    np.testing.assert_array_equal(cfg.model.unknown_A, [[False, True], [True, False]])
    np.testing.assert_array_equal(cfg.model.unknown_B, [[False], [True]])
    assert cfg.model.parameter_names() == ["A[1,2]", "A[2,1]", "B[2,1]"]


def test_mask_none_and_none_is_an_error():
    d = with_(with_(full_state_config(), "model.unknown_A", "none"), "model.unknown_B", "none")
    with pytest.raises(ConfigError, match=r"model\.unknown_A and model\.unknown_B mark no entry unknown"):
        parse_config(d)


def test_mask_bad_string():
    with pytest.raises(ConfigError, match=esc("model.unknown_A must be \"all\", \"none\" or a 2x2 matrix of 0/1") + ".*'some'"):
        parse_config(with_(full_state_config(), "model.unknown_A", "some"))


def test_mask_not_zero_one():
    with pytest.raises(ConfigError, match=esc("model.unknown_B must contain only 0 and 1")):
        parse_config(with_(full_state_config(), "model.unknown_B", [[2], [0]]))


def test_scalar_Q_and_A_H_mean_multiples_of_identity():
    cfg = parse_config(full_state_config(Q=20.0, A_H=-10.0))
    d = make_design(cfg)
    np.testing.assert_array_equal(d.Q, 20.0 * np.eye(2))
    np.testing.assert_array_equal(d.A_H, -10.0 * np.eye(2))
    # the same as giving the matrices
    cfg2 = parse_config(full_state_config(Q=[[20.0, 0.0], [0.0, 20.0]], A_H=[[-10.0, 0.0], [0.0, -10.0]]))
    d2 = make_design(cfg2)
    np.testing.assert_array_equal(d.P_tilde, d2.P_tilde)
    np.testing.assert_allclose(d.P_tilde, np.eye(2), atol=1e-12)


def test_scalar_Q_and_L1_partial_state():
    d = make_design(parse_config(partial_state_config(Q=3.0, L1=-5.0)))
    np.testing.assert_array_equal(d.Q, 3.0 * np.eye(2))
    np.testing.assert_array_equal(d.L, [[-5.0], [4.0]])


def test_integer_scalars_accepted_as_numbers():
    cfg = parse_config(full_state_config(Q=20, A_H=-10, gamma_A=40, gamma_B=1))
    d = make_design(cfg)
    np.testing.assert_array_equal(d.Q, 20.0 * np.eye(2))


def test_noise_free_turns_robust_off():
    cfg = parse_config(without(full_state_config(noise_free=True), "observer.robust"))
    assert cfg.observer.noise_free is True and cfg.observer.robust is False


def test_projection_disabled_for_p_lt_n():
    cfg = parse_config(partial_state_config(projection={"enabled": False}))
    assert cfg.observer.projection is None


def test_simulation_table_parses():
    cfg = parse_config(with_(full_state_config(), "simulation", small_simulation(measurement_noise=0.1, seed=3)))
    assert cfg.simulation.times.shape == (501,)
    assert cfg.simulation.seed == 3


def test_averaging_seconds():
    cfg = parse_config(with_(full_state_config(), "averaging", {"seconds": 5.0}))
    assert cfg.averaging.seconds == 5.0 and cfg.averaging.fraction is None


def test_load_valid_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(
        """
[model]
n = 2
m = 1
A = [[0.0, 0.0], [0.0, 0.0]]
B = [[0.0], [0.0]]
sigma_A = 4.5

[observer]
A_H = -10.0
Q = 20.0
""",
        encoding="utf-8",
    )
    cfg = load_config(p)
    assert cfg.model.p == 2  # default p = n
    assert cfg.observer.robust is False  # u2 is off unless asked for
    assert cfg.observer.gamma_A == "auto"  # chosen from the data at fit time
    assert cfg.prefilter.method == "auto" and cfg.passes.count == 4 and cfg.passes.select == "output-error"
    assert cfg.source == str(p)


def test_load_utf8_with_non_ascii_comment(tmp_path):
    p = tmp_path / "c.toml"
    text = (EXAMPLES / "full_state.toml").read_text(encoding="utf-8")
    p.write_text("# Schätzung — σ\n" + text, encoding="utf-8")
    assert load_config(p).model.n == 2


# ---------------------------------------------------------------------------
# unknown keys


def test_unknown_key_top_level():
    with pytest.raises(ConfigError, match=r"unknown key 'bogus' in the top level"):
        parse_config({**full_state_config(), "bogus": 1})


def test_unknown_key_top_level_lists_allowed():
    with pytest.raises(ConfigError, match=r"allowed: .*model.*observer"):
        parse_config({**full_state_config(), "modle": {}})


def test_unknown_key_in_model():
    with pytest.raises(ConfigError, match=esc("unknown key 'model.sigma' in [model]")):
        parse_config(with_(full_state_config(), "model.sigma", 4.5))


def test_unknown_key_in_observer():
    with pytest.raises(ConfigError, match=esc("unknown key 'observer.gain' in [observer]")):
        parse_config(full_state_config(gain=3.0))


def test_typo_gama_A():
    with pytest.raises(ConfigError, match=esc("unknown key 'observer.gama_A' in [observer]") + ".*gamma_A"):
        parse_config(full_state_config(gama_A=40.0))


def test_unknown_key_in_projection():
    d = partial_state_config(projection={"theta_max": 10.0, "theta_min": 1.0})
    with pytest.raises(ConfigError, match=esc("unknown key 'observer.projection.theta_min' in [observer.projection]")):
        parse_config(d)


@pytest.mark.parametrize(
    "table, key",
    [("prefilter", "cutoff"), ("averaging", "frac"), ("data", "state"), ("truth", "C"), ("simulation", "noise")],
)
def test_unknown_key_in_other_tables(table, key):
    d = full_state_config()
    d.setdefault(table, {})
    d[table] = {**d[table], key: 1}
    with pytest.raises(ConfigError, match=esc(f"unknown key '{table}.{key}' in [{table}]")):
        parse_config(d)


# ---------------------------------------------------------------------------
# wrong types


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("model.sigma_A", "4.5", "model.sigma_A must be a number, got '4.5'"),
        ("observer.gamma_A", "40", """observer.gamma_A must be a positive number, a list, a matrix or "auto"; got '40'"""),
        ("observer.gamma_B", True, "observer.gamma_B must be a number or a (nested) list of numbers, got True"),
        ("observer.Q", "20", "observer.Q must be a number or a (nested) list of numbers, got '20'"),
        ("model.A", [[0.0, "x"], [0.0, 0.0]], "model.A must be a number or a (nested) list of numbers"),
        ("model.n", True, "model.n must be an integer, got True"),
        ("model.m", True, "model.m must be an integer, got True"),
        ("model.p", False, "model.p must be an integer, got False"),
        ("model.n", 2.0, "model.n must be an integer, got 2.0"),
        ("model.n", "2", "model.n must be an integer, got '2'"),
        ("observer.robust", 1, "observer.robust must be true or false, got 1"),
        ("observer.noise_free", "yes", "observer.noise_free must be true or false, got 'yes'"),
        ("observer.integrator", 4, "observer.integrator must be a string, got 4"),
        ("observer.integrator", "rk45", "observer.integrator must be one of 'rk4', 'euler'; got 'rk45'"),
        ("observer", 5, "observer must be a table"),
        ("model", [1, 2], "model must be a table"),
    ],
)
def test_wrong_types(path, value, message):
    with pytest.raises(ConfigError, match=esc(message)):
        parse_config(with_(full_state_config(), path, value))


def test_bool_where_integer_seed():
    d = with_(full_state_config(), "simulation", small_simulation(seed=True))
    with pytest.raises(ConfigError, match=esc("simulation.seed must be an integer, got True")):
        parse_config(d)


def test_bool_where_integer_prefilter_order():
    d = with_(full_state_config(), "prefilter", {"method": "butterworth", "cutoff_hz": 2.0, "order": True})
    with pytest.raises(ConfigError, match=esc("prefilter.order must be an integer, got True")):
        parse_config(d)


def test_string_where_number_cutoff():
    d = with_(full_state_config(), "prefilter", {"method": "butterworth", "cutoff_hz": "2 Hz"})
    with pytest.raises(ConfigError, match=esc("prefilter.cutoff_hz must be a number, got '2 Hz'")):
        parse_config(d)


def test_string_where_number_theta_max():
    with pytest.raises(ConfigError, match=esc("observer.projection.theta_max must be a number, got 'ten'")):
        parse_config(partial_state_config(projection={"theta_max": "ten"}))


def test_string_where_number_duration():
    d = with_(full_state_config(), "simulation", small_simulation(duration="10 s"))
    with pytest.raises(ConfigError, match=esc("simulation.duration must be a number, got '10 s'")):
        parse_config(d)


def test_not_finite_number():
    with pytest.raises(ConfigError, match=esc("model.sigma_A must be finite, got inf")):
        parse_config(with_(full_state_config(), "model.sigma_A", float("inf")))


# ---------------------------------------------------------------------------
# missing tables and keys, shapes


def test_missing_model():
    with pytest.raises(ConfigError, match=esc("missing table [model]")):
        parse_config(without(full_state_config(), "model"))


def test_missing_observer_means_every_choice_automatic():
    cfg = parse_config(without(full_state_config(), "observer"))
    ob = cfg.observer
    assert ob.A_H is None and ob.Q is None and ob.gamma_A == "auto" and ob.gamma_B == "auto"
    assert ob.regressor_gain is None and ob.robust is False


@pytest.mark.parametrize("key", ["A", "B"])
def test_missing_model_matrix(key):
    with pytest.raises(ConfigError, match=esc(f"missing key model.{key}")):
        parse_config(without(full_state_config(), f"model.{key}"))


def test_missing_keys_are_reported_at_once():
    d = without(without(full_state_config(), "model.A"), "model.B")
    with pytest.raises(ConfigError, match=esc("missing keys model.A (known values and initial values of the unknown entries), model.B")):
        parse_config(d)
    d = without(without(full_state_config(), "model.n"), "model.B")
    with pytest.raises(ConfigError, match=esc("missing keys model.n (states), model.B")):
        parse_config(d)
    d = full_state_config() | {"data": {"time": "t"}}
    with pytest.raises(ConfigError, match=esc("missing keys data.inputs, data.outputs")):
        parse_config(d)


@pytest.mark.parametrize("key", ["n", "m"])
def test_missing_model_size(key):
    with pytest.raises(ConfigError, match=esc(f"missing key model.{key}")):
        parse_config(without(full_state_config(), f"model.{key}"))


@pytest.mark.parametrize(("make", "key"), [(full_state_config, "Q"), (full_state_config, "A_H"), (partial_state_config, "L1")])
def test_missing_design_keys_are_chosen_at_fit_time(make, key):
    """Left out, A_H / L1 / Q are picked from the data by a fit; the design without data says so."""
    cfg = parse_config(without(make(), f"observer.{key}"))
    assert getattr(cfg.observer, key) is None
    with pytest.raises(ConfigError, match=esc(f"observer.{key} is chosen from the data (a fit's record, a stream's first samples)")):
        make_design(cfg)


def test_every_key_left_to_the_data_is_named_at_once():
    from adaptid.identify.configure import make_observer

    d = full_state_config()
    for key in ("A_H", "Q", "gamma_A", "gamma_B"):
        d = without(d, f"observer.{key}")
    with pytest.raises(ConfigError, match=esc("observer.A_H, observer.Q, observer.gamma_A, observer.gamma_B are chosen from the data")) as e:
        make_observer(parse_config(d))
    assert "choose_observer" in str(e.value) and "\n" not in str(e.value)


def test_A_H_and_L1_in_the_wrong_section():
    with pytest.raises(ConfigError, match=esc("observer.L1 is for p < n")):
        parse_config(with_(full_state_config(), "observer.L1", -1.0))
    with pytest.raises(ConfigError, match=esc("observer.A_H is for p = n")):
        parse_config(with_(partial_state_config(), "observer.A_H", -1.0))


def test_model_A_wrong_shape():
    d = with_(full_state_config(), "model.A", [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    with pytest.raises(ConfigError, match=esc("model.A must be 2x2, got shape 3x2")):
        parse_config(d)


def test_model_B_wrong_shape():
    d = with_(full_state_config(), "model.B", [[0.0, 0.0], [0.0, 0.0]])
    with pytest.raises(ConfigError, match=esc("model.B must be 2x1, got shape 2x2")):
        parse_config(d)


def test_model_A_ragged():
    d = with_(full_state_config(), "model.A", [[0.0, 0.0], [0.0]])
    with pytest.raises(ConfigError, match=esc("model.A must be a number, a list or a matrix with rows of equal length")):
        parse_config(d)


def test_mask_wrong_shape():
    d = with_(full_state_config(), "model.unknown_A", [[1, 0, 1], [0, 1, 0]])
    with pytest.raises(ConfigError, match=esc("model.unknown_A must be 2x2, got shape 2x3")):
        parse_config(d)


def test_observer_Q_wrong_size():
    cfg = parse_config(full_state_config(Q=np.eye(3).tolist()))
    with pytest.raises(DesignError, match=esc("observer.Q must be a number or 2x2, got shape 3x3")):
        make_design(cfg)


def test_observer_Q_wrong_size_fails_fit(paper_noise_free):
    sim = paper_noise_free
    cfg = parse_config(full_state_config(Q=[[20.0, 0.0]]))
    rec = adaptid.Recording(sim.t[:200], sim.u[:200], sim.y[:200])
    with pytest.raises(DesignError, match=esc("observer.Q must be a number or 2x2, got shape 1x2")):
        adaptid.fit(cfg, rec)


def test_observer_A_H_wrong_size():
    cfg = parse_config(full_state_config(A_H=[-10.0, -10.0]))
    with pytest.raises(DesignError, match=esc("observer.A_H must be a number or 2x2, got shape 2")):
        make_design(cfg)


def test_observer_L1_wrong_size():
    cfg = parse_config(partial_state_config(L1=[[-5.0, 0.0], [0.0, -5.0]]))
    with pytest.raises(DesignError, match=esc("observer.L1 must be a number or 1x1, got shape 2x2")):
        make_design(cfg)


def test_x0_hat_wrong_length():
    with pytest.raises(ConfigError, match=esc("observer.x0_hat must be a list of n = 2 numbers")):
        parse_config(full_state_config(x0_hat=[0.0, 0.0, 0.0]))


def test_truth_wrong_shape():
    d = with_(full_state_config(), "truth.A", [[1.0, 2.0, 3.0]])
    with pytest.raises(ConfigError, match=esc("truth.A must be 2x2, got shape 1x3")):
        parse_config(d)


def test_truth_missing_B():
    with pytest.raises(ConfigError, match=esc("missing key truth.B")):
        parse_config(without(full_state_config(), "truth.B"))


# ---------------------------------------------------------------------------
# p, identifiable block


def test_p_greater_than_n():
    with pytest.raises(ConfigError, match=esc("model.p must satisfy 1 <= p <= n = 2, got p = 3")):
        parse_config(with_(full_state_config(), "model.p", 3))


@pytest.mark.parametrize("p", [0, -1])
def test_p_less_than_one(p):
    with pytest.raises(ConfigError, match=esc(f"model.p must be >= 1, got {p}")):
        parse_config(with_(full_state_config(), "model.p", p))


def test_n_less_than_one():
    with pytest.raises(ConfigError, match=esc("model.n must be >= 1, got 0")):
        parse_config(with_(full_state_config(), "model.n", 0))


def test_unknown_A_outside_identifiable_block():
    d = with_(partial_state_config(), "model.unknown_A", [[1, 0], [1, 0]])
    with pytest.raises(ConfigError) as ei:
        parse_config(d)
    msg = str(ei.value)
    assert "model.unknown_A" in msg
    assert "A[2,1]" in msg
    assert "p^2 + pm = 2" in msg


def test_unknown_A_all_with_p_lt_n_says_all_is_the_cause():
    d = with_(partial_state_config(), "model.unknown_A", "all")
    with pytest.raises(ConfigError, match=esc('model.unknown_A = "all" marks every entry unknown, but with p = 1 < n = 2 only the top-left 1x1 block')
                       + ".*" + esc("give a 0/1 mask, such as [[1, 0], [0, 0]], and the known entries in model.A")):
        parse_config(d)
    d = with_(partial_state_config(), "model.unknown_B", "all")
    with pytest.raises(ConfigError, match=esc('model.unknown_B = "all" marks every entry unknown') + ".*" + esc("only the top 1 row of B")):
        parse_config(d)


def test_unknown_A_outside_block_bigger_model():
    # n = 3, m = 1, p = 2: only A[1..2, 1..2] and B[1..2, :] may be unknown; bound 2^2 + 2*1 = 6
    d = {
        "model": {
            "n": 3, "m": 1, "p": 2,
            "A": np.zeros((3, 3)).tolist(), "B": np.zeros((3, 1)).tolist(),
            "unknown_A": [[1, 1, 0], [1, 1, 1], [0, 0, 0]], "unknown_B": [[1], [1], [0]],
        },
        "observer": {"L1": -5.0, "Q": 1.0, "projection": {"theta_max": 10.0}},
    }
    with pytest.raises(ConfigError, match=esc("A[2,3]") + ".*" + esc("p^2 + pm = 6")):
        parse_config(d)


def test_unknown_B_outside_top_rows():
    d = with_(partial_state_config(), "model.unknown_B", [[1], [1]])
    with pytest.raises(ConfigError) as ei:
        parse_config(d)
    msg = str(ei.value)
    assert "model.unknown_B" in msg
    assert "B[2,1]" in msg
    assert "top 1 rows of B" in msg
    assert "p^2 + pm = 2" in msg


# ---------------------------------------------------------------------------
# design conditions


def test_A_H_not_hurwitz_make_design():
    cfg = parse_config(full_state_config(A_H=1.0))
    with pytest.raises(DesignError, match=r"A_H Hurwitz.*max Re\(eig\(A_H\)\) = 1"):
        make_design(cfg)


def test_A_H_marginal_not_hurwitz():
    cfg = parse_config(full_state_config(A_H=[[0.0, 1.0], [-1.0, 0.0]]))  # eigenvalues +-i
    with pytest.raises(DesignError, match=r"A_H Hurwitz"):
        make_design(cfg)


def test_A_H_not_hurwitz_fit(paper_noise_free):
    sim = paper_noise_free
    cfg = parse_config(full_state_config(A_H=[[-10.0, 0.0], [0.0, 2.0]]))
    rec = adaptid.Recording(sim.t[:200], sim.u[:200], sim.y[:200])
    with pytest.raises(DesignError, match=r"A_H Hurwitz.*= 2"):
        adaptid.fit(cfg, rec)


def test_partial_state_A_H_not_hurwitz():
    cfg = parse_config(partial_state_config(L1=3.0))  # A_H = diag(3, -2)
    with pytest.raises(DesignError, match=r"A_H Hurwitz.*= 3"):
        make_design(cfg)


def test_Q_not_symmetric():
    cfg = parse_config(full_state_config(Q=[[20.0, 1.0], [0.0, 20.0]]))
    with pytest.raises(DesignError, match=r"observer.Q: Q symmetric positive definite does not hold \(symmetric: no"):
        make_design(cfg)


@pytest.mark.parametrize("Q", [[[1.0, 2.0], [2.0, 1.0]], 0.0, -20.0])
def test_Q_not_positive_definite(Q):
    cfg = parse_config(full_state_config(Q=Q))
    with pytest.raises(DesignError, match=r"observer.Q: Q symmetric positive definite does not hold \(symmetric: yes, lambda_min\(Q\) = "):
        make_design(cfg)


def test_design_error_is_adaptid_error():
    assert issubclass(DesignError, AdaptidError) and issubclass(ConfigError, AdaptidError)
    assert issubclass(adaptid.DataError, AdaptidError)


# ---------------------------------------------------------------------------
# gains, projection, robust, noise-free, prefilter, averaging


@pytest.mark.parametrize("key", ["gamma_A", "gamma_B"])
@pytest.mark.parametrize("value", [0, 0.0, -1.0])
def test_gamma_not_positive(key, value):
    with pytest.raises(ConfigError, match=esc(f"observer.{key} must be > 0")):
        parse_config(full_state_config(**{key: value}))


def test_gamma_list_with_negative_entry_fails_at_fit(paper_noise_free):
    sim = paper_noise_free
    cfg = parse_config(full_state_config(gamma_A=[40.0, -1.0]))
    rec = adaptid.Recording(sim.t[:200], sim.u[:200], sim.y[:200])
    with pytest.raises(DesignError, match=r"observer\.gamma_A|Gamma_A|gamma_A"):
        adaptid.fit(cfg, rec)


@pytest.mark.parametrize("value", [0, 0.0, -10.0])
def test_theta_max_not_positive(value):
    with pytest.raises(ConfigError, match=esc("observer.projection.theta_max must be > 0")):
        parse_config(partial_state_config(projection={"theta_max": value}))


def test_epsilon_not_positive():
    with pytest.raises(ConfigError, match=esc("observer.projection.epsilon must be > 0")):
        parse_config(partial_state_config(projection={"theta_max": 10.0, "epsilon": 0.0}))


def test_projection_without_theta_max():
    with pytest.raises(ConfigError, match=esc("missing key observer.projection.theta_max")):
        parse_config(partial_state_config(projection={"epsilon": 1.0}))


def test_p_lt_n_without_projection_gets_an_automatic_set():
    cfg = parse_config(without(partial_state_config(), "observer.projection"))
    assert cfg.observer.projection == "auto"
    off = parse_config(with_(partial_state_config(), "observer.projection", {"enabled": False}))
    assert off.observer.projection is None


def test_projection_not_a_table():
    with pytest.raises(ConfigError, match=esc("observer.projection must be a table")):
        parse_config(partial_state_config(projection=10.0))


def test_robust_full_state_needs_sigma_A():
    d = without(full_state_config(robust=True), "model.sigma_A")
    with pytest.raises(ConfigError, match=esc("observer.robust = true with p = n needs model.sigma_A")):
        parse_config(d)


def test_robust_is_off_by_default():
    d = without(without(full_state_config(), "observer.robust"), "model.sigma_A")
    assert parse_config(d).observer.robust is False


def test_negative_sigma_A():
    with pytest.raises(ConfigError, match=esc("model.sigma_A must be >= 0, got -1")):
        parse_config(with_(full_state_config(), "model.sigma_A", -1.0))


def test_noise_free_conflicts_with_robust():
    with pytest.raises(ConfigError, match=esc("observer.noise_free = true") + ".*" + esc("observer.robust = true")):
        parse_config(full_state_config(noise_free=True, robust=True))


@pytest.mark.parametrize(
    "prefilter",
    [
        {"method": "butterworth", "cutoff_hz": 2.0},
        {"method": "causal-butterworth", "cutoff_hz": 2.0},
        {"method": "savgol", "window": 11},
    ],
)
def test_noise_free_with_prefilter(prefilter):
    d = with_(full_state_config(noise_free=True), "prefilter", prefilter)
    with pytest.raises(ConfigError, match=esc("observer.noise_free = true") + ".*" + esc('prefilter.method = "none"')):
        parse_config(d)


def test_noise_free_with_prefilter_none_ok():
    cfg = parse_config(with_(full_state_config(noise_free=True), "prefilter", {"method": "none"}))
    assert cfg.prefilter.method == "none"


def test_prefilter_unknown_method():
    d = with_(full_state_config(), "prefilter", {"method": "kalman"})
    with pytest.raises(ConfigError, match=esc("prefilter.method must be one of auto, none, butterworth, savgol, causal-butterworth; got 'kalman'")):
        parse_config(d)


@pytest.mark.parametrize("window", [4, 10])
def test_savgol_even_window(window):
    d = with_(full_state_config(), "prefilter", {"method": "savgol", "window": window})
    with pytest.raises(ConfigError, match=esc(f"prefilter.window must be an odd number >= 3, got {window}")):
        parse_config(d)


def test_savgol_without_window():
    d = with_(full_state_config(), "prefilter", {"method": "savgol"})
    with pytest.raises(ConfigError, match=esc("prefilter.window (samples, odd) is required")):
        parse_config(d)


def test_savgol_order_not_below_window():
    d = with_(full_state_config(), "prefilter", {"method": "savgol", "window": 5, "order": 5})
    with pytest.raises(ConfigError, match=esc("prefilter.order must be >= 0 and < window = 5, got 5")):
        parse_config(d)


def test_butterworth_needs_cutoff():
    d = with_(full_state_config(), "prefilter", {"method": "butterworth"})
    with pytest.raises(ConfigError, match=esc("prefilter.cutoff_hz is required for method 'butterworth'")):
        parse_config(d)


@pytest.mark.parametrize("order", [0, 11])
def test_butterworth_order_range(order):
    d = with_(full_state_config(), "prefilter", {"method": "butterworth", "cutoff_hz": 2.0, "order": order})
    with pytest.raises(ConfigError, match=esc(f"prefilter.order must be between 1 and 10 for Butterworth, got {order}")):
        parse_config(d)


@pytest.mark.parametrize(
    "averaging, message",
    [
        ({"fraction": 0.0}, "averaging.fraction must be > 0"),
        ({"fraction": 1.5}, "averaging.fraction must be in (0, 1], got 1.5"),
        ({"seconds": -1.0}, "averaging.seconds must be > 0"),
        ({"fraction": 0.5, "seconds": 10.0}, "give only one of averaging.fraction and averaging.seconds"),
    ],
)
def test_averaging_invalid(averaging, message):
    with pytest.raises(ConfigError, match=esc(message)):
        parse_config(with_(full_state_config(), "averaging", averaging))


def test_coupling_with_full_state():
    with pytest.raises(ConfigError, match=esc("observer.coupling applies only when p < n")):
        parse_config(full_state_config(coupling=True))


def test_regressor_gain_bad_string():
    with pytest.raises(ConfigError, match=esc("observer.regressor_gain must be \"none\", \"whiten\" or a matrix; got 'white'")):
        parse_config(full_state_config(regressor_gain="white"))


# ---------------------------------------------------------------------------
# [data]


def test_data_outputs_count_not_p():
    d = with_(full_state_config(), "data.outputs", ["x1"])
    with pytest.raises(ConfigError, match=esc("data.outputs names 1 columns, but model.p = 2")):
        parse_config(d)


def test_data_outputs_count_not_p_partial():
    d = with_(partial_state_config(), "data.outputs", ["x1", "x2"])
    with pytest.raises(ConfigError, match=esc("data.outputs names 2 columns, but model.p = 1")):
        parse_config(d)


def test_data_inputs_count_not_m():
    d = with_(full_state_config(), "data.inputs", ["u1", "u2"])
    with pytest.raises(ConfigError, match=esc("data.inputs names 2 columns, but model.m = 1")):
        parse_config(d)


def test_data_duplicate_output_columns():
    d = with_(full_state_config(), "data.outputs", ["x1", "x1"])
    with pytest.raises(ConfigError, match=esc("data: column 'x1' is named more than once")):
        parse_config(d)


def test_data_duplicate_time_and_input():
    d = with_(full_state_config(), "data.inputs", ["t"])
    with pytest.raises(ConfigError, match=esc("data: column 't' is named more than once")):
        parse_config(d)


def test_data_missing_outputs():
    with pytest.raises(ConfigError, match=esc("missing key data.outputs")):
        parse_config(without(full_state_config(), "data.outputs"))


@pytest.mark.parametrize("value", [[], [""], -1, ["x1", 2.5], ["x1", True], 3.0])
def test_data_outputs_bad_names(value):
    d = with_(full_state_config(), "data.outputs", value)
    with pytest.raises(ConfigError, match=esc("data.outputs must be a column (a name, or a 0-based index) or a non-empty list of columns")):
        parse_config(d)


def test_data_columns_by_index():
    d = with_(full_state_config(), "data.outputs", ["x1", 2])
    assert parse_config(d).data.outputs == ("x1", 2)


def test_data_time_default():
    cfg = parse_config(without(full_state_config(), "data.time"))
    assert cfg.data.time == "t"


# ---------------------------------------------------------------------------
# [simulation]


def test_simulation_without_truth():
    d = with_(without(full_state_config(), "truth"), "simulation", small_simulation())
    with pytest.raises(ConfigError, match=esc("[simulation] needs [truth] A and B")):
        parse_config(d)


def test_simulation_without_input():
    d = with_(full_state_config(), "simulation", small_simulation(input=[]))
    with pytest.raises(ConfigError, match=esc("[simulation] needs at least one [[simulation.input]]")):
        parse_config(d)


def test_simulation_x0_wrong_length():
    d = with_(full_state_config(), "simulation", small_simulation(x0=[1.0]))
    with pytest.raises(ConfigError, match=esc("simulation.x0 must be a list of n = 2 numbers")):
        parse_config(d)


def test_simulation_needs_rate():
    sim = small_simulation()
    del sim["rate_hz"]
    with pytest.raises(ConfigError, match=esc("[simulation] needs duration (s) and rate_hz")):
        parse_config(with_(full_state_config(), "simulation", sim))


def test_simulation_too_many_samples():
    d = with_(full_state_config(), "simulation", small_simulation(duration=1e6, rate_hz=1e3))
    with pytest.raises(ConfigError, match=r"simulation\.duration \* rate_hz = .* too many"):
        parse_config(d)


# ---------------------------------------------------------------------------
# ragged (mixed) arrays: valid TOML 1.0, must still be a ConfigError


def test_x0_hat_ragged():
    with pytest.raises(ConfigError, match=esc("observer.x0_hat")):
        parse_config(full_state_config(x0_hat=[0.0, [0.0]]))


def test_gamma_ragged():
    with pytest.raises(ConfigError, match=esc("observer.gamma_A")):
        parse_config(full_state_config(gamma_A=[40.0, [1.0]]))


def test_truth_ragged():
    with pytest.raises(ConfigError, match=esc("truth.A")):
        parse_config(with_(full_state_config(), "truth.A", [[-1.0, 1.0], [-4.0]]))


def test_simulation_x0_ragged():
    with pytest.raises(ConfigError, match=esc("simulation.x0")):
        parse_config(with_(full_state_config(), "simulation", small_simulation(x0=[1.0, [5.0]])))


# ---------------------------------------------------------------------------
# files: load_config


FULL_STATE_TEXT = (EXAMPLES / "full_state.toml").read_text(encoding="utf-8")


def test_load_invalid_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[model]\nn = 2\nm = = 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=esc(f"{p}: invalid TOML") + r".*line 3"):
        load_config(p)


def test_load_invalid_toml_duplicate_key(tmp_path):
    p = tmp_path / "dup.toml"
    p.write_text(FULL_STATE_TEXT + "\n[model]\nn = 3\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=esc(f"{p}: invalid TOML")):
        load_config(p)


def test_load_not_utf8(tmp_path):
    p = tmp_path / "latin.toml"
    p.write_bytes(b"\xff\xfe[model]\nn = 2\n")
    with pytest.raises(ConfigError, match=esc(f"{p}: not UTF-8 text (byte 0)")):
        load_config(p)


def test_load_not_utf8_later_byte(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes("# Sch".encode() + b"\xe4tzung\n" + FULL_STATE_TEXT.encode())
    with pytest.raises(ConfigError, match=esc(f"{p}: not UTF-8 text (byte 5)")):
        load_config(p)


def test_load_directory(tmp_path):
    with pytest.raises(ConfigError, match=esc(f"{tmp_path}: is a directory, not a configuration file")):
        load_config(tmp_path)


def test_load_missing_file(tmp_path):
    p = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match=esc(f"{p}: no such file")):
        load_config(p)


def test_load_accepts_str_path():
    cfg = load_config(str(EXAMPLES / "full_state.toml"))
    assert cfg.model.n == 2


def test_load_prefixes_file_name_to_validation_errors(tmp_path):
    p = tmp_path / "typo.toml"
    p.write_text(FULL_STATE_TEXT.replace("gamma_A = 40.0", "gama_A = 40.0"), encoding="utf-8")
    with pytest.raises(ConfigError, match=esc(f"{p}: unknown key 'observer.gama_A' in [observer]")):
        load_config(p)


def test_load_prefixes_file_name_model_errors(tmp_path):
    p = tmp_path / "p3.toml"
    p.write_text(FULL_STATE_TEXT.replace("p = 2", "p = 3"), encoding="utf-8")
    with pytest.raises(ConfigError, match=esc(f"{p}: model.p must satisfy 1 <= p <= n = 2, got p = 3")):
        load_config(p)


def test_load_prefixes_file_name_prefilter_errors(tmp_path):
    p = tmp_path / "sg.toml"
    text = FULL_STATE_TEXT.replace('method = "butterworth"', 'method = "savgol"\nwindow = 8')
    p.write_text(re.sub(r"cutoff_hz = .*\n", "", text), encoding="utf-8")
    with pytest.raises(ConfigError, match=esc(f"{p}: prefilter.window must be an odd number >= 3, got 8")):
        load_config(p)
    p.write_text(text, encoding="utf-8")  # cutoff_hz kept: it does not apply to savgol
    with pytest.raises(ConfigError, match=esc(f"{p}: prefilter.cutoff_hz does not apply to method 'savgol'")):
        load_config(p)


def test_load_error_message_is_one_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[model\n", encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert "\n" not in str(ei.value)


def test_load_wrong_shape_from_file(tmp_path):
    p = tmp_path / "shape.toml"
    p.write_text(
        FULL_STATE_TEXT.replace("A = [[0.0, 0.0], [0.0, 0.0]]", "A = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]"),
        encoding="utf-8",
    )
    with pytest.raises(ConfigError, match=esc(f"{p}: model.A must be 2x2, got shape 3x2")):
        load_config(p)


def test_load_ragged_array_from_file(tmp_path):
    p = tmp_path / "ragged.toml"
    p.write_text(FULL_STATE_TEXT.replace("x0_hat = [0.0, 0.0]", "x0_hat = [0.0, [0.0]]"), encoding="utf-8")
    with pytest.raises(ConfigError, match=esc(f"{p}: observer.x0_hat")):
        load_config(p)


# ---------------------------------------------------------------------------
# values that [model] would reject must not pass in [truth] / [simulation]


def test_model_A_not_finite():
    with pytest.raises(ConfigError, match=esc("model.A contains a value that is not finite")):
        parse_config(with_(full_state_config(), "model.A", [[float("nan"), 0.0], [0.0, 0.0]]))


def test_truth_not_finite():
    with pytest.raises(ConfigError, match=esc("truth.A") + ".*finite"):
        parse_config(with_(full_state_config(), "truth.A", [[float("nan"), 1.0], [-4.0, -2.0]]))


def test_simulation_x0_not_finite():
    d = with_(full_state_config(), "simulation", small_simulation(x0=[float("inf"), 5.0]))
    with pytest.raises(ConfigError, match=esc("simulation.x0") + ".*finite"):
        parse_config(d)


def test_simulation_input_unknown_key_rejected_at_parse():
    d = with_(full_state_config(), "simulation", small_simulation(input=[{"type": "sine", "omega": 1.0, "omgea": 2.0}]))
    with pytest.raises(ConfigError, match=esc("simulation.input[1]") + ".*" + esc("'omgea'")):
        parse_config(d)


def test_review_config_cases():
    with pytest.raises(ConfigError, match=esc("model.unknown_A must be a 2x2 matrix of 0/1")):
        parse_config(with_(full_state_config(), "model.unknown_A", [["1", 0], [0, 1]]))
    with pytest.raises(ConfigError, match=esc("model.A must be a number or a (nested) list of numbers")):
        parse_config(with_(full_state_config(), "model.A", [["0", 0.0], [0.0, 0.0]]))
    with pytest.raises(ConfigError, match=esc("data.time must be one column (a name, or a 0-based index)")):
        parse_config(with_(full_state_config(), "data.time", ["t", "u"]))
    with pytest.raises(ConfigError, match=esc("prefilter.window does not apply to method 'butterworth'")):
        parse_config(with_(full_state_config(), "prefilter", {"method": "butterworth", "cutoff_hz": 2.0, "window": 11}))
    with pytest.raises(ConfigError, match=esc('observer.input_hold = "zoh" holds the raw input')):
        parse_config(with_(with_(full_state_config(), "observer.input_hold", "zoh"), "prefilter", {"method": "butterworth", "cutoff_hz": 2.0}))
    with pytest.raises(ConfigError, match=esc("observer.input_hold must be one of")):
        parse_config(with_(full_state_config(), "observer.input_hold", "cubic"))


def test_averaging_window_longer_than_record():
    from adaptid import Recording, fit
    from conftest import paper_simulation

    sim = paper_simulation(duration=10.0)
    cfg = parse_config(with_(full_state_config(), "averaging", {"seconds": 1e9}))
    with pytest.raises(ConfigError, match=esc("averaging.seconds = 1e+09 is longer than the record")):
        fit(cfg, Recording(sim.t, sim.u, sim.y))
