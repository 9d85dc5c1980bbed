/*
 * adaptid._core: the thin private binding of the C core (core/include/adaptid/adaptid.h).
 *
 * The public Python layer (adaptid/observer/compiled.py) checks every argument; this
 * module only moves buffers (float64, or int32 for the index arrays, C
 * contiguous) in and out and releases the GIL around whole-record runs.
 * The workspace is allocated once per Core object, never on the step path.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <string.h>

#include "adaptid/adaptid.h"

typedef struct {
    PyObject_HEAD adaptid_observer obs;
    void *work;
    size_t work_size;
} CoreObject;

static PyTypeObject CoreType;

/* A read-only (or writable) contiguous buffer of `count` items of format fmt ("d" or "i"). */
static int get_buffer(PyObject *obj, Py_buffer *view, const char *fmt, Py_ssize_t count, int writable, const char *name) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    Py_ssize_t itemsize = fmt[0] == 'd' ? (Py_ssize_t)sizeof(double) : (Py_ssize_t)sizeof(int);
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

static PyObject *Core_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
    adaptid_config c;
    PyObject *objs[11];
    Py_buffer views[11];
    const char *names[11] = {"A_H", "L", "B_bar", "P", "G_u2", "K", "row", "col", "x0_hat", "P_tilde", "Q"};
    Py_ssize_t klen;
    CoreObject *self;
    int i, rc;
    (void)kwds;
    memset(&c, 0, sizeof c);
    memset(views, 0, sizeof views);
    if (!PyArg_ParseTuple(args, "iiiiiiiiiddddnOOOOOOOOOOO", &c.n, &c.m, &c.p, &c.q, &c.integrator, &c.u2,
                          &c.adaptation_measured, &c.projection, &c.gain_kind, &c.kappa, &c.theta_max, &c.epsilon,
                          &c.limit, &klen,
                          &objs[0], &objs[1], &objs[2], &objs[3], &objs[4], &objs[5], &objs[6], &objs[7], &objs[8],
                          &objs[9], &objs[10]))
        return NULL;
    if (c.n < 1 || c.m < 1 || c.p < 1 || c.q < 1) {
        PyErr_SetString(PyExc_ValueError, "sizes must be >= 1");
        return NULL;
    }
    {
        Py_ssize_t n = c.n, m = c.m, p = c.p, q = c.q;
        Py_ssize_t counts[11] = {n * n, n * p, n * m, p * p, n * p, klen, q, q, n, n * n, n * n};
        for (i = 0; i < 11; ++i) {
            if (get_buffer(objs[i], &views[i], i == 6 || i == 7 ? "i" : "d", counts[i], 0, names[i]) != 0) {
                release_all(views, 11);
                return NULL;
            }
        }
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
        get_buffer(oth, &v[4], "d", q, 1, "theta_out")) {
        release_all(v, 5);
        return NULL;
    }
    rc = adaptid_step(&self->obs, t, (const double *)v[0].buf, (const double *)v[1].buf, (const double *)v[2].buf, &flags);
    memcpy(v[3].buf, adaptid_x_hat(&self->obs), (size_t)n * sizeof(double));
    adaptid_theta(&self->obs, (double *)v[4].buf);
    release_all(v, 5);
    return PyLong_FromLong(rc != ADAPTID_OK ? (long)rc : (long)flags);
}

/* run(t, y, y_f, u, x_out, theta_out, error_out, flags_out) -> (code, done); the GIL is released */
static PyObject *Core_run(CoreObject *self, PyObject *args) {
    PyObject *o[8];
    Py_buffer v[8];
    Py_ssize_t N;
    size_t done = 0;
    int rc, i, n = self->obs.n, m = self->obs.m, p = self->obs.p, q = self->obs.q;
    memset(v, 0, sizeof v);
    if (!PyArg_ParseTuple(args, "nOOOOOOOO", &N, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7])) return NULL;
    {
        Py_ssize_t counts[8] = {N, N * p, N * p, N * m, N * n, N * q, N * p, N};
        const char *fmts[8] = {"d", "d", "d", "d", "d", "d", "d", "B"};
        const char *names[8] = {"t", "y", "y_f", "u", "x_out", "theta_out", "error_out", "flags_out"};
        for (i = 0; i < 8; ++i) {
            int ok;
            if (i == 7) { /* flags: uint8 */
                ok = PyObject_GetBuffer(o[i], &v[i], PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) == 0 && v[i].len == N;
                if (!ok && !PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "flags_out: expected N bytes");
            } else {
                ok = get_buffer(o[i], &v[i], fmts[i], counts[i], i >= 4, names[i]) == 0;
            }
            if (!ok) {
                release_all(v, 8);
                return NULL;
            }
        }
    }
    Py_BEGIN_ALLOW_THREADS rc = adaptid_run(&self->obs, (size_t)N, (const double *)v[0].buf, (const double *)v[1].buf,
                                            (const double *)v[2].buf, (const double *)v[3].buf, (double *)v[4].buf,
                                            (double *)v[5].buf, (double *)v[6].buf, (unsigned char *)v[7].buf, &done);
    Py_END_ALLOW_THREADS release_all(v, 8);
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
    if (n < 1 || N < 1) {
        PyErr_SetString(PyExc_ValueError, "lti: n and N must be positive");
        return NULL;
    }
    {
        Py_ssize_t counts[4] = {n * n, (N - 1) * n, n, N * n};
        const char *names[4] = {"F", "w", "x0", "x_out"};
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

static PyMethodDef module_methods[] = {
    {"lti", lti, METH_VARARGS, "lti(n, N, F, w, x0, x_out): x[k+1] = F x[k] + w[k]"},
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
