/* Unit tests of the adaptid core that need no test vectors: return codes,
 * the paper's noise-free example, projection, copies and states. */
#include "adaptid/adaptid.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef adaptid_real real;

#ifdef ADAPTID_FLOAT
#define RECOVERY_TOL 2e-2
#else
#define RECOVERY_TOL 1e-3
#endif

static int failures = 0;
#define CHECK(cond)                                                           \
    do {                                                                      \
        if (!(cond)) {                                                        \
            if (failures < 20) fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
            failures++;                                                       \
        }                                                                     \
    } while (0)

/* The paper's Section IV.1: A_H = -10 I, Q = 20 I, P = I, Gamma_A = 40, Gamma_B = 1. */
static const real A_H[4] = {-10, 0, 0, -10};
static const real L_full[4] = {-10, 0, 0, -10}; /* L = A_H - A_bar, A_bar = 0 */
static const real B_bar[2] = {0, 0};
static const real P2[4] = {1, 0, 0, 1};
static const real G2[4] = {1, 0, 0, 1};
static const real K_diag[6] = {40, 40, 1, 40, 40, 1}; /* theta = A11 A12 B11 A21 A22 B21 */
static const int ROW[6] = {0, 0, 0, 1, 1, 1};
static const int COL[6] = {0, 1, 2, 0, 1, 2};
static const real X0[2] = {0, 0};
static const real Q20[4] = {20, 0, 0, 20};

static adaptid_config paper_config(void) {
    adaptid_config c;
    memset(&c, 0, sizeof c);
    c.n = 2;
    c.m = 1;
    c.p = 2;
    c.q = 6;
    c.integrator = ADAPTID_RK4;
    c.u2 = ADAPTID_U2_OFF;
    c.gain_kind = ADAPTID_GAIN_DIAGONAL;
    c.A_H = A_H;
    c.L = L_full;
    c.B_bar = B_bar;
    c.P = P2;
    c.G_u2 = G2;
    c.K = K_diag;
    c.row = ROW;
    c.col = COL;
    c.x0_hat = X0;
    c.P_tilde = P2;
    c.Q = Q20;
    return c;
}

static double work_a[4096], work_b[4096];

static void plant(double t, const double *x, double *dx) {
    double u = sin(t) + sin(5 * t);
    dx[0] = -1 * x[0] + 1 * x[1] + 1 * u;
    dx[1] = -4 * x[0] - 2 * x[1] + 2 * u;
}

/* x at t + h from x at t by 40 RK4 substeps */
static void plant_advance(double t, double h, double *x) {
    int s, i;
    double dt = h / 40, k1[2], k2[2], k3[2], k4[2], xt[2];
    for (s = 0; s < 40; ++s) {
        double ts = t + s * dt;
        plant(ts, x, k1);
        for (i = 0; i < 2; ++i) xt[i] = x[i] + 0.5 * dt * k1[i];
        plant(ts + 0.5 * dt, xt, k2);
        for (i = 0; i < 2; ++i) xt[i] = x[i] + 0.5 * dt * k2[i];
        plant(ts + 0.5 * dt, xt, k3);
        for (i = 0; i < 2; ++i) xt[i] = x[i] + dt * k3[i];
        plant(ts + dt, xt, k4);
        for (i = 0; i < 2; ++i) x[i] += dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
    }
}

static void test_codes(void) {
    adaptid_config c = paper_config();
    adaptid_observer o;
    size_t need = adaptid_workspace_size(&c);
    real y[2] = {1, 5}, u[1] = {0};
    unsigned fl;
    CHECK(need > 0 && need <= sizeof work_a);
    CHECK(adaptid_init(&o, &c, work_a, need - 1) == ADAPTID_ERR_WORKSPACE);
    CHECK(adaptid_init(&o, &c, (char *)work_a + 1, need) == ADAPTID_ERR_WORKSPACE);
    c.p = 3;
    CHECK(adaptid_workspace_size(&c) == 0);
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_ERR_ARGUMENT);
    c = paper_config();
    c.row = NULL;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_ERR_ARGUMENT);
    c = paper_config();
    {
        /* A_H not Hurwitz: no P > 0 solves the Lyapunov equation with the given one */
        static const real bad[4] = {1, 0, 0, -10};
        c.A_H = bad;
        CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_ERR_NOT_HURWITZ);
    }
    c = paper_config();
    {
        static const real notpd[4] = {20, 0, 0, -20};
        c.Q = notpd;
        CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_ERR_NOT_HURWITZ);
    }
    c = paper_config();
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_OK);
    CHECK(adaptid_step(&o, 0, y, NULL, u, &fl) == ADAPTID_OK);
    CHECK(adaptid_step(&o, 0, y, NULL, u, &fl) == ADAPTID_ERR_TIME);
    y[0] = NAN;
    CHECK(adaptid_step(&o, 0.02, y, NULL, u, &fl) == ADAPTID_ERR_NONFINITE_INPUT);
    y[0] = 1;
    u[0] = INFINITY;
    CHECK(adaptid_step(&o, 0.02, y, NULL, u, &fl) == ADAPTID_ERR_NONFINITE_INPUT);
    u[0] = 0;
    CHECK(adaptid_step(&o, 0.02, y, NULL, u, &fl) == ADAPTID_OK);
}

static void test_paper_noise_free(int integrator, double lo, double hi) {
    adaptid_config c = paper_config();
    adaptid_observer o;
    double x[2] = {1, 5}, t = 0;
    const double h = 0.02, truth[6] = {-1, 1, 1, -4, -2, 2};
    int k, i;
    double err = 0;
    real th[6];
    c.integrator = integrator;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_OK);
    for (k = 0; k <= 10000; ++k) {
        real y[2], u[1];
        t = k * h;
        y[0] = (real)x[0];
        y[1] = (real)x[1];
        u[0] = (real)(sin(t) + sin(5 * t));
        CHECK(adaptid_step(&o, t, y, NULL, u, NULL) == ADAPTID_OK);
        plant_advance(t, h, x);
    }
    adaptid_theta(&o, th);
    for (i = 0; i < 6; ++i) {
        double d = fabs((double)th[i] - truth[i]);
        err = d > err ? d : err;
    }
    if (!(err >= lo && err <= hi)) fprintf(stderr, "paper example, integrator %d: max error %g\n", integrator, err);
    CHECK(err >= lo && err <= hi);
}

static void test_projection_and_copy(void) {
    adaptid_config c = paper_config();
    adaptid_observer o, o2;
    double x[2] = {1, 5};
    const double h = 0.02;
    double state[32];
    real th[6], th2[6];
    int k;
    double r2max = 0;
    static const real K_fast[6] = {40, 40, 1, 40, 40, 1};
    c.projection = 1;
    c.theta_max = 2;
    c.epsilon = (real)0.5;
    c.K = K_fast;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_OK);
    for (k = 0; k <= 5000; ++k) {
        double t = k * h, r2 = 0;
        real y[2], u[1];
        unsigned fl;
        int i;
        y[0] = (real)x[0];
        y[1] = (real)x[1];
        u[0] = (real)(sin(t) + sin(5 * t));
        {
            int rc = adaptid_step(&o, t, y, NULL, u, &fl);
            if (rc != ADAPTID_OK && failures < 3) fprintf(stderr, "projection run: step %d rc %d\n", k, rc);
            CHECK(rc == ADAPTID_OK);
        }
        adaptid_theta(&o, th);
        for (i = 0; i < 6; ++i) r2 += (double)th[i] * th[i];
        r2max = r2 > r2max ? r2 : r2max;
        plant_advance(t, h, x);
        if (k == 2500) {
            CHECK(adaptid_copy(&o2, work_b, sizeof work_b, &o) == ADAPTID_OK);
            CHECK(adaptid_state_size(&o) == 2 + 2 + 6 + 4 + 1);
            adaptid_get_state(&o, state);
        }
        if (k > 2500) {
            CHECK(adaptid_step(&o2, t, y, NULL, u, &fl) == ADAPTID_OK);
        }
    }
    CHECK(r2max <= (4 + 0.5) * (1 + 1e-6));
    CHECK(r2max > 3.9); /* the bound was reached */
    adaptid_theta(&o, th);
    adaptid_theta(&o2, th2);
    CHECK(memcmp(th, th2, 6 * sizeof(real)) == 0);
    CHECK(memcmp(adaptid_x_hat(&o), adaptid_x_hat(&o2), 2 * sizeof(real)) == 0);
    CHECK(adaptid_set_state(&o2, state) == ADAPTID_OK);
    {
        double s2[32];
        adaptid_get_state(&o2, s2);
        CHECK(memcmp(state, s2, adaptid_state_size(&o) * sizeof(real)) == 0);
    }
}

static void test_divergence_is_caught(void) {
    adaptid_config c = paper_config();
    adaptid_observer o;
    static const real K_huge[6] = {1e30f, 1e30f, 1e30f, 1e30f, 1e30f, 1e30f};
    double t[50];
    real yy[100], uu[50], xs[100], ths[300];
    size_t done = 0;
    int rc, k;
    for (k = 0; k < 50; ++k) {
        t[k] = 0.02 * k;
        yy[2 * k] = 1;
        yy[2 * k + 1] = 5;
        uu[k] = 1;
    }
    c.K = K_huge;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_OK);
    rc = adaptid_run(&o, 50, t, yy, NULL, uu, xs, ths, NULL, NULL, &done);
    CHECK(rc == ADAPTID_ERR_NONFINITE_STATE);
    CHECK(done >= 1 && done < 50);
    adaptid_theta(&o, ths);
    for (k = 0; k < 6; ++k) CHECK(isfinite(ths[k])); /* the state before the failing step */
    for (k = 0; k < 2; ++k) CHECK(isfinite(adaptid_x_hat(&o)[k]));
}

/* A fault (a non-finite sample, a time that does not increase, a step whose estimate diverges past
 * the limit) returns its code and leaves the whole state as it was, bit for bit; the next good
 * sample carries on. Run on the PC and, by make test-embedded, on the Cortex-M4F. */
static void test_faults_keep_the_state(void) {
    adaptid_config c = paper_config();
    adaptid_observer o;
    double before[16], after[16], t = 0;
    real y[2] = {1, 5}, u[1] = {1}, bad[2];
    int k, code;
    c.limit = 1e3f;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_OK);
    CHECK(adaptid_state_size(&o) == 2 + 2 + 6 + 2 * 2 + 1);
    for (k = 0; k < 20; ++k, t += 0.02) CHECK(adaptid_step(&o, t, y, NULL, u, NULL) == ADAPTID_OK);
    for (code = 0; code < 5; ++code) {
        const real *yk = y, *uk = u;
        double tk = t;
        int want = ADAPTID_ERR_NONFINITE_INPUT;
        bad[0] = y[0], bad[1] = y[1];
        if (code == 0) bad[0] = (real)NAN, yk = bad;
        if (code == 1) bad[1] = (real)-INFINITY, yk = bad;
        if (code == 2) tk = NAN;
        if (code == 3) tk = t - 0.04, want = ADAPTID_ERR_TIME;
        if (code == 4) bad[0] = (real)1e30, yk = bad, want = ADAPTID_ERR_NONFINITE_STATE; /* x^ leaves |x| <= 1e3 */
        adaptid_get_state(&o, before);
        CHECK(adaptid_step(&o, tk, yk, NULL, uk, NULL) == want);
        adaptid_get_state(&o, after);
        CHECK(memcmp(before, after, sizeof(double) * adaptid_state_size(&o)) == 0);
    }
    CHECK(adaptid_step(&o, t, y, NULL, u, NULL) == ADAPTID_OK);
    adaptid_get_state(&o, after);
    CHECK(after[1] == t);
}

/* h_max: a step across a longer interval holds instead of integrating: x^ and theta kept, the
 * sample's y_f, s and u taken, the next interval starting there */
static void test_gap_is_held(void) {
    adaptid_config c = paper_config();
    adaptid_observer o;
    double before[16], after[16], t = 0;
    real y[2] = {1, 5}, u[1] = {1}, y2[2] = {2, -3}, u2[1] = {0.5f};
    unsigned fl = 0;
    int k;
    c.h_max = 1;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_OK);
    for (k = 0; k < 20; ++k, t += 0.02) CHECK(adaptid_step(&o, t, y, NULL, u, &fl) == ADAPTID_OK && fl != ADAPTID_FLAG_GAP);
    adaptid_get_state(&o, before);
    CHECK(adaptid_step(&o, t + 5, y2, NULL, u2, &fl) == ADAPTID_OK && fl == ADAPTID_FLAG_GAP);
    adaptid_get_state(&o, after);
    CHECK(after[0] == 1 && after[1] == t + 5);
    for (k = 2; k < 2 + 2 + 6; ++k) CHECK(after[k] == before[k]); /* x^ and theta kept */
    CHECK(after[10] == 2 && after[11] == -3 && after[12] == 2 && after[13] == -3 && after[14] == 0.5); /* y_f, s, u */
    CHECK(adaptid_step(&o, t + 5.02, y2, NULL, u2, &fl) == ADAPTID_OK && fl != ADAPTID_FLAG_GAP);
    adaptid_get_state(&o, after);
    CHECK(after[2] != before[2]); /* integrated again */
    c.h_max = (real)NAN;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_ERR_ARGUMENT);
}

/* time is double in either build: a run that starts after days of uptime keeps its steps */
static void test_long_uptime(void) {
    adaptid_config c = paper_config();
    adaptid_observer o;
    double t0 = 1e6, x[2] = {1, 5};
    int k;
    real th[6];
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_OK);
    for (k = 0; k <= 2000; ++k) {
        double t = t0 + 0.01 * k;
        real y[2] = {(real)x[0], (real)x[1]}, u[1] = {(real)(sin(0.01 * k) + sin(0.05 * k))};
        CHECK(adaptid_step(&o, t, y, NULL, u, NULL) == ADAPTID_OK);
    }
    adaptid_theta(&o, th);
    for (k = 0; k < 6; ++k) CHECK(isfinite(th[k]));
    {
        double st[16];
        adaptid_get_state(&o, st);
        CHECK(st[1] == t0 + 0.01 * 2000); /* the time survives the state exactly */
    }
}

/* init refuses what would make every later step wrong */
static void test_init_checks(void) {
    adaptid_config c = paper_config();
    adaptid_observer o;
    static real Lnan[4] = {-10, 0, 0, -10}, Kneg[6] = {40, 40, -1, 40, 40, 1};
    Lnan[1] = (real)NAN;
    c.L = Lnan;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_ERR_ARGUMENT);
    c = paper_config();
    c.kappa = (real)NAN;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_ERR_ARGUMENT);
    c = paper_config();
    c.K = Kneg;
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_ERR_ARGUMENT);
    c = paper_config();
    c.limit = (real)INFINITY; /* treated as "no limit": infinities still count as divergence */
    CHECK(adaptid_init(&o, &c, work_a, sizeof work_a) == ADAPTID_OK);
}

int main(void) {
    test_codes();
    test_long_uptime();
    test_init_checks();
    test_paper_noise_free(ADAPTID_RK4, 0.0, RECOVERY_TOL);
    test_paper_noise_free(ADAPTID_EULER, 0.05, 0.5); /* NOTES §2: Euler's bias */
    test_projection_and_copy();
    test_divergence_is_caught();
    test_faults_keep_the_state();
    test_gap_is_held();
    if (failures) {
        fprintf(stderr, "%d check(s) failed\n", failures);
        return 1;
    }
    printf("test_unit: all checks passed\n");
    return 0;
}
