/* The codec's compiled path. Decoder: a whole message (envelope, body, schema and value checks,
 * the session's policy) decoded and validated in one call, where the Python path makes a
 * dozen calls of its own per message, each of them costing its cold-cache price in a process
 * just woken (docs/cpu.md).
 *
 * It only ever accepts: a payload it is not sure of (anything malformed, of a type it does not
 * know, a covariance whose definiteness is close to a call, a value it does not handle) makes
 * it return None, and the caller's Python path decides and names the reason. So what it
 * accepts is a subset of what the Python path accepts, with the same values; the tests hold it
 * to that over the fuzz tests' payloads (tests/runtime/test_runtime_cwire.py).
 *
 * The plan of each message type (its fields, kinds, shapes, dtypes) comes from
 * activesense.runtime.messages at construction; the value checks are written out here per
 * type, by name, and a type this file does not know is declined.
 *
 * Encoder: a message's envelope and body written as msgpack in one call, the same bytes as the
 * Python encoder's (tests/runtime/test_runtime_cwire.py); a message it does not take (an array
 * to convert first) is the Python encoder's.
 *
 * MailCore: the mailbox's hot path (mailbox.Mailbox's base; mailbox.PyMailbox, its Python
 * twin, is the reference it is tested against): see its section below.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include <structmember.h>

#include <math.h>
#include <time.h>
#include <stdint.h>
#include <string.h>

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define WIRE_NATIVE 1 /* the wire's arrays are little-endian: copied as they are */
#else
#define WIRE_NATIVE 0 /* any other host: every message declined (the Python path swaps) */
#endif

enum { K_ARRAY = 0, K_FLOAT = 1, K_INT = 2, K_BOOL = 3, K_STR = 4 }; /* messages._ARRAY.. */
enum {
    C_NONE, C_SENSING, C_TRUTH, C_REPORT, C_POSTERIOR, C_POSES, C_BELIEF,
    C_PROPOSAL, C_RELPOSE
};

#define MAX_RANK 4
#define MAX_FIELDS 12
#define MAX_NEEDS 10 /* fields one type's checks read */
#define MAX_SYM 8
#define MAX_TYPES 24
#define MAX_ROLES 8
#define MAX_DEPTH 32
#define SYM_RTOL 1e-9     /* messages.SYM_RTOL */
#define PIVOT_MARGIN 1e-9 /* messages._PIVOT_MARGIN */

typedef struct {
    char name[32];
    Py_ssize_t name_len;
    PyObject *pyname; /* the field's name, interned */
    int kind;
    int rank;
    int shape[MAX_RANK]; /* >= 0: fixed; < 0: symbolic dimension -(slot + 1) */
    int npy_type;        /* NPY_DOUBLE or NPY_INT64 */
    int itemsize;
    int is_float;
    char dtype[8]; /* the wire's dtype string, e.g. "<f8" */
    Py_ssize_t dtype_len;
} Field;

typedef struct {
    char name[32];
    Py_ssize_t name_len;
    PyObject *cls;
    PyObject *pyname; /* cls.TYPE */
    int check;
    int nfields;
    Field f[MAX_FIELDS];
    int nroles;
    char roles[MAX_ROLES][16];
    Py_ssize_t role_len[MAX_ROLES];
    int ix[MAX_NEEDS]; /* the fields the type's checks read, by position (see type_checks) */
} Type;

typedef struct {
    PyObject_HEAD
    int ntypes;
    Type types[MAX_TYPES];
    PyObject *envelope_cls;
    PyObject *session; /* str */
    const char *session_utf8;
    Py_ssize_t session_len;
    PyObject *members; /* frozenset of str, or None */
    int64_t *robots;   /* sorted, or NULL: not checked */
    Py_ssize_t nrobots;
    int has_landmarks;
    int64_t landmarks;
    int has_max_step;
    int64_t max_step;
    int has_max_payload;
    int64_t max_payload;
} Decoder;

/* ---------------------------------------------------------------------------------------- */
/* msgpack reading                                                                          */
/* ---------------------------------------------------------------------------------------- */

typedef struct {
    const uint8_t *p, *end;
} Rd;

static inline int need(Rd *r, Py_ssize_t n) { return (r->end - r->p) >= n; }

static inline uint64_t be(const uint8_t *p, int n) {
    uint64_t v = 0;
    for (int i = 0; i < n; i++) v = (v << 8) | p[i];
    return v;
}

/* An integer (any msgpack int that fits int64); 0 when the next value is not one. */
static int rd_int(Rd *r, int64_t *out) {
    if (!need(r, 1)) return 0;
    uint8_t c = *r->p;
    if (c <= 0x7f) { *out = c; r->p += 1; return 1; }
    if (c >= 0xe0) { *out = (int8_t)c; r->p += 1; return 1; }
    int n;
    int sign;
    switch (c) {
        case 0xcc: n = 1; sign = 0; break;
        case 0xcd: n = 2; sign = 0; break;
        case 0xce: n = 4; sign = 0; break;
        case 0xcf: n = 8; sign = 0; break;
        case 0xd0: n = 1; sign = 1; break;
        case 0xd1: n = 2; sign = 1; break;
        case 0xd2: n = 4; sign = 1; break;
        case 0xd3: n = 8; sign = 1; break;
        default: return 0;
    }
    if (!need(r, 1 + n)) return 0;
    uint64_t u = be(r->p + 1, n);
    if (sign) {
        if (n == 1) *out = (int8_t)u;
        else if (n == 2) *out = (int16_t)u;
        else if (n == 4) *out = (int32_t)u;
        else *out = (int64_t)u;
    } else {
        if (u > (uint64_t)INT64_MAX) return 0;
        *out = (int64_t)u;
    }
    r->p += 1 + n;
    return 1;
}

static int rd_float(Rd *r, double *out) {
    if (!need(r, 1)) return 0;
    uint8_t c = *r->p;
    if (c == 0xcb) {
        if (!need(r, 9)) return 0;
        uint64_t u = be(r->p + 1, 8);
        memcpy(out, &u, 8);
        r->p += 9;
        return 1;
    }
    if (c == 0xca) {
        if (!need(r, 5)) return 0;
        uint32_t u = (uint32_t)be(r->p + 1, 4);
        float f;
        memcpy(&f, &u, 4);
        *out = (double)f;
        r->p += 5;
        return 1;
    }
    return 0;
}

/* A str's bytes (pure ASCII only: anything else is the Python path's). */
static int rd_str(Rd *r, const char **s, Py_ssize_t *n) {
    if (!need(r, 1)) return 0;
    uint8_t c = *r->p;
    Py_ssize_t len, h;
    if (c >= 0xa0 && c <= 0xbf) { len = c & 0x1f; h = 1; }
    else if (c == 0xd9) { if (!need(r, 2)) return 0; len = r->p[1]; h = 2; }
    else if (c == 0xda) { if (!need(r, 3)) return 0; len = (Py_ssize_t)be(r->p + 1, 2); h = 3; }
    else if (c == 0xdb) { if (!need(r, 5)) return 0; len = (Py_ssize_t)be(r->p + 1, 4); h = 5; }
    else return 0;
    if (!need(r, h + len)) return 0;
    const uint8_t *b = r->p + h;
    for (Py_ssize_t i = 0; i < len; i++)
        if (b[i] & 0x80) return 0;
    *s = (const char *)b;
    *n = len;
    r->p += h + len;
    return 1;
}

static int rd_bin(Rd *r, const uint8_t **s, Py_ssize_t *n) {
    if (!need(r, 1)) return 0;
    uint8_t c = *r->p;
    Py_ssize_t len, h;
    if (c == 0xc4) { if (!need(r, 2)) return 0; len = r->p[1]; h = 2; }
    else if (c == 0xc5) { if (!need(r, 3)) return 0; len = (Py_ssize_t)be(r->p + 1, 2); h = 3; }
    else if (c == 0xc6) { if (!need(r, 5)) return 0; len = (Py_ssize_t)be(r->p + 1, 4); h = 5; }
    else return 0;
    if (!need(r, h + len)) return 0;
    *s = r->p + h;
    *n = len;
    r->p += h + len;
    return 1;
}

/* A map's or an array's length: fix* header (``fix``: 0x80 or 0x90, 16 of them), or the 16-
 * and 32-bit forms (``h16``, ``h16 + 1``). */
static int rd_len(Rd *r, uint8_t fix, uint8_t h16, Py_ssize_t *n) {
    if (!need(r, 1)) return 0;
    uint8_t c = *r->p;
    if (c >= fix && c <= fix + 0x0f) { *n = c & 0x0f; r->p += 1; return 1; }
    int w = c == h16 ? 2 : c == h16 + 1 ? 4 : 0;
    if (w == 0 || !need(r, 1 + w)) return 0;
    *n = (Py_ssize_t)be(r->p + 1, w);
    r->p += 1 + w;
    return 1;
}

static inline int rd_map(Rd *r, Py_ssize_t *n) { return rd_len(r, 0x80, 0xde, n); }
static inline int rd_array(Rd *r, Py_ssize_t *n) { return rd_len(r, 0x90, 0xdc, n); }

/* Skip one value, checking that it is what msgpack's unpacker would take without error:
 * nil, bools, ints, floats, ASCII strs, bins, arrays, and maps with str or bin keys. */
static int skip(Rd *r, int depth) {
    if (depth > MAX_DEPTH || !need(r, 1)) return 0;
    uint8_t c = *r->p;
    int64_t i;
    double d;
    const char *s;
    const uint8_t *b;
    Py_ssize_t n;
    if (c <= 0x7f || c >= 0xe0 || (c >= 0xcc && c <= 0xd3)) return rd_int(r, &i);
    if (c == 0xc0 || c == 0xc2 || c == 0xc3) { r->p += 1; return 1; }
    if (c == 0xca || c == 0xcb) return rd_float(r, &d);
    if ((c >= 0xa0 && c <= 0xbf) || (c >= 0xd9 && c <= 0xdb)) return rd_str(r, &s, &n);
    if (c >= 0xc4 && c <= 0xc6) return rd_bin(r, &b, &n);
    if ((c >= 0x90 && c <= 0x9f) || c == 0xdc || c == 0xdd) {
        if (!rd_array(r, &n)) return 0;
        for (Py_ssize_t k = 0; k < n; k++)
            if (!skip(r, depth + 1)) return 0;
        return 1;
    }
    if ((c >= 0x80 && c <= 0x8f) || c == 0xde || c == 0xdf) {
        if (!rd_map(r, &n)) return 0;
        for (Py_ssize_t k = 0; k < n; k++) {
            if (!need(r, 1)) return 0;
            uint8_t kc = *r->p;
            Py_ssize_t kn;
            if ((kc >= 0xa0 && kc <= 0xbf) || (kc >= 0xd9 && kc <= 0xdb)) {
                if (!rd_str(r, &s, &kn)) return 0;
            } else if (kc >= 0xc4 && kc <= 0xc6) {
                if (!rd_bin(r, &b, &kn)) return 0;
            } else {
                return 0;
            }
            if (!skip(r, depth + 1)) return 0;
        }
        return 1;
    }
    return 0; /* ext, 0xc1 */
}

static inline int eq(const char *s, Py_ssize_t n, const char *lit) {
    return (Py_ssize_t)strlen(lit) == n && memcmp(s, lit, n) == 0;
}

/* ---------------------------------------------------------------------------------------- */
/* value checks                                                                             */
/* ---------------------------------------------------------------------------------------- */

/* Symmetric (to SYM_RTOL of its largest variance) and clearly positive definite: a Cholesky
 * of its lower triangle (what dpotrf reads) with every pivot above PIVOT_MARGIN of the largest
 * variance. 0: not sure (the Python path decides, with LAPACK). */
static int cov_ok(const double *P, Py_ssize_t n) {
    if (n == 0) return 1;
    double scale = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double a = fabs(P[i * n + i]);
        if (a > scale) scale = a;
    }
    double asym = 0.0;
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = 0; j < i; j++) {
            double a = fabs(P[i * n + j] - P[j * n + i]);
            if (a > asym) asym = a;
        }
    if (!(asym <= SYM_RTOL * scale)) return 0;
    double tol = PIVOT_MARGIN * scale;
    double small[64], *L = small;
    if (n * n > 64) {
        L = PyMem_Malloc(sizeof(double) * n * n);
        if (L == NULL) return 0;
    }
    int ok = 1;
    for (Py_ssize_t j = 0; j < n && ok; j++) {
        double dj = P[j * n + j];
        for (Py_ssize_t k = 0; k < j; k++) dj -= L[j * n + k] * L[j * n + k];
        if (!(dj > tol) || !(dj > 0.0)) { ok = 0; break; }
        double ljj = sqrt(dj);
        L[j * n + j] = ljj;
        for (Py_ssize_t i = j + 1; i < n; i++) {
            double a = P[i * n + j];
            for (Py_ssize_t k = 0; k < j; k++) a -= L[i * n + k] * L[j * n + k];
            L[i * n + j] = a / ljj;
        }
    }
    if (L != small) PyMem_Free(L);
    return ok;
}

static int robot_known(const Decoder *D, int64_t x) {
    if (D->robots == NULL) return 1;
    Py_ssize_t lo = 0, hi = D->nrobots;
    while (lo < hi) {
        Py_ssize_t mid = (lo + hi) / 2;
        if (D->robots[mid] < x) lo = mid + 1;
        else hi = mid;
    }
    return lo < D->nrobots && D->robots[lo] == x;
}

/* messages._check_ids of an int array: ids >= 0, of the session, none twice */
static int ids_ok(const Decoder *D, const int64_t *ids, Py_ssize_t n) {
    for (Py_ssize_t i = 0; i < n; i++) {
        if (ids[i] < 0 || !robot_known(D, ids[i])) return 0;
        for (Py_ssize_t j = 0; j < i; j++)
            if (ids[j] == ids[i]) return 0;
    }
    return 1;
}

/* an id carried as a float (a measurement row's): an integer >= 0 (of the session, of the
 * map) */
static int fid_ok(const Decoder *D, double x, int landmark) {
    if (!(x >= 0.0) || x != floor(x) || x > 9.0e15) return 0;
    if (landmark) return !D->has_landmarks || x < (double)D->landmarks;
    return robot_known(D, (int64_t)x);
}

/* messages._check_rows: [id, range, bearing] rows, ids known, ranges > 0 */
static int rows_ok(const Decoder *D, PyArrayObject *a, int landmark) {
    npy_intp n = PyArray_DIM(a, 0);
    const double *v = (const double *)PyArray_DATA(a);
    for (npy_intp i = 0; i < n; i++) {
        if (!fid_ok(D, v[3 * i], landmark)) return 0;
        if (!(v[3 * i + 1] > 0.0)) return 0;
    }
    return 1;
}

static int cov_field_ok(PyObject *o) {
    PyArrayObject *a = (PyArrayObject *)o;
    return cov_ok((const double *)PyArray_DATA(a), PyArray_DIM(a, 0));
}

/* A robot's measurements (messages._check_measurements: of HwSensing and RobotReport alike):
 * rows of robot ids and of landmark ids, a target measurement of at most two values. */
static int measurements_ok(const Decoder *D, PyArrayObject *rel, PyArrayObject *landmarks,
                           PyArrayObject *target) {
    return rows_ok(D, rel, 0) && rows_ok(D, landmarks, 1) && PyArray_SIZE(target) <= 2;
}

/* The robots' pose posteriors (RobotPoses, and the belief's): ids, and a 3x3 covariance each
 * (P (n, 3, 3)). */
static int poses_ok(const Decoder *D, PyArrayObject *ids, PyArrayObject *P) {
    if (!ids_ok(D, (const int64_t *)PyArray_DATA(ids), PyArray_SIZE(ids))) return 0;
    npy_intp n = PyArray_DIM(P, 0);
    const double *p = (const double *)PyArray_DATA(P);
    for (npy_intp i = 0; i < n; i++)
        if (!cov_ok(p + 9 * i, 3)) return 0;
    return 1;
}

#define ARR(j) ((PyArrayObject *)vals[T->ix[j]])
#define SIZE(j) PyArray_SIZE(ARR(j))
#define DBL(j) PyFloat_AS_DOUBLE(vals[T->ix[j]])
#define INT(j) PyLong_AsLongLong(vals[T->ix[j]])

/* The type's value checks (messages._check_*), on the decoded fields; 0: declined. */
static int type_checks(const Decoder *D, const Type *T, PyObject **vals) {
    switch (T->check) {
        case C_NONE:
            return 1;
        case C_SENSING: { /* ix: dt, rel, landmarks, target */
            npy_intp n = SIZE(0);
            const double *dt = (const double *)PyArray_DATA(ARR(0));
            for (npy_intp i = 0; i < n; i++)
                if (!(dt[i] >= 0.0)) return 0;
            return measurements_ok(D, ARR(1), ARR(2), ARR(3));
        }
        case C_TRUTH: /* ix: ids, target */
            return ids_ok(D, (const int64_t *)PyArray_DATA(ARR(0)), SIZE(0)) &&
                   (SIZE(1) == 0 || SIZE(1) == 4);
        case C_REPORT: /* ix: rel, landmarks, target, cov */
            return measurements_ok(D, ARR(0), ARR(1), ARR(2)) && cov_field_ok(vals[T->ix[3]]);
        case C_POSTERIOR: { /* ix: ids, P, accepted, rejected */
            npy_intp n = SIZE(0);
            if (PyArray_DIM(ARR(1), 0) != 3 * n) return 0;
            return ids_ok(D, (const int64_t *)PyArray_DATA(ARR(0)), n) &&
                   cov_field_ok(vals[T->ix[1]]) && INT(2) >= 0 && INT(3) >= 0;
        }
        case C_POSES: /* ix: ids, P (n, 3, 3) */
            return poses_ok(D, ARR(0), ARR(1));
        case C_BELIEF: { /* ix: x_post, P_post, P_pred, order, objective0, max_sweeps, rtol,
                            ids, P (n, 3, 3) */
            npy_intp t = SIZE(0);
            if (t != 0 && t != 4) return 0;
            if (!cov_field_ok(vals[T->ix[1]]) || !cov_field_ok(vals[T->ix[2]])) return 0;
            if (!ids_ok(D, (const int64_t *)PyArray_DATA(ARR(3)), SIZE(3))) return 0;
            return DBL(4) >= 0.0 && INT(5) >= 1 && DBL(6) > 0.0 && DBL(6) < 1.0 &&
                   poses_ok(D, ARR(7), ARR(8));
        }
        case C_PROPOSAL: { /* ix: sweep, turn, ss, objective, prev_objective */
            int64_t turn = INT(1);
            return INT(0) >= 0 && turn >= 0 && turn < PyArray_DIM(ARR(2), 0) &&
                   DBL(3) >= 0.0 && DBL(4) >= 0.0;
        }
        case C_RELPOSE: /* ix: P */
            return cov_field_ok(vals[T->ix[0]]);
    }
    return 0;
}

/* ---------------------------------------------------------------------------------------- */
/* the body                                                                                 */
/* ---------------------------------------------------------------------------------------- */

/* One array map {dtype, shape, data} of field F; a new array, or NULL (declined, no error). */
static PyObject *rd_array_field(Rd *r, const Field *F, int64_t *sym) {
    Py_ssize_t n;
    if (!rd_map(r, &n) || n != 3) return NULL;
    int got_dtype = 0, got_shape = 0, got_data = 0;
    npy_intp dims[MAX_RANK];
    const uint8_t *data = NULL;
    Py_ssize_t data_len = 0;
    for (int k = 0; k < 3; k++) {
        const char *key;
        Py_ssize_t kn;
        if (!rd_str(r, &key, &kn)) return NULL;
        if (eq(key, kn, "dtype")) {
            const char *s;
            Py_ssize_t sn;
            if (got_dtype++ || !rd_str(r, &s, &sn)) return NULL;
            if (sn != F->dtype_len || memcmp(s, F->dtype, sn) != 0) return NULL;
        } else if (eq(key, kn, "shape")) {
            Py_ssize_t rank;
            if (got_shape++ || !rd_array(r, &rank) || rank != F->rank) return NULL;
            for (int d = 0; d < rank; d++) {
                int64_t v;
                if (!rd_int(r, &v) || v < 0 || v > (int64_t)1 << 31) return NULL;
                int exp = F->shape[d];
                if (exp >= 0) {
                    if (v != exp) return NULL;
                } else {
                    int slot = -exp - 1;
                    if (sym[slot] < 0) sym[slot] = v;
                    else if (sym[slot] != v) return NULL;
                }
                dims[d] = (npy_intp)v;
            }
        } else if (eq(key, kn, "data")) {
            if (got_data++ || !rd_bin(r, &data, &data_len)) return NULL;
        } else {
            return NULL;
        }
    }
    int64_t count = 1;
    for (int d = 0; d < F->rank; d++) {
        if (dims[d] != 0 && count > ((int64_t)1 << 40) / dims[d]) return NULL;
        count *= dims[d];
    }
    if (data_len != count * F->itemsize) return NULL;
    if (F->is_float) {
        for (int64_t i = 0; i < count; i++) {
            double v;
            memcpy(&v, data + 8 * i, 8);
            if (!isfinite(v)) return NULL;
        }
    }
    PyObject *a = PyArray_SimpleNew(F->rank, dims, F->npy_type);
    if (a == NULL) {
        PyErr_Clear();
        return NULL;
    }
    if (data_len) memcpy(PyArray_DATA((PyArrayObject *)a), data, data_len);
    return a;
}

/* The body of type T at r: the message object, or NULL (declined, no error set). */
static PyObject *rd_body(const Decoder *D, const Type *T, Rd *r) {
    Py_ssize_t n;
    if (!rd_map(r, &n) || n != T->nfields) return NULL;
    PyObject *vals[MAX_FIELDS] = {NULL};
    int64_t sym[MAX_SYM];
    for (int s = 0; s < MAX_SYM; s++) sym[s] = -1;
    PyObject *msg = NULL;
    for (Py_ssize_t k = 0; k < n; k++) {
        const char *key;
        Py_ssize_t kn;
        if (!rd_str(r, &key, &kn)) goto done;
        int j = 0;
        while (j < T->nfields && !(T->f[j].name_len == kn && memcmp(T->f[j].name, key, kn) == 0))
            j++;
        if (j == T->nfields || vals[j] != NULL) goto done; /* unknown, or twice */
        const Field *F = &T->f[j];
        switch (F->kind) {
            case K_ARRAY:
                vals[j] = rd_array_field(r, F, sym);
                break;
            case K_FLOAT: {
                double v;
                if (rd_float(r, &v) && isfinite(v)) vals[j] = PyFloat_FromDouble(v);
                break;
            }
            case K_INT: {
                int64_t v;
                if (rd_int(r, &v)) vals[j] = PyLong_FromLongLong(v);
                break;
            }
            case K_BOOL:
                if (need(r, 1) && (*r->p == 0xc2 || *r->p == 0xc3)) {
                    vals[j] = *r->p == 0xc3 ? Py_True : Py_False;
                    Py_INCREF(vals[j]);
                    r->p += 1;
                }
                break;
            default: /* str fields: the Python path's */
                break;
        }
        if (vals[j] == NULL) {
            PyErr_Clear();
            goto done;
        }
    }
    if (!type_checks(D, T, vals)) {
        PyErr_Clear();
        goto done;
    }
    msg = ((PyTypeObject *)T->cls)->tp_alloc((PyTypeObject *)T->cls, 0);
    if (msg == NULL) goto fail;
    PyObject *dict = PyObject_GenericGetDict(msg, NULL);
    if (dict == NULL) goto fail;
    for (int j = 0; j < T->nfields; j++) {
        if (PyDict_SetItem(dict, T->f[j].pyname, vals[j]) < 0) {
            Py_DECREF(dict);
            goto fail;
        }
    }
    Py_DECREF(dict);
    goto done;
fail:
    PyErr_Clear();
    Py_CLEAR(msg);
done:
    for (int j = 0; j < T->nfields; j++) Py_XDECREF(vals[j]);
    return msg;
}

/* ---------------------------------------------------------------------------------------- */
/* Decoder                                                                                  */
/* ---------------------------------------------------------------------------------------- */

static PyObject *ENVELOPE_KEYS[6]; /* type, session, step, stamp, sender, msg */

static const Type *find_type(const Decoder *D, const char *s, Py_ssize_t n) {
    for (int i = 0; i < D->ntypes; i++)
        if (D->types[i].name_len == n && memcmp(D->types[i].name, s, n) == 0) return &D->types[i];
    return NULL;
}

static int role_ok(const Type *T, const char *sender, Py_ssize_t n) {
    Py_ssize_t cut = 0;
    while (cut < n && sender[cut] != '/') cut++;
    for (int i = 0; i < T->nroles; i++)
        if (T->role_len[i] == cut && memcmp(T->roles[i], sender, cut) == 0) return 1;
    return 0;
}

static PyObject *Decoder_decode(Decoder *D, PyObject *const *args, Py_ssize_t nargs) {
    /* decode(payload, expected, step, min_step, max_step, body) */
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "decode(payload, expected, step, min_step, max_step, body)");
        return NULL;
    }
    PyObject *payload = args[0], *expected = args[1];
    if (!WIRE_NATIVE || !PyBytes_CheckExact(payload)) Py_RETURN_NONE;
    int64_t step_want = 0, min_step = 0, max_step = 0;
    int has_step = args[2] != Py_None, has_min = args[3] != Py_None, has_max = args[4] != Py_None;
    if ((has_step && !PyLong_CheckExact(args[2])) || (has_min && !PyLong_CheckExact(args[3])) ||
        (has_max && !PyLong_CheckExact(args[4])))
        Py_RETURN_NONE;
    if (has_step) step_want = PyLong_AsLongLong(args[2]);
    if (has_min) min_step = PyLong_AsLongLong(args[3]);
    if (has_max) max_step = PyLong_AsLongLong(args[4]);
    if (PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    int body = PyObject_IsTrue(args[5]);
    if (body < 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    Py_ssize_t len = PyBytes_GET_SIZE(payload);
    if (D->has_max_payload && len > D->max_payload) Py_RETURN_NONE;
    Rd r = {(const uint8_t *)PyBytes_AS_STRING(payload), NULL};
    r.end = r.p + len;

    /* the envelope: exactly its seven fields, once each */
    Py_ssize_t n;
    if (!rd_map(&r, &n) || n != 7) Py_RETURN_NONE;
    int seen = 0;
    int64_t v = -1, step = -1, stamp = 0;
    const char *typ = NULL, *sess = NULL, *sender = NULL;
    Py_ssize_t typ_n = 0, sess_n = 0, sender_n = 0;
    Rd body_at = {NULL, NULL};
    for (Py_ssize_t k = 0; k < 7; k++) {
        const char *key;
        Py_ssize_t kn;
        int bit, ok;
        if (!rd_str(&r, &key, &kn)) Py_RETURN_NONE;
        if (eq(key, kn, "v")) { bit = 1; ok = rd_int(&r, &v); }
        else if (eq(key, kn, "type")) { bit = 2; ok = rd_str(&r, &typ, &typ_n); }
        else if (eq(key, kn, "session")) { bit = 4; ok = rd_str(&r, &sess, &sess_n); }
        else if (eq(key, kn, "step")) { bit = 8; ok = rd_int(&r, &step); }
        else if (eq(key, kn, "stamp")) { bit = 16; ok = rd_int(&r, &stamp); }
        else if (eq(key, kn, "sender")) { bit = 32; ok = rd_str(&r, &sender, &sender_n); }
        else if (eq(key, kn, "body")) { bit = 64; body_at = r; ok = skip(&r, 0); }
        else Py_RETURN_NONE;
        if (!ok || (seen & bit)) Py_RETURN_NONE;
        seen |= bit;
    }
    if (r.p != r.end || v != 1 || step < 0) Py_RETURN_NONE;
    const Type *T = find_type(D, typ, typ_n);
    if (T == NULL) Py_RETURN_NONE;

    /* the policy and the caller's window (messages.Codec.decode's checks) */
    if (sess_n != D->session_len || memcmp(sess, D->session_utf8, sess_n) != 0) Py_RETURN_NONE;
    if (D->has_max_step && step > D->max_step) Py_RETURN_NONE;
    if ((has_step && step != step_want) || (has_min && step < min_step) ||
        (has_max && step > max_step))
        Py_RETURN_NONE;
    if (body && expected != Py_None && expected != T->cls) {
        int sub = PyObject_IsSubclass(T->cls, expected);
        if (sub != 1) {
            PyErr_Clear();
            Py_RETURN_NONE;
        }
    }
    PyObject *py_sender = PyUnicode_DecodeASCII(sender, sender_n, NULL);
    if (py_sender == NULL) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    if (D->members != Py_None) {
        int in = PySet_Contains(D->members, py_sender);
        if (in != 1 || !role_ok(T, sender, sender_n)) {
            PyErr_Clear();
            Py_DECREF(py_sender);
            Py_RETURN_NONE;
        }
    }
    PyObject *msg = Py_None;
    Py_INCREF(msg);
    if (body) {
        Py_DECREF(msg);
        msg = rd_body(D, T, &body_at);
        if (msg == NULL) {
            Py_DECREF(py_sender);
            Py_RETURN_NONE;
        }
    }
    PyObject *vals[6] = {T->pyname, D->session, PyLong_FromLongLong(step),
                         PyLong_FromLongLong(stamp), py_sender, msg};
    PyObject *env = NULL, *dict = NULL;
    if (vals[2] == NULL || vals[3] == NULL) goto fail;
    env = ((PyTypeObject *)D->envelope_cls)->tp_alloc((PyTypeObject *)D->envelope_cls, 0);
    if (env == NULL) goto fail;
    dict = PyObject_GenericGetDict(env, NULL);
    if (dict == NULL) goto fail;
    for (int i = 0; i < 6; i++)
        if (PyDict_SetItem(dict, ENVELOPE_KEYS[i], vals[i]) < 0) goto fail;
    Py_DECREF(dict);
    Py_XDECREF(vals[2]);
    Py_XDECREF(vals[3]);
    Py_DECREF(py_sender);
    Py_DECREF(msg);
    return env;
fail:
    PyErr_Clear();
    Py_XDECREF(dict);
    Py_XDECREF(env);
    Py_XDECREF(vals[2]);
    Py_XDECREF(vals[3]);
    Py_DECREF(py_sender);
    Py_DECREF(msg);
    Py_RETURN_NONE;
}

static int copy_name(char *dst, size_t cap, Py_ssize_t *len, PyObject *s, const char *what) {
    Py_ssize_t n;
    const char *u = PyUnicode_AsUTF8AndSize(s, &n);
    if (u == NULL) return -1;
    if ((size_t)n >= cap) {
        PyErr_Format(PyExc_ValueError, "%s %R: longer than %zu bytes", what, s, cap - 1);
        return -1;
    }
    memcpy(dst, u, n);
    dst[n] = 0;
    *len = n;
    return 0;
}

static int check_of(const char *name) {
    static const struct { const char *name; int check; } table[] = {
        {"sensing", C_SENSING}, {"truth", C_TRUTH}, {"robot_report", C_REPORT},
        {"posterior", C_POSTERIOR}, {"robot_poses", C_POSES}, {"target_belief", C_BELIEF},
        {"proposal", C_PROPOSAL}, {"command", C_NONE}, {"relative_pose", C_RELPOSE},
    };
    for (size_t i = 0; i < sizeof(table) / sizeof(table[0]); i++)
        if (strcmp(table[i].name, name) == 0) return table[i].check;
    return -1;
}

/* the fields each check reads, by name, with the kind it must be */
static const struct {
    int check;
    const char *names[MAX_NEEDS];
    int kinds[MAX_NEEDS];
} NEEDS[] = {
    {C_SENSING, {"dt", "rel", "landmarks", "target"}, {K_ARRAY, K_ARRAY, K_ARRAY, K_ARRAY}},
    {C_TRUTH, {"ids", "target"}, {K_ARRAY, K_ARRAY}},
    {C_REPORT, {"rel", "landmarks", "target", "cov"}, {K_ARRAY, K_ARRAY, K_ARRAY, K_ARRAY}},
    {C_POSTERIOR, {"ids", "P", "accepted", "rejected"}, {K_ARRAY, K_ARRAY, K_INT, K_INT}},
    {C_POSES, {"ids", "P"}, {K_ARRAY, K_ARRAY}},
    {C_BELIEF,
     {"x_post", "P_post", "P_pred", "order", "objective0", "max_sweeps", "rtol", "ids", "P"},
     {K_ARRAY, K_ARRAY, K_ARRAY, K_ARRAY, K_FLOAT, K_INT, K_FLOAT, K_ARRAY, K_ARRAY}},
    {C_PROPOSAL, {"sweep", "turn", "ss", "objective", "prev_objective"},
     {K_INT, K_INT, K_ARRAY, K_FLOAT, K_FLOAT}},
    {C_RELPOSE, {"P"}, {K_ARRAY}},
};

static int resolve_checks(Type *T) {
    for (size_t i = 0; i < sizeof(NEEDS) / sizeof(NEEDS[0]); i++) {
        if (NEEDS[i].check != T->check) continue;
        for (int k = 0; k < MAX_NEEDS && NEEDS[i].names[k] != NULL; k++) {
            int j = 0;
            while (j < T->nfields && strcmp(T->f[j].name, NEEDS[i].names[k]) != 0) j++;
            if (j == T->nfields || T->f[j].kind != NEEDS[i].kinds[k]) {
                PyErr_Format(PyExc_ValueError, "%s: its checks need field %s of kind %d",
                             T->name, NEEDS[i].names[k], NEEDS[i].kinds[k]);
                return -1;
            }
            T->ix[k] = j;
        }
    }
    return 0;
}

/* One type's plan: (name, cls, roles, fields); fields: (name, kind, shape, dtype, npy, size),
 * shape of ints (< 0: symbolic, its slot), dtype the wire's string ("" unless an array). */
static int load_type(Type *T, PyObject *plan) {
    PyObject *name, *cls, *roles, *fields;
    if (!PyArg_ParseTuple(plan, "UOOO", &name, &cls, &roles, &fields)) return -1;
    if (copy_name(T->name, sizeof T->name, &T->name_len, name, "type")) return -1;
    if (!PyType_Check(cls)) {
        PyErr_Format(PyExc_TypeError, "%R: not a class", cls);
        return -1;
    }
    T->cls = cls;
    Py_INCREF(cls);
    T->pyname = name;
    Py_INCREF(name);
    T->check = check_of(T->name);
    PyObject *rs = PySequence_Fast(roles, "roles: a sequence");
    if (rs == NULL) return -1;
    Py_ssize_t nr = PySequence_Fast_GET_SIZE(rs);
    if (nr > MAX_ROLES) nr = 0;
    T->nroles = (int)nr;
    for (Py_ssize_t i = 0; i < nr; i++)
        if (copy_name(T->roles[i], sizeof T->roles[i], &T->role_len[i],
                      PySequence_Fast_GET_ITEM(rs, i), "role")) {
            Py_DECREF(rs);
            return -1;
        }
    Py_DECREF(rs);
    PyObject *fs = PySequence_Fast(fields, "fields: a sequence");
    if (fs == NULL) return -1;
    Py_ssize_t nf = PySequence_Fast_GET_SIZE(fs);
    if (nf > MAX_FIELDS) {
        Py_DECREF(fs);
        PyErr_Format(PyExc_ValueError, "%s: more than %d fields", T->name, MAX_FIELDS);
        return -1;
    }
    T->nfields = (int)nf;
    for (Py_ssize_t j = 0; j < nf; j++) {
        Field *F = &T->f[j];
        PyObject *fname, *shape, *dtype;
        int kind, npy, size;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(fs, j), "UiOUii", &fname, &kind, &shape,
                              &dtype, &npy, &size) ||
            copy_name(F->name, sizeof F->name, &F->name_len, fname, "field") ||
            copy_name(F->dtype, sizeof F->dtype, &F->dtype_len, dtype, "dtype")) {
            Py_DECREF(fs);
            return -1;
        }
        Py_INCREF(fname);
        F->pyname = fname;
        PyUnicode_InternInPlace(&F->pyname);
        F->kind = kind;
        F->npy_type = npy == 'f' ? NPY_DOUBLE : NPY_INT64;
        F->itemsize = size;
        F->is_float = npy == 'f';
        F->rank = 0;
        if (kind == K_ARRAY) {
            PyObject *ss = PySequence_Fast(shape, "shape: a sequence");
            if (ss == NULL) {
                Py_DECREF(fs);
                return -1;
            }
            Py_ssize_t rank = PySequence_Fast_GET_SIZE(ss);
            int bad = rank > MAX_RANK || size != 8 || (npy != 'f' && npy != 'i');
            for (Py_ssize_t d = 0; d < rank && !bad; d++) {
                long x = PyLong_AsLong(PySequence_Fast_GET_ITEM(ss, d));
                if (x == -1 && PyErr_Occurred()) bad = 1;
                else if (x < -MAX_SYM) bad = 1;
                else F->shape[d] = (int)x;
            }
            Py_DECREF(ss);
            if (bad) {
                Py_DECREF(fs);
                if (!PyErr_Occurred())
                    PyErr_Format(PyExc_ValueError, "%s.%s: an array this decoder cannot take",
                                 T->name, F->name);
                return -1;
            }
            F->rank = (int)rank;
        }
    }
    Py_DECREF(fs);
    if (T->check >= 0 && resolve_checks(T)) return -1;
    return 0;
}

static void clear_type(Type *T) {
    Py_CLEAR(T->cls);
    Py_CLEAR(T->pyname);
    for (int j = 0; j < MAX_FIELDS; j++) Py_CLEAR(T->f[j].pyname);
}

/* Every plan of ``plans`` into ``types`` (``*ntypes`` of them); ``checked_only``: a type this
 * file has no value checks for is left out (the decoder declines it). -1 with an error set. */
static int load_plans(Type *types, int *ntypes, PyObject *plans, int checked_only) {
    PyObject *ps = PySequence_Fast(plans, "plans: a sequence");
    if (ps == NULL) return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(ps);
    if (n > MAX_TYPES) {
        Py_DECREF(ps);
        PyErr_Format(PyExc_ValueError, "more than %d message types", MAX_TYPES);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        Type *T = &types[*ntypes];
        memset(T, 0, sizeof *T);
        int rc = load_type(T, PySequence_Fast_GET_ITEM(ps, i));
        if (rc || (checked_only && T->check < 0)) {
            clear_type(T);
            if (rc) {
                Py_DECREF(ps);
                return -1;
            }
            continue;
        }
        (*ntypes)++;
    }
    Py_DECREF(ps);
    return 0;
}

static int Decoder_init(Decoder *D, PyObject *args, PyObject *kw) {
    static char *kwlist[] = {"plans", "envelope", "session", "members", "robots", "landmarks",
                             "max_step", "max_payload", NULL};
    PyObject *plans, *env, *session, *members, *robots, *landmarks, *max_step, *max_payload;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOUOOOOO", kwlist, &plans, &env, &session,
                                     &members, &robots, &landmarks, &max_step, &max_payload))
        return -1;
    if (D->ntypes) {
        PyErr_SetString(PyExc_RuntimeError, "a Decoder is initialized once");
        return -1;
    }
    if (!PyType_Check(env)) {
        PyErr_SetString(PyExc_TypeError, "envelope: a class");
        return -1;
    }
    if (load_plans(D->types, &D->ntypes, plans, 1)) return -1;
    D->envelope_cls = env;
    Py_INCREF(env);
    D->session = session;
    Py_INCREF(session);
    D->session_utf8 = PyUnicode_AsUTF8AndSize(session, &D->session_len);
    if (D->session_utf8 == NULL) return -1;
    if (members != Py_None && !PyFrozenSet_Check(members)) {
        PyErr_SetString(PyExc_TypeError, "members: a frozenset or None");
        return -1;
    }
    D->members = members;
    Py_INCREF(members);
    if (robots != Py_None) {
        PyObject *rs = PySequence_Fast(robots, "robots: a sequence of ints");
        if (rs == NULL) return -1;
        Py_ssize_t nr = PySequence_Fast_GET_SIZE(rs);
        D->robots = PyMem_Malloc(sizeof(int64_t) * (nr ? nr : 1));
        D->nrobots = nr;
        for (Py_ssize_t i = 0; i < nr; i++) {
            D->robots[i] = PyLong_AsLongLong(PySequence_Fast_GET_ITEM(rs, i));
            for (Py_ssize_t j = i; j > 0 && D->robots[j - 1] > D->robots[j]; j--) {
                int64_t t = D->robots[j];
                D->robots[j] = D->robots[j - 1];
                D->robots[j - 1] = t;
            }
        }
        Py_DECREF(rs);
        if (PyErr_Occurred()) return -1;
    }
#define OPT(obj, flag, field)                                  \
    if (obj != Py_None) {                                      \
        D->flag = 1;                                           \
        D->field = PyLong_AsLongLong(obj);                     \
        if (D->field == -1 && PyErr_Occurred()) return -1;     \
    }
    OPT(landmarks, has_landmarks, landmarks)
    OPT(max_step, has_max_step, max_step)
    OPT(max_payload, has_max_payload, max_payload)
#undef OPT
    return 0;
}

static void Decoder_dealloc(Decoder *D) {
    for (int i = 0; i < D->ntypes; i++) clear_type(&D->types[i]);
    Py_XDECREF(D->envelope_cls);
    Py_XDECREF(D->session);
    Py_XDECREF(D->members);
    PyMem_Free(D->robots);
    Py_TYPE(D)->tp_free((PyObject *)D);
}

static PyObject *Decoder_types(Decoder *D, PyObject *Py_UNUSED(unused)) {
    PyObject *out = PyList_New(0);
    for (int i = 0; out != NULL && i < D->ntypes; i++)
        if (PyList_Append(out, D->types[i].pyname) < 0) Py_CLEAR(out);
    return out;
}

static PyMethodDef Decoder_methods[] = {
    {"decode", (PyCFunction)(void (*)(void))Decoder_decode, METH_FASTCALL,
     "decode(payload, expected, step, min_step, max_step, body) -> Envelope or None\n\n"
     "The message, decoded and validated as messages.Codec.decode would accept it; None when "
     "this path is not sure (the Python path decides)."},
    {"types", (PyCFunction)Decoder_types, METH_NOARGS, "the message types this decoder takes"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject DecoderType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "activesense.runtime._wire.Decoder",
    .tp_basicsize = sizeof(Decoder),
    .tp_dealloc = (destructor)Decoder_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Decoder(plans, envelope, session, members, robots, landmarks, max_step, "
              "max_payload): one codec's compiled path (see the module's docstring).",
    .tp_methods = Decoder_methods,
    .tp_init = (initproc)Decoder_init,
    .tp_new = PyType_GenericNew,
};


/* ---------------------------------------------------------------------------------------- */
/* Encoder                                                                                  */
/* ---------------------------------------------------------------------------------------- */

/* One call for messages._fast_encoder's bytes (msgpack's own, as msgspec writes them: ints in
 * their shortest form, floats as float64, maps, strs and bins with the shortest header): the
 * envelope and the body of a message whose arrays are C-contiguous ndarrays of their wire
 * dtype; None for anything else (the Python encoder converts it). */

typedef struct {
    PyObject_HEAD
    int ntypes;
    Type types[MAX_TYPES];
} Encoder;

typedef struct {
    char *p, *end;
} Wr;

static inline void w_raw(Wr *w, const void *src, size_t n) {
    memcpy(w->p, src, n);
    w->p += n;
}

static inline void w_be(Wr *w, uint8_t head, uint64_t v, int n) {
    *w->p++ = (char)head;
    for (int i = n - 1; i >= 0; i--) *w->p++ = (char)((v >> (8 * i)) & 0xff);
}

static void w_int(Wr *w, int64_t v) {
    if (v >= 0) {
        if (v < 128) *w->p++ = (char)v;
        else if (v <= 0xff) w_be(w, 0xcc, (uint64_t)v, 1);
        else if (v <= 0xffff) w_be(w, 0xcd, (uint64_t)v, 2);
        else if (v <= 0xffffffffLL) w_be(w, 0xce, (uint64_t)v, 4);
        else w_be(w, 0xcf, (uint64_t)v, 8);
    } else {
        if (v >= -32) *w->p++ = (char)(int8_t)v;
        else if (v >= -128) w_be(w, 0xd0, (uint64_t)(uint8_t)(int8_t)v, 1);
        else if (v >= -32768) w_be(w, 0xd1, (uint64_t)(uint16_t)(int16_t)v, 2);
        else if (v >= -2147483648LL) w_be(w, 0xd2, (uint64_t)(uint32_t)(int32_t)v, 4);
        else w_be(w, 0xd3, (uint64_t)v, 8);
    }
}

static void w_float(Wr *w, double d) {
    uint64_t u;
    memcpy(&u, &d, 8);
    w_be(w, 0xcb, u, 8);
}

static void w_str(Wr *w, const char *s, Py_ssize_t n) {
    if (n < 32) *w->p++ = (char)(0xa0 | n);
    else if (n <= 0xff) w_be(w, 0xd9, (uint64_t)n, 1);
    else if (n <= 0xffff) w_be(w, 0xda, (uint64_t)n, 2);
    else w_be(w, 0xdb, (uint64_t)n, 4);
    w_raw(w, s, n);
}

static void w_bin(Wr *w, const void *s, Py_ssize_t n) {
    if (n <= 0xff) w_be(w, 0xc4, (uint64_t)n, 1);
    else if (n <= 0xffff) w_be(w, 0xc5, (uint64_t)n, 2);
    else w_be(w, 0xc6, (uint64_t)n, 4);
    w_raw(w, s, n);
}

static void w_map(Wr *w, Py_ssize_t n) {
    if (n < 16) *w->p++ = (char)(0x80 | n);
    else if (n <= 0xffff) w_be(w, 0xde, (uint64_t)n, 2);
    else w_be(w, 0xdf, (uint64_t)n, 4);
}

static void w_array(Wr *w, Py_ssize_t n) {
    if (n < 16) *w->p++ = (char)(0x90 | n);
    else if (n <= 0xffff) w_be(w, 0xdc, (uint64_t)n, 2);
    else w_be(w, 0xdd, (uint64_t)n, 4);
}

#define W_LIT(w, lit) w_str(w, lit, (Py_ssize_t)(sizeof(lit) - 1))

/* a scalar field's value as the fast encoder casts it (float(), int(), bool(), str()) */
typedef struct {
    int kind;
    double d;
    int64_t i;
    int b;
    PyObject *s; /* a new reference to a str (K_STR) */
} Scalar;

static PyObject *Encoder_encode(Encoder *E, PyObject *const *args, Py_ssize_t nargs) {
    /* encode(msg, session, step, stamp, sender) */
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "encode(msg, session, step, stamp, sender)");
        return NULL;
    }
    PyObject *msg = args[0], *session = args[1], *sender = args[4];
    if (!WIRE_NATIVE || !PyUnicode_CheckExact(session) || !PyUnicode_CheckExact(sender) ||
        !PyLong_CheckExact(args[2]) || !PyLong_CheckExact(args[3]))
        Py_RETURN_NONE;
    const Type *T = NULL;
    for (int i = 0; i < E->ntypes; i++)
        if ((PyObject *)Py_TYPE(msg) == E->types[i].cls) T = &E->types[i];
    if (T == NULL) Py_RETURN_NONE;
    int overflow = 0;
    int64_t step = PyLong_AsLongLongAndOverflow(args[2], &overflow);
    if (overflow) Py_RETURN_NONE;
    int64_t stamp = PyLong_AsLongLongAndOverflow(args[3], &overflow);
    if (overflow) Py_RETURN_NONE;
    Py_ssize_t sess_n, sender_n;
    const char *sess = PyUnicode_AsUTF8AndSize(session, &sess_n);
    const char *snd = sess ? PyUnicode_AsUTF8AndSize(sender, &sender_n) : NULL;
    if (snd == NULL) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    PyObject *dict = PyObject_GenericGetDict(msg, NULL);
    if (dict == NULL) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    PyObject *vals[MAX_FIELDS] = {NULL}; /* held: a field's __float__ (or the like) may run
                                            code that changes the message's dict */
    Scalar sc[MAX_FIELDS];
    PyObject *out = NULL;
    Py_ssize_t size = 128 + sess_n + sender_n + T->name_len;
    int j, filled = 0; /* sc[:filled] and vals[:filled] are set (released at the end) */
    for (j = 0; j < T->nfields; j++) {
        const Field *F = &T->f[j];
        PyObject *v = PyDict_GetItemWithError(dict, F->pyname);
        sc[j].s = NULL;
        filled = j + 1;
        sc[j].kind = F->kind;
        if (v == NULL) goto decline; /* an attribute elsewhere than the instance: Python's */
        Py_INCREF(v);
        vals[j] = v;
        size += 64 + F->name_len;
        if (F->kind == K_ARRAY) {
            if (!PyArray_CheckExact(v)) goto decline;
            PyArrayObject *a = (PyArrayObject *)v;
            PyArray_Descr *dt = PyArray_DESCR(a);
            if (dt->type_num != F->npy_type || !PyArray_ISNBO(dt->byteorder) ||
                !PyArray_IS_C_CONTIGUOUS(a) || PyArray_NDIM(a) > 16)
                goto decline;
            size += PyArray_NBYTES(a) + 9 * PyArray_NDIM(a);
        } else if (F->kind == K_FLOAT) {
            sc[j].d = PyFloat_CheckExact(v) ? PyFloat_AS_DOUBLE(v) : PyFloat_AsDouble(v);
            if (sc[j].d == -1.0 && PyErr_Occurred()) goto decline;
        } else if (F->kind == K_INT) {
            if (PyLong_CheckExact(v)) {
                sc[j].i = PyLong_AsLongLongAndOverflow(v, &overflow);
            } else {
                PyObject *n = PyNumber_Long(v);
                if (n == NULL) goto decline;
                sc[j].i = PyLong_AsLongLongAndOverflow(n, &overflow);
                Py_DECREF(n);
            }
            if (overflow || (sc[j].i == -1 && PyErr_Occurred())) goto decline;
        } else if (F->kind == K_BOOL) {
            sc[j].b = PyObject_IsTrue(v);
            if (sc[j].b < 0) goto decline;
        } else {
            sc[j].s = PyObject_Str(v);
            if (sc[j].s == NULL) goto decline;
            Py_ssize_t n;
            if (PyUnicode_AsUTF8AndSize(sc[j].s, &n) == NULL) goto decline;
            size += n;
        }
    }
    out = PyBytes_FromStringAndSize(NULL, size);
    if (out == NULL) goto decline;
    Wr w = {PyBytes_AS_STRING(out), PyBytes_AS_STRING(out) + size};
    w_map(&w, 7);
    W_LIT(&w, "v");
    w_int(&w, 1);
    W_LIT(&w, "type");
    w_str(&w, T->name, T->name_len);
    W_LIT(&w, "session");
    w_str(&w, sess, sess_n);
    W_LIT(&w, "step");
    w_int(&w, step);
    W_LIT(&w, "stamp");
    w_int(&w, stamp);
    W_LIT(&w, "sender");
    w_str(&w, snd, sender_n);
    W_LIT(&w, "body");
    w_map(&w, T->nfields);
    for (j = 0; j < T->nfields; j++) {
        const Field *F = &T->f[j];
        w_str(&w, F->name, F->name_len);
        if (F->kind == K_ARRAY) {
            PyArrayObject *a = (PyArrayObject *)vals[j];
            int nd = PyArray_NDIM(a);
            if (w.end - w.p < PyArray_NBYTES(a) + 9 * nd + 64) goto decline; /* changed since */
            w_map(&w, 3);
            W_LIT(&w, "dtype");
            w_str(&w, F->dtype, F->dtype_len);
            W_LIT(&w, "shape");
            w_array(&w, nd);
            for (int d = 0; d < nd; d++) w_int(&w, (int64_t)PyArray_DIM(a, d));
            W_LIT(&w, "data");
            w_bin(&w, PyArray_DATA(a), PyArray_NBYTES(a));
        } else if (F->kind == K_FLOAT) {
            w_float(&w, sc[j].d);
        } else if (F->kind == K_INT) {
            w_int(&w, sc[j].i);
        } else if (F->kind == K_BOOL) {
            *w.p++ = sc[j].b ? (char)0xc3 : (char)0xc2;
        } else {
            Py_ssize_t n;
            const char *u = PyUnicode_AsUTF8AndSize(sc[j].s, &n);
            w_str(&w, u, n);
        }
    }
    for (int k = 0; k < filled; k++) {
        Py_XDECREF(sc[k].s);
        Py_XDECREF(vals[k]);
    }
    Py_DECREF(dict);
    if (_PyBytes_Resize(&out, w.p - PyBytes_AS_STRING(out)) < 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    return out;
decline:
    PyErr_Clear();
    for (int k = 0; k < filled; k++) {
        Py_XDECREF(sc[k].s);
        Py_XDECREF(vals[k]);
    }
    Py_XDECREF(out);
    Py_DECREF(dict);
    Py_RETURN_NONE;
}

static int Encoder_init(Encoder *E, PyObject *args, PyObject *kw) {
    static char *kwlist[] = {"plans", NULL};
    PyObject *plans;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "O", kwlist, &plans)) return -1;
    if (E->ntypes) {
        PyErr_SetString(PyExc_RuntimeError, "an Encoder is initialized once");
        return -1;
    }
    return load_plans(E->types, &E->ntypes, plans, 0);
}

static void Encoder_dealloc(Encoder *E) {
    for (int i = 0; i < E->ntypes; i++) clear_type(&E->types[i]);
    Py_TYPE(E)->tp_free((PyObject *)E);
}

static PyMethodDef Encoder_methods[] = {
    {"encode", (PyCFunction)(void (*)(void))Encoder_encode, METH_FASTCALL,
     "encode(msg, session, step, stamp, sender) -> bytes or None\n\n"
     "The envelope's msgpack bytes, as messages._fast_encoder writes them; None for a message "
     "this path does not take (an array to convert, a type it was not given)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject EncoderType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "activesense.runtime._wire.Encoder",
    .tp_basicsize = sizeof(Encoder),
    .tp_dealloc = (destructor)Encoder_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Encoder(plans): the encoder's compiled path (see the module's docstring).",
    .tp_methods = Encoder_methods,
    .tp_init = (initproc)Encoder_init,
    .tp_new = PyType_GenericNew,
};

/* ---------------------------------------------------------------------------------------- */
/* The mailbox's hot path                                                                   */
/* ---------------------------------------------------------------------------------------- */

/* MailCore: the base of activesense.runtime.mailbox.Mailbox. Its put, _take_in, wait, wait_one
 * and next are mailbox.PyMailbox's, line for line (the same acceptance, the same rejections with
 * the same reasons and details, the same state after), in one C call each: a wait takes in
 * sample after sample from the inbox's queue, decodes each by the codec's Decoder (above,
 * without a Python frame), files it and claims what it waits for, where the Python path makes
 * some twenty calls of its own a message (docs/cpu.md, sixth session). The state is the
 * Python subclass's too (the members below): its rare paths (advance, newest, wait_up's outer
 * loop, a joining process's trim) stay Python. tests/runtime/test_runtime_mailbox.py runs
 * every test on both and holds them to each other over random sequences. */

typedef struct {
    PyObject_HEAD
    PyObject *codec;       /* messages.Codec */
    PyObject *box;         /* bus.Inbox */
    PyObject *kept;        /* dict: (type, step) -> list of Envelope */
    PyObject *seen;        /* dict: step -> dict: (type, sender, stamp) -> bytes */
    PyObject *ahead;       /* int or None */
    PyObject *window;      /* int or None */
    PyObject *sample_type; /* zenoh.Sample (or None): what the inbox's queue hands over raw */
    PyObject *timeout;     /* mailbox.Timeout */
    PyObject *decode;      /* None, or what decodes instead of the Decoder (the timers') */
    long long floor;
    Py_ssize_t n_kept;
    Py_ssize_t max_kept;
    char joining;
} Mail;

enum {
    MS_Q, MS_LIMIT, MS_QSIZE, MS_GET_NOWAIT, MS_GET, MS_KEY_EXPR, MS_PAYLOAD, MS_TO_BYTES,
    MS_COMPILED, MS_SESSION, MS_POLICY, MS_RECEIVED, MS_DECODE, MS_REVOKE, MS_KEEP_NEWEST,
    MS_TYPEATTR, MS_N
};
static PyObject *MS[MS_N]; /* interned names, by MS_* */
static const char *MS_NAMES[MS_N] = {
    "_q", "limit", "qsize", "get_nowait", "get", "key_expr", "payload", "to_bytes",
    "_compiled", "session", "policy", "received", "decode", "revoke", "_keep_newest", "TYPE",
};
static PyObject *QueueEmpty; /* _queue.Empty */

static double mono(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts); /* time.monotonic()'s clock on Linux */
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int mail_ready(Mail *M) {
    if (M->codec == NULL || M->box == NULL || M->kept == NULL || M->seen == NULL ||
        M->window == NULL || M->ahead == NULL || M->timeout == NULL || M->sample_type == NULL ||
        M->decode == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "MailCore: its state was not set (Mailbox.__init__)");
        return 0;
    }
    if (!PyDict_Check(M->kept) || !PyDict_Check(M->seen)) {
        PyErr_SetString(PyExc_TypeError, "MailCore: _kept and _seen must be dicts");
        return 0;
    }
    return 1;
}

static int mail_revoke(Mail *M, const char *reason, PyObject *detail) {
    /* codec.revoke(reason, detail); steals detail */
    if (detail == NULL) return -1;
    PyObject *r = PyUnicode_FromString(reason);
    if (r == NULL) {
        Py_DECREF(detail);
        return -1;
    }
    PyObject *args[3] = {M->codec, r, detail};
    PyObject *out = PyObject_VectorcallMethod(MS[MS_REVOKE], args, 3, NULL);
    Py_DECREF(r);
    Py_DECREF(detail);
    if (out == NULL) return -1;
    Py_DECREF(out);
    return 0;
}

/* The next item of the inbox (bus.Inbox.get): 1 with *item (a new reference), 0 when none came
 * by the deadline, -1 on an error. */
static int inbox_get(Mail *M, double deadline, PyObject **item) {
    *item = NULL;
    PyObject *box = M->box;
    PyObject *q = PyObject_GetAttr(box, MS[MS_Q]);
    if (q == NULL) return -1;
    PyObject *lim = PyObject_GetAttr(box, MS[MS_LIMIT]);
    long long limit = lim == NULL ? -1 : PyLong_AsLongLong(lim);
    Py_XDECREF(lim);
    if (limit == -1 && PyErr_Occurred()) goto fail;
    PyObject *args[2] = {q, NULL};
    PyObject *nobj = PyObject_VectorcallMethod(MS[MS_QSIZE], args, 1, NULL);
    if (nobj == NULL) goto fail;
    long long n = PyLong_AsLongLong(nobj);
    Py_DECREF(nobj);
    if (n == -1 && PyErr_Occurred()) goto fail;
    PyObject *it;
    if (n > limit) { /* a flood: the inbox's own get drops the oldest and converts */
        PyObject *d = PyFloat_FromDouble(deadline);
        if (d == NULL) goto fail;
        PyObject *a2[2] = {box, d};
        it = PyObject_VectorcallMethod(MS[MS_GET], a2, 2, NULL);
        Py_DECREF(d);
        Py_DECREF(q);
        if (it == NULL) return -1;
        if (it == Py_None) {
            Py_DECREF(it);
            return 0;
        }
        *item = it;
        return 1;
    }
    if (n > 0) {
        it = PyObject_VectorcallMethod(MS[MS_GET_NOWAIT], args, 1, NULL);
    } else {
        double timeout = deadline - mono();
        if (timeout <= 0) {
            Py_DECREF(q);
            return 0;
        }
        PyObject *t = PyFloat_FromDouble(timeout);
        if (t == NULL) goto fail;
        PyObject *a3[3] = {q, Py_True, t};
        it = PyObject_VectorcallMethod(MS[MS_GET], a3, 3, NULL);
        Py_DECREF(t);
        if (it == NULL && PyErr_ExceptionMatches(QueueEmpty)) {
            PyErr_Clear();
            Py_DECREF(q);
            return 0;
        }
    }
    Py_DECREF(q);
    if (it == NULL) return -1;
    if (M->sample_type != Py_None && (PyObject *)Py_TYPE(it) == M->sample_type) {
        /* (str(sample.key_expr), sample.payload.to_bytes()) */
        PyObject *ke = PyObject_GetAttr(it, MS[MS_KEY_EXPR]);
        PyObject *key = ke == NULL ? NULL : PyObject_Str(ke);
        Py_XDECREF(ke);
        PyObject *pl = key == NULL ? NULL : PyObject_GetAttr(it, MS[MS_PAYLOAD]);
        PyObject *payload = NULL;
        if (pl != NULL) {
            PyObject *a1[1] = {pl};
            payload = PyObject_VectorcallMethod(MS[MS_TO_BYTES], a1, 1, NULL);
            Py_DECREF(pl);
        }
        Py_DECREF(it);
        if (payload == NULL) {
            Py_XDECREF(key);
            return -1;
        }
        it = PyTuple_Pack(2, key, payload);
        Py_DECREF(key);
        Py_DECREF(payload);
        if (it == NULL) return -1;
    }
    *item = it;
    return 1;
fail:
    Py_DECREF(q);
    return -1;
}

/* Does sender publish on data key ``key`` (mailbox._key_matches)? 1 yes, 0 no, -1 error. */
static int key_matches(PyObject *key, PyObject *sender) {
    PyObject *ks = PyUnicode_CheckExact(key) ? (Py_INCREF(key), key) : PyObject_Str(key);
    if (ks == NULL) return -1;
    Py_ssize_t kn, sn;
    const char *k = PyUnicode_AsUTF8AndSize(ks, &kn);
    const char *s = PyUnicode_Check(sender) ? PyUnicode_AsUTF8AndSize(sender, &sn) : NULL;
    if (k == NULL || s == NULL) {
        Py_DECREF(ks);
        if (PyErr_Occurred()) return -1;
        return 0; /* a sender that is no str is no one's */
    }
    const char *cut[6];
    int parts = 1;
    cut[0] = k;
    for (Py_ssize_t i = 0; i < kn; i++)
        if (k[i] == '/') {
            if (parts < 6) cut[parts] = k + i + 1;
            parts++;
        }
    int ok = 1;
    if (parts == 5 && cut[1] - cut[0] - 1 == 11 && memcmp(k, "activesense", 11) == 0) {
        const char *role = cut[2], *ident = cut[3];
        Py_ssize_t rn = cut[3] - cut[2] - 1, in = cut[4] - cut[3] - 1;
        if (rn == 2 && memcmp(role, "hw", 2) == 0)
            ok = (sn == 5 && memcmp(s, "sim/0", 5) == 0) ||
                 (sn == 3 + in && memcmp(s, "hw/", 3) == 0 && memcmp(s + 3, ident, in) == 0);
        else
            ok = sn == rn + 1 + in && memcmp(s, role, rn) == 0 && s[rn] == '/' &&
                 memcmp(s + rn + 1, ident, in) == 0;
    }
    Py_DECREF(ks);
    return ok;
}

/* codec.decode(payload, min_step=floor): the Decoder's path without a frame where the codec's
 * compiled decoder is set (counted received as Codec.decode counts it), else the codec's. */
static PyObject *mail_decode(Mail *M, PyObject *payload) {
    PyObject *floor = PyLong_FromLongLong(M->floor);
    if (floor == NULL) return NULL;
    PyObject *env = NULL;
    if (M->decode != Py_None) { /* (bench profile --timers: the codec's decode, timed by type) */
        PyObject *args[4] = {payload, Py_None, Py_None, floor};
        env = PyObject_Vectorcall(M->decode, args, 4, NULL);
        Py_DECREF(floor);
        return env;
    }
    PyObject *comp = PyObject_GetAttr(M->codec, MS[MS_COMPILED]);
    if (comp == NULL) goto out;
    if (PyTuple_CheckExact(comp) && PyTuple_GET_SIZE(comp) == 3 &&
        Py_TYPE(PyTuple_GET_ITEM(comp, 2)) == &DecoderType) {
        PyObject *sess = PyObject_GetAttr(M->codec, MS[MS_SESSION]);
        PyObject *pol = sess == NULL ? NULL : PyObject_GetAttr(M->codec, MS[MS_POLICY]);
        int same = pol != NULL && PyTuple_GET_ITEM(comp, 0) == sess && PyTuple_GET_ITEM(comp, 1) == pol;
        Py_XDECREF(sess);
        Py_XDECREF(pol);
        if (PyErr_Occurred()) goto out;
        if (same) {
            PyObject *args[6] = {payload, Py_None, Py_None, floor, Py_None, Py_True};
            env = Decoder_decode((Decoder *)PyTuple_GET_ITEM(comp, 2), args, 6);
            if (env == NULL) goto out;
            if (env != Py_None) {
                PyObject *rec = PyObject_GetAttr(M->codec, MS[MS_RECEIVED]);
                long long nrec = rec == NULL ? -1 : PyLong_AsLongLong(rec);
                Py_XDECREF(rec);
                PyObject *one = PyErr_Occurred() ? NULL : PyLong_FromLongLong(nrec + 1);
                if (one == NULL || PyObject_SetAttr(M->codec, MS[MS_RECEIVED], one) < 0)
                    Py_CLEAR(env);
                Py_XDECREF(one);
                goto out;
            }
            Py_CLEAR(env); /* not sure: the codec's own path decides and names the reason */
        }
    }
    {
        PyObject *args[5] = {M->codec, payload, Py_None, Py_None, floor};
        env = PyObject_VectorcallMethod(MS[MS_DECODE], args, 5, NULL);
    }
out:
    Py_XDECREF(comp);
    Py_DECREF(floor);
    return env;
}

/* Mailbox.put(key, payload): the envelope kept for its wait (a new reference), or None. */
static PyObject *mail_put(Mail *M, PyObject *key, PyObject *payload) {
    PyObject *env = mail_decode(M, payload);
    if (env == NULL || env == Py_None) return env;
    PyObject *typ = NULL, *step = NULL, *sender = NULL, *stamp = NULL, *seen = NULL;
    PyObject *ident = NULL, *kkey = NULL, *result = NULL;
    typ = PyObject_GetAttr(env, ENVELOPE_KEYS[0]);
    step = typ == NULL ? NULL : PyObject_GetAttr(env, ENVELOPE_KEYS[2]);
    sender = step == NULL ? NULL : PyObject_GetAttr(env, ENVELOPE_KEYS[4]);
    stamp = sender == NULL ? NULL : PyObject_GetAttr(env, ENVELOPE_KEYS[3]);
    if (stamp == NULL) goto done;
    if (key != Py_None) {
        int ok = key_matches(key, sender);
        if (ok < 0) goto done;
        if (!ok) {
            if (mail_revoke(M, "key", PyUnicode_FromFormat("%S from %R on %R", typ, sender, key)) == 0)
                result = Py_NewRef(Py_None);
            goto done;
        }
    }
    long long k = PyLong_AsLongLong(step);
    if (k == -1 && PyErr_Occurred()) goto done;
    if (M->window != Py_None && !M->joining) {
        long long w = PyLong_AsLongLong(M->window);
        if (w == -1 && PyErr_Occurred()) goto done;
        if (k > M->floor + w) {
            if (M->ahead == Py_None || k > PyLong_AsLongLong(M->ahead)) {
                if (PyErr_Occurred()) goto done;
                Py_SETREF(M->ahead, Py_NewRef(step));
            }
            if (mail_revoke(M, "future-step",
                       PyUnicode_FromFormat("%S of step %S > %lld + %S", typ, step, M->floor, M->window)) == 0)
                result = Py_NewRef(Py_None);
            goto done;
        }
    }
    seen = PyDict_GetItemWithError(M->seen, step);
    if (seen == NULL) {
        if (PyErr_Occurred()) goto done;
        seen = PyDict_New();
        if (seen == NULL || PyDict_SetItem(M->seen, step, seen) < 0) goto done;
    } else {
        Py_INCREF(seen);
    }
    ident = PyTuple_Pack(3, typ, sender, stamp);
    if (ident == NULL) goto done;
    PyObject *prev = PyDict_GetItemWithError(seen, ident); /* borrowed */
    if (prev == NULL && PyErr_Occurred()) goto done;
    if (prev != NULL) {
        int same = PyObject_RichCompareBool(prev, payload, Py_EQ);
        if (same < 0) goto done;
        if (same) {
            if (mail_revoke(M, "duplicate", PyUnicode_FromFormat("%S from %S at step %S, again", typ, sender, step)) == 0)
                result = Py_NewRef(Py_None);
            goto done;
        }
    }
    if (M->n_kept >= M->max_kept) {
        if (mail_revoke(M, "kept-full", PyUnicode_FromFormat("%zd messages kept", M->n_kept)) == 0)
            result = Py_NewRef(Py_None);
        goto done;
    }
    if (prev == NULL && PyDict_SetItem(seen, ident, payload) < 0) goto done;
    kkey = PyTuple_Pack(2, typ, step);
    if (kkey == NULL) goto done;
    PyObject *lst = PyDict_GetItemWithError(M->kept, kkey); /* borrowed */
    if (lst == NULL) {
        if (PyErr_Occurred()) goto done;
        lst = PyList_New(0);
        if (lst == NULL) goto done;
        int bad = PyDict_SetItem(M->kept, kkey, lst);
        Py_DECREF(lst); /* the dict holds it */
        if (bad < 0) goto done;
    }
    if (PyList_Append(lst, env) < 0) goto done;
    M->n_kept++;
    if (M->joining && M->window != Py_None) {
        PyObject *args[2] = {(PyObject *)M, M->window};
        PyObject *r = PyObject_VectorcallMethod(MS[MS_KEEP_NEWEST], args, 2, NULL);
        if (r == NULL) goto done;
        Py_DECREF(r);
    }
    result = Py_NewRef(env);
done:
    Py_XDECREF(typ);
    Py_XDECREF(step);
    Py_XDECREF(sender);
    Py_XDECREF(stamp);
    Py_XDECREF(seen);
    Py_XDECREF(ident);
    Py_XDECREF(kkey);
    Py_DECREF(env);
    return result;
}

/* One item of the inbox into the mailbox (Mailbox._take_in): 1 taken, 0 none by the deadline,
 * -1 on an error. */
static int take_in(Mail *M, double deadline) {
    PyObject *item;
    int r = inbox_get(M, deadline, &item);
    if (r <= 0) return r;
    PyObject *tup = PyTuple_CheckExact(item) ? (Py_INCREF(item), item) : PySequence_Tuple(item);
    Py_DECREF(item);
    if (tup == NULL) return -1;
    if (PyTuple_GET_SIZE(tup) != 2) {
        PyErr_Format(PyExc_TypeError, "put() takes 2 arguments (key, payload), the item has %zd",
                     PyTuple_GET_SIZE(tup));
        Py_DECREF(tup);
        return -1;
    }
    PyObject *env = mail_put(M, PyTuple_GET_ITEM(tup, 0), PyTuple_GET_ITEM(tup, 1));
    Py_DECREF(tup);
    if (env == NULL) return -1;
    Py_DECREF(env);
    return 1;
}

static int arg_deadline(PyObject *o, double *out) {
    *out = PyFloat_AsDouble(o);
    return !(*out == -1.0 && PyErr_Occurred());
}

static PyObject *Mail_put(Mail *M, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "put(key, payload)");
        return NULL;
    }
    if (!mail_ready(M)) return NULL;
    return mail_put(M, args[0], args[1]);
}

static PyObject *Mail_take_in(Mail *M, PyObject *arg) {
    double deadline;
    if (!arg_deadline(arg, &deadline) || !mail_ready(M)) return NULL;
    int r = take_in(M, deadline);
    if (r < 0) return NULL;
    return PyBool_FromLong(r);
}

static PyObject *raise_timeout(Mail *M, PyObject *detail) {
    if (detail != NULL) {
        PyErr_SetObject(M->timeout, detail);
        Py_DECREF(detail);
    }
    return NULL;
}

/* Pop a kept list of (type, step) out of the store (a new reference, or NULL: none / error). */
static PyObject *pop_kept(Mail *M, PyObject *kkey) {
    PyObject *envs = PyDict_GetItemWithError(M->kept, kkey);
    if (envs == NULL) return NULL;
    Py_INCREF(envs);
    if (PyDict_DelItem(M->kept, kkey) < 0) Py_CLEAR(envs);
    return envs;
}

/* Claim the kept (type, step) messages into got (Mailbox._claim): the first of each sender of
 * want not in it yet; a stranger or a second one is rejected. 0, or -1 on an error. */
static int mail_claim(Mail *M, PyObject *kkey, PyObject *typ, PyObject *step, PyObject *want,
                      PyObject *got) {
    PyObject *envs = pop_kept(M, kkey);
    if (envs == NULL) return PyErr_Occurred() ? -1 : 0;
    Py_ssize_t n = PyObject_Length(envs);
    if (n < 0) {
        Py_DECREF(envs);
        return -1;
    }
    M->n_kept -= n;
    int bad = 0;
    for (Py_ssize_t j = 0; j < n && !bad; j++) {
        PyObject *env = PySequence_GetItem(envs, j);
        PyObject *s = env == NULL ? NULL : PyObject_GetAttr(env, ENVELOPE_KEYS[4]);
        int ours = s == NULL ? -1 : PySequence_Contains(want, s);
        int dup = ours == 1 ? PyDict_Contains(got, s) : 0;
        if (ours < 0 || dup < 0)
            bad = 1;
        else if (!ours)
            bad = mail_revoke(M, "unexpected-sender",
                              PyUnicode_FromFormat("%S from %R at step %S", typ, s, step)) < 0;
        else if (dup)
            bad = mail_revoke(M, "duplicate",
                              PyUnicode_FromFormat("a second %S from %S at step %S", typ, s, step)) < 0;
        else
            bad = PyDict_SetItem(got, s, env) < 0;
        Py_XDECREF(s);
        Py_XDECREF(env);
    }
    Py_DECREF(envs);
    return bad ? -1 : 0;
}

/* The arguments of a wait (cls, step, senders, deadline): the deadline, cls.TYPE and the key
 * (TYPE, step) of its kept messages (new references); 0 on an error. */
static int wait_args(Mail *M, PyObject *const *args, Py_ssize_t nargs, const char *usage,
                     double *deadline, PyObject **typ, PyObject **kkey) {
    *typ = *kkey = NULL;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, usage);
        return 0;
    }
    if (!arg_deadline(args[3], deadline) || !mail_ready(M)) return 0;
    *typ = PyObject_GetAttr(args[0], MS[MS_TYPEATTR]);
    if (*typ == NULL) return 0;
    *kkey = PyTuple_Pack(2, *typ, args[1]);
    if (*kkey == NULL) {
        Py_CLEAR(*typ);
        return 0;
    }
    return 1;
}

/* The loop of wait and wait_one: claim, and take in until every sender of want is in got or
 * the deadline passed; 1 all came, 0 not by the deadline, -1 on an error. */
static int wait_all(Mail *M, PyObject *kkey, PyObject *typ, PyObject *step, PyObject *want,
                    Py_ssize_t n_want, PyObject *got, double deadline) {
    for (;;) {
        if (mail_claim(M, kkey, typ, step, want, got) < 0) return -1;
        if (PyDict_GET_SIZE(got) == n_want) return 1;
        int r = take_in(M, deadline);
        if (r < 0) return -1;
        if (r == 0 && mono() >= deadline) return 0;
    }
}

static PyObject *Mail_wait_one(Mail *M, PyObject *const *args, Py_ssize_t nargs) {
    double deadline;
    PyObject *typ, *kkey;
    if (!wait_args(M, args, nargs, "wait_one(cls, step, sender_name, deadline)", &deadline, &typ,
                   &kkey))
        return NULL;
    PyObject *step = args[1], *sender = args[2], *env = NULL;
    PyObject *want = PyTuple_Pack(1, sender), *got = want == NULL ? NULL : PyDict_New();
    int r = got == NULL ? -1 : wait_all(M, kkey, typ, step, want, 1, got, deadline);
    if (r == 1) {
        env = PyDict_GetItemWithError(got, sender);
        Py_XINCREF(env);
    } else if (r == 0) {
        raise_timeout(M, PyUnicode_FromFormat("no %S of step %S from %S by the deadline", typ, step, sender));
    }
    Py_DECREF(typ);
    Py_DECREF(kkey);
    Py_XDECREF(want);
    Py_XDECREF(got);
    return env;
}

static PyObject *Mail_next(Mail *M, PyObject *const *args, Py_ssize_t nargs) {
    double deadline;
    PyObject *typ, *kkey;
    if (!wait_args(M, args, nargs, "next(cls, step, senders, deadline)", &deadline, &typ, &kkey))
        return NULL;
    PyObject *step = args[1], *senders = args[2];
    for (;;) {
        PyObject *kept = PyDict_GetItemWithError(M->kept, kkey); /* borrowed */
        if (kept == NULL && PyErr_Occurred()) goto fail;
        if (kept != NULL) {
            Py_INCREF(kept);
            for (;;) {
                int nonempty = PyObject_IsTrue(kept);
                if (nonempty < 0) {
                    Py_DECREF(kept);
                    goto fail;
                }
                if (!nonempty) break;
                PyObject *env = PySequence_GetItem(kept, 0);
                if (env == NULL || PySequence_DelItem(kept, 0) < 0) {
                    Py_XDECREF(env);
                    Py_DECREF(kept);
                    goto fail;
                }
                M->n_kept--;
                PyObject *s = PyObject_GetAttr(env, ENVELOPE_KEYS[4]);
                int ours = s == NULL ? -1 : PySequence_Contains(senders, s);
                if (ours == 1) {
                    Py_DECREF(s);
                    Py_DECREF(kept);
                    Py_DECREF(typ);
                    Py_DECREF(kkey);
                    return env;
                }
                int bad = ours < 0 ||
                          mail_revoke(M, "unexpected-sender",
                                 PyUnicode_FromFormat("%S from %R at step %S", typ, s, step)) < 0;
                Py_XDECREF(s);
                Py_DECREF(env);
                if (bad) {
                    Py_DECREF(kept);
                    goto fail;
                }
            }
            Py_DECREF(kept);
        }
        int r = take_in(M, deadline);
        if (r < 0) goto fail;
        if (r == 0 && mono() >= deadline) {
            PyObject *lst = PySequence_List(senders);
            if (lst == NULL || PyList_Sort(lst) < 0) {
                Py_XDECREF(lst);
                goto fail;
            }
            raise_timeout(M, PyUnicode_FromFormat("no %S of step %S from %S in time", typ, step, lst));
            Py_DECREF(lst);
            goto fail;
        }
    }
fail:
    Py_DECREF(typ);
    Py_XDECREF(kkey);
    return NULL;
}

static PyObject *Mail_wait(Mail *M, PyObject *const *args, Py_ssize_t nargs) {
    double deadline;
    PyObject *typ, *kkey;
    if (!wait_args(M, args, nargs, "wait(cls, step, senders, deadline)", &deadline, &typ, &kkey))
        return NULL;
    PyObject *want = PySet_New(args[2]), *got = want == NULL ? NULL : PyDict_New();
    int r = got == NULL ? -1
                        : wait_all(M, kkey, typ, args[1], want, PySet_GET_SIZE(want), got, deadline);
    Py_DECREF(typ);
    Py_DECREF(kkey);
    Py_XDECREF(want);
    if (r < 0) Py_CLEAR(got);
    return got;
}

static int Mail_traverse(Mail *M, visitproc visit, void *arg) {
    Py_VISIT(M->codec);
    Py_VISIT(M->box);
    Py_VISIT(M->kept);
    Py_VISIT(M->seen);
    Py_VISIT(M->ahead);
    Py_VISIT(M->window);
    Py_VISIT(M->sample_type);
    Py_VISIT(M->timeout);
    Py_VISIT(M->decode);
    return 0;
}

static int Mail_clear(Mail *M) {
    Py_CLEAR(M->codec);
    Py_CLEAR(M->box);
    Py_CLEAR(M->kept);
    Py_CLEAR(M->seen);
    Py_CLEAR(M->ahead);
    Py_CLEAR(M->window);
    Py_CLEAR(M->sample_type);
    Py_CLEAR(M->timeout);
    Py_CLEAR(M->decode);
    return 0;
}

static void Mail_dealloc(Mail *M) {
    /* (a Python subclass's instance: its subtype_dealloc untracks it before and drops its
     * type's reference after) */
    PyObject_GC_UnTrack(M);
    Mail_clear(M);
    Py_TYPE(M)->tp_free((PyObject *)M);
}

static PyMethodDef Mail_methods[] = {
    {"put", (PyCFunction)(void (*)(void))Mail_put, METH_FASTCALL,
     "put(key, payload) -> Envelope or None: decode one sample and keep it for its wait"},
    {"_take_in", (PyCFunction)Mail_take_in, METH_O,
     "_take_in(deadline) -> bool: take in the inbox's next sample (False: none came in time)"},
    {"wait_one", (PyCFunction)(void (*)(void))Mail_wait_one, METH_FASTCALL,
     "wait_one(cls, step, sender_name, deadline) -> Envelope (Timeout at the deadline)"},
    {"wait", (PyCFunction)(void (*)(void))Mail_wait, METH_FASTCALL,
     "wait(cls, step, senders, deadline) -> dict: one message from every sender, by then"},
    {"next", (PyCFunction)(void (*)(void))Mail_next, METH_FASTCALL,
     "next(cls, step, senders, deadline) -> Envelope (Timeout at the deadline)"},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef Mail_members[] = {
    {"codec", T_OBJECT_EX, offsetof(Mail, codec), 0, NULL},
    {"box", T_OBJECT_EX, offsetof(Mail, box), 0, NULL},
    {"_kept", T_OBJECT_EX, offsetof(Mail, kept), 0, NULL},
    {"_seen", T_OBJECT_EX, offsetof(Mail, seen), 0, NULL},
    {"ahead", T_OBJECT_EX, offsetof(Mail, ahead), 0, NULL},
    {"window", T_OBJECT_EX, offsetof(Mail, window), 0, NULL},
    {"_sample_type", T_OBJECT_EX, offsetof(Mail, sample_type), 0, NULL},
    {"_timeout", T_OBJECT_EX, offsetof(Mail, timeout), 0, NULL},
    {"_decode", T_OBJECT_EX, offsetof(Mail, decode), 0, NULL},
    {"floor", T_LONGLONG, offsetof(Mail, floor), 0, NULL},
    {"_n_kept", T_PYSSIZET, offsetof(Mail, n_kept), 0, NULL},
    {"max_kept", T_PYSSIZET, offsetof(Mail, max_kept), 0, NULL},
    {"joining", T_BOOL, offsetof(Mail, joining), 0, NULL},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject MailType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "activesense.runtime._wire.MailCore",
    .tp_basicsize = sizeof(Mail),
    .tp_dealloc = (destructor)Mail_dealloc,
    .tp_traverse = (traverseproc)Mail_traverse,
    .tp_clear = (inquiry)Mail_clear,
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_doc = "The mailbox's hot path (see the section's comment); the base of mailbox.Mailbox.",
    .tp_methods = Mail_methods,
    .tp_members = Mail_members,
    .tp_new = PyType_GenericNew,
};

static int mail_init_module(void) {
    for (int i = 0; i < MS_N; i++) {
        MS[i] = PyUnicode_InternFromString(MS_NAMES[i]);
        if (MS[i] == NULL) return -1;
    }
    PyObject *qm = PyImport_ImportModule("_queue");
    if (qm == NULL) return -1;
    QueueEmpty = PyObject_GetAttrString(qm, "Empty");
    Py_DECREF(qm);
    if (QueueEmpty == NULL) return -1;
    return PyType_Ready(&MailType);
}

static struct PyModuleDef wire_module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "activesense.runtime._wire",
    .m_doc = "The decoder's compiled path (activesense/runtime/_wire.c).",
    .m_size = -1,
};

PyMODINIT_FUNC PyInit__wire(void) {
    import_array();
    static const char *keys[6] = {"type", "session", "step", "stamp", "sender", "msg"};
    for (int i = 0; i < 6; i++) {
        ENVELOPE_KEYS[i] = PyUnicode_InternFromString(keys[i]);
        if (ENVELOPE_KEYS[i] == NULL) return NULL;
    }
    if (PyType_Ready(&DecoderType) < 0 || PyType_Ready(&EncoderType) < 0) return NULL;
    if (mail_init_module() < 0) return NULL;
    PyObject *mod = PyModule_Create(&wire_module);
    if (mod == NULL) return NULL;
    if (PyModule_AddObjectRef(mod, "Decoder", (PyObject *)&DecoderType) < 0 ||
        PyModule_AddObjectRef(mod, "Encoder", (PyObject *)&EncoderType) < 0 ||
        PyModule_AddObjectRef(mod, "MailCore", (PyObject *)&MailType) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
