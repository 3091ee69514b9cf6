/* activesense.cl._ownblock: a robot's own block of the CL filter, Eq. (5.1), in C.
 *
 * The same arithmetic as activesense.cl._kernel.propagate_ticks (the numba loop, whose
 * reference is activesense.cl.motion.propagate_robot), called without numba's dispatch and
 * its boxing of three arrays in and three out. A robot calls it once a step, right after it
 * wakes up: there the numba call cost about 47 us and this one about 11 (docs/cpu.md, "tenth
 * session"). Hot, 11 us against 0.6.
 *
 * Optional, like activesense.runtime._wire: without it (no C compiler) activesense.roles.robot
 * takes the numba loop. Each function returns None for input it does not take (another dtype,
 * shape or layout; a non-finite value; dt < 0): the caller then goes through the checked
 * library call, which raises where the input is bad.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

static const double TWO_PI = 2.0 * 3.14159265358979323846;
static const double PI = 3.14159265358979323846;
static const double EYE[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}; /* Phi restarted */

/* The data of o if it is a C-contiguous, aligned, native array of numpy type `type` with nd
 * dimensions of the lengths dims (a length < 0: any; *len: the first one), else NULL. */
static const void *arr(PyObject *o, int type, int nd, const npy_intp *dims, npy_intp *len) {
    if (!PyArray_CheckExact(o)) return NULL;
    PyArrayObject *a = (PyArrayObject *)o;
    if (PyArray_TYPE(a) != type || PyArray_NDIM(a) != nd || !PyArray_IS_C_CONTIGUOUS(a) ||
        !PyArray_ISALIGNED(a) || !PyArray_ISNOTSWAPPED(a))
        return NULL;
    for (int d = 0; d < nd; d++)
        if (dims[d] >= 0 && PyArray_DIM(a, d) != dims[d]) return NULL;
    if (len != NULL) *len = PyArray_DIM(a, 0);
    return PyArray_DATA(a);
}

/* A float64 array of nd <= 2 dimensions (n0, n1; n0 < 0: any length): arr()'s data. */
static const double *f64(PyObject *o, int nd, npy_intp n0, npy_intp n1, npy_intp *len) {
    const npy_intp dims[2] = {n0, n1};
    return (const double *)arr(o, NPY_DOUBLE, nd, dims, len);
}

/* 1 when a function called `name` got `want` arguments; else 0, with a TypeError. */
static int nargs_are(const char *name, Py_ssize_t nargs, Py_ssize_t want) {
    if (nargs == want) return 1;
    PyErr_Format(PyExc_TypeError, "%s takes %zd arguments, got %zd", name, want, nargs);
    return 0;
}

static int all_finite(const double *x, npy_intp n) {
    for (npy_intp i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

/* activesense.estimation.angles.wrap_scalar: Python's float % (the divisor's sign), then the
 * interval's closed end moved to +pi. The same value, bit for bit. */
static double wrap(double a) {
    double x = a + PI;
    double mod = fmod(x, TWO_PI);
    if (mod != 0.0) {
        if (mod < 0.0) mod += TWO_PI;
    } else {
        mod = copysign(0.0, TWO_PI);
    }
    double w = mod - PI;
    return w <= -PI ? w + TWO_PI : w;
}

/* Three new float64 arrays holding p (3,), P (3, 3) and A (3, 3), as a tuple. */
static PyObject *pack3(const double *p, const double *P, const double *A) {
    npy_intp d1[1] = {3}, d2[2] = {3, 3};
    PyObject *op = PyArray_SimpleNew(1, d1, NPY_DOUBLE);
    PyObject *oP = PyArray_SimpleNew(2, d2, NPY_DOUBLE);
    PyObject *oA = PyArray_SimpleNew(2, d2, NPY_DOUBLE);
    PyObject *t = NULL;
    if (op != NULL && oP != NULL && oA != NULL) {
        memcpy(PyArray_DATA((PyArrayObject *)op), p, 3 * sizeof(double));
        memcpy(PyArray_DATA((PyArrayObject *)oP), P, 9 * sizeof(double));
        memcpy(PyArray_DATA((PyArrayObject *)oA), A, 9 * sizeof(double));
        t = PyTuple_Pack(3, op, oP, oA);
    }
    Py_XDECREF(op);
    Py_XDECREF(oP);
    Py_XDECREF(oA);
    return t;
}

PyDoc_STRVAR(propagate_ticks_doc,
             "propagate_ticks(pose, cov, phi, v, omega, dt, Q) -> (pose, cov, phi) or None\n\n"
             "Every odometry tick of one robot's own block, Eq. (5.1): per tick, with\n"
             "Phi = [[1, 0, -v dt s], [0, 1, v dt c], [0, 0, 1]] and\n"
             "G = [[dt c, 0], [dt s, 0], [0, dt]] at the tick's start heading,\n"
             "P <- sym(Phi P Phi^T + G Q G^T), Phi_acc <- Phi Phi_acc, and the pose moves by\n"
             "v dt (c, s), its heading wrapped after + omega dt. New arrays; None for input it\n"
             "does not take (C-contiguous float64 of shapes (3,), (3, 3), (3, 3), (n,) x 3,\n"
             "(2, 2); finite; dt >= 0).");

static PyObject *propagate_ticks(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (!nargs_are("propagate_ticks", nargs, 7)) return NULL;
    npy_intp n = 0;
    const double *p0 = f64(args[0], 1, 3, 0, NULL), *P0 = f64(args[1], 2, 3, 3, NULL),
                 *A0 = f64(args[2], 2, 3, 3, NULL), *v = f64(args[3], 1, -1, 0, &n),
                 *Q = f64(args[6], 2, 2, 2, NULL);
    if (p0 == NULL || P0 == NULL || A0 == NULL || v == NULL || Q == NULL) Py_RETURN_NONE;
    const double *w = f64(args[4], 1, n, 0, NULL), *dt = f64(args[5], 1, n, 0, NULL);
    if (w == NULL || dt == NULL) Py_RETURN_NONE;
    if (!all_finite(p0, 3) || !all_finite(P0, 9) || !all_finite(A0, 9) || !all_finite(Q, 4) ||
        !all_finite(v, n) || !all_finite(w, n) || !all_finite(dt, n))
        Py_RETURN_NONE;
    for (npy_intp j = 0; j < n; j++)
        if (!(dt[j] >= 0.0)) Py_RETURN_NONE;
    double p[3], P[9], A[9];
    memcpy(p, p0, sizeof p);
    memcpy(P, P0, sizeof P);
    memcpy(A, A0, sizeof A);
    for (npy_intp j = 0; j < n; j++) {
        const double vj = v[j], wj = w[j], dj = dt[j];
        const double c = cos(p[2]), s = sin(p[2]);
        const double f02 = -vj * dj * s, f12 = vj * dj * c; /* Phi's last column */
        const double G[6] = {dj * c, 0.0, dj * s, 0.0, 0.0, dj};
        double T[9], N[9], GQ[6], B[9];
        for (int k = 0; k < 3; k++) { /* T = Phi P */
            T[k] = P[k] + f02 * P[6 + k];
            T[3 + k] = P[3 + k] + f12 * P[6 + k];
            T[6 + k] = P[6 + k];
        }
        for (int r = 0; r < 3; r++) { /* N = T Phi^T */
            N[3 * r] = T[3 * r] + T[3 * r + 2] * f02;
            N[3 * r + 1] = T[3 * r + 1] + T[3 * r + 2] * f12;
            N[3 * r + 2] = T[3 * r + 2];
        }
        for (int r = 0; r < 3; r++) /* GQ = G Q */
            for (int k = 0; k < 2; k++) GQ[2 * r + k] = G[2 * r] * Q[k] + G[2 * r + 1] * Q[2 + k];
        for (int r = 0; r < 3; r++) /* N += GQ G^T */
            for (int k = 0; k < 3; k++)
                N[3 * r + k] += GQ[2 * r] * G[2 * k] + GQ[2 * r + 1] * G[2 * k + 1];
        for (int r = 0; r < 3; r++)
            for (int k = 0; k < 3; k++) P[3 * r + k] = 0.5 * (N[3 * r + k] + N[3 * k + r]);
        for (int k = 0; k < 3; k++) { /* A <- Phi A */
            B[k] = A[k] + f02 * A[6 + k];
            B[3 + k] = A[3 + k] + f12 * A[6 + k];
            B[6 + k] = A[6 + k];
        }
        memcpy(A, B, sizeof A);
        const double x = p[0] + vj * dj * c, y = p[1] + vj * dj * s;
        p[2] = wrap(p[2] + wj * dj);
        p[0] = x;
        p[1] = y;
    }
    return pack3(p, P, A);
}

PyDoc_STRVAR(reset_doc,
             "reset(x, P) -> (pose, cov, eye(3)) or None\n\n"
             "A robot's own block from the fusion center's posterior of it: copies of its pose\n"
             "x (3,) and marginal covariance P (3, 3), and Phi restarted. None for input it does\n"
             "not take (C-contiguous float64 of those shapes; finite).");

static PyObject *reset(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (!nargs_are("reset", nargs, 2)) return NULL;
    const double *x = f64(args[0], 1, 3, 0, NULL), *P = f64(args[1], 2, 3, 3, NULL);
    if (x == NULL || P == NULL || !all_finite(x, 3) || !all_finite(P, 9)) Py_RETURN_NONE;
    return pack3(x, P, EYE);
}

PyDoc_STRVAR(own_reset_doc,
             "own_reset(ids, x, P, i) -> (pose, cov, eye(3)) or None\n\n"
             "reset(x[j], P[j]) for the row j of robot i in a decoded RobotPoses (ids (n,)\n"
             "int64, x (n, 3), P (n, 3, 3) float64, C-contiguous): j = i when ids[i] == i (the\n"
             "fusion center's state order), else the first j with ids[j] == i. None for arrays\n"
             "it does not take, a non-finite row, or no row of robot i (the caller decides).");

static PyObject *own_reset(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (!nargs_are("own_reset", nargs, 4)) return NULL;
    if (!PyLong_Check(args[3])) Py_RETURN_NONE;
    npy_intp n = 0;
    const npy_intp any[1] = {-1};
    const int64_t *id = arr(args[0], NPY_INT64, 1, any, &n);
    if (id == NULL) Py_RETURN_NONE;
    const npy_intp dx[2] = {n, 3}, dP[3] = {n, 3, 3};
    const double *x = arr(args[1], NPY_DOUBLE, 2, dx, NULL);
    const double *P = arr(args[2], NPY_DOUBLE, 3, dP, NULL);
    if (x == NULL || P == NULL) Py_RETURN_NONE;
    long long i = PyLong_AsLongLong(args[3]);
    if (i == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    npy_intp j = -1;
    if (i >= 0 && i < n && id[i] == i) {
        j = (npy_intp)i;
    } else {
        for (npy_intp q = 0; q < n; q++)
            if (id[q] == i) {
                j = q;
                break;
            }
    }
    if (j < 0) Py_RETURN_NONE;
    const double *xj = x + 3 * j, *Pj = P + 9 * j;
    if (!all_finite(xj, 3) || !all_finite(Pj, 9)) Py_RETURN_NONE;
    return pack3(xj, Pj, EYE);
}

static PyMethodDef methods[] = {
    {"propagate_ticks", (PyCFunction)(void (*)(void))propagate_ticks, METH_FASTCALL,
     propagate_ticks_doc},
    {"reset", (PyCFunction)(void (*)(void))reset, METH_FASTCALL, reset_doc},
    {"own_reset", (PyCFunction)(void (*)(void))own_reset, METH_FASTCALL, own_reset_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_ownblock", "A robot's own CL block in C (Eq. 5.1).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__ownblock(void) {
    import_array();
    return PyModule_Create(&module);
}
