/* Parity of the C core with the NumPy reference on shared test vectors.
 *
 * The vectors are written by tests/vectors/generate.py (the NumPy engine) into
 * a folder with an index.txt naming one file per case. Usage:
 *     test_vectors FOLDER
 * Exit 77 (skipped) when no folder is given. */
#include "adaptid/adaptid.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef adaptid_real real;

#ifdef ADAPTID_FLOAT
#define REL_TOL 2e-3
#else
#define REL_TOL 1e-12
#endif

/* sizes are read and printed as unsigned long: newlib, the C library of the embedded build, may lack %zu */
static int read_size(FILE *f, size_t *v) {
    unsigned long x;
    if (fscanf(f, "%lu", &x) != 1) return 0;
    *v = (size_t)x;
    return 1;
}

static int read_label(FILE *f, const char *want) {
    char buf[64];
    if (fscanf(f, "%63s", buf) != 1 || strcmp(buf, want) != 0) {
        fprintf(stderr, "expected section '%s', got '%s'\n", want, buf);
        return 0;
    }
    return 1;
}

static real *read_reals(FILE *f, const char *label, size_t count) {
    size_t i, declared;
    real *v;
    if (!read_label(f, label) || !read_size(f, &declared) || declared != count) {
        fprintf(stderr, "section '%s': expected %lu values\n", label, (unsigned long)count);
        return NULL;
    }
    v = (real *)malloc((count ? count : 1) * sizeof(real));
    for (i = 0; i < count; ++i) {
        double d;
        if (fscanf(f, "%lf", &d) != 1) {
            free(v);
            return NULL;
        }
        v[i] = (real)d;
    }
    return v;
}

static double *read_doubles(FILE *f, const char *label, size_t count) {
    size_t i, declared;
    double *v;
    if (!read_label(f, label) || !read_size(f, &declared) || declared != count) return NULL;
    v = (double *)malloc((count ? count : 1) * sizeof(double));
    for (i = 0; i < count; ++i)
        if (fscanf(f, "%lf", &v[i]) != 1) {
            free(v);
            return NULL;
        }
    return v;
}

static int *read_ints(FILE *f, const char *label, size_t count) {
    size_t i, declared;
    int *v;
    if (!read_label(f, label) || !read_size(f, &declared) || declared != count) return NULL;
    v = (int *)malloc((count ? count : 1) * sizeof(int));
    for (i = 0; i < count; ++i)
        if (fscanf(f, "%d", &v[i]) != 1) {
            free(v);
            return NULL;
        }
    return v;
}

static double rel_err(const real *a, const real *b, size_t count) {
    size_t i;
    double scale = 0, diff = 0;
    for (i = 0; i < count; ++i) {
        double s = fabs((double)b[i]), d = fabs((double)a[i] - (double)b[i]);
        scale = s > scale ? s : scale;
        diff = d > diff ? d : diff;
    }
    return diff / (scale > 0 ? scale : 1);
}

/* returns 0 on success */
static int run_case(const char *path, double *worst) {
    FILE *f = fopen(path, "r");
    int n, m, p, q, integ, u2, measured, proj, kind, rc = 1, ok;
    size_t N, kl, ws, done = 0;
    double kappa, tmax, eps, limit;
    adaptid_config c;
    adaptid_observer o;
    real *AH = NULL, *L = NULL, *Bb = NULL, *P = NULL, *G = NULL, *K = NULL, *x0 = NULL, *Pt = NULL, *Q = NULL;
    double *t = NULL;
    real *y = NULL, *yf = NULL, *u = NULL, *ex = NULL, *eth = NULL, *eerr = NULL, *efl = NULL;
    real *ox = NULL, *oth = NULL, *oerr = NULL;
    unsigned char *ofl = NULL;
    int *row = NULL, *col = NULL;
    void *work = NULL;
    char name[128];
    if (!f) {
        fprintf(stderr, "%s: cannot open\n", path);
        return 1;
    }
    ok = fscanf(f, "adaptid-vector 1 %127s", name) == 1 && read_label(f, "sizes") &&
         fscanf(f, "%d %d %d %d", &n, &m, &p, &q) == 4 && read_label(f, "modes") &&
         fscanf(f, "%d %d %d %d %d", &integ, &u2, &measured, &proj, &kind) == 5 && read_label(f, "scalars") &&
         fscanf(f, "%lf %lf %lf %lf", &kappa, &tmax, &eps, &limit) == 4 && read_label(f, "K_length") && read_size(f, &kl) &&
         read_label(f, "samples") && read_size(f, &N);
    if (!ok) {
        fprintf(stderr, "%s: bad header\n", path);
        fclose(f);
        return 1;
    }
    AH = read_reals(f, "A_H", (size_t)n * n);
    L = read_reals(f, "L", (size_t)n * p);
    Bb = read_reals(f, "B_bar", (size_t)n * m);
    P = read_reals(f, "P", (size_t)p * p);
    G = read_reals(f, "G_u2", (size_t)n * p);
    K = read_reals(f, "K", kl);
    row = read_ints(f, "row", (size_t)q);
    col = read_ints(f, "col", (size_t)q);
    x0 = read_reals(f, "x0_hat", (size_t)n);
    Pt = read_reals(f, "P_tilde", (size_t)n * n);
    Q = read_reals(f, "Q", (size_t)n * n);
    t = read_doubles(f, "t", N);
    y = read_reals(f, "y", N * p);
    yf = read_reals(f, "y_f", N * p);
    u = read_reals(f, "u", N * m);
    ex = read_reals(f, "x_hat", N * n);
    eth = read_reals(f, "theta", N * q);
    eerr = read_reals(f, "error", N * p);
    efl = read_reals(f, "flags", N);
    fclose(f);
    if (!AH || !L || !Bb || !P || !G || !K || !row || !col || !x0 || !Pt || !Q || !t || !y || !yf || !u || !ex || !eth ||
        !eerr || !efl) {
        fprintf(stderr, "%s: incomplete file\n", path);
        goto out;
    }
    memset(&c, 0, sizeof c);
    c.n = n;
    c.m = m;
    c.p = p;
    c.q = q;
    c.integrator = integ;
    c.u2 = u2;
    c.adaptation_measured = measured;
    c.projection = proj;
    c.gain_kind = kind;
    c.kappa = (real)kappa;
    c.theta_max = (real)tmax;
    c.epsilon = (real)eps;
    c.limit = (real)(limit < 3e38 ? limit : 0); /* a double limit beyond float's range means none */
    c.A_H = AH;
    c.L = L;
    c.B_bar = Bb;
    c.P = P;
    c.G_u2 = G;
    c.K = K;
    c.row = row;
    c.col = col;
    c.x0_hat = x0;
    c.P_tilde = Pt;
    c.Q = Q;
    ws = adaptid_workspace_size(&c);
    if (ws == 0) {
        fprintf(stderr, "%s: invalid configuration\n", path);
        goto out;
    }
    work = malloc(ws);
    ox = (real *)malloc(N * n * sizeof(real));
    oth = (real *)malloc(N * q * sizeof(real));
    oerr = (real *)malloc(N * p * sizeof(real));
    ofl = (unsigned char *)malloc(N);
    if (adaptid_init(&o, &c, work, ws) != ADAPTID_OK) {
        fprintf(stderr, "%s: init failed\n", path);
        goto out;
    }
    if (adaptid_run(&o, N, t, y, yf, u, ox, oth, oerr, ofl, &done) != ADAPTID_OK || done != N) {
        fprintf(stderr, "%s: run failed at sample %lu\n", path, (unsigned long)done);
        goto out;
    }
    {
        double ex_ = rel_err(ox, ex, N * n), et = rel_err(oth, eth, N * q), ee = rel_err(oerr, eerr, N * p);
        double e = ex_ > et ? ex_ : et;
        size_t k, flag_mismatch = 0;
        e = ee > e ? ee : e;
        for (k = 0; k < N; ++k) flag_mismatch += (unsigned)ofl[k] != (unsigned)efl[k];
        printf("%-40s n=%d m=%d p=%d q=%d N=%lu  max rel diff %.2e  flag mismatches %lu\n", name, n, m, p, q, (unsigned long)N, e,
               (unsigned long)flag_mismatch);
        *worst = e > *worst ? e : *worst;
#ifdef ADAPTID_FLOAT
        rc = e <= REL_TOL ? 0 : 1;
#else
        rc = (e <= REL_TOL && flag_mismatch == 0) ? 0 : 1;
#endif
    }
out:
    free(AH), free(L), free(Bb), free(P), free(G), free(K), free(x0), free(Pt), free(Q);
    free(t), free(y), free(yf), free(u), free(ex), free(eth), free(eerr), free(efl);
    free(ox), free(oth), free(oerr), free(ofl), free(row), free(col), free(work);
    return rc;
}

int main(int argc, char **argv) {
    char index[4096], line[512], path[4608];
    FILE *f;
    int failures = 0, cases = 0;
    double worst = 0;
    if (argc < 2 || argv[1][0] == '\0') {
        printf("test_vectors: no vector folder given (configure with -DADAPTID_VECTORS=...); skipped\n");
        return 77;
    }
    snprintf(index, sizeof index, "%s/index.txt", argv[1]);
    f = fopen(index, "r");
    if (!f) {
        fprintf(stderr, "test_vectors: cannot open %s (run tests/vectors/generate.py first)\n", index);
        return 1;
    }
    while (fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = 0;
        if (!line[0]) continue;
        snprintf(path, sizeof path, "%s/%s", argv[1], line);
        cases++;
        if (run_case(path, &worst) != 0) {
            fprintf(stderr, "FAILED: %s\n", line);
            failures++;
        }
    }
    fclose(f);
    printf("test_vectors: %d cases, %d failed, worst max rel diff %.2e (tolerance %.0e)\n", cases, failures, worst, REL_TOL);
    return failures || cases == 0 ? 1 : 0;
}
