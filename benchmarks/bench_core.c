/* The C core alone on the paper's full-state example (Sec. IV.1: n = 2, m = 1,
 * A_H = -10 I, P = I, Gamma_A = 40, Gamma_B = 1, RK4 with linear interpolation),
 * beside a plain C loop that hard-codes the same observer for n = 2 (no
 * generality, no checks): the floor a compiled loop reaches.
 *
 *     cc -O3 -std=c99 -I core/include benchmarks/bench_core.c core/src/adaptid.c -lm -o bench_core
 *     ./bench_core [N]
 *
 * Prints one line per variant: ns per sample and the final theta (both must agree). */
#define _POSIX_C_SOURCE 199309L
#include "adaptid/adaptid.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* the paper's observer written out by hand: x' = -10 x + (A^ + 10 I) y + B^ u; A^' = 40 e y^T, B^' = e u */
static void plain_deriv(const double *x, const double *th, const double *y, double u, double *dx, double *dth) {
    double e0 = y[0] - x[0], e1 = y[1] - x[1];
    dx[0] = -10 * x[0] + (th[0] + 10) * y[0] + th[1] * y[1] + th[2] * u;
    dx[1] = -10 * x[1] + th[3] * y[0] + (th[4] + 10) * y[1] + th[5] * u;
    dth[0] = 40 * e0 * y[0];
    dth[1] = 40 * e0 * y[1];
    dth[2] = e0 * u;
    dth[3] = 40 * e1 * y[0];
    dth[4] = 40 * e1 * y[1];
    dth[5] = e1 * u;
}

static void plain_run(size_t N, const double *t, const double *y, const double *u, double *xs, double *ths) {
    double x[2] = {0, 0}, th[6] = {0, 0, 0, 0, 0, 0};
    size_t k;
    int i;
    memcpy(xs, x, sizeof x);
    memcpy(ths, th, sizeof th);
    for (k = 1; k < N; ++k) {
        const double h = t[k] - t[k - 1], *ya = y + 2 * (k - 1), *yb = y + 2 * k;
        const double ym[2] = {0.5 * (ya[0] + yb[0]), 0.5 * (ya[1] + yb[1])}, um = 0.5 * (u[k - 1] + u[k]);
        double k1x[2], k2x[2], k3x[2], k4x[2], k1t[6], k2t[6], k3t[6], k4t[6], xt[2], tt[6];
        plain_deriv(x, th, ya, u[k - 1], k1x, k1t);
        for (i = 0; i < 2; ++i) xt[i] = x[i] + 0.5 * h * k1x[i];
        for (i = 0; i < 6; ++i) tt[i] = th[i] + 0.5 * h * k1t[i];
        plain_deriv(xt, tt, ym, um, k2x, k2t);
        for (i = 0; i < 2; ++i) xt[i] = x[i] + 0.5 * h * k2x[i];
        for (i = 0; i < 6; ++i) tt[i] = th[i] + 0.5 * h * k2t[i];
        plain_deriv(xt, tt, ym, um, k3x, k3t);
        for (i = 0; i < 2; ++i) xt[i] = x[i] + h * k3x[i];
        for (i = 0; i < 6; ++i) tt[i] = th[i] + h * k3t[i];
        plain_deriv(xt, tt, yb, u[k], k4x, k4t);
        for (i = 0; i < 2; ++i) x[i] += h / 6 * (k1x[i] + 2 * k2x[i] + 2 * k3x[i] + k4x[i]);
        for (i = 0; i < 6; ++i) th[i] += h / 6 * (k1t[i] + 2 * k2t[i] + 2 * k3t[i] + k4t[i]);
        memcpy(xs + 2 * k, x, sizeof x);
        memcpy(ths + 6 * k, th, sizeof th);
    }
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
    double best_core = 1e9, best_plain = 1e9, th_core, th_plain;
    int rep;
    for (k = 0; k < N; ++k) { /* the paper's noise-free states would do; any smooth signals time the same */
        t[k] = 0.02 * (double)k;
        y[2 * k] = sin(t[k]);
        y[2 * k + 1] = cos(t[k]);
        u[k] = sin(t[k]) + sin(5 * t[k]);
    }
    memset(&c, 0, sizeof c);
    c.n = 2, c.m = 1, c.p = 2, c.q = 6, c.A_H = A_H, c.L = L, c.B_bar = Bb, c.P = P, c.G_u2 = P, c.K = K;
    c.row = row, c.col = col, c.x0_hat = X0, c.P_tilde = P, c.Q = Q;
    if (adaptid_workspace_size(&c) > sizeof work || adaptid_init(&o, &c, work, sizeof work) != ADAPTID_OK) return 1;
    for (rep = 0; rep < 5; ++rep) {
        size_t done;
        double t0;
        adaptid_reset(&o);
        t0 = now();
        if (adaptid_run(&o, N, t, y, NULL, u, xs, th, er, fl, &done) != ADAPTID_OK) return 1;
        t0 = now() - t0;
        best_core = t0 < best_core ? t0 : best_core;
    }
    th_core = th[6 * (N - 1)];
    for (rep = 0; rep < 5; ++rep) {
        double t0 = now();
        plain_run(N, t, y, u, xs, th);
        t0 = now() - t0;
        best_plain = t0 < best_plain ? t0 : best_plain;
    }
    th_plain = th[6 * (N - 1)];
    printf("core %.2f ns/sample theta0 %.17g\n", best_core / (double)N * 1e9, th_core);
    printf("plain %.2f ns/sample theta0 %.17g\n", best_plain / (double)N * 1e9, th_plain);
    free(t), free(y), free(u), free(xs), free(th), free(er), free(fl);
    /* theta is read from T = T0 + theta, so it carries an absolute rounding of ulp(max|L|) */
    return fabs(th_core - th_plain) <= 1e-12 + 1e-9 * fabs(th_plain) ? 0 : 2;
}
