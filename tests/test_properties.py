"""Property-based tests (hypothesis) over random valid configurations and data,
and over random bytes fed to the readers."""

from __future__ import annotations

import io

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from adaptid import AdaptidError, DivergenceError, Recording, fit, parse_config, read_csv
from adaptid.inputs.config import DataSpec
from adaptid.apps.stream import run_stream

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def systems(draw):
    """A valid configuration and finite data that fits it."""
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 2))
    p = draw(st.integers(1, n))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    uA = np.zeros((n, n), dtype=int)
    uB = np.zeros((n, m), dtype=int)
    uA[:p, :p] = rng.random((p, p)) < 0.7
    uB[:p, :] = rng.random((p, m)) < 0.7
    uA[0, 0] = 1
    A = rng.standard_normal((n, n))
    A[p:, p:] = -np.eye(n - p) * (1.0 + rng.random())  # A_4 Hurwitz
    a = draw(st.floats(1.0, 20.0))
    ob = {"Q": 2 * a, "robust": draw(st.booleans()), "integrator": draw(st.sampled_from(["rk4", "euler"]))}
    N = 200
    h = 0.01
    t = np.cumsum(h * (0.5 + rng.random(N))) if draw(st.booleans()) else np.arange(N) * h
    y = draw(st.floats(0.1, 10.0)) * np.sin(np.outer(t, 1 + np.arange(p)) + rng.random(p))
    u = np.cos(np.outer(t, 0.5 + np.arange(m)))
    scale = max(1.0, np.abs(y).max()) ** 2
    ob["gamma_A"] = ob["gamma_B"] = draw(st.floats(0.01, 1.0)) * a * a / (4 * scale * (p + m))
    if p == n:
        ob["A_H"] = -a
    else:
        ob["L1"] = (-a * np.eye(p) - np.where(uA[:p, :p], 0.0, A[:p, :p])).tolist()
        ob["coupling"] = draw(st.booleans())
    projection = draw(st.booleans())
    theta_max = draw(st.floats(0.05, 5.0))
    if projection or p < n:
        ob["projection"] = {"theta_max": theta_max, "epsilon": draw(st.floats(0.01, 1.0)), "enabled": projection}
    model = {"n": n, "m": m, "p": p, "A": np.where(uA, 0.0, A).tolist(), "B": np.zeros((n, m)).tolist(),
             "unknown_A": uA.tolist(), "unknown_B": uB.tolist(), "sigma_A": float(np.linalg.norm(A, 2))}
    return {"model": model, "observer": ob}, Recording(t, u, y), projection, theta_max


@SETTINGS
@given(systems())
def test_random_valid_configs_run_with_finite_outputs(case):
    cfg_dict, rec, projection, theta_max = case
    cfg = parse_config(cfg_dict)
    try:
        fr = fit(cfg, rec)
    except DivergenceError as e:
        # a divergence is only acceptable where the sample time is too long for the
        # observer's fastest mode, and then the message says so
        assert "needs <" in str(e), str(e)
        return
    res = fr.result
    assert np.all(np.isfinite(res.x_hat)) and np.all(np.isfinite(res.theta)) and np.all(np.isfinite(res.error))
    assert np.all(np.isfinite(fr.A_hat_avg)) and np.all(np.isfinite(fr.B_hat_avg))
    if projection:
        dev = res.theta - fr.spec.theta0
        assert np.einsum("ij,ij->i", dev, dev).max() <= (theta_max**2 + fr.spec.epsilon) * (1 + 1e-12)


@SETTINGS
@given(systems())
def test_backends_agree_on_random_systems(case):
    cfg_dict, rec, _, _ = case
    cfg = parse_config({**cfg_dict, "refine": {"output_error": False}})  # the observers compared, not the refinement
    try:
        a = fit(cfg, rec, backend="c").result
    except DivergenceError:
        return
    b = fit(cfg, rec, backend="numpy").result
    scale = max(np.abs(b.theta).max(), 1e-12)
    d = np.diff(b.theta, axis=0)
    if len(d) > 2 and np.mean(np.sign(d[1:]) * np.sign(d[:-1]) < 0) > 0.5:
        # the discrete adaptation chatters (its change reverses at most steps: a gain too high for
        # the step, held by the projection), so each step amplifies the rounding of the last
        # (1.3e-10 relative seen with Euler, gamma = 6.4): the backends agree only to that growth
        assert np.all(np.isfinite(a.theta)) and np.abs(a.theta - b.theta).max() <= 1e-6 * scale
        return
    assert np.abs(a.theta - b.theta).max() <= 1e-10 * scale + 1e-13
    assert np.array_equal(a.projection_active, b.projection_active) or np.abs(a.theta - b.theta).max() < 1e-12


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 5) | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=8), children, max_size=3),
    max_leaves=8,
)


@SETTINGS
@given(st.dictionaries(st.sampled_from(["model", "observer", "prefilter", "data", "truth", "simulation", "averaging", "x"]), json_values, max_size=5))
def test_config_parser_never_fails_other_than_cleanly(d):
    try:
        parse_config(d)
    except AdaptidError as e:
        assert "\n" not in str(e)


@SETTINGS
@given(st.binary(max_size=400))
def test_csv_reader_never_fails_other_than_cleanly(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("csv") / "f.csv"
    path.write_bytes(b"t,u,x1\n" + data)
    try:
        read_csv(path, DataSpec("t", ("u",), ("x1",)))
    except AdaptidError as e:
        assert "\n" not in str(e)


@SETTINGS
@given(st.lists(st.one_of(st.binary(max_size=30), st.tuples(st.floats(0, 1e3), st.floats(-5, 5), st.floats(-5, 5)).map(lambda r: ",".join(map(repr, r)).encode())), max_size=60))
def test_stream_never_dies_on_bad_lines(lines):
    cfg = parse_config(
        {
            "model": {"n": 1, "m": 1, "A": [[0.0]], "B": [[0.0]], "sigma_A": 1.0},
            "observer": {"A_H": -5.0, "Q": 10.0, "gamma_A": 1.0, "gamma_B": 1.0},
            "data": {"time": "t", "inputs": ["u"], "outputs": ["x1"]},
        }
    )
    assume(all(b"\n" not in ln for ln in lines))
    text = b"t,u,x1\n" + b"\n".join(lines) + b"\n"
    out, err = io.StringIO(), io.StringIO()
    stats = run_stream(cfg, io.BytesIO(text), out, err)
    data_lines = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith(b"#")]
    assert stats.accepted + stats.skipped == len(data_lines)
    assert len(out.getvalue().splitlines()) == 1 + stats.accepted
