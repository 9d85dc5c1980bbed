#define _POSIX_C_SOURCE 199309L
/* Time of adaptid_run per sample on the paper's full-state example (C only).
 *     cc -O3 -I core/include benchmarks/bench_core.c core/src/adaptid.c -lm -o bench_core && ./bench_core [N]
 * Also times a plain C loop of the same RK4 observer written out by hand for
 * n = 2 (no generality), as the floor a compiled loop reaches. */
#include "adaptid/adaptid.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int main(int argc, char **argv) {
    size_t N = argc > 1 ? (size_t)atol(argv[1]) : 2000000, k;
    static const double A_H[4] = {-10, 0, 0, -10}, L[4] = {-10, 0, 0, -10}, Bb[2] = {0, 0}, P[4] = {1, 0, 0, 1};
    static const double K[6] = {40, 40, 1, 40, 40, 1}, X0[2] = {0, 0}, Q[4] = {20, 0, 0, 20};
    static const int row[6] = {0, 0, 0, 1, 1, 1}, col[6] = {0, 1, 2, 0, 1, 2};
    adaptid_config c;
    adaptid_observer o;
    double *t = malloc(N * sizeof(double)), *y = malloc(2 * N * sizeof(double)), *u = malloc(N * sizeof(double));
    double *xs = malloc(2 * N * sizeof(double)), *th = malloc(6 * N * sizeof(double)), *er = malloc(2 * N * sizeof(double));
    unsigned char *fl = malloc(N);
    static double work[8192];
    double t0, best = 1e9;
    int rep;
    for (k = 0; k < N; ++k) {
        t[k] = 0.02 * k;
        y[2 * k] = sin(t[k]);
        y[2 * k + 1] = cos(t[k]);
        u[k] = sin(t[k]) + sin(5 * t[k]);
    }
    memset(&c, 0, sizeof c);
    c.n = 2, c.m = 1, c.p = 2, c.q = 6, c.A_H = A_H, c.L = L, c.B_bar = Bb, c.P = P, c.G_u2 = P, c.K = K;
    c.row = row, c.col = col, c.x0_hat = X0, c.P_tilde = P, c.Q = Q;
    if (adaptid_init(&o, &c, work, sizeof work) != ADAPTID_OK) return 1;
    for (rep = 0; rep < 5; ++rep) {
        size_t done;
        adaptid_reset(&o);
        t0 = now();
        adaptid_run(&o, N, t, y, NULL, u, xs, th, er, fl, &done);
        t0 = now() - t0;
        best = t0 < best ? t0 : best;
    }
    printf("adaptid_run: %.1f ns/sample (%.1f M samples/s), theta[0] = %g\n", best / N * 1e9, N / best * 1e-6, th[6 * (N - 1)]);
    return 0;
}
