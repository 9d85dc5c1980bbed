/*
 * adaptid core: the per-sample work of the adaptive observer of
 * Mallikarjunan & Madyastha, Section II (p = n) and Section III (p < n).
 *
 * Observer, Eq. (17) (Eq. (2) is its case p = n, L = A_H - A_bar):
 *
 *     x^' = A_H x^ + (A^_0 - L) y^_f + B^ u - u2,        A_H = A_bar + L C
 *
 * Adaptation, Eq. (4) / Eq. (21), for the vector theta of the unknown entries
 * of Theta = [A B] (row-major), as the deviation from their initial values:
 *
 *     theta' = Proj_K(theta, g),   g_k = (P e)_{row_k} phi_{reg_k},
 *     e = s - C x^ (measurement minus estimate),   phi = [s; u],
 *
 * with s = y^_f ("filtered") or y ("measured"). The pseudo-control -u2 adds
 * kappa_eff * G_u2 e, G_u2 = P~^-1 C^T, with kappa_eff = kappa (Section II:
 * sigma* / 2) or kappa * (||A^_0 - L||_F + 2) (Section III: sigma~*).
 * Proj_K is Definition 3.9 in the metric of K; a step that ends outside
 * theta^T theta <= theta_max^2 + epsilon is scaled back onto it.
 * Between samples: classical RK4 with the signals linear in between (or with
 * u held, for zero-order-hold inputs), or forward Euler with them held.
 * Sample times may be non-uniform.
 *
 * Design (Lyapunov solve, gains) is done by the caller; adaptid_init checks
 * Theorem 2.6 from the given P~ and Q.
 *
 * Memory: nothing here allocates. The caller provides one workspace of
 * adaptid_workspace_size() bytes; adaptid_init copies the configuration into
 * it, so the configuration arrays need not outlive the call. Matrices are
 * row-major. Inputs are const; failures are return codes.
 *
 * C99, libm only. The float type is adaptid_real: double, or float when
 * compiled with -DADAPTID_FLOAT. Compiled with -DADAPTID_FIXED_N=n -DADAPTID_FIXED_P=p
 * -DADAPTID_FIXED_M=m it holds the step for those sizes alone (smaller code, for a target)
 * and adaptid_init refuses other sizes with ADAPTID_ERR_ARGUMENT.
 */
#ifndef ADAPTID_H
#define ADAPTID_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#ifdef ADAPTID_FLOAT
typedef float adaptid_real;
#else
typedef double adaptid_real;
#endif

/* return codes */
#define ADAPTID_OK 0
#define ADAPTID_ERR_ARGUMENT (-1)          /* a size or mode is out of range, or a pointer is NULL */
#define ADAPTID_ERR_WORKSPACE (-2)         /* the workspace is too small or misaligned */
#define ADAPTID_ERR_NOT_HURWITZ (-3)       /* P~, Q do not certify A_H Hurwitz (Theorem 2.6) */
#define ADAPTID_ERR_NONFINITE_INPUT (-4)   /* a sample (t, y, y_f, u) is NaN or infinite */
#define ADAPTID_ERR_NONFINITE_STATE (-5)   /* the step produced a non-finite (or beyond-limit) x^ or theta; state kept */
#define ADAPTID_ERR_TIME (-6)              /* the sample time does not increase */

/* integrators */
#define ADAPTID_RK4 0     /* classical RK4, the measurements and u linear between samples */
#define ADAPTID_EULER 1   /* forward Euler, all signals held at the sample */
#define ADAPTID_RK4_ZOH 2 /* RK4, the measurements linear, u held (steps, PRBS: zero-order-hold inputs) */

/* pseudo-control u2 */
#define ADAPTID_U2_OFF 0
#define ADAPTID_U2_CONSTANT 1 /* Section II */
#define ADAPTID_U2_ADAPTIVE 2 /* Section III */

/* storage of the gain K */
#define ADAPTID_GAIN_DIAGONAL 0   /* K: q values */
#define ADAPTID_GAIN_ROW_BLOCKS 1 /* K: one q_i x q_i block per row of Theta, concatenated (each row-major) */
#define ADAPTID_GAIN_DENSE 2      /* K: q x q */

/* bits of the step flags */
#define ADAPTID_FLAG_PROJECTION 1u /* the projection was active during the interval */
#define ADAPTID_FLAG_CLIPPED 2u    /* theta was scaled back onto the set at the end */
#define ADAPTID_FLAG_GAP 4u        /* the interval was longer than h_max: held, not integrated */

typedef struct {
    int n; /* states, >= 1 */
    int m; /* inputs, >= 1 */
    int p; /* measured states (the first p), 1 <= p <= n */
    int q; /* unknown parameters, >= 1 */
    int integrator;          /* ADAPTID_RK4, ADAPTID_EULER or ADAPTID_RK4_ZOH */
    int u2;                  /* ADAPTID_U2_* */
    int adaptation_measured; /* 0: s = y^_f; 1: s = y */
    int projection;          /* 0 or 1 */
    int gain_kind;           /* ADAPTID_GAIN_* */
    adaptid_real kappa;      /* u2 gain (see above) */
    adaptid_real theta_max;  /* projection radius, > 0 when projection */
    adaptid_real epsilon;    /* projection tolerance, > 0 when projection */
    adaptid_real limit;      /* |x^| and |T| entries above this count as divergence; <= 0: only non-finite */
    const adaptid_real *A_H;   /* n x n */
    const adaptid_real *L;     /* n x p */
    const adaptid_real *B_bar; /* n x m */
    const adaptid_real *P;     /* p x p, C P~ C^T */
    const adaptid_real *G_u2;  /* n x p, P~^-1 C^T */
    const adaptid_real *K;     /* see ADAPTID_GAIN_*; symmetric positive definite */
    const int *row;            /* q: row of Theta of each entry, nondecreasing, < p */
    const int *col;            /* q: column of Theta = [A B]: < p for A, n .. n+m-1 for B */
    const adaptid_real *x0_hat;  /* n: initial state estimate */
    const adaptid_real *P_tilde; /* n x n or NULL: with Q, A_H is checked against Eq. (3)/(18) */
    const adaptid_real *Q;       /* n x n or NULL */
    adaptid_real h_max;          /* an interval longer than this is not integrated across: x^ and theta are
                                    held and the next interval starts at the sample (ADAPTID_FLAG_GAP); <= 0: none */
} adaptid_config;

/* The observer. Its fields are private: they point into the workspace. */
typedef struct {
    int n, m, p, q, integrator, u2, measured, projection, gain_kind;
    adaptid_real kappa, theta_max2, epsilon, normL2, limit, h_max;
    size_t gain_len;
    int kernel;
    unsigned char *work;
    size_t work_size;
} adaptid_observer;

/* Bytes of workspace that adaptid_init needs for cfg (0 if cfg is invalid). */
size_t adaptid_workspace_size(const adaptid_config *cfg);

/* Set up obs in the caller's workspace (aligned to sizeof(double)) and reset it.
 * Checks that every number in cfg is finite, that K is positive definite, and,
 * when P_tilde and Q are given, Theorem 2.6 (A_H Hurwitz); without them the
 * caller vouches for A_H. */
int adaptid_init(adaptid_observer *obs, const adaptid_config *cfg, void *work, size_t work_size);

/* Back to no sample seen, x^ = x0_hat, theta = 0. */
void adaptid_reset(adaptid_observer *obs);

/* Feed one sample at time t (double in either build, so that long runs keep their
 * time resolution): y (p), y_f (p; NULL: y_f = y), u (m). The first sample after a
 * reset only starts the observer. flags (may be NULL) receives ADAPTID_FLAG_* bits.
 * On an error the state is unchanged. */
int adaptid_step(adaptid_observer *obs, double t, const adaptid_real *y, const adaptid_real *y_f,
                 const adaptid_real *u, unsigned *flags);

/* Feed N samples: t (N), y (N x p), y_f (N x p, or NULL for y_f = y), u (N x m). Writes, for each
 * sample, x^ (N x n), theta (N x q), e = s - C x^ (N x p) and flags (N); any
 * output pointer may be NULL. *done (may be NULL) receives the number of
 * samples processed; on an error it is the index of the failing sample. */
int adaptid_run(adaptid_observer *obs, size_t N, const double *t, const adaptid_real *y, const adaptid_real *y_f,
                const adaptid_real *u, adaptid_real *x_hat, adaptid_real *theta, adaptid_real *error,
                unsigned char *flags, size_t *done);

/* Current estimates: x^ (n), and theta (q, the deviation from the initial values) written to theta. */
const adaptid_real *adaptid_x_hat(const adaptid_observer *obs);
void adaptid_theta(const adaptid_observer *obs, adaptid_real *theta);

/* The complete state, in double in either build: [started, t, x^ (n), theta (q),
 * y^_f (p), s (p), u (m)] of the last sample; adaptid_state_size() = 2 + n + q + 2p + m. */
size_t adaptid_state_size(const adaptid_observer *obs);
void adaptid_get_state(const adaptid_observer *obs, double *state);
int adaptid_set_state(adaptid_observer *obs, const double *state);

/* dst becomes an independent copy of src in dst_work (same size as src's). */
int adaptid_copy(adaptid_observer *dst, void *dst_work, size_t dst_work_size, const adaptid_observer *src);

#ifdef __cplusplus
}
#endif

#endif /* ADAPTID_H */
