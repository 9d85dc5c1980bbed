"""C code generation: ``adaptid codegen CONFIG [--estimates DIR] --out DIR``.

Writes a small C99 project that runs a configuration's streaming observer (the one ``adaptid
stream CONFIG`` runs, or with ``--estimates`` the one ``adaptid stream --from-fit`` runs,
started at the fit's estimates) on the C core, with no memory manager:

* ``<name>.c``, ``<name>.h``: the configuration as ``static const`` data (sizes, A_H, L, B_bar,
  P, G_u2 = P~^-1 C^T, the gain K, the unknown entries' rows and columns, x^(0), P~ and Q of
  Eq. (3)/(18) for the check of Theorem 2.6), the initial values of the unknown entries, a
  static workspace of the exact size the core asks for, and ``<name>_init``, ``_reset``,
  ``_step``, ``_x_hat``, ``_estimates``;
* ``adaptid.c``, ``adaptid/adaptid.h``: the core, as in the package;
* ``main.c``: an example that reads samples ``t, inputs..., outputs...`` from a CSV file on a PC,
  or with ``-D<NAME>_TARGET`` steps through the samples of ``samples.h`` on a target;
* ``CMakeLists.txt`` and a plain ``Makefile``; ``README.md``.

The observer's sizes are fixed at generation (``-DADAPTID_FIXED_N/P/M``): the core compiles only
the kernel of those sizes. The stream's causal prefilter (a Butterworth on y, and u when so
configured), when there is one, is generated too: the step filters each sample, with the stream's
own discretization of the nominal interval (the fit's record's, or 1 / [simulation] rate_hz) and
a balanced matrix exponential for any other interval. A gap longer than the integrator's stable
step is held as the stream holds it (Observer.hold; the core's h_max). Not generated: the state filter of
``stream --filtered``, and the stream's dropping of corrupted time stamps (a CSV matter).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..inputs.config import Config
from ..observer.prefilter import round_intervals
from ..observer.spec import EngineSpec

NAME = "adaptid_model"
SAMPLES = 200  # samples in samples.h, the target example's input
WS_HEADER = {4: 128, 8: 256}  # bytes of the core's private header (ws_t) by pointer size, aligned to 16


def core_sources() -> tuple[Path, Path]:
    """(adaptid.c, adaptid.h): of the source checkout (core/) when adaptid runs from one (an
    editable install), else installed next to the extension (adaptid/observer/csrc)."""
    from ..observer import compiled

    places = [Path(__file__).resolve().parents[3] / "core"]
    if compiled.native is not None:
        places.append(Path(compiled.native.__file__).parent / "csrc")
    for d in places:
        c, h = d / "adaptid.c", d / "adaptid.h"
        if c.is_file() and h.is_file():
            return c, h
        c, h = d / "src" / "adaptid.c", d / "include" / "adaptid" / "adaptid.h"
        if c.is_file() and h.is_file():
            return c, h
    raise ConfigError("codegen: the C core's sources are not installed with this adaptid (adaptid/observer/csrc)")


def workspace_bytes(spec: EngineSpec, real_bytes: int, pointer_bytes: int) -> int:
    """adaptid_workspace_size() of the core for this spec, for a build with adaptid_real of
    ``real_bytes`` and pointers of ``pointer_bytes``: the same layout as the core's layout()
    (checked by the generated init, which refuses a workspace of another size)."""
    from ..observer.compiled import gain_storage

    mdl = spec.model
    n, m, p, q = mdl.n, mdl.m, mdl.p, mdl.q
    r = p + m
    kind, _ = gain_storage(spec.K)
    kb = p * r * r if kind == 1 else (q * q if kind == 2 else 0)

    def up(s: int) -> int:
        return (s + 15) & ~15

    off = WS_HEADER[pointer_bytes]
    R, I, D = real_bytes, 4, 8
    for size, count in (
        (R, n * n), (R, n), (R, n * p), (R, p * p), (R, n * r), (R, p * r), (R, kb), (R, n),
        (I, q), (I, q), (R, n), (R, n * r), (R, 2 * r), (D, 1), (R, 1),
        (R, 4 * n), (R, 2 * p * r), (R, n), (R, n * r), (R, 2 * r), (R, 4 * r),
        (R, p), (R, p), (R, q), (R, q), (R, p * r), (R, p * r), (R, n), (R, p * r), (R, n * n),
    ):
        off = up(off + size * count)
    return off


def _num(v: float) -> str:
    if v == 0:
        return "0"
    s = repr(float(v))
    return s if ("." in s or "e" in s or "inf" in s or "nan" in s) else s + ".0"


def _array(ctype: str, name: str, values, per_line: int = 6) -> str:
    vals = [str(int(v)) for v in values] if ctype == "int" else [_num(v) for v in np.ravel(values)]
    if not vals:
        vals = ["0"]
    lines = [", ".join(vals[i : i + per_line]) for i in range(0, len(vals), per_line)]
    return f"static const {ctype} {name}[{len(vals)}] = {{\n    " + ",\n    ".join(lines) + "\n};\n"


def _spec_of(config: Config, estimates: str | None):
    """(spec, theta_start deviation, source words) of the stream's observer."""
    from ..identify.configure import make_observer
    from ..identify.startup import from_fit

    if estimates is not None:
        obs = from_fit(config, estimates)[0].observer
        source = f"the fit {estimates}, started at its estimates"
    else:
        from ..identify.configure import left_to_data

        keys = left_to_data(config)
        if keys:
            raise ConfigError(f"{config.source}: codegen: observer.{', observer.'.join(keys)} "
                              f"{'is' if len(keys) == 1 else 'are'} chosen from the data; give --estimates DIR "
                              "(a fit's folder: its observer, started at its estimates) or set them in the configuration")
        obs = make_observer(config)
        source = "the configuration's initial values"
    theta_start = np.asarray(obs.get_state().theta, dtype=float)
    return obs.spec, theta_start, source, obs.prefilter


PF_TERMS = 18  # Taylor terms of the prefilter's matrix exponential, after scaling to a norm <= 1/2


def nominal_interval(config: Config, estimates: str | None) -> float | None:
    """The sample interval the generated prefilter gets precomputed (by the same scipy
    discretization as the stream's): the fit's record's mean interval, or 1 / [simulation]
    rate_hz; None when neither is known."""
    if estimates is not None:
        from ..inputs.estimates import read_estimates

        doc, _ = read_estimates(estimates)
        try:
            n, d = int(doc.get("samples")), float(doc.get("duration"))
            if n > 1 and np.isfinite(d) and d > 0:
                return float(round_intervals(d / (n - 1)))
        except (TypeError, ValueError):
            pass
    if config.simulation is not None:
        return float(round_intervals(1.0 / config.simulation.rate_hz))
    return None


def _prefilter_code(pre, U: str, h0: float | None) -> str:
    """C of the stream's causal prefilter (observer/prefilter.py, CausalButterworth): its
    continuous (F, G, H, D), the steady state -F^-1 G, the discretization of an interval h by
    expm([[F h, G h, 0], [0, 0, 1], [0, 0, 0]]) (scaling, Taylor, squaring; recomputed when h
    changes, h rounded to 30 bits of mantissa as there), and one step."""
    f = pre.filter
    N = f.F.shape[0]
    Z0 = -np.linalg.solve(f.F, f.G)
    # balancing by powers of two (exact): the companion form's entries grow as w_c^k, and its
    # exponential by scaling and squaring loses digits with every squaring (1e-13 at 4th order);
    # balanced, the entries are about w_c and one or two squarings do
    k = int(round(np.log2(np.abs(f.F).max() ** (1.0 / N)))) if N > 1 else 0
    dscale = 2.0 ** (-k * np.arange(N))
    FB = f.F * dscale[None, :] / dscale[:, None]
    GB = f.G / dscale
    if h0 is not None:
        Phi0, G10, G20 = f._discrete(h0)
    else:
        h0, Phi0, G10, G20 = -1.0, np.zeros((N, N)), np.zeros(N), np.zeros(N)
    return f"""
/* the stream's causal prefilter: {pre.filter.F.shape[0]}th-order Butterworth low-pass on y{" and u" if pre.inputs else ""}, exact per
 * interval for signals linear between samples (adaptid's observer/prefilter.py, CausalButterworth) */
#define PF_N {N}
#define PF_C {f.channels}
#define PF_A (PF_N + 2)
#define PF_TERMS {PF_TERMS}
/* (F, G) balanced by S = diag(PF_S) (powers of two): PF_FB = S^-1 F S, PF_GB = S^-1 G; H, D */
{_array("double", "PF_FB", FB)}{_array("double", "PF_GB", GB)}{_array("double", "PF_S", dscale)}{_array("real", "PF_H", f.H)}#define PF_D ((real){_num(f.D)})
{_array("double", "PF_Z0", Z0)}
/* the discretization of the nominal interval PF_H0 ({"none known" if h0 < 0 else _num(h0) + " s"}), computed as the stream computes it */
#define PF_H0 {_num(h0)}
{_array("real", "PF_PHI0", Phi0)}{_array("real", "PF_G10", G10)}{_array("real", "PF_G20", G20)}
static real pf_z[PF_N * PF_C], pf_v[PF_C], pf_Phi[PF_N * PF_N], pf_G1[PF_N], pf_G2[PF_N];
static real pf_X[PF_A * PF_A], pf_T[PF_A * PF_A], pf_S[PF_A * PF_A]; /* in adaptid_real: float on a float target */
static double pf_t, pf_h = -1;
static int pf_started;

static void pf_product(const real *a, const real *b, real *c) {{
    int i, j, k;
    for (i = 0; i < PF_A; ++i)
        for (j = 0; j < PF_A; ++j) {{
            real s = 0;
            for (k = 0; k < PF_A; ++k) s += a[i * PF_A + k] * b[k * PF_A + j];
            c[i * PF_A + j] = s;
        }}
}}

/* Phi, G1, G2 of the interval h: the blocks of expm(M h), M = [[F, G, 0], [0, 0, 1/h], [0, 0, 0]],
 * computed balanced (S^-1 M S) by scaling to a norm <= 1/2, PF_TERMS Taylor terms and squaring */
static void pf_discretize(double h) {{
    real norm = 0, scale = 1;
    int i, j, k, s = 0;
    memset(pf_X, 0, sizeof pf_X);
    for (i = 0; i < PF_N; ++i) {{
        for (j = 0; j < PF_N; ++j) pf_X[i * PF_A + j] = (real)(PF_FB[i * PF_N + j] * h);
        pf_X[i * PF_A + PF_N] = (real)(PF_GB[i] * h);
    }}
    pf_X[PF_N * PF_A + PF_N + 1] = (real)((1.0 / h) * h);
    for (j = 0; j < PF_A; ++j) {{
        real c = 0;
        for (i = 0; i < PF_A; ++i) c += pf_X[i * PF_A + j] < 0 ? -pf_X[i * PF_A + j] : pf_X[i * PF_A + j];
        norm = c > norm ? c : norm;
    }}
    while (norm * scale > 0.5) scale *= 0.5, ++s;
    for (i = 0; i < PF_A * PF_A; ++i) pf_X[i] *= scale;
    memset(pf_T, 0, sizeof pf_T);
    for (i = 0; i < PF_A; ++i) pf_T[i * PF_A + i] = 1;
    for (k = PF_TERMS; k >= 1; --k) {{ /* T = I + X T / k */
        pf_product(pf_X, pf_T, pf_S);
        for (i = 0; i < PF_A * PF_A; ++i) pf_T[i] = pf_S[i] / (real)k;
        for (i = 0; i < PF_A; ++i) pf_T[i * PF_A + i] += 1;
    }}
    for (; s > 0; --s) {{
        pf_product(pf_T, pf_T, pf_S);
        memcpy(pf_T, pf_S, sizeof pf_T);
    }}
    for (i = 0; i < PF_N; ++i) {{
        for (j = 0; j < PF_N; ++j) pf_Phi[i * PF_N + j] = pf_T[i * PF_A + j] * (real)(PF_S[i] / PF_S[j]); /* S E S^-1 */
        pf_G1[i] = pf_T[i * PF_A + PF_N] * (real)PF_S[i];
        pf_G2[i] = pf_T[i * PF_A + PF_N + 1] * (real)PF_S[i];
    }}
    pf_h = h;
}}

/* Double arithmetic by its bits where a float target would need soft-float calls. */
static uint64_t pf_bits(double x) {{
    uint64_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}}

static int pf_same(double a, double b) {{ return pf_bits(a) == pf_bits(b); }}

/* an interval h > 0 rounded to 30 bits of mantissa, half to even (the stream's rounding: the
 * jitter of decimal time stamps does not give every interval its own discretization) */
static double pf_round(double h) {{
    uint64_t b = pf_bits(h);
    const uint64_t low = b & 0x7FFFFFu, half = 0x400000u;
    if (((b >> 52) & 0x7FFu) == 0) {{ /* subnormal */
        int e;
        const double mant = frexp(h, &e);
        return ldexp(nearbyint(mant * 1073741824.0) / 1073741824.0, e);
    }}
    b &= ~(uint64_t)0x7FFFFFu;
    if (low > half || (low == half && ((b >> 23) & 1u))) b += (uint64_t)1 << 23; /* a carry moves the exponent, as it should */
    memcpy(&h, &b, sizeof h);
    return h;
}}

/* the filtered v at t into out, the filter's next state into z (committed by the caller) */
static void pf_filter(double t, const real *v, real *z, real *out, int restart) {{
    int i, j, c;
    if (!pf_started || restart) {{ /* the first sample, or after a gap: the steady state of v */
        for (i = 0; i < PF_N; ++i)
            for (c = 0; c < PF_C; ++c) z[i * PF_C + c] = (real)(PF_Z0[i] * (double)v[c]);
    }} else {{
        const double h = pf_round(t - pf_t);
        const int nominal = pf_same(h, PF_H0);
        const real *Phi = nominal ? PF_PHI0 : pf_Phi, *G1 = nominal ? PF_G10 : pf_G1, *G2 = nominal ? PF_G20 : pf_G2;
        if (!nominal && !pf_same(h, pf_h)) pf_discretize(h);
        for (c = 0; c < PF_C; ++c)
            for (i = 0; i < PF_N; ++i) {{
                real acc = G1[i] * pf_v[c] + G2[i] * (v[c] - pf_v[c]);
                for (j = 0; j < PF_N; ++j) acc += Phi[i * PF_N + j] * pf_z[j * PF_C + c];
                z[i * PF_C + c] = acc;
            }}
    }}
    for (c = 0; c < PF_C; ++c) {{
        real acc = PF_D * v[c];
        for (i = 0; i < PF_N; ++i) acc += PF_H[i] * z[i * PF_C + c];
        out[c] = acc;
    }}
}}
"""


def _step_code(name: str, U: str, mdl, pre) -> str:
    """NAME_step: the bias column's 1 appended; the prefilter (if any), restarted after a gap; the
    core, which holds a gap longer than the integrator's stable step itself (config.h_max: the
    estimates kept, the interval starting at the sample, as Observer.hold does in the stream)."""
    lines = []
    u = "u"
    if mdl.bias:
        lines += [f"    real uu[{U}_M];", f"    memcpy(uu, u, sizeof(real) * {U}_INPUTS);", f"    uu[{U}_M - 1] = 1;"]
        u = "uu"
    if pre is None:
        lines.append(f"    return adaptid_step(&observer, t, y, NULL, {u}, flags);")
    else:
        lines += [
            "    real v[PF_C], z[PF_N * PF_C], out[PF_C];",
            "    int k, rc, gap = 0;",
            "    /* checked before the filter moves, as the stream does; the core checks them again */",
            "    if (!isfinite(t)) return ADAPTID_ERR_NONFINITE_INPUT;",
            f"    for (k = 0; k < {U}_P; ++k) v[k] = y[k];",
        ]
        if pre.inputs:
            lines.append(f"    for (k = 0; k < {U}_M; ++k) v[{U}_P + k] = {u}[k];")
        lines += [
            "    for (k = 0; k < PF_C; ++k)",
            "        if (!isfinite(v[k])) return ADAPTID_ERR_NONFINITE_INPUT;",
            "    if (pf_started) {",
            "        const real h = (real)(t - pf_t); /* the core's own test of the interval */",
            "        if (!(h > 0)) return ADAPTID_ERR_TIME;",
            "        gap = h > (real)H_MAX;",
            "    }",
            "    pf_filter(t, v, z, out, gap);",
            f"    rc = adaptid_step(&observer, t, y, out, {('out + ' + U + '_P') if pre.inputs else u}, flags);",
            "    if (rc != ADAPTID_OK) return rc; /* the filter keeps its state too */",
            "    memcpy(pf_z, z, sizeof pf_z);",
            "    memcpy(pf_v, v, sizeof pf_v);",
            "    pf_t = t;",
            "    pf_started = 1;",
            "    return ADAPTID_OK;",
        ]
    return "int " + name + "_step(double t, const real *y, const real *u, unsigned *flags) {\n" + "\n".join(lines) + "\n}"


def generate(config: Config, out: Path, estimates: str | None = None, name: str = NAME) -> list[str]:
    """Write the C project into the folder ``out`` (which must exist and be empty of it); returns
    the names of the files written."""
    from ..observer.compiled import EULER, RK4, RK4_ZOH, U2, config_arrays, gain_storage

    if not name.isidentifier() or not name.isascii():
        raise ConfigError(f"codegen: --name must be a C identifier, got {name!r}")
    from ..identify.configure import longest_stable_step

    spec, theta_start, source, pre = _spec_of(config, estimates)
    h_max = float(longest_stable_step(spec))
    mdl = spec.model
    n, m, p, q = mdl.n, mdl.m, mdl.p, mdl.q
    scalars, arrays = config_arrays(spec)
    AH, L, Bb, P, G, _, rows, cols, x0, Pt, Q = arrays
    kind, Kvals = gain_storage(spec.K)
    integ = {EULER: "ADAPTID_EULER", RK4: "ADAPTID_RK4", RK4_ZOH: "ADAPTID_RK4_ZOH"}[scalars[4]]
    u2 = {U2["off"]: "ADAPTID_U2_OFF", U2["constant"]: "ADAPTID_U2_CONSTANT", U2["adaptive"]: "ADAPTID_U2_ADAPTIVE"}[scalars[5]]
    gk = ("ADAPTID_GAIN_DIAGONAL", "ADAPTID_GAIN_ROW_BLOCKS", "ADAPTID_GAIN_DENSE")[kind]
    limit = float(spec.limit)
    inputs = mdl.inputs  # measured inputs; a bias column's 1 is appended by the step
    U = name.upper()
    names = mdl.parameter_names()
    cnames = mdl.column_names()
    ws = {(rb, pb): workspace_bytes(spec, rb, pb) for rb in (4, 8) for pb in (4, 8)}
    c_src, h_src = core_sources()
    out = Path(out)
    shutil.copyfile(c_src, out / "adaptid.c")
    (out / "adaptid").mkdir()
    shutil.copyfile(h_src, out / "adaptid" / "adaptid.h")

    header = f"""/* {name}: the adaptive observer of adaptid, generated by `adaptid codegen` from
 * {config.source} ({source}).
 *
 * Model x' = A x + B u with n = {n} states, the first p = {p} measured, {inputs} measured input(s)
 * {"(and the constant 1 of a bias column, appended by the step) " if mdl.bias else ""}and q = {q} unknown entries of [A B]:
 * {", ".join(names)}.
 *
 * Build: double by default, float with -DADAPTID_FLOAT (the core's adaptid_real). Nothing here
 * allocates: the observer lives in a static workspace of {name.upper()}_WORKSPACE_BYTES bytes. */
#ifndef {U}_H
#define {U}_H

#include "adaptid/adaptid.h"

#define {U}_N {n}        /* states */
#define {U}_P {p}        /* measured states, the first P */
#define {U}_INPUTS {inputs}   /* measured inputs (u of {name}_step) */
#define {U}_M {m}        /* inputs of the core{" (the measured ones and the bias column's 1)" if mdl.bias else ""} */
#define {U}_Q {q}        /* unknown entries */

/* Set up the observer and reset it; ADAPTID_OK or the core's code. Call once before the rest. */
int {name}_init(void);

/* Back to no sample seen, x^ = x^(0), the unknown entries at their initial values. */
void {name}_reset(void);

/* One sample at time t (seconds, increasing): y ({U}_P measured states), u ({U}_INPUTS inputs).
 * ADAPTID_OK, or a code (ADAPTID_ERR_NONFINITE_INPUT, ADAPTID_ERR_TIME, ADAPTID_ERR_NONFINITE_STATE)
 * with the state unchanged. flags (may be NULL) receives ADAPTID_FLAG_* bits: ADAPTID_FLAG_GAP when
 * the interval was longer than the integrator's stable step, the estimates held across it and
 * the observer going on from this sample, as adaptid stream does. */
int {name}_step(double t, const adaptid_real *y, const adaptid_real *u, unsigned *flags);

/* The current state estimate x^ ({U}_N values). */
void {name}_x_hat(adaptid_real *x_hat);

/* The current estimates of the unknown entries ({U}_Q values, in the order of {name}_parameter_names). */
void {name}_estimates(adaptid_real *theta);

/* Bytes of the static workspace (what adaptid_workspace_size asks for this configuration). */
size_t {name}_workspace_bytes(void);

/* "A[1,1]", ... and the same as CSV column names ("A1_1", ...). */
extern const char *const {name}_parameter_names[{U}_Q];
extern const char *const {name}_column_names[{U}_Q];

#endif
"""
    if np.any(theta_start != 0):  # a fit's start: theta (the deviation from THETA0) set in the state
        reset_body = (f"    double state[2 + {U}_N + {U}_Q + 2 * {U}_P + {U}_M];\n    int k;\n    adaptid_reset(&observer);\n"
                      f"    adaptid_get_state(&observer, state);\n    for (k = 0; k < {U}_Q; ++k) state[2 + {U}_N + k] = THETA_START[k];\n"
                      "    (void)adaptid_set_state(&observer, state);\n")
    else:  # the configuration's start: theta = 0
        reset_body = "    adaptid_reset(&observer);\n"
    if pre is not None:
        reset_body += "    pf_started = 0;\n"
    quoted = ", ".join(f'"{s}"' for s in names)
    cquoted = ", ".join(f'"{s}"' for s in cnames)
    body = f"""/* {name}: generated by `adaptid codegen` from {config.source} ({source}). See {name}.h. */
#include "{name}.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

#if ADAPTID_FIXED_N != {n} || ADAPTID_FIXED_P != {p} || ADAPTID_FIXED_M != {m}
#error "build adaptid.c with -DADAPTID_FIXED_N={n} -DADAPTID_FIXED_P={p} -DADAPTID_FIXED_M={m} (the CMakeLists.txt and Makefile do)"
#endif

typedef adaptid_real real;

/* the design (Eq. (2)/(17)): A_H = A_bar + L C, L, B_bar, P = C P~ C^T, G_u2 = P~^-1 C^T, K */
{_array("real", "A_H", AH)}{_array("real", "L_GAIN", L)}{_array("real", "B_BAR", Bb)}{_array("real", "P_C", P)}{_array("real", "G_U2", G)}{_array("real", "K_GAIN", Kvals)}
/* the unknown entries: row of [A B] and column (< n: A, n.. : B) */
{_array("int", "ROW", rows, 12)}{_array("int", "COL", cols, 12)}
/* x^(0); P~ and Q of the Lyapunov equation (3)/(18), for init's check of Theorem 2.6 */
{_array("real", "X0_HAT", x0)}{_array("real", "P_TILDE", Pt)}{_array("real", "Q_LYAP", Q)}
/* the unknown entries' initial values (theta = 0 in the core) and the start of theta */
{_array("real", "THETA0", spec.theta0)}{_array("double", "THETA_START", theta_start) if np.any(theta_start != 0) else ""}
#ifdef ADAPTID_FLOAT
#define LIMIT {_num(limit if limit < 3e38 else 0.0)} /* beyond float's range: only non-finite values count */
#else
#define LIMIT {_num(limit)}
#endif

/* a longer interval is not integrated across (RK4: 2.78, Euler: 2, over the observer's fastest mode) */
#define H_MAX {_num(h_max)}

static const adaptid_config CONFIG = {{
    {n}, {m}, {p}, {q}, {integ}, {u2}, {scalars[6]}, {scalars[7]}, {gk},
    (real){_num(scalars[9])}, (real){_num(scalars[10])}, (real){_num(scalars[11])}, (real)LIMIT,
    A_H, L_GAIN, B_BAR, P_C, G_U2, K_GAIN, ROW, COL, X0_HAT, P_TILDE, Q_LYAP, (real)H_MAX,
}};

/* the exact size adaptid_workspace_size(&CONFIG) returns (init checks it) */
#if UINTPTR_MAX == 0xFFFFFFFFu
#ifdef ADAPTID_FLOAT
#define WORKSPACE_BYTES {ws[(4, 4)]}
#else
#define WORKSPACE_BYTES {ws[(8, 4)]}
#endif
#elif UINTPTR_MAX == 0xFFFFFFFFFFFFFFFFu
#ifdef ADAPTID_FLOAT
#define WORKSPACE_BYTES {ws[(4, 8)]}
#else
#define WORKSPACE_BYTES {ws[(8, 8)]}
#endif
#else
#error "pointers of 32 or 64 bits only"
#endif

static double workspace[WORKSPACE_BYTES / sizeof(double)];
static adaptid_observer observer;

const char *const {name}_parameter_names[{U}_Q] = {{{quoted}}};
const char *const {name}_column_names[{U}_Q] = {{{cquoted}}};
{"" if pre is None else _prefilter_code(pre, U, nominal_interval(config, estimates))}
int {name}_init(void) {{
    int rc = adaptid_init(&observer, &CONFIG, workspace, sizeof workspace);
    if (rc != ADAPTID_OK) return rc;
    /* the workspace is exactly what the core takes (its own record of it, kept by adaptid_init) */
    if (observer.work_size != sizeof workspace) return ADAPTID_ERR_WORKSPACE;
    {name}_reset();
    return ADAPTID_OK;
}}

void {name}_reset(void) {{
{reset_body}}}

{_step_code(name, U, mdl, pre)}

size_t {name}_workspace_bytes(void) {{ return sizeof workspace; }}

void {name}_x_hat(real *x_hat) {{ memcpy(x_hat, adaptid_x_hat(&observer), sizeof(real) * {U}_N); }}

void {name}_estimates(real *theta) {{
    int k;
    adaptid_theta(&observer, theta);
    for (k = 0; k < {U}_Q; ++k) theta[k] = THETA0[k] + theta[k];
}}
"""
    h = 0.01
    tk = np.arange(SAMPLES) * h
    uk = np.column_stack([np.sin(2 * np.pi * (0.5 + j) * tk) for j in range(inputs)]) if inputs else np.zeros((SAMPLES, 0))
    samples = f"""/* {SAMPLES} samples for the target example (main.c with -D{U}_TARGET): t, u ({U}_INPUTS per
 * sample), y ({U}_P per sample). A placeholder excitation (sines in u, y = 0): replace it with the
 * sensor reads of the target. */
#ifndef {U}_SAMPLES_H
#define {U}_SAMPLES_H
#define {U}_SAMPLES {SAMPLES}
{_array("double", name + "_samples_t", tk)}{_array("adaptid_real", name + "_samples_u", uk if inputs else [0])}{_array("adaptid_real", name + "_samples_y", np.zeros(SAMPLES * p))}#endif
"""
    main = f"""/* Example: the observer {name} over samples.
 *
 * PC:     ./{name} [FILE.csv]   reads "t, u_1..u_{inputs}, y_1..y_{p}" lines (a header line first) from FILE or
 *         standard input and writes "t, x_hat1..{n}, <unknowns>" lines with 17 significant digits.
 *         A sample the observer refuses is reported on standard error and skipped, as by adaptid stream.
 * Target: built with -D{U}_TARGET it steps through the samples of samples.h and returns the
 *         number of samples refused (0). */
#include "{name}.h"

#ifdef {U}_TARGET
#include "samples.h"

int main(void) {{
    int k, refused = 0;
    if ({name}_init() != ADAPTID_OK) return 255;
    for (k = 0; k < {U}_SAMPLES; ++k)
        refused += {name}_step({name}_samples_t[k], {name}_samples_y + k * {U}_P,
                               {name}_samples_u + k * ({U}_INPUTS ? {U}_INPUTS : 1), NULL) != ADAPTID_OK;
    return refused;
}}
#else
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int main(int argc, char **argv) {{
    FILE *f = argc > 1 ? fopen(argv[1], "r") : stdin;
    char line[4096];
    long lineno = 0;
    int k, rc;
    adaptid_real y[{U}_P], u[{U}_INPUTS + 1], x[{U}_N], th[{U}_Q];
    if (!f) {{
        fprintf(stderr, "{name}: cannot open %s\\n", argv[1]);
        return 2;
    }}
    rc = {name}_init();
    if (rc != ADAPTID_OK) {{
        fprintf(stderr, "{name}: init failed (%d)\\n", rc);
        return 2;
    }}
    printf("t");
    for (k = 0; k < {U}_N; ++k) printf(",x_hat%d", k + 1);
    for (k = 0; k < {U}_Q; ++k) printf(",%s", {name}_column_names[k]);
    printf("\\n");
    while (fgets(line, sizeof line, f)) {{
        double v[1 + {U}_INPUTS + {U}_P];
        char *s = line, *end;
        int got = 0;
        if (++lineno == 1) continue; /* the header */
        for (k = 0; k < 1 + {U}_INPUTS + {U}_P; ++k) {{
            v[k] = strtod(s, &end);
            if (end == s) break;
            got++;
            s = end;
            while (*s == ',' || *s == ' ' || *s == ';' || *s == '\\t') ++s;
        }}
        if (got != 1 + {U}_INPUTS + {U}_P) {{
            fprintf(stderr, "{name}: line %ld: expected %d numbers; skipped\\n", lineno, 1 + {U}_INPUTS + {U}_P);
            continue;
        }}
        for (k = 0; k < {U}_INPUTS; ++k) u[k] = (adaptid_real)v[1 + k];
        for (k = 0; k < {U}_P; ++k) y[k] = (adaptid_real)v[1 + {U}_INPUTS + k];
        rc = {name}_step(v[0], y, u, NULL);
        if (rc != ADAPTID_OK) {{
            fprintf(stderr, "{name}: line %ld: refused (code %d); the state is unchanged\\n", lineno, rc);
            continue;
        }}
        {name}_x_hat(x);
        {name}_estimates(th);
        printf("%.17g", v[0]);
        for (k = 0; k < {U}_N; ++k) printf(",%.17g", (double)x[k]);
        for (k = 0; k < {U}_Q; ++k) printf(",%.17g", (double)th[k]);
        printf("\\n");
    }}
    if (f != stdin) fclose(f);
    return 0;
}}
#endif
"""
    fixed = f"-DADAPTID_FIXED_N={n} -DADAPTID_FIXED_P={p} -DADAPTID_FIXED_M={m}"
    cmake = f"""# {name}: generated by `adaptid codegen`. cmake -S . -B build [-DADAPTID_FLOAT=ON] && cmake --build build
cmake_minimum_required(VERSION 3.15)
project({name} C)
option(ADAPTID_FLOAT "adaptid_real is float instead of double" OFF)
add_library({name} STATIC {name}.c adaptid.c)
target_include_directories({name} PUBLIC ${{CMAKE_CURRENT_SOURCE_DIR}})
target_compile_definitions({name} PUBLIC ADAPTID_FIXED_N={n} ADAPTID_FIXED_P={p} ADAPTID_FIXED_M={m})
set_target_properties({name} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
if(ADAPTID_FLOAT)
  target_compile_definitions({name} PUBLIC ADAPTID_FLOAT)
endif()
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options({name} PRIVATE -Wall -Wextra -Werror)
endif()
find_library(LIBM m)
if(LIBM)
  target_link_libraries({name} PUBLIC ${{LIBM}})
endif()
add_executable({name}_example main.c)
target_link_libraries({name}_example PRIVATE {name})
set_target_properties({name}_example PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF OUTPUT_NAME {name})
"""
    make = f"""# {name}: generated by `adaptid codegen`.
#   make            the PC example ./{name} (double)
#   make FLOAT=1    the same in float
# For a target, compile {name}.c and adaptid.c with these CFLAGS and your CPU's flags
# (for a Cortex-M4F: -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -DADAPTID_FLOAT).
CC ?= cc
CFLAGS ?= -O2
DEFS := {fixed}$(if $(FLOAT), -DADAPTID_FLOAT)
WARN := -std=c99 -Wall -Wextra -Werror -I.

{name}: main.c {name}.c {name}.h adaptid.c adaptid/adaptid.h samples.h
\t$(CC) $(CFLAGS) $(WARN) $(DEFS) -o $@ main.c {name}.c adaptid.c -lm

clean:
\trm -f {name}
"""
    readme = f"""# {name}

Generated by `adaptid codegen` from `{config.source}` ({source}): the adaptive observer of
adaptid for a model of {n} states (the first {p} measured), {inputs} measured input(s) and the
unknown entries {", ".join(names)}. C99, no allocation, no I/O in the observer.

- `{name}.h`, `{name}.c`: the configuration as static data, a static workspace of the exact
  size, and `{name}_init`, `_reset`, `_step`, `_x_hat`, `_estimates`.
- `adaptid/adaptid.h`, `adaptid.c`: the core, built for these sizes only (`{fixed}`).
- `main.c`: reads `t, u..., y...` from a CSV on a PC; with `-D{U}_TARGET` steps through
  `samples.h` (a placeholder excitation) on a target.

Build on a PC: `make` (or `make FLOAT=1`), or `cmake -S . -B build && cmake --build build`; then
`./{name} record.csv`. The samples must be at increasing times; the observer integrates between
them{" (no prefilter: y^_f = y)" if pre is None else ", the prefilter too"}, and holds its estimates across a gap longer
than {_num(h_max)} s (the integrator's stable step), as adaptid stream does. A refused sample (not finite, time not increasing, an estimate
that would diverge) returns a code and leaves the state unchanged.
"""
    files = {f"{name}.h": header, f"{name}.c": body, "samples.h": samples, "main.c": main,
             "CMakeLists.txt": cmake, "Makefile": make, "README.md": readme}
    for fname, text in files.items():
        (out / fname).write_text(text)
    return ["adaptid.c", "adaptid/adaptid.h", *files]


__all__ = ["NAME", "core_sources", "generate", "workspace_bytes"]
