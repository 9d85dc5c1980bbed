/* A bounded fuzz run of the public API: random (often invalid) configurations,
 * samples with NaN, infinities, huge values and repeated times, random states,
 * copies. Every call must return one of the documented codes and never touch
 * memory it does not own (run under AddressSanitizer/UBSan by the sanitize build).
 *     fuzz_api [iterations] */
#include "adaptid/adaptid.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef adaptid_real real;

static unsigned long long rng_state = 88172645463325252ull;
static unsigned long long next_u64(void) { /* xorshift64 */
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return rng_state;
}
static int rnd(int lo, int hi) { return lo + (int)(next_u64() % (unsigned long long)(hi - lo + 1)); }
static double unif(void) { return (double)(next_u64() >> 11) / 9007199254740992.0; }

/* mostly ordinary numbers, sometimes the values that break things */
static real value(void) {
    switch (rnd(0, 19)) {
    case 0: return (real)NAN;
    case 1: return (real)INFINITY;
    case 2: return (real)-INFINITY;
    case 3: return (real)1e300;
    case 4: return (real)-1e300;
    case 5: return 0;
    case 6: return (real)1e-300;
    default: return (real)(4 * unif() - 2);
    }
}

static int known(int rc) { return rc <= 0 && rc >= -6; }

int main(int argc, char **argv) {
    long iters = argc > 1 ? atol(argv[1]) : 20000, it;
    long inits_ok = 0, steps = 0;
    for (it = 0; it < iters; ++it) {
        adaptid_config c;
        adaptid_observer o, o2;
        int n = rnd(1, 6), m = rnd(1, 3), p = rnd(1, n), r = p + m, maxq = p * r, q, k, i;
        real AH[36], L[36], Bb[18], P[36], G[36], K[81 * 81], x0[6], Pt[36], Q[36];
        int row[81], col[81];
        size_t ws;
        void *work, *work2;
        memset(&c, 0, sizeof c);
        /* sizes: sometimes out of range */
        c.n = rnd(0, 20) == 0 ? rnd(-2, 0) : n;
        c.m = m;
        c.p = rnd(0, 20) == 0 ? n + 1 : p;
        q = rnd(1, maxq);
        c.q = rnd(0, 30) == 0 ? maxq + 1 : q;
        c.integrator = rnd(0, 20) == 0 ? 7 : rnd(0, 2);
        c.u2 = rnd(0, 20) == 0 ? -1 : rnd(0, 2);
        c.adaptation_measured = rnd(0, 1);
        c.projection = rnd(0, 1);
        c.gain_kind = rnd(0, 20) == 0 ? 5 : rnd(0, 2);
        c.kappa = rnd(0, 3) ? (real)(5 * unif()) : value();
        c.theta_max = rnd(0, 3) ? (real)(3 * unif()) : value();
        c.epsilon = rnd(0, 3) ? (real)unif() : value();
        c.limit = rnd(0, 1) ? 0 : (real)(1e6 * unif());
        for (i = 0; i < n * n; ++i) AH[i] = rnd(0, 9) ? (real)((i % (n + 1) == 0 ? -5 : 0) + 0.3 * unif()) : value();
        for (i = 0; i < n * p; ++i) L[i] = rnd(0, 40) ? (real)(2 * unif() - 1) : value(), G[i] = rnd(0, 40) ? (real)unif() : value();
        for (i = 0; i < n * m; ++i) Bb[i] = rnd(0, 40) ? (real)(2 * unif() - 1) : value();
        for (i = 0; i < p * p; ++i) P[i] = (i % (p + 1) == 0) ? 1 : 0;
        for (i = 0; i < 81 * 81; ++i) K[i] = rnd(0, 200) ? (real)unif() : value();
        for (i = 0; i < n; ++i) x0[i] = rnd(0, 20) ? (real)unif() : value();
        for (i = 0; i < n * n; ++i) Pt[i] = (i % (n + 1) == 0) ? (real)0.1 : 0, Q[i] = (i % (n + 1) == 0) ? 1 : 0;
        /* unknowns: the first q entries of the p x r block (sometimes disordered or out of range) */
        for (k = 0; k < q; ++k) {
            int rr = k / r, cc = k % r;
            row[k] = rr;
            col[k] = cc < p ? cc : n + (cc - p);
        }
        if (rnd(0, 20) == 0) row[rnd(0, q - 1)] = rnd(-1, n + 1);
        if (rnd(0, 20) == 0) col[rnd(0, q - 1)] = rnd(-1, n + m + 1);
        c.A_H = AH, c.L = L, c.B_bar = Bb, c.P = P, c.G_u2 = G, c.K = K, c.row = row, c.col = col, c.x0_hat = x0;
        if (rnd(0, 1)) c.P_tilde = Pt, c.Q = Q;
        if (rnd(0, 30) == 0) c.K = NULL;
        ws = adaptid_workspace_size(&c);
        if (ws == 0) {
            static double w[64];
            if (adaptid_init(&o, &c, w, sizeof w) != ADAPTID_ERR_ARGUMENT) {
                fprintf(stderr, "iteration %ld: an invalid configuration was accepted\n", it);
                return 1;
            }
            continue;
        }
        work = malloc(ws);
        work2 = malloc(ws);
        {
            int rc = adaptid_init(&o, &c, work, ws - (rnd(0, 10) == 0 ? 1 : 0));
            if (!known(rc)) {
                fprintf(stderr, "iteration %ld: init returned %d\n", it, rc);
                return 1;
            }
            if (rc == ADAPTID_OK) {
                double t = 0, state[256], ts[32];
                real y[6], yf[6], u[3], th[81], ys[32 * 6], us[32 * 3], xs[32 * 6], ths[32 * 81], es[32 * 6];
                unsigned char fl[32];
                unsigned flags;
                size_t done;
                int s;
                inits_ok++;
                for (s = 0; s < 40; ++s) {
                    for (i = 0; i < p; ++i) y[i] = rnd(0, 9) ? (real)unif() : value(), yf[i] = rnd(0, 9) ? (real)unif() : value();
                    for (i = 0; i < m; ++i) u[i] = rnd(0, 9) ? (real)unif() : value();
                    t += rnd(0, 9) ? 0.01 : (rnd(0, 1) ? 0 : -0.01);
                    rc = adaptid_step(&o, t, y, rnd(0, 1) ? yf : NULL, u, &flags);
                    steps++;
                    if (!known(rc)) {
                        fprintf(stderr, "iteration %ld: step returned %d\n", it, rc);
                        return 1;
                    }
                }
                for (i = 0; i < 32; ++i) {
                    ts[i] = t + 0.01 * (double)(i + 1) * (rnd(0, 15) ? 1 : -1);
                    for (k = 0; k < p; ++k) ys[i * p + k] = rnd(0, 15) ? (real)unif() : value();
                    for (k = 0; k < m; ++k) us[i * m + k] = (real)unif();
                }
                rc = adaptid_run(&o, 32, ts, ys, NULL, us, xs, ths, es, fl, &done);
                if (!known(rc) || done > 32) {
                    fprintf(stderr, "iteration %ld: run returned %d, done %lu\n", it, rc, (unsigned long)done);
                    return 1;
                }
                adaptid_theta(&o, th);
                adaptid_get_state(&o, state);
                if (adaptid_state_size(&o) > 256) return 1;
                for (i = 0; i < (int)adaptid_state_size(&o); ++i)
                    if (rnd(0, 5) == 0) state[i] = (double)value();
                rc = adaptid_set_state(&o, state);
                if (!known(rc)) return 1;
                rc = adaptid_copy(&o2, work2, ws, &o);
                if (rc == ADAPTID_OK) {
                    rc = adaptid_step(&o2, t + 1, y, NULL, u, &flags);
                    if (!known(rc)) return 1;
                }
                adaptid_reset(&o);
            }
        }
        free(work);
        free(work2);
    }
    printf("fuzz_api: %ld iterations, %ld set up, %ld steps: all returned documented codes\n", iters, inits_ok, steps);
    return 0;
}
