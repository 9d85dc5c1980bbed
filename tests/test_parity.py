"""Parity of the C core with the NumPy reference, on the shared test vectors.

The vectors are written by tests/vectors/generate.py (the NumPy engine); the C
unit tests read the same files through ctest. Set ADAPTID_VECTORS to a folder
made by the generator to reuse it (the Makefile does); otherwise they are
generated here.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "vectors"))
import generate  # noqa: E402

from adaptid.observer import _core  # noqa: E402
from adaptid.observer.compiled import FLAG_CLIPPED, FLAG_PROJECTION  # noqa: E402

REL_TOL = 1e-12


def read_vector(path: Path) -> dict:
    tokens = path.read_text().split()
    it = iter(tokens)
    assert next(it) == "adaptid-vector" and next(it) == "1"
    out: dict = {"name": next(it)}
    for label, count in (("sizes", 4), ("modes", 5), ("scalars", 4), ("K_length", 1), ("samples", 1)):
        assert next(it) == label
        out[label] = [float(next(it)) for _ in range(count)]
    while True:
        try:
            label = next(it)
        except StopIteration:
            break
        count = int(next(it))
        out[label] = np.array([float(next(it)) for _ in range(count)])
    return out


@pytest.fixture(scope="session")
def vector_dir(tmp_path_factory) -> Path:
    env = os.environ.get("ADAPTID_VECTORS")
    if env and (Path(env) / "index.txt").exists():
        return Path(env)
    out = tmp_path_factory.mktemp("vectors")
    assert generate.main([str(out)]) == 0
    return out


def test_enough_cases_and_coverage(vector_dir):
    names = (vector_dir / "index.txt").read_text().split()
    assert len(names) >= 26  # the paper's examples and >= 20 random systems
    vecs = [read_vector(vector_dir / n) for n in names]
    p_lt_n = sum(1 for v in vecs if v["sizes"][2] < v["sizes"][0])
    projection_active = sum(1 for v in vecs if np.any(v["flags"].astype(int) & FLAG_PROJECTION))
    u2_on = sum(1 for v in vecs if v["modes"][1] != 0)
    whitened = sum(1 for v in vecs if v["modes"][4] == 1)
    dense = sum(1 for v in vecs if v["modes"][4] == 2)
    euler = sum(1 for v in vecs if v["modes"][0] == 1)
    zoh = sum(1 for v in vecs if v["modes"][0] == 2)
    nonuniform = sum(1 for v in vecs if np.ptp(np.diff(v["t"])) > 1e-9)
    assert min(p_lt_n, projection_active, u2_on, whitened, dense, euler, zoh, nonuniform) >= 2


def test_c_core_matches_numpy_reference(vector_dir):
    names = (vector_dir / "index.txt").read_text().split()
    worst = 0.0
    for name in names:
        v = read_vector(vector_dir / name)
        n, m, p, q = (int(x) for x in v["sizes"])
        integ, u2, measured, proj, kind = (int(x) for x in v["modes"])
        kappa, tmax, eps, limit = v["scalars"]
        N = int(v["samples"][0])
        arrays = [np.ascontiguousarray(v[k]) for k in ("A_H", "L", "B_bar", "P", "G_u2", "K")]
        arrays += [np.ascontiguousarray(v[k], dtype=np.int32) for k in ("row", "col")]
        arrays += [np.ascontiguousarray(v[k]) for k in ("x0_hat", "P_tilde", "Q")]
        core = _core.Core(n, m, p, q, integ, u2, measured, proj, kind, kappa, tmax, eps, limit, len(v["K"]), *arrays)
        xs, ths, errs = np.empty(N * n), np.empty(N * q), np.empty(N * p)
        flags = np.zeros(N, dtype=np.uint8)
        rc, done = core.run(N, v["t"], v["y"], v["y_f"], v["u"], xs, ths, errs, flags)
        assert rc == 0 and done == N, name
        for got, key in ((xs, "x_hat"), (ths, "theta"), (errs, "error")):
            ref = v[key]
            rel = np.abs(got - ref).max() / max(np.abs(ref).max(), 1e-300)
            worst = max(worst, rel)
            assert rel <= REL_TOL, f"{name}: {key} differs by {rel:.2e} relative"
        np.testing.assert_array_equal(flags, v["flags"].astype(np.uint8), err_msg=name)
    assert worst > 0.0  # the two implementations are independent, not the same code


def test_public_api_backends_agree_on_the_paper_example():
    case = generate.paper_cases()[1]  # noisy, u2 on, prefiltered
    from adaptid.observer.observer import Observer

    a = Observer(case.spec, backend="numpy").run(case.t, case.y, case.u, y_f=case.y_f)
    b = Observer(case.spec, backend="c").run(case.t, case.y, case.u, y_f=case.y_f)
    np.testing.assert_allclose(b.x_hat, a.x_hat, rtol=0, atol=1e-12 * np.abs(a.x_hat).max())
    np.testing.assert_allclose(b.theta, a.theta, rtol=0, atol=1e-12 * np.abs(a.theta).max())
    np.testing.assert_array_equal(b.projection_active, a.projection_active)
    assert FLAG_CLIPPED == 2
