/*
 * adaptid core: see include/adaptid/adaptid.h for the equations and the API.
 *
 * Internally the estimates are kept as the dense n x r matrix (r = p + m)
 *
 *     T = [A^_0 - L | B_bar + B^_0],      so that  x^' = A_H x^ + T [y^_f; u] - u2,
 *
 * whose rows >= p never change (no unknowns there, Assumption 3.1) and whose
 * known entries in the first p rows stay at their initial values because the
 * gain is zero there. theta (the deviation of the unknown entries) is read
 * from T at the unknown positions. Every loop is then a short dense loop over
 * contiguous memory. The NumPy reference (src/adaptid/engine.py) computes the
 * same right-hand side (derivative), projection (projection), steps
 * (step_rk4, step_euler) and guard (clip_to_set).
 */
#include "adaptid/adaptid.h"

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef adaptid_real real;

#ifdef ADAPTID_FLOAT
#define R(x) x##f
#define SQRT sqrtf
#define FABS fabsf
#define REAL_MAX FLT_MAX
#else
#define R(x) x
#define SQRT sqrt
#define FABS fabs
#define REAL_MAX DBL_MAX
#endif

#if defined(ADAPTID_SMALL_CODE) /* code size first (a small flash): the compiler decides what to inline but dot */
#define RESTRICT
#define KERNEL_INLINE static
#if defined(__GNUC__) || defined(__clang__)
#define DOT_INLINE static inline __attribute__((always_inline))
#endif
#elif defined(__GNUC__) || defined(__clang__)
#define RESTRICT __restrict__
#define KERNEL_INLINE static inline __attribute__((always_inline))
#else
#define RESTRICT
#define KERNEL_INLINE static inline
#endif
#ifndef DOT_INLINE
#define DOT_INLINE KERNEL_INLINE
#endif

/* Dot product with four partial sums: the short dependency chains let the loop run at
 * the machine's throughput instead of its add latency (long rows, n >= 8). */
DOT_INLINE real dot(const real *RESTRICT a, const real *RESTRICT b, const int len) {
    real s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    const int len4 = len - len % 4;
    int j = 0;
    for (; j < len4; j += 4) {
        s0 += a[j] * b[j];
        s1 += a[j + 1] * b[j + 1];
        s2 += a[j + 2] * b[j + 2];
        s3 += a[j + 3] * b[j + 3];
    }
    for (; j < len; ++j) s0 += a[j] * b[j];
    return (s0 + s1) + (s2 + s3);
}

/* Private header at the start of the workspace: pointers into the rest. */
typedef struct {
    /* constants */
    real *A_H;  /* n x n */
    real *ahd;  /* n: the diagonal of A_H, used when A_H is diagonal (ah_diag) */
    int ah_diag; /* A_H has no off-diagonal entry (A_H = -a I, the usual design): x^' skips the n x n product */
    real *G;    /* n x p: P~^-1 C^T */
    real *P;    /* p x p */
    real *T0;   /* n x r: T at theta = 0 */
    real *Kd;   /* p x r: diagonal gain per entry (0 at known entries), GAIN_DIAGONAL */
    real *Kb;   /* p x r x r: per-row gain blocks (GAIN_ROW_BLOCKS), or q x q (GAIN_DENSE) */
    real *x0;   /* n */
    int *row, *reg; /* q: row of T and column of T of each unknown */
    /* state */
    real *x, *T; /* n; n x r */
    real *sig;   /* 2r: [y^_f; u; s; u] of the last sample */
    double *tprev;
    real *started;
    /* scratch */
    real *kx, *kT;        /* 4 n; 2 p r: RK4 stages (theta: sum and current stage) */
    real *xt, *Tt;        /* n; n x r */
    real *mid, *pack;     /* 2r; 2 x 2r */
    real *e, *Pe, *gq, *dq; /* p; p; q; q */
    real *dev, *Kdev;     /* p x r */
    real *xsave, *Tsave;  /* n; p x r */
    real *chk;            /* n x n (init only) */
} ws_t;

#define ALIGN_UP(s) (((s) + 15u) & ~(size_t)15u)

static int config_valid(const adaptid_config *c) {
    int k;
    if (!c || c->n < 1 || c->m < 1 || c->p < 1 || c->p > c->n || c->q < 1) return 0;
    if (c->q > c->p * (c->p + c->m)) return 0;
    if (c->integrator != ADAPTID_RK4 && c->integrator != ADAPTID_EULER && c->integrator != ADAPTID_RK4_ZOH) return 0;
    if (c->u2 < ADAPTID_U2_OFF || c->u2 > ADAPTID_U2_ADAPTIVE) return 0;
    if (c->gain_kind < ADAPTID_GAIN_DIAGONAL || c->gain_kind > ADAPTID_GAIN_DENSE) return 0;
    if (!c->A_H || !c->L || !c->B_bar || !c->P || !c->G_u2 || !c->K || !c->row || !c->col || !c->x0_hat) return 0;
    if ((c->P_tilde == NULL) != (c->Q == NULL)) return 0;
    if (c->projection && !(c->theta_max > 0 && c->epsilon > 0)) return 0;
    for (k = 0; k < c->q; ++k) {
        int col = c->col[k];
        if (c->row[k] < 0 || c->row[k] >= c->p) return 0;
        if (k > 0 && (c->row[k] < c->row[k - 1] || (c->row[k] == c->row[k - 1] && col <= c->col[k - 1]))) return 0;
        if (!((col >= 0 && col < c->p) || (col >= c->n && col < c->n + c->m))) return 0;
    }
    return 1;
}

static size_t block_length(const adaptid_config *c) {
    size_t r = (size_t)(c->p + c->m);
    if (c->gain_kind == ADAPTID_GAIN_ROW_BLOCKS) return (size_t)c->p * r * r;
    if (c->gain_kind == ADAPTID_GAIN_DENSE) return (size_t)c->q * (size_t)c->q;
    return 0;
}

/* Length of cfg->K as given by the caller. */
static size_t given_gain_length(const adaptid_config *c) {
    size_t total = 0, run = 0;
    int k;
    if (c->gain_kind == ADAPTID_GAIN_DIAGONAL) return (size_t)c->q;
    if (c->gain_kind == ADAPTID_GAIN_DENSE) return (size_t)c->q * (size_t)c->q;
    for (k = 0; k < c->q; ++k) { /* row blocks: sum of q_i^2 */
        run++;
        if (k == c->q - 1 || c->row[k + 1] != c->row[k]) {
            total += run * run;
            run = 0;
        }
    }
    return total;
}

/* Byte layout of the workspace; fills w with pointers when base != NULL. */
static size_t layout(int n, int m, int p, int q, size_t kb, unsigned char *base, ws_t *w) {
    size_t off = ALIGN_UP(sizeof(ws_t));
    const size_t N = (size_t)n, Pn = (size_t)p, Qn = (size_t)q, r = (size_t)(p + m);
#define TAKE(type, field, count)                                       \
    do {                                                               \
        if (base) w->field = (type *)(void *)(base + off);             \
        off = ALIGN_UP(off + (size_t)(count) * sizeof(type));          \
    } while (0)
    TAKE(real, A_H, N * N);
    TAKE(real, ahd, N);
    TAKE(real, G, N * Pn);
    TAKE(real, P, Pn * Pn);
    TAKE(real, T0, N * r);
    TAKE(real, Kd, Pn * r);
    TAKE(real, Kb, kb);
    TAKE(real, x0, N);
    TAKE(int, row, Qn);
    TAKE(int, reg, Qn);
    TAKE(real, x, N);
    TAKE(real, T, N * r);
    TAKE(real, sig, 2 * r);
    TAKE(double, tprev, 1);
    TAKE(real, started, 1);
    TAKE(real, kx, 4 * N);
    TAKE(real, kT, 2 * Pn * r);
    TAKE(real, xt, N);
    TAKE(real, Tt, N * r);
    TAKE(real, mid, 2 * r);
    TAKE(real, pack, 4 * r);
    TAKE(real, e, Pn);
    TAKE(real, Pe, Pn);
    TAKE(real, gq, Qn);
    TAKE(real, dq, Qn);
    TAKE(real, dev, Pn * r);
    TAKE(real, Kdev, Pn * r);
    TAKE(real, xsave, N);
    TAKE(real, Tsave, Pn * r);
    TAKE(real, chk, N * N);
#undef TAKE
    return off;
}

size_t adaptid_workspace_size(const adaptid_config *cfg) {
    if (!config_valid(cfg)) return 0;
    return layout(cfg->n, cfg->m, cfg->p, cfg->q, block_length(cfg), NULL, NULL);
}

static ws_t *W(const adaptid_observer *obs) { return (ws_t *)(void *)obs->work; }
static int kernel_for(int n, int p, int m);

/* Cholesky of the symmetric part of S (n x n) in place; 0 if not positive definite. */
static int cholesky_pd(real *S, int n) {
    int i, j, k;
    for (j = 0; j < n; ++j) {
        real d = S[j * n + j];
        for (k = 0; k < j; ++k) d -= S[j * n + k] * S[j * n + k];
        if (!(d > 0)) return 0;
        d = SQRT(d);
        S[j * n + j] = d;
        for (i = j + 1; i < n; ++i) {
            real s = R(0.5) * (S[i * n + j] + S[j * n + i]);
            for (k = 0; k < j; ++k) s -= S[i * n + k] * S[j * n + k];
            S[i * n + j] = s / d;
        }
    }
    return 1;
}

/* Theorem 2.6: A_H is Hurwitz iff some P = P^T > 0 solves P A_H + A_H^T P = -Q for a Q = Q^T > 0.
 * Checks symmetry, definiteness (Cholesky) and the residual of the Lyapunov equation. */
static int certifies_hurwitz(const real *A, const real *Pt, const real *Q, int n, real *scratch) {
    int i, j, k;
    real scale = 0, normA = 0, normQ = 0, resid = 0;
#ifdef ADAPTID_FLOAT
    const real tol = R(1e-4);
#else
    const real tol = R(1e-8);
#endif
    for (i = 0; i < n * n; ++i) {
        if (!isfinite(A[i]) || !isfinite(Pt[i]) || !isfinite(Q[i])) return 0;
        scale = FABS(Pt[i]) > scale ? FABS(Pt[i]) : scale;
        normA = FABS(A[i]) > normA ? FABS(A[i]) : normA;
        normQ = FABS(Q[i]) > normQ ? FABS(Q[i]) : normQ;
    }
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j)
            if (FABS(Pt[i * n + j] - Pt[j * n + i]) > tol * scale || FABS(Q[i * n + j] - Q[j * n + i]) > tol * normQ)
                return 0;
    memcpy(scratch, Pt, (size_t)n * (size_t)n * sizeof(real));
    if (!cholesky_pd(scratch, n)) return 0;
    memcpy(scratch, Q, (size_t)n * (size_t)n * sizeof(real));
    if (!cholesky_pd(scratch, n)) return 0;
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j) {
            real s = Q[i * n + j];
            for (k = 0; k < n; ++k) s += Pt[i * n + k] * A[k * n + j] + A[k * n + i] * Pt[k * n + j];
            resid = FABS(s) > resid ? FABS(s) : resid;
        }
    return resid <= tol * ((real)n * scale * normA + normQ);
}

static int finite_array(const real *v, size_t count) {
    size_t i;
    for (i = 0; i < count; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* K symmetric positive definite: positive diagonal, or a Cholesky of each block / of the whole */
static int gain_positive_definite(const adaptid_config *c, const ws_t *w) {
    int k;
    if (c->gain_kind == ADAPTID_GAIN_DIAGONAL) {
        for (k = 0; k < c->q; ++k)
            if (!(c->K[k] > 0)) return 0;
        return 1;
    }
    if (c->gain_kind == ADAPTID_GAIN_DENSE) {
        if ((size_t)c->q * (size_t)c->q > (size_t)c->n * (size_t)c->n) {
            /* no scratch of q x q: check the diagonal only (the caller's design makes K) */
            for (k = 0; k < c->q; ++k)
                if (!(c->K[k * c->q + k] > 0)) return 0;
            return 1;
        }
        memcpy(w->chk, c->K, (size_t)c->q * c->q * sizeof(real));
        return cholesky_pd(w->chk, c->q);
    }
    {
        int off = 0, a = 0;
        while (a < c->q) {
            int b = a, qi, i;
            while (b < c->q && c->row[b] == c->row[a]) ++b;
            qi = b - a;
            for (i = 0; i < qi; ++i)
                if (!(c->K[off + i * qi + i] > 0)) return 0;
            off += qi * qi;
            a = b;
        }
        return 1;
    }
}

int adaptid_init(adaptid_observer *obs, const adaptid_config *cfg, void *work, size_t work_size) {
    ws_t w;
    size_t need, kb;
    int n, m, p, q, r, i, j, k;
    if (!obs || !work || !config_valid(cfg) || kernel_for(cfg->n, cfg->p, cfg->m) < 0) return ADAPTID_ERR_ARGUMENT;
    if (((size_t)work) % sizeof(double) != 0) return ADAPTID_ERR_WORKSPACE;
    n = cfg->n;
    m = cfg->m;
    p = cfg->p;
    q = cfg->q;
    r = p + m;
    kb = block_length(cfg);
    need = layout(n, m, p, q, kb, NULL, NULL);
    if (work_size < need) return ADAPTID_ERR_WORKSPACE;
    if (!finite_array(cfg->K, given_gain_length(cfg)) || !finite_array(cfg->A_H, (size_t)n * n) ||
        !finite_array(cfg->L, (size_t)n * p) || !finite_array(cfg->B_bar, (size_t)n * m) ||
        !finite_array(cfg->P, (size_t)p * p) || !finite_array(cfg->G_u2, (size_t)n * p) ||
        !finite_array(cfg->x0_hat, (size_t)n) || !isfinite(cfg->kappa) || cfg->kappa < 0 || !isfinite(cfg->h_max) ||
        (cfg->projection && (!isfinite(cfg->theta_max) || !isfinite(cfg->epsilon))))
        return ADAPTID_ERR_ARGUMENT;
    memset(work, 0, need);
    memset(&w, 0, sizeof(ws_t));
    layout(n, m, p, q, kb, (unsigned char *)work, &w);
    memcpy(w.A_H, cfg->A_H, (size_t)n * n * sizeof(real));
    w.ah_diag = 1;
    for (i = 0; i < n; ++i) {
        w.ahd[i] = cfg->A_H[i * n + i];
        for (j = 0; j < n; ++j)
            if (j != i && cfg->A_H[i * n + j] != 0) w.ah_diag = 0;
    }
    memcpy(work, &w, sizeof(ws_t)); /* the header: pointers and flags, all set */
    memcpy(w.G, cfg->G_u2, (size_t)n * p * sizeof(real));
    memcpy(w.P, cfg->P, (size_t)p * p * sizeof(real));
    memcpy(w.x0, cfg->x0_hat, (size_t)n * sizeof(real));
    for (i = 0; i < n; ++i) { /* T0 = [-L | B_bar] */
        for (j = 0; j < p; ++j) w.T0[i * r + j] = -cfg->L[i * p + j];
        for (j = 0; j < m; ++j) w.T0[i * r + p + j] = cfg->B_bar[i * m + j];
    }
    /* rows >= p of T never change; the RK4 stage copy Tt keeps them from here on */
    memcpy(w.Tt, w.T0, (size_t)n * r * sizeof(real));
    for (k = 0; k < q; ++k) {
        int c = cfg->col[k];
        w.row[k] = cfg->row[k];
        w.reg[k] = c < n ? c : p + (c - n);
    }
    if (cfg->gain_kind == ADAPTID_GAIN_DIAGONAL) {
        for (k = 0; k < q; ++k) w.Kd[w.row[k] * r + w.reg[k]] = cfg->K[k];
    } else if (cfg->gain_kind == ADAPTID_GAIN_ROW_BLOCKS) {
        /* compact q_i x q_i blocks -> dense r x r blocks with zeros at known entries */
        int a = 0, off = 0;
        while (a < q) {
            int b = a, rw = w.row[a], qi, ii, jj;
            while (b < q && w.row[b] == rw) ++b;
            qi = b - a;
            for (ii = 0; ii < qi; ++ii)
                for (jj = 0; jj < qi; ++jj)
                    w.Kb[((size_t)rw * r + w.reg[a + ii]) * r + w.reg[a + jj]] = cfg->K[off + ii * qi + jj];
            off += qi * qi;
            a = b;
        }
    } else {
        memcpy(w.Kb, cfg->K, (size_t)q * q * sizeof(real));
    }
    if (cfg->P_tilde && !certifies_hurwitz(cfg->A_H, cfg->P_tilde, cfg->Q, n, w.chk)) return ADAPTID_ERR_NOT_HURWITZ;
    if (!gain_positive_definite(cfg, &w)) return ADAPTID_ERR_ARGUMENT;
    obs->normL2 = 0; /* ||rows >= p of -L||^2: the constant part of ||A^_0 - L||_F^2 */
    for (i = p; i < n; ++i)
        for (j = 0; j < p; ++j) obs->normL2 += w.T0[i * r + j] * w.T0[i * r + j];
    obs->n = n;
    obs->m = m;
    obs->p = p;
    obs->q = q;
    obs->integrator = cfg->integrator;
    obs->u2 = cfg->u2;
    obs->measured = cfg->adaptation_measured ? 1 : 0;
    obs->projection = cfg->projection ? 1 : 0;
    obs->gain_kind = cfg->gain_kind;
    obs->kappa = cfg->kappa;
    obs->theta_max2 = cfg->theta_max * cfg->theta_max;
    obs->epsilon = cfg->epsilon;
    obs->limit = (cfg->limit > 0 && cfg->limit < REAL_MAX) ? cfg->limit : REAL_MAX;
    obs->h_max = cfg->h_max > 0 ? cfg->h_max : REAL_MAX;
    obs->gain_len = kb;
    obs->kernel = kernel_for(n, p, m);
    obs->work = (unsigned char *)work;
    obs->work_size = need;
    adaptid_reset(obs);
    return ADAPTID_OK;
}

void adaptid_reset(adaptid_observer *obs) {
    ws_t *w = W(obs);
    const size_t r = (size_t)(obs->p + obs->m);
    memcpy(w->x, w->x0, (size_t)obs->n * sizeof(real));
    memcpy(w->T, w->T0, (size_t)obs->n * r * sizeof(real));
    w->tprev[0] = 0;
    w->started[0] = 0;
}

/* out (p x r) = K applied to the gradient-shaped matrix in (p x r), zero at known entries. */
static void apply_gain(const adaptid_observer *o, ws_t *w, const real *RESTRICT in, real *RESTRICT out) {
    const int p = o->p, r = o->p + o->m, q = o->q;
    int i, j, k;
    if (o->gain_kind == ADAPTID_GAIN_DIAGONAL) {
        const real *RESTRICT Kd = w->Kd;
        for (i = 0; i < p * r; ++i) out[i] = Kd[i] * in[i];
    } else if (o->gain_kind == ADAPTID_GAIN_ROW_BLOCKS) {
        for (i = 0; i < p; ++i) {
            const real *RESTRICT Kb = w->Kb + (size_t)i * r * r;
            const real *RESTRICT g = in + i * r;
            real *RESTRICT d = out + i * r;
            for (j = 0; j < r; ++j) d[j] = dot(Kb + j * r, g, r);
        }
    } else {
        real *RESTRICT gq = w->gq, *RESTRICT dq = w->dq;
        for (k = 0; k < q; ++k) gq[k] = in[w->row[k] * r + w->reg[k]];
        for (i = 0; i < q; ++i) dq[i] = dot(w->Kb + (size_t)i * q, gq, q);
        memset(out, 0, (size_t)p * r * sizeof(real));
        for (k = 0; k < q; ++k) out[w->row[k] * r + w->reg[k]] = dq[k];
    }
}

/* Right-hand side of Eq. (17)/(2) and Eq. (21)/(4); returns 1 when the projection is active.
 * T: n x r estimates; sig = [y^_f; u; s; u] (2r); dT: p x r (the rows that move). */
KERNEL_INLINE int derivative(const adaptid_observer *o, ws_t *w, const int n, const int p, const int m,
                             const real *RESTRICT x, const real *RESTRICT T, const real *RESTRICT sig, real *RESTRICT dx,
                             real *RESTRICT dT) {
    const int r = p + m;
    const real *RESTRICT phif = sig, *RESTRICT phia = sig + r;
    const real *RESTRICT A = w->A_H;
    real *RESTRICT e = w->e, *RESTRICT Pe = w->Pe;
    int i, j, active = 0;

    for (i = 0; i < p; ++i) e[i] = phia[i] - x[i]; /* NOTES §1: measurement minus estimate */
    /* x^' = A_H x^ + [A^_0 - L | B^] [y^_f; u] */
    if (w->ah_diag)
        for (i = 0; i < n; ++i) dx[i] = w->ahd[i] * x[i] + dot(T + i * r, phif, r);
    else
        for (i = 0; i < n; ++i) dx[i] = dot(A + i * n, x, n) + dot(T + i * r, phif, r);
    if (o->u2 != ADAPTID_U2_OFF) { /* -u2 = +kappa_eff P~^-1 C^T e */
        real kap = o->kappa;
        if (o->u2 == ADAPTID_U2_ADAPTIVE) { /* sigma~* = sigma_bar_P~ (||A^_0 - L||_F + 2) */
            real nrm = o->normL2;
            for (i = 0; i < p; ++i) nrm += dot(T + i * r, T + i * r, p);
            kap = o->kappa * (SQRT(nrm) + R(2.0));
        }
        for (i = 0; i < n; ++i) dx[i] += kap * dot(w->G + i * p, e, p);
    }
    /* Eq. (4)/(21): dT = K (P e phi^T) at the unknown entries */
    for (i = 0; i < p; ++i) Pe[i] = dot(w->P + i * p, e, p);
    if (o->gain_kind == ADAPTID_GAIN_DIAGONAL) {
        const real *RESTRICT Kd = w->Kd;
        for (i = 0; i < p; ++i) {
            const real pe = Pe[i];
            for (j = 0; j < r; ++j) dT[i * r + j] = Kd[i * r + j] * (pe * phia[j]);
        }
    } else {
        real *RESTRICT g = w->Kdev; /* scratch: the gradient, p x r */
        for (i = 0; i < p; ++i)
            for (j = 0; j < r; ++j) g[i * r + j] = Pe[i] * phia[j];
        apply_gain(o, w, g, dT);
    }
    if (o->projection) { /* Definition 3.9 in the metric of K, on theta = T - T0 */
        real *RESTRICT dev = w->dev;
        real tt = 0, G, c = 0;
        const int pr = p * r;
        for (i = 0; i < pr; ++i) dev[i] = T[i] - w->T0[i];
        tt = dot(dev, dev, pr);
        G = (tt - o->theta_max2) / o->epsilon;
        if (G >= 0) {
            c = dot(dev, dT, pr);
            if (c > 0) {
                real tKt, f;
                apply_gain(o, w, dev, w->Kdev);
                tKt = dot(dev, w->Kdev, pr);
                f = c * (G < 1 ? G : R(1.0)) / tKt; /* the cap: see engine.projection */
                for (i = 0; i < pr; ++i) dT[i] -= w->Kdev[i] * f;
                active = 1;
            }
        }
    }
    return active;
}

/* Classical RK4 over one interval of length h; a, b = signals [y^_f; u; s; u] at its ends,
 * linear in between; with zoh, u stays at its value in a over the interval. */
KERNEL_INLINE int step_rk4(const adaptid_observer *o, ws_t *w, const int n, const int p, const int m, real h,
                           const real *a, const real *b, const int zoh) {
    const int pr = p * (p + m), r = p + m, s2 = 2 * r;
    real *RESTRICT x = w->x, *RESTRICT T = w->T, *RESTRICT xt = w->xt, *RESTRICT Tt = w->Tt, *RESTRICT mid = w->mid;
    real *k1x = w->kx, *k2x = w->kx + n, *k3x = w->kx + 2 * n, *k4x = w->kx + 3 * n;
    /* theta's stages share two buffers (a small working set for large q): acc gathers
     * k1 + 2 k2 + 2 k3 in the order of the classical formula, kT holds the current stage */
    real *RESTRICT acc = w->kT, *RESTRICT kT = w->kT + pr;
    const real hh = R(0.5) * h, h6 = h / R(6.0);
    int i, act;
    for (i = 0; i < s2; ++i) mid[i] = R(0.5) * (a[i] + b[i]);
    if (zoh) {
        real *bh = w->pack; /* b with a's input */
        for (i = 0; i < s2; ++i) bh[i] = b[i];
        for (i = 0; i < m; ++i) {
            mid[p + i] = a[p + i];
            mid[r + p + i] = a[r + p + i];
            bh[p + i] = a[p + i];
            bh[r + p + i] = a[r + p + i];
        }
        b = bh;
    }
    act = derivative(o, w, n, p, m, x, T, a, k1x, acc);
    for (i = 0; i < n; ++i) xt[i] = x[i] + hh * k1x[i];
    for (i = 0; i < pr; ++i) Tt[i] = T[i] + hh * acc[i];
    act |= derivative(o, w, n, p, m, xt, Tt, mid, k2x, kT);
    for (i = 0; i < n; ++i) xt[i] = x[i] + hh * k2x[i];
    for (i = 0; i < pr; ++i) {
        acc[i] = acc[i] + R(2.0) * kT[i];
        Tt[i] = T[i] + hh * kT[i];
    }
    act |= derivative(o, w, n, p, m, xt, Tt, mid, k3x, kT);
    for (i = 0; i < n; ++i) xt[i] = x[i] + h * k3x[i];
    for (i = 0; i < pr; ++i) {
        acc[i] = acc[i] + R(2.0) * kT[i];
        Tt[i] = T[i] + h * kT[i];
    }
    act |= derivative(o, w, n, p, m, xt, Tt, b, k4x, kT);
    for (i = 0; i < n; ++i) x[i] = x[i] + h6 * (k1x[i] + R(2.0) * k2x[i] + R(2.0) * k3x[i] + k4x[i]);
    for (i = 0; i < pr; ++i) T[i] = T[i] + h6 * (acc[i] + kT[i]);
    return act;
}

/* Forward Euler, the signals held at the first sample. */
KERNEL_INLINE int step_euler(const adaptid_observer *o, ws_t *w, const int n, const int p, const int m, real h,
                             const real *a) {
    const int pr = p * (p + m);
    int i, act = derivative(o, w, n, p, m, w->x, w->T, a, w->kx, w->kT);
    for (i = 0; i < n; ++i) w->x[i] = w->x[i] + h * w->kx[i];
    for (i = 0; i < pr; ++i) w->T[i] = w->T[i] + h * w->kT[i];
    return act;
}

/* The sampled-data guard of the projection; returns 1 when theta was scaled back onto the set. */
KERNEL_INLINE int clip_to_set(const adaptid_observer *o, ws_t *w, const int pr) {
    real lim = o->theta_max2 + o->epsilon, r2 = 0;
    int i;
    for (i = 0; i < pr; ++i) {
        real d = w->T[i] - w->T0[i];
        r2 += d * d;
    }
    if (r2 > lim) {
        real f = SQRT(lim / r2);
        for (i = 0; i < pr; ++i) w->T[i] = w->T0[i] + (w->T[i] - w->T0[i]) * f;
        return 1;
    }
    return 0;
}

KERNEL_INLINE int all_finite(const real *v, const int count) {
    int i, ok = 1;
    for (i = 0; i < count; ++i) ok &= isfinite(v[i]) != 0;
    return ok;
}

/* every |v_i| <= limit (false for NaN and infinities) */
KERNEL_INLINE int all_within(const real *v, const int count, const real limit) {
    int i, ok = 1;
    for (i = 0; i < count; ++i) ok &= (isfinite(v[i]) != 0) & (FABS(v[i]) <= limit);
    return ok;
}

/* sig = [y^_f; u; s; u] of one sample */
KERNEL_INLINE void pack_sample(const int measured, const int p, const int m, real *sig, const real *y, const real *y_f,
                               const real *u) {
    const int r = p + m;
    int i;
    for (i = 0; i < p; ++i) {
        sig[i] = y_f[i];
        sig[r + i] = measured ? y[i] : y_f[i];
    }
    for (i = 0; i < m; ++i) {
        sig[p + i] = u[i];
        sig[r + p + i] = u[i];
    }
}

/* isfinite of a time, from its bits: in the float build on a target without a double FPU this
 * needs no soft-float comparisons (isfinite calls two there). */
static int time_finite(double t) {
    uint64_t b;
    memcpy(&b, &t, sizeof b);
    return ((b >> 52) & 0x7ffu) != 0x7ffu;
}

/* One sample: everything adaptid_step does, for sizes that may be compile-time constants. */
KERNEL_INLINE int step_body(adaptid_observer *obs, ws_t *w, const int n, const int p, const int m, double t,
                            const real *y, const real *y_f, const real *u, unsigned *flags) {
    const int r = p + m, pr = p * r;
    unsigned fl = 0;
    if (!time_finite(t) || !all_finite(y, p) || !all_finite(y_f, p) || !all_finite(u, m)) return ADAPTID_ERR_NONFINITE_INPUT;
    if (w->started[0] != 0) {
        const real h = (real)(t - w->tprev[0]);
        real *b = w->pack + 2 * r;
        int act;
        if (!(h > 0)) return ADAPTID_ERR_TIME; /* t - tprev > 0 exactly when t > tprev; a step below the
                                                  smallest float rounds to 0 and is refused too */
        if (h > obs->h_max) { /* a gap: x^ and theta held, the next interval starts at this sample */
            pack_sample(obs->measured, p, m, w->sig, y, y_f, u);
            w->tprev[0] = t;
            *flags = ADAPTID_FLAG_GAP;
            return ADAPTID_OK;
        }
        pack_sample(obs->measured, p, m, b, y, y_f, u);
        memcpy(w->xsave, w->x, (size_t)n * sizeof(real));
        memcpy(w->Tsave, w->T, (size_t)pr * sizeof(real));
        act = obs->integrator == ADAPTID_EULER ? step_euler(obs, w, n, p, m, h, w->sig)
                                                : step_rk4(obs, w, n, p, m, h, w->sig, b, obs->integrator == ADAPTID_RK4_ZOH);
        if (act) fl |= ADAPTID_FLAG_PROJECTION;
        if (obs->projection && clip_to_set(obs, w, pr)) fl |= ADAPTID_FLAG_CLIPPED;
        if (!all_within(w->x, n, obs->limit) || !all_within(w->T, pr, obs->limit)) {
            memcpy(w->x, w->xsave, (size_t)n * sizeof(real));
            memcpy(w->T, w->Tsave, (size_t)pr * sizeof(real));
            return ADAPTID_ERR_NONFINITE_STATE;
        }
        memcpy(w->sig, b, (size_t)(2 * r) * sizeof(real));
    } else {
        pack_sample(obs->measured, p, m, w->sig, y, y_f, u);
    }
    w->tprev[0] = t;
    w->started[0] = 1;
    *flags = fl;
    return ADAPTID_OK;
}

#if defined(ADAPTID_FIXED_N) && defined(ADAPTID_FIXED_P) && defined(ADAPTID_FIXED_M)
#define ADAPTID_ONE_KERNEL
static int step_fixed(adaptid_observer *o, ws_t *w, double t, const real *y, const real *yf, const real *u, unsigned *fl);
#endif

/* N samples, writing the outputs of adaptid_run. */
KERNEL_INLINE int run_body(adaptid_observer *obs, ws_t *w, const int n, const int p, const int m, size_t N,
                           const double *t, const real *y, const real *y_f, const real *u, real *x_hat, real *theta,
                           real *error, unsigned char *flags, size_t *done) {
    const int r = p + m, q = obs->q;
    size_t k;
    int rc = ADAPTID_OK;
    for (k = 0; k < N; ++k) {
        unsigned fl = 0;
        const real *yk = y + k * (size_t)p;
#ifdef ADAPTID_ONE_KERNEL /* one size: the run calls its step instead of a second inlined copy */
        rc = step_fixed(obs, w, t[k], yk, y_f ? y_f + k * (size_t)p : yk, u + k * (size_t)m, &fl);
#else
        rc = step_body(obs, w, n, p, m, t[k], yk, y_f ? y_f + k * (size_t)p : yk, u + k * (size_t)m, &fl);
#endif
        if (rc != ADAPTID_OK) break;
        if (x_hat) memcpy(x_hat + k * (size_t)n, w->x, (size_t)n * sizeof(real));
        if (theta) {
            real *th = theta + k * (size_t)q;
            int j;
            for (j = 0; j < q; ++j) {
                const int at = w->row[j] * r + w->reg[j];
                th[j] = w->T[at] - w->T0[at];
            }
        }
        if (error) {
            int i;
            for (i = 0; i < p; ++i) error[k * (size_t)p + i] = w->sig[r + i] - w->x[i];
        }
        if (flags) flags[k] = (unsigned char)fl;
    }
    *done = k;
    return rc;
}

/* Kernels: the same step with the sizes of common small systems fixed at compile time, so that
 * the compiler unrolls the short loops; any other size runs the generic kernel. Same arithmetic. */
typedef int (*step_fn)(adaptid_observer *, ws_t *, double, const real *, const real *, const real *, unsigned *);
typedef int (*run_fn)(adaptid_observer *, ws_t *, size_t, const double *, const real *, const real *, const real *,
                      real *, real *, real *, unsigned char *, size_t *);

#define DEFINE_KERNEL(NAME, N_, P_, M_)                                                                        \
    static int step_##NAME(adaptid_observer *o, ws_t *w, double t, const real *y, const real *yf, const real *u,\
                           unsigned *fl) {                                                                     \
        return step_body(o, w, N_, P_, M_, t, y, yf, u, fl);                                                   \
    }                                                                                                          \
    static int run_##NAME(adaptid_observer *o, ws_t *w, size_t N, const double *t, const real *y, const real *yf,\
                          const real *u, real *x, real *th, real *e, unsigned char *f, size_t *d) {            \
        return run_body(o, w, N_, P_, M_, N, t, y, yf, u, x, th, e, f, d);                                     \
    }

#ifdef ADAPTID_ONE_KERNEL
/* A build for one size only (generated projects, small targets): its kernel alone, and init
 * refuses any other size with ADAPTID_ERR_ARGUMENT. */
DEFINE_KERNEL(fixed, ADAPTID_FIXED_N, ADAPTID_FIXED_P, ADAPTID_FIXED_M)
#define KERNEL_STEP(obs) step_fixed /* called directly: a program that never runs blocks links no run */
#define KERNEL_RUN(obs) run_fixed

static int kernel_for(int n, int p, int m) {
    return n == ADAPTID_FIXED_N && p == ADAPTID_FIXED_P && m == ADAPTID_FIXED_M ? 0 : -1;
}
#else
DEFINE_KERNEL(generic, o->n, o->p, o->m)
DEFINE_KERNEL(1_1_1, 1, 1, 1)
DEFINE_KERNEL(2_1_1, 2, 1, 1)
DEFINE_KERNEL(2_2_1, 2, 2, 1)
DEFINE_KERNEL(2_2_2, 2, 2, 2)
DEFINE_KERNEL(3_3_1, 3, 3, 1)
DEFINE_KERNEL(3_3_2, 3, 3, 2)
DEFINE_KERNEL(4_4_1, 4, 4, 1)
DEFINE_KERNEL(4_4_2, 4, 4, 2)
DEFINE_KERNEL(4_2_2, 4, 2, 2)

static const struct {
    int n, p, m;
    step_fn step;
    run_fn run;
} KERNELS[] = {
    {0, 0, 0, step_generic, run_generic}, {1, 1, 1, step_1_1_1, run_1_1_1}, {2, 1, 1, step_2_1_1, run_2_1_1},
    {2, 2, 1, step_2_2_1, run_2_2_1},     {2, 2, 2, step_2_2_2, run_2_2_2}, {3, 3, 1, step_3_3_1, run_3_3_1},
    {3, 3, 2, step_3_3_2, run_3_3_2},     {4, 4, 1, step_4_4_1, run_4_4_1}, {4, 4, 2, step_4_4_2, run_4_4_2},
    {4, 2, 2, step_4_2_2, run_4_2_2},
};

#define KERNEL_STEP(obs) KERNELS[(obs)->kernel].step
#define KERNEL_RUN(obs) KERNELS[(obs)->kernel].run

static int kernel_for(int n, int p, int m) {
    int k;
    for (k = 1; k < (int)(sizeof KERNELS / sizeof KERNELS[0]); ++k)
        if (KERNELS[k].n == n && KERNELS[k].p == p && KERNELS[k].m == m) return k;
    return 0;
}
#endif

int adaptid_step(adaptid_observer *obs, double t, const adaptid_real *y, const adaptid_real *y_f,
                 const adaptid_real *u, unsigned *flags) {
    unsigned fl = 0;
    int rc;
    if (!obs || !obs->work || !y || !u) return ADAPTID_ERR_ARGUMENT;
    rc = KERNEL_STEP(obs)(obs, W(obs), t, y, y_f ? y_f : y, u, &fl);
    if (flags) *flags = fl;
    return rc;
}

static void read_theta(const adaptid_observer *o, const ws_t *w, real *theta) {
    const int r = o->p + o->m;
    int k;
    for (k = 0; k < o->q; ++k) {
        const int at = w->row[k] * r + w->reg[k];
        theta[k] = w->T[at] - w->T0[at];
    }
}

int adaptid_run(adaptid_observer *obs, size_t N, const double *t, const adaptid_real *y, const adaptid_real *y_f,
                const adaptid_real *u, adaptid_real *x_hat, adaptid_real *theta, adaptid_real *error,
                unsigned char *flags, size_t *done) {
    size_t d = 0;
    int rc;
    if (!obs || !obs->work || (N > 0 && (!t || !y || !u))) return ADAPTID_ERR_ARGUMENT;
    rc = KERNEL_RUN(obs)(obs, W(obs), N, t, y, y_f, u, x_hat, theta, error, flags, &d);
    if (done) *done = d;
    return rc;
}

const adaptid_real *adaptid_x_hat(const adaptid_observer *obs) { return W(obs)->x; }

void adaptid_theta(const adaptid_observer *obs, adaptid_real *theta) { read_theta(obs, W(obs), theta); }

size_t adaptid_state_size(const adaptid_observer *obs) {
    return (size_t)(2 + obs->n + obs->q + 2 * obs->p + obs->m);
}

void adaptid_get_state(const adaptid_observer *obs, double *s) {
    const ws_t *w = W(obs);
    const int n = obs->n, q = obs->q, p = obs->p, m = obs->m, r = p + m;
    int i, k;
    real *th = w->dq; /* scratch of q reals */
    s[0] = w->started[0];
    s[1] = w->tprev[0];
    for (i = 0; i < n; ++i) s[2 + i] = w->x[i];
    for (k = 0; k < q; ++k) {
        const int at = w->row[k] * r + w->reg[k];
        th[k] = w->T[at] - w->T0[at];
        s[2 + n + k] = th[k];
    }
    for (i = 0; i < p; ++i) {
        s[2 + n + q + i] = w->sig[i];         /* y^_f */
        s[2 + n + q + p + i] = w->sig[r + i]; /* s */
    }
    for (i = 0; i < m; ++i) s[2 + n + q + 2 * p + i] = w->sig[p + i]; /* u */
}

int adaptid_set_state(adaptid_observer *obs, const double *s) {
    ws_t *w;
    int n, q, p, m, r, k, i;
    size_t j;
    if (!obs || !obs->work || !s) return ADAPTID_ERR_ARGUMENT;
    w = W(obs);
    n = obs->n;
    q = obs->q;
    p = obs->p;
    m = obs->m;
    r = p + m;
    for (j = 0; j < adaptid_state_size(obs); ++j)
        if (!isfinite(s[j]) || fabs(s[j]) > (double)REAL_MAX) return ADAPTID_ERR_NONFINITE_INPUT;
    w->started[0] = s[0] != 0 ? 1 : 0;
    w->tprev[0] = s[1];
    for (i = 0; i < n; ++i) w->x[i] = (real)s[2 + i];
    memcpy(w->T, w->T0, (size_t)n * r * sizeof(real));
    for (k = 0; k < q; ++k) {
        const int at = w->row[k] * r + w->reg[k];
        w->T[at] = w->T0[at] + (real)s[2 + n + k];
    }
    for (i = 0; i < p; ++i) {
        w->sig[i] = (real)s[2 + n + q + i];
        w->sig[r + i] = (real)s[2 + n + q + p + i];
    }
    for (i = 0; i < m; ++i) {
        w->sig[p + i] = (real)s[2 + n + q + 2 * p + i];
        w->sig[r + p + i] = (real)s[2 + n + q + 2 * p + i];
    }
    return ADAPTID_OK;
}

int adaptid_copy(adaptid_observer *dst, void *dst_work, size_t dst_work_size, const adaptid_observer *src) {
    ws_t w;
    if (!dst || !dst_work || !src || !src->work) return ADAPTID_ERR_ARGUMENT;
    if (((size_t)dst_work) % sizeof(double) != 0 || dst_work_size < src->work_size) return ADAPTID_ERR_WORKSPACE;
    memcpy(dst_work, src->work, src->work_size);
    memcpy(&w, src->work, sizeof(ws_t)); /* flags as in the source; pointers rebased below */
    *dst = *src;
    dst->work = (unsigned char *)dst_work;
    layout(src->n, src->m, src->p, src->q, src->gain_len, dst->work, &w); /* pointers for the new base */
    memcpy(dst_work, &w, sizeof(ws_t));
    return ADAPTID_OK;
}
