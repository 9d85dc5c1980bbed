"""Test vectors for the C core, computed by the NumPy reference engine.

    python tests/vectors/generate.py OUTDIR

Writes one text file per case into OUTDIR and OUTDIR/index.txt listing them.
The C tests (core/tests/test_vectors.c, via ctest) and the Python parity tests
(tests/test_parity.py) read the same files. Cases: the paper's two examples in
several settings, and random systems and configurations (p < n, projection
active, u2 on and off, whitening, matrix gains, Euler, non-uniform sampling,
noisy and prefiltered measurements). Nothing here is committed output: the
files are made at test time.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adaptid.observer.compiled import config_arrays
from adaptid.model.design import design
from adaptid.observer.spec import EngineSpec
from adaptid.observer.reference import NumpyCore
from adaptid.model.gains import gain_matrix, gram_matrix
from adaptid.model.structure import ModelStructure
from adaptid.observer.prefilter import PrefilterSpec, prepare
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate

A_PAPER = np.array([[-1.0, 1.0], [-4.0, -2.0]])
B_PAPER = np.array([[1.0], [2.0]])
N_RANDOM = 24


@dataclass(frozen=True, eq=False)
class Case:
    name: str
    spec: EngineSpec
    t: np.ndarray
    y: np.ndarray
    y_f: np.ndarray
    u: np.ndarray


def _paper(name, p, noise, robust, integrator="rk4", coupling=False, projection=None, adaptation="filtered", prefilter=None, T=40.0):
    t = np.arange(0, T + 1e-9, 0.02)
    comps = make_components([{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}], 1, 0, T)
    sim = simulate(A_PAPER, B_PAPER, comps, t, [1.0, 5.0], p=p, measurement_noise=noise, seed=1)
    if p == 2:
        mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
        d = design(mdl, Q=20.0, A_H=-10.0, sigma_A=4.5)
        K = gain_matrix(mdl, 40.0, 1.0)
    else:
        mdl = ModelStructure(2, 1, 1, np.array([[0.0, 1.0], [-4.0, -2.0]]), np.array([[0.0], [2.0]]), [[1, 0], [0, 0]], [[1], [0]])
        d = design(mdl, Q=1.0, L1=-5.0, coupling=coupling)
        K = gain_matrix(mdl, 10.0, 1.0)
    spec = EngineSpec.from_design(d, K, robust=robust, integrator=integrator, adaptation=adaptation, projection=projection)
    pre = prepare(prefilter or PrefilterSpec(), t, sim.y, sim.u)
    return Case(name, spec, pre.t, pre.y, pre.y_f, pre.u)


def paper_cases() -> list[Case]:
    bw = PrefilterSpec("butterworth", cutoff_hz=2.0)
    return [
        _paper("paper_full_noise_free", 2, 0.0, False),
        _paper("paper_full_noisy_u2", 2, 0.1, True, prefilter=bw),
        _paper("paper_full_euler", 2, 0.0, False, integrator="euler"),
        _paper("paper_full_projection", 2, 0.0, False, projection=(2.0, 0.5)),
        _paper("paper_partial_u2_measured", 1, 0.1, True, projection=(10.0, 1.0), adaptation="measured", prefilter=bw),
        _paper("paper_partial_coupling", 1, 0.0, False, coupling=True, projection=(0.8, 0.2)),
    ]


def _stable(rng, n, margin=0.5):
    M = rng.standard_normal((n, n))
    return M - (np.linalg.eigvals(M).real.max() + margin) * np.eye(n)


def random_case(index: int) -> Case:
    rng = np.random.default_rng(1000 + index)
    n = int(rng.integers(1, 7))
    m = int(rng.integers(1, 4))
    p = n if rng.random() < 0.5 else int(rng.integers(1, n + 1))
    A = _stable(rng, n)
    if p < n:
        A[p:, p:] = _stable(rng, n - p, 1.0)
    B = rng.standard_normal((n, m))
    uA = np.zeros((n, n), dtype=int)
    uB = np.zeros((n, m), dtype=int)
    uA[:p, :p] = rng.random((p, p)) < 0.75
    uB[:p, :] = rng.random((p, m)) < 0.75
    uA[0, 0] = 1
    A0 = np.where(uA, A + 0.3 * rng.standard_normal((n, n)), A)  # initial guesses at the unknowns
    B0 = np.where(uB, 0.0, B)
    mdl = ModelStructure(n, m, p, A0, B0, uA, uB)
    a = float(rng.uniform(4.0, 12.0))
    T = 30.0
    if rng.random() < 0.3:  # non-uniform sample times
        dt = 0.01 * (0.5 + rng.random(int(T / 0.01)))
        t = np.concatenate([[0.0], np.cumsum(dt)])
    else:
        t = np.arange(0, T + 1e-9, 0.01)
    freqs = sorted(rng.uniform(0.05, 2.0, 4))
    if rng.random() < 0.5:
        inputs = [{"type": "multisine", "channel": c + 1, "frequencies_hz": list(rng.permutation(freqs))} for c in range(m)]
    else:
        inputs = [{"type": "prbs", "channel": c + 1, "hold": 0.3, "seed": c + 1, "bits": 7} for c in range(m)]
    noise = 0.02 if rng.random() < 0.4 else 0.0
    sim = simulate(A, B, make_components(inputs, m, float(t[0]), float(t[-1])), t, np.zeros(n), p=p, measurement_noise=noise, seed=index)
    pf = PrefilterSpec("butterworth", cutoff_hz=5.0) if noise and rng.random() < 0.7 else PrefilterSpec()
    pre = prepare(pf, t, sim.y, sim.u)
    if p == n:
        AH = -a * np.eye(n) + (0.3 * rng.standard_normal((n, n)) if rng.random() < 0.3 else 0.0)
        d = design(mdl, Q=2 * a * np.eye(n), A_H=AH, sigma_A=float(np.linalg.norm(A, 2)))
    else:
        L1 = -a * np.eye(p) - mdl.A[:p, :p]
        d = design(mdl, Q=2 * a * np.eye(n), L1=L1, coupling=bool(rng.random() < 0.5))
    adaptation = "measured" if rng.random() < 0.3 else "filtered"
    s = pre.y if adaptation == "measured" else pre.y_f
    R = gram_matrix(pre.t, np.hstack([s, pre.u]))
    kind = ["scalar", "list", "whiten", "gamma_x", "gamma_A"][index % 5]
    gamma = 0.1 * a * a / max(np.linalg.eigvalsh(R).max(), 1e-9)
    if kind == "scalar":
        K = gain_matrix(mdl, gamma, 0.5 * gamma)
    elif kind == "list":
        K = gain_matrix(mdl, list(gamma * (0.5 + rng.random(p))), list(gamma * (0.5 + rng.random(p))))
    elif kind == "whiten":
        K = gain_matrix(mdl, 0.1 * a * a, 0.1 * a * a, "whiten", R)
    elif kind == "gamma_x":
        M = rng.standard_normal((p + m, p + m))
        Gx = M @ M.T + np.eye(p + m)
        Gx /= np.linalg.eigvalsh(Gx).max()
        K = gain_matrix(mdl, gamma, gamma, Gx)
    else:
        M = rng.standard_normal((p, p))
        GA = M @ M.T + np.eye(p)
        GA *= gamma / np.linalg.eigvalsh(GA).max()
        K = gain_matrix(mdl, GA, gamma)
    theta_star = mdl.theta_of(A, B) - mdl.theta_of(mdl.A, mdl.B)
    projection = None
    if rng.random() < 0.5:
        projection = (max(0.6 * float(np.linalg.norm(theta_star)), 0.05), 0.1)
    robust = bool(rng.random() < 0.5)
    integrator = "euler" if rng.random() < 0.2 else "rk4"
    hold = "zoh" if integrator == "rk4" and rng.random() < 0.3 else "linear"
    spec = EngineSpec.from_design(
        d, K, robust=robust, integrator=integrator, adaptation=adaptation, projection=projection, input_hold=hold
    )
    tag = integrator + ("_zoh" if hold == "zoh" else "")
    name = f"random_{index:02d}_n{n}m{m}p{p}_{kind}_{tag}{'_proj' if projection else ''}{'_u2' if robust else ''}"
    return Case(name, spec, pre.t, pre.y, pre.y_f, pre.u)


def cases() -> list[Case]:
    return paper_cases() + [random_case(i) for i in range(N_RANDOM)]


def expected(case: Case):
    """The NumPy reference run: x^, theta (deviation), e, flags per sample."""
    core = NumpyCore(case.spec)
    xs, ths, errs, act, clip = core.run(case.t, case.y, case.y_f, case.u)
    return xs, ths, errs, act.astype(int) + 2 * clip.astype(int)


def _fmt(label: str, values) -> str:
    v = np.asarray(values).ravel()
    if v.dtype.kind in "iub":
        body = " ".join(str(int(x)) for x in v)
    else:
        body = " ".join(repr(float(x)) for x in v)
    return f"{label} {v.size}\n{body}\n"


def write_case(case: Case, path: Path) -> None:
    scalars, arrays = config_arrays(case.spec)
    n, m, p, q, integ, u2, measured, proj, kind, kappa, tmax, eps, limit, klen = scalars
    A_H, L, B_bar, P, G, K, row, col, x0, Pt, Q = arrays
    xs, ths, errs, flags = expected(case)
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ths))):
        raise RuntimeError(f"{case.name}: the reference run is not finite")
    parts = [
        f"adaptid-vector 1 {case.name}\n",
        f"sizes {n} {m} {p} {q}\n",
        f"modes {integ} {u2} {measured} {proj} {kind}\n",
        f"scalars {kappa!r} {tmax!r} {eps!r} {limit!r}\n",
        f"K_length {klen}\n",
        f"samples {len(case.t)}\n",
        _fmt("A_H", A_H), _fmt("L", L), _fmt("B_bar", B_bar), _fmt("P", P), _fmt("G_u2", G), _fmt("K", K),
        _fmt("row", row), _fmt("col", col), _fmt("x0_hat", x0), _fmt("P_tilde", Pt), _fmt("Q", Q),
        _fmt("t", case.t), _fmt("y", case.y), _fmt("y_f", case.y_f), _fmt("u", case.u),
        _fmt("x_hat", xs), _fmt("theta", ths), _fmt("error", errs), _fmt("flags", flags),
    ]
    path.write_text("".join(parts))


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python tests/vectors/generate.py OUTDIR", file=sys.stderr)
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    names = []
    for case in cases():
        write_case(case, out / f"{case.name}.vec")
        names.append(f"{case.name}.vec")
    (out / "index.txt").write_text("\n".join(names) + "\n")
    print(f"wrote {len(names)} test vectors to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
