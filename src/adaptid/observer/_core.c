/*
 * adaptid._core: the thin private binding of the C core (core/include/adaptid/adaptid.h).
 *
 * The public Python layer (adaptid/observer/compiled.py) checks every argument; this
 * module only moves buffers (float64, or int32 for the index arrays, C
 * contiguous) in and out and releases the GIL around whole-record runs.
 * The workspace is allocated once per Core object, never on the step path.
 *
 * It is still the last line of defence for memory: every size and length given to it
 * (n, m, p, q, klen, N and each buffer's length) is checked here, with products that
 * cannot overflow, so that a bad call raises ValueError or OverflowError and never
 * writes past a buffer. A Core serves one thread at a time (see refuse_if_busy).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "adaptid/adaptid.h"

/* Largest n, m or p accepted: with them, every index the core computes in int
 * (n n, p (p + m), q <= p (p + m)) stays far below INT_MAX. */
#define MAX_DIM 16384

#define BUSY_MESSAGE "this Observer is being run by another thread; give each thread its own Observer"

typedef struct {
    PyObject_HEAD adaptid_observer obs;
    void *work;
    size_t work_size;
    int busy; /* a run (GIL released) is in progress: see refuse_if_busy */
} CoreObject;

static PyTypeObject CoreType;

/* One call at a time on a Core. Core.run sets busy while it runs without the GIL; every
 * method that touches the workspace checks it with the GIL held, right before the touch
 * (nothing in between can let another thread in), and a call from another thread
 * meanwhile raises RuntimeError instead of racing on the workspace. */
static int refuse_if_busy(const CoreObject *self) {
    if (!self->busy) return 0;
    PyErr_SetString(PyExc_RuntimeError, BUSY_MESSAGE);
    return -1;
}

/* *count = a * b (a, b >= 0) items of itemsize bytes, or OverflowError naming the
 * product when its bytes would not fit in a Py_ssize_t. */
static int product(Py_ssize_t a, Py_ssize_t b, Py_ssize_t itemsize, const char *what, Py_ssize_t *count) {
    if (b != 0 && a > PY_SSIZE_T_MAX / itemsize / b) {
        PyErr_Format(PyExc_OverflowError, "%s = %zd x %zd items overflows the size of a buffer", what, a, b);
        return -1;
    }
    *count = a * b;
    return 0;
}

/* ValueError unless lo <= value <= hi. */
static int in_range(Py_ssize_t value, Py_ssize_t lo, Py_ssize_t hi, const char *what) {
    if (value >= lo && value <= hi) return 0;
    PyErr_Format(PyExc_ValueError, "%s must be between %zd and %zd, got %zd", what, lo, hi, value);
    return -1;
}

static Py_ssize_t itemsize_of(const char *fmt) {
    return fmt[0] == 'd' ? (Py_ssize_t)sizeof(double) : fmt[0] == 'i' ? (Py_ssize_t)sizeof(int) : 1;
}

/* A read-only (or writable) contiguous buffer of `count` items of format fmt ("d", "i" or "B"). */
static int get_buffer(PyObject *obj, Py_buffer *view, const char *fmt, Py_ssize_t count, int writable, const char *name) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    Py_ssize_t itemsize = itemsize_of(fmt);
    if (count < 0 || count > PY_SSIZE_T_MAX / itemsize) { /* callers check their sizes; never compare a wrapped length */
        PyErr_Format(PyExc_OverflowError, "%s: %zd items do not fit in a buffer", name, count);
        return -1;
    }
    if (PyObject_GetBuffer(obj, view, flags) != 0) return -1;
    if (view->format == NULL || strcmp(view->format, fmt) != 0 || view->itemsize != itemsize) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous buffer of format '%s'", name, fmt);
        PyBuffer_Release(view);
        return -1;
    }
    if (view->len != count * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items, got %zd", name, count, view->len / itemsize);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static void release_all(Py_buffer *views, int count) {
    int i;
    for (i = 0; i < count; ++i)
        if (views[i].obj) PyBuffer_Release(&views[i]);
}

/* The sizes of a configuration: 1 <= n, m <= MAX_DIM, 1 <= p <= n, 1 <= q <= p (p + m),
 * and a known gain_kind. */
static int check_sizes(const adaptid_config *c) {
    if (in_range(c->n, 1, MAX_DIM, "Core: n") || in_range(c->m, 1, MAX_DIM, "Core: m") ||
        in_range(c->p, 1, c->n, "Core: p") || in_range(c->q, 1, (Py_ssize_t)c->p * (c->p + c->m), "Core: q"))
        return -1;
    if (c->gain_kind < ADAPTID_GAIN_DIAGONAL || c->gain_kind > ADAPTID_GAIN_DENSE) {
        PyErr_Format(PyExc_ValueError, "Core: gain_kind must be 0 (diagonal), 1 (row blocks) or 2 (dense), got %d",
                     c->gain_kind);
        return -1;
    }
    return 0;
}

/* Values of K that the core reads for its gain_kind: q (diagonal), q x q (dense), or the
 * sum of q_i^2 over the runs of equal entries of row (row blocks; row holds q ints). */
static long long gain_length(const adaptid_config *c, const int *row) {
    long long total = 0, run = 0;
    int k;
    if (c->gain_kind == ADAPTID_GAIN_DIAGONAL) return c->q;
    if (c->gain_kind == ADAPTID_GAIN_DENSE) return (long long)c->q * c->q;
    for (k = 0; k < c->q; ++k) {
        run++;
        if (k == c->q - 1 || row[k + 1] != row[k]) {
            total += run * run;
            run = 0;
        }
    }
    return total;
}

/* klen must be the length the gain kind needs (K itself is then checked against klen),
 * and within the core's int offsets into K. */
static int check_gain(const adaptid_config *c, const int *row, Py_ssize_t klen) {
    static const char *kinds[3] = {"diagonal: q", "row blocks: the sum of q_i^2", "dense: q x q"};
    long long need = gain_length(c, row);
    if (need > INT_MAX) {
        PyErr_Format(PyExc_OverflowError, "Core: K of gain_kind %d would hold %lld values, more than the core can index",
                     c->gain_kind, need);
        return -1;
    }
    if ((long long)klen != need) {
        PyErr_Format(PyExc_ValueError, "Core: klen must be %lld for gain_kind %d (%s), got %zd", need, c->gain_kind,
                     kinds[c->gain_kind], klen);
        return -1;
    }
    return 0;
}

/* The 11 configuration buffers, K (index 5) last: its length depends on row (index 6). */
static int get_config_buffers(const adaptid_config *c, Py_ssize_t klen, PyObject **objs, Py_buffer *views) {
    static const char *names[11] = {"A_H", "L", "B_bar", "P", "G_u2", "K", "row", "col", "x0_hat", "P_tilde", "Q"};
    const Py_ssize_t n = c->n, m = c->m, p = c->p, q = c->q; /* each <= MAX_DIM (q <= 2 MAX_DIM^2): no overflow */
    const Py_ssize_t counts[11] = {n * n, n * p, n * m, p * p, n * p, klen, q, q, n, n * n, n * n};
    int i;
    for (i = 0; i < 11; ++i)
        if (i != 5 && get_buffer(objs[i], &views[i], i == 6 || i == 7 ? "i" : "d", counts[i], 0, names[i]) != 0)
            return -1;
    if (check_gain(c, (const int *)views[6].buf, klen) != 0) return -1;
    return get_buffer(objs[5], &views[5], "d", klen, 0, names[5]);
}

static PyObject *Core_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
    adaptid_config c;
    PyObject *objs[11];
    Py_buffer views[11];
    Py_ssize_t klen;
    CoreObject *self;
    int rc;
    (void)kwds;
    memset(&c, 0, sizeof c);
    memset(views, 0, sizeof views);
    if (!PyArg_ParseTuple(args, "iiiiiiiiiddddnOOOOOOOOOOO", &c.n, &c.m, &c.p, &c.q, &c.integrator, &c.u2,
                          &c.adaptation_measured, &c.projection, &c.gain_kind, &c.kappa, &c.theta_max, &c.epsilon,
                          &c.limit, &klen,
                          &objs[0], &objs[1], &objs[2], &objs[3], &objs[4], &objs[5], &objs[6], &objs[7], &objs[8],
                          &objs[9], &objs[10]))
        return NULL;
    if (check_sizes(&c) != 0) return NULL;
    if (get_config_buffers(&c, klen, objs, views) != 0) {
        release_all(views, 11);
        return NULL;
    }
    c.A_H = (const double *)views[0].buf;
    c.L = (const double *)views[1].buf;
    c.B_bar = (const double *)views[2].buf;
    c.P = (const double *)views[3].buf;
    c.G_u2 = (const double *)views[4].buf;
    c.K = (const double *)views[5].buf;
    c.row = (const int *)views[6].buf;
    c.col = (const int *)views[7].buf;
    c.x0_hat = (const double *)views[8].buf;
    c.P_tilde = (const double *)views[9].buf;
    c.Q = (const double *)views[10].buf;
    self = (CoreObject *)type->tp_alloc(type, 0);
    if (!self) {
        release_all(views, 11);
        return NULL;
    }
    self->work_size = adaptid_workspace_size(&c);
    if (self->work_size == 0) {
        release_all(views, 11);
        Py_DECREF(self);
        PyErr_SetString(PyExc_ValueError, "adaptid core: invalid configuration");
        return NULL;
    }
    self->work = PyMem_Malloc(self->work_size);
    if (!self->work) {
        release_all(views, 11);
        Py_DECREF(self);
        return PyErr_NoMemory();
    }
    rc = adaptid_init(&self->obs, &c, self->work, self->work_size);
    release_all(views, 11);
    if (rc != ADAPTID_OK) {
        Py_DECREF(self);
        PyErr_Format(PyExc_ValueError, "adaptid core: init failed with code %d", rc);
        return NULL;
    }
    return (PyObject *)self;
}

static void Core_dealloc(CoreObject *self) {
    PyMem_Free(self->work);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Core_reset(CoreObject *self, PyObject *unused) {
    (void)unused;
    if (refuse_if_busy(self)) return NULL;
    adaptid_reset(&self->obs);
    Py_RETURN_NONE;
}

/* step(t, y, y_f, u, x_out, theta_out) -> code (< 0) or flags (>= 0) */
static PyObject *Core_step(CoreObject *self, PyObject *args) {
    double t;
    PyObject *oy, *oyf, *ou, *ox, *oth;
    Py_buffer v[5];
    unsigned flags = 0;
    int rc, n = self->obs.n, m = self->obs.m, p = self->obs.p, q = self->obs.q;
    memset(v, 0, sizeof v);
    if (!PyArg_ParseTuple(args, "dOOOOO", &t, &oy, &oyf, &ou, &ox, &oth)) return NULL;
    if (get_buffer(oy, &v[0], "d", p, 0, "y") || get_buffer(oyf, &v[1], "d", p, 0, "y_f") ||
        get_buffer(ou, &v[2], "d", m, 0, "u") || get_buffer(ox, &v[3], "d", n, 1, "x_out") ||
        get_buffer(oth, &v[4], "d", q, 1, "theta_out") || refuse_if_busy(self)) {
        release_all(v, 5);
        return NULL;
    }
    rc = adaptid_step(&self->obs, t, (const double *)v[0].buf, (const double *)v[1].buf, (const double *)v[2].buf, &flags);
    memcpy(v[3].buf, adaptid_x_hat(&self->obs), (size_t)n * sizeof(double));
    adaptid_theta(&self->obs, (double *)v[4].buf);
    release_all(v, 5);
    return PyLong_FromLong(rc != ADAPTID_OK ? (long)rc : (long)flags);
}

/* The 8 buffers of run for N samples: t (N), y, y_f (N x p), u (N x m), and the outputs
 * x_out (N x n), theta_out (N x q), error_out (N x p), flags_out (N bytes). */
static int get_run_buffers(const adaptid_observer *obs, Py_ssize_t N, PyObject **o, Py_buffer *v) {
    static const char *names[8] = {"t", "y", "y_f", "u", "x_out", "theta_out", "error_out", "flags_out"};
    static const char *what[8] = {"run: N (t)", "run: N x p (y)", "run: N x p (y_f)", "run: N x m (u)",
                                  "run: N x n (x_out)", "run: N x q (theta_out)", "run: N x p (error_out)",
                                  "run: N (flags_out)"};
    const Py_ssize_t width[8] = {1, obs->p, obs->p, obs->m, obs->n, obs->q, obs->p, 1};
    int i;
    if (N < 0) {
        PyErr_Format(PyExc_ValueError, "run: N must be >= 0, got %zd", N);
        return -1;
    }
    for (i = 0; i < 8; ++i) {
        const char *fmt = i == 7 ? "B" : "d";
        Py_ssize_t count;
        if (product(N, width[i], itemsize_of(fmt), what[i], &count) ||
            get_buffer(o[i], &v[i], fmt, count, i >= 4, names[i]))
            return -1;
    }
    return 0;
}

/* run(N, t, y, y_f, u, x_out, theta_out, error_out, flags_out) -> (code, done); the GIL is
 * released, and the Core is busy meanwhile (refuse_if_busy) */
static PyObject *Core_run(CoreObject *self, PyObject *args) {
    PyObject *o[8];
    Py_buffer v[8];
    Py_ssize_t N;
    size_t done = 0;
    int rc;
    memset(v, 0, sizeof v);
    if (!PyArg_ParseTuple(args, "nOOOOOOOO", &N, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7])) return NULL;
    if (get_run_buffers(&self->obs, N, o, v) || refuse_if_busy(self)) {
        release_all(v, 8);
        return NULL;
    }
    self->busy = 1; /* set with the GIL held, right after the check: no other thread in between */
    Py_BEGIN_ALLOW_THREADS rc = adaptid_run(&self->obs, (size_t)N, (const double *)v[0].buf, (const double *)v[1].buf,
                                            (const double *)v[2].buf, (const double *)v[3].buf, (double *)v[4].buf,
                                            (double *)v[5].buf, (double *)v[6].buf, (unsigned char *)v[7].buf, &done);
    Py_END_ALLOW_THREADS self->busy = 0;
    release_all(v, 8);
    return Py_BuildValue("in", rc, (Py_ssize_t)done);
}

static PyObject *Core_state_size(CoreObject *self, PyObject *unused) {
    (void)unused;
    return PyLong_FromSize_t(adaptid_state_size(&self->obs));
}

static PyObject *Core_get_state(CoreObject *self, PyObject *args) {
    PyObject *o;
    Py_buffer v;
    if (!PyArg_ParseTuple(args, "O", &o)) return NULL;
    if (get_buffer(o, &v, "d", (Py_ssize_t)adaptid_state_size(&self->obs), 1, "state")) return NULL;
    if (refuse_if_busy(self)) {
        PyBuffer_Release(&v);
        return NULL;
    }
    adaptid_get_state(&self->obs, (double *)v.buf);
    PyBuffer_Release(&v);
    Py_RETURN_NONE;
}

static PyObject *Core_set_state(CoreObject *self, PyObject *args) {
    PyObject *o;
    Py_buffer v;
    int rc;
    if (!PyArg_ParseTuple(args, "O", &o)) return NULL;
    if (get_buffer(o, &v, "d", (Py_ssize_t)adaptid_state_size(&self->obs), 0, "state")) return NULL;
    if (refuse_if_busy(self)) {
        PyBuffer_Release(&v);
        return NULL;
    }
    rc = adaptid_set_state(&self->obs, (const double *)v.buf);
    PyBuffer_Release(&v);
    return PyLong_FromLong(rc);
}

static PyObject *Core_copy(CoreObject *self, PyObject *unused) {
    CoreObject *dst;
    int rc;
    (void)unused;
    dst = (CoreObject *)CoreType.tp_alloc(&CoreType, 0);
    if (!dst) return NULL;
    dst->work = PyMem_Malloc(self->work_size);
    if (!dst->work) {
        Py_DECREF(dst);
        return PyErr_NoMemory();
    }
    dst->work_size = self->work_size;
    if (refuse_if_busy(self)) { /* here, after tp_alloc, which may run Python code (a collection) */
        Py_DECREF(dst);
        return NULL;
    }
    rc = adaptid_copy(&dst->obs, dst->work, dst->work_size, &self->obs);
    if (rc != ADAPTID_OK) {
        Py_DECREF(dst);
        PyErr_Format(PyExc_RuntimeError, "adaptid core: copy failed with code %d", rc);
        return NULL;
    }
    return (PyObject *)dst;
}

static PyMethodDef Core_methods[] = {
    {"reset", (PyCFunction)Core_reset, METH_NOARGS, "reset()"},
    {"step", (PyCFunction)Core_step, METH_VARARGS, "step(t, y, y_f, u, x_out, theta_out) -> code < 0 or flags"},
    {"run", (PyCFunction)Core_run, METH_VARARGS, "run(N, t, y, y_f, u, x_out, theta_out, error_out, flags_out) -> (code, done)"},
    {"state_size", (PyCFunction)Core_state_size, METH_NOARGS, "state_size() -> int"},
    {"get_state", (PyCFunction)Core_get_state, METH_VARARGS, "get_state(out)"},
    {"set_state", (PyCFunction)Core_set_state, METH_VARARGS, "set_state(state) -> code"},
    {"copy", (PyCFunction)Core_copy, METH_NOARGS, "copy() -> Core"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "adaptid._core.Core",
    .tp_basicsize = sizeof(CoreObject),
    .tp_dealloc = (destructor)Core_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The C adaptive observer (private; use adaptid.Observer).",
    .tp_methods = Core_methods,
    .tp_new = Core_new,
};

/* lti(n, N, F, w, x0, x_out): x[0] = x0, x[k+1] = F x[k] + w[k] for k < N - 1 (row-major
 * float64; F n x n, w (N-1) x n, x_out N x n); the GIL is released. The discrete-time
 * recursion behind validate.simulate_model, not part of the C core. */
static PyObject *lti(PyObject *module, PyObject *args) {
    PyObject *o[4];
    Py_buffer v[4];
    Py_ssize_t n, N, i, j, k;
    (void)module;
    memset(v, 0, sizeof v);
    if (!PyArg_ParseTuple(args, "nnOOOO", &n, &N, &o[0], &o[1], &o[2], &o[3])) return NULL;
    if (in_range(n, 1, MAX_DIM, "lti: n")) return NULL;
    if (N < 1) {
        PyErr_Format(PyExc_ValueError, "lti: N must be >= 1, got %zd", N);
        return NULL;
    }
    {
        const char *names[4] = {"F", "w", "x0", "x_out"};
        Py_ssize_t counts[4] = {n * n, 0, n, 0}; /* n <= MAX_DIM: n n cannot overflow */
        if (product(N - 1, n, sizeof(double), "lti: (N - 1) x n (w)", &counts[1]) ||
            product(N, n, sizeof(double), "lti: N x n (x_out)", &counts[3]))
            return NULL;
        for (i = 0; i < 4; ++i)
            if (get_buffer(o[i], &v[i], "d", counts[i], i == 3, names[i]) != 0) {
                release_all(v, 4);
                return NULL;
            }
    }
    Py_BEGIN_ALLOW_THREADS {
        const double *F = (const double *)v[0].buf, *w = (const double *)v[1].buf, *x0 = (const double *)v[2].buf;
        double *x = (double *)v[3].buf;
        for (i = 0; i < n; ++i) x[i] = x0[i];
        for (k = 0; k + 1 < N; ++k) {
            const double *xk = x + k * n, *wk = w + k * n;
            double *xn = x + (k + 1) * n;
            for (i = 0; i < n; ++i) {
                const double *Fi = F + i * n;
                double s = wk[i];
                for (j = 0; j < n; ++j) s += Fi[j] * xk[j];
                xn[i] = s;
            }
        }
    }
    Py_END_ALLOW_THREADS release_all(v, 4);
    Py_RETURN_NONE;
}

/* csv_rows(values, digits) -> bytes: the rows of an N x c float64 array (C contiguous) as CSV
 * lines, each value by Python's own formatter (PyOS_double_to_string, the "%.<digits>g" of
 * Python, nan and inf spelled as Python spells them), the values of a row joined by "," and
 * each row ended by "\n". The writer of `adaptid stream`, where formatting in Python was most
 * of the time per sample.
 *
 * Most values take a short path (format_g) that gives the same characters: the value scaled
 * by one exact power of ten (a single rounding, at most half an ulp of the scaled value),
 * rounded to `digits` significant digits when it is not within a few ulps of a half (where
 * the exact decimal value would decide), and spelled as "%g" spells it. Everything else
 * (nan, inf, subnormal and extreme exponents, digits > 14, the near-halves) goes to Python's
 * formatter. */
static const double POW10[23] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
                                 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

/* x as "%.<digits>g" into b (at most 24 characters); the count written, or -1 when the short
 * path cannot be sure (the caller then asks Python). */
static int format_g(double x, int digits, char *b) {
    double a = fabs(x), scaled, r, f;
    int e, k, w = 0, i, nd, ex;
    uint64_t m, top;
    char d[20];
    if (x == 0.0) {
        if (signbit(x)) b[w++] = '-';
        b[w++] = '0';
        return w;
    }
    if (!isfinite(x) || digits > 14 || a < 1e-280 || a > 1e280) return -1;
    e = (int)floor(log10(a));
    for (i = 0; i < 2; ++i) { /* log10 can be one off near a power of ten */
        k = digits - 1 - e;
        if (k > 22 || k < -22) return -1;
        scaled = k >= 0 ? a * POW10[k] : a / POW10[-k];
        if (scaled < POW10[digits - 1]) --e;
        else if (scaled >= POW10[digits]) ++e;
        else break;
    }
    if (i == 2) return -1;
    r = floor(scaled);
    f = scaled - r;
    if (fabs(f - 0.5) <= scaled * 0x1p-49) return -1; /* too near a half to round from the scaled value */
    if (f > 0.5) r += 1.0;
    m = (uint64_t)r;
    top = (uint64_t)POW10[digits];
    if (m >= top) { /* rounded up to the next power of ten */
        m /= 10;
        ++e;
    }
    for (nd = digits; nd > 0; --nd) { /* the digits, most significant first */
        d[nd - 1] = (char)('0' + (int)(m % 10));
        m /= 10;
    }
    nd = digits;
    while (nd > 1 && d[nd - 1] == '0') --nd; /* "%g" drops trailing zeros */
    if (x < 0) b[w++] = '-';
    if (e < -4 || e >= digits) { /* d.ddde+XX */
        b[w++] = d[0];
        if (nd > 1) {
            b[w++] = '.';
            for (i = 1; i < nd; ++i) b[w++] = d[i];
        }
        b[w++] = 'e';
        b[w++] = e < 0 ? '-' : '+';
        ex = e < 0 ? -e : e; /* two digits: |k| <= 22 keeps e within -22..35 */
        b[w++] = (char)('0' + (ex / 10) % 10);
        b[w++] = (char)('0' + ex % 10);
    } else if (e >= 0) { /* ddd.ddd */
        for (i = 0; i <= e; ++i) b[w++] = d[i];
        if (nd > e + 1) {
            b[w++] = '.';
            for (i = e + 1; i < nd; ++i) b[w++] = d[i];
        }
    } else { /* 0.000ddd */
        b[w++] = '0';
        b[w++] = '.';
        for (i = 0; i < -e - 1; ++i) b[w++] = '0';
        for (i = 0; i < nd; ++i) b[w++] = d[i];
    }
    return w;
}

static PyObject *csv_rows(PyObject *module, PyObject *args) {
    PyObject *o, *out = NULL;
    Py_buffer v;
    int digits;
    Py_ssize_t N, c, i, j, cap, used = 0;
    char *b;
    (void)module;
    if (!PyArg_ParseTuple(args, "Oi", &o, &digits)) return NULL;
    if (digits < 1 || digits > 17) {
        PyErr_Format(PyExc_ValueError, "csv_rows: digits must be 1..17, got %d", digits);
        return NULL;
    }
    if (PyObject_GetBuffer(o, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) return NULL;
    if (v.ndim != 2 || v.format == NULL || strcmp(v.format, "d") != 0 || v.itemsize != (Py_ssize_t)sizeof(double)) {
        PyBuffer_Release(&v);
        PyErr_SetString(PyExc_ValueError, "csv_rows: a C-contiguous 2-d float64 array is needed");
        return NULL;
    }
    N = v.shape[0];
    c = v.shape[1];
    if (product(N, c, 32, "csv_rows: N x c", &cap)) { /* "%.17g" is at most 24 characters, 25 with the separator */
        PyBuffer_Release(&v);
        return NULL;
    }
    cap *= 32;
    out = PyBytes_FromStringAndSize(NULL, cap);
    if (!out) {
        PyBuffer_Release(&v);
        return NULL;
    }
    b = PyBytes_AS_STRING(out);
    {
        const double *x = (const double *)v.buf;
        for (i = 0; i < N; ++i)
            for (j = 0; j < c; ++j) {
                char *cell;
                size_t w;
                int fast = format_g(x[i * c + j], digits, b + used);
                if (fast >= 0) {
                    used += fast;
                    b[used++] = j + 1 < c ? ',' : '\n';
                    continue;
                }
                cell = PyOS_double_to_string(x[i * c + j], 'g', digits, 0, NULL);
                if (!cell) {
                    Py_DECREF(out);
                    PyBuffer_Release(&v);
                    return NULL;
                }
                w = strlen(cell);
                if (w > 30) w = 30; /* cannot happen for digits <= 17; keeps the buffer safe */
                memcpy(b + used, cell, w);
                PyMem_Free(cell);
                used += (Py_ssize_t)w;
                b[used++] = j + 1 < c ? ',' : '\n';
            }
    }
    PyBuffer_Release(&v);
    if (_PyBytes_Resize(&out, used) != 0) return NULL;
    return out;
}

static PyMethodDef module_methods[] = {
    {"lti", lti, METH_VARARGS, "lti(n, N, F, w, x0, x_out): x[k+1] = F x[k] + w[k]"},
    {"csv_rows", csv_rows, METH_VARARGS, "csv_rows(values, digits) -> bytes: CSV lines of an N x c float64 array"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef core_module = {PyModuleDef_HEAD_INIT, "_core", "Private binding of the adaptid C core.", -1,
                                         module_methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__core(void) {
    PyObject *mod;
    if (PyType_Ready(&CoreType) < 0) return NULL;
    mod = PyModule_Create(&core_module);
    if (!mod) return NULL;
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(mod, "Core", (PyObject *)&CoreType) < 0) {
        Py_DECREF(&CoreType);
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
