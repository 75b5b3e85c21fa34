/* Fixed-size kernels of the physics step, in C (module pip_physics.core._kernels; wrapped by kernels.py).
 *
 * The per-frame kinematic terms are a few thousand multiply-adds on arrays of 3 to 75 entries; in numpy each of
 * their ~40 small operations costs more in call overhead than in arithmetic. These loops do the same arithmetic
 * (test/pip_physics/test_kernels.py compares them with plain numpy).
 *
 * Conventions: float64 arrays, intp (int64) index arrays, all C-contiguous, passed through the buffer protocol
 * and checked against the sizes they must have; outputs are preallocated by the caller and fully written. World
 * frame = Pinocchio's WORLD (REP 103, z up). Jt is the TRANSPOSED WORLD joint Jacobian (nv, 6): row i is column i
 * of J = [linear (3); angular (3)], i.e. Pinocchio's data.J.T (a C-contiguous view, no copy).
 * No allocation, no numpy C API, no state; the GIL is held (the calls take microseconds).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define PI_ 3.14159265358979323846

/* BLAS / LAPACK: scipy's (scipy.linalg.cython_blas / cython_lapack export them as capsules), so the kernels use the
 * same OpenBLAS as numpy and scipy do, with nothing to link. Column-major, Fortran argument conventions. */
typedef void (*dgemm_t)(char *, char *, int *, int *, int *, double *, double *, int *, double *, int *, double *,
                        double *, int *);
typedef void (*dgemv_t)(char *, int *, int *, double *, double *, int *, double *, int *, double *, double *, int *);
typedef void (*dsyrk_t)(char *, char *, int *, int *, double *, double *, int *, double *, double *, int *);
typedef void (*dtrsm_t)(char *, char *, char *, char *, int *, int *, double *, double *, int *, double *, int *);
typedef void (*dpotrf_t)(char *, int *, double *, int *, int *);
typedef void (*dpotrs_t)(char *, int *, int *, double *, int *, double *, int *, int *);
static dgemm_t dgemm_;
static dgemv_t dgemv_;
static dsyrk_t dsyrk_;
static dtrsm_t dtrsm_;
static dpotrf_t dpotrf_;
static dpotrs_t dpotrs_;

typedef struct {
    Py_buffer view;
    int held;
} buf_t;

static void release_all(buf_t *b, int n)
{
    for (int i = 0; i < n; i++)
        if (b[i].held)
            PyBuffer_Release(&b[i].view);
}

/* Acquire a C-contiguous buffer of exactly `count` items of `itemsize` bytes (writable if asked); the item
 * type is checked apart (check_float, check_index). */
static int acquire(PyObject *obj, buf_t *b, Py_ssize_t count, Py_ssize_t itemsize, int writable,
                   const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b->view, flags) != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s array", name, writable ? " writable" : "");
        return -1;
    }
    b->held = 1;
    if (b->view.itemsize != itemsize || b->view.len != count * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items of %zd bytes, got %zd bytes", name, count, itemsize,
                     b->view.len);
        return -1;
    }
    return 0;
}

static int check_float(buf_t *b, const char *name)
{
    const char *fmt = b->view.format;
    char code = fmt[0] == '<' || fmt[0] == '=' || fmt[0] == '@' ? fmt[1] : fmt[0];
    if (code != 'd') {
        PyErr_Format(PyExc_ValueError, "%s must be float64", name);
        return -1;
    }
    return 0;
}

static int check_index(buf_t *b, const char *name, int64_t hi)
{
    const char *fmt = b->view.format;
    char code = fmt[0] == '<' || fmt[0] == '=' || fmt[0] == '@' ? fmt[1] : fmt[0];
    if (code != 'l' && code != 'q') {
        PyErr_Format(PyExc_ValueError, "%s must be int64", name);
        return -1;
    }
    const int64_t *ix = (const int64_t *)b->view.buf;
    for (Py_ssize_t i = 0; i < b->view.len / 8; i++)
        if (ix[i] < 0 || ix[i] >= hi) {
            PyErr_Format(PyExc_IndexError, "%s[%zd] = %lld outside [0, %lld)", name, i, (long long)ix[i],
                         (long long)hi);
            return -1;
        }
    return 0;
}

/* The n positional arguments of a METH_VARARGS call, as borrowed references. */
static int objects(PyObject *args, PyObject **o, Py_ssize_t n, const char *fname)
{
    if (PyTuple_GET_SIZE(args) != n) {
        PyErr_Format(PyExc_TypeError, "%s takes %zd arguments (%zd given)", fname, n, PyTuple_GET_SIZE(args));
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++)
        o[i] = PyTuple_GET_ITEM(args, i);
    return 0;
}

/* One buffer argument: its name, how many items it must hold, writable (an output) or not, float64 or int64
 * indices in [0, bound). A NULL name marks an argument slot that is not a buffer. */
enum { F64, IDX };
typedef struct {
    const char *name;
    Py_ssize_t count;
    int writable;
    int kind;
    int64_t bound;
} spec_t;

/* Acquire o[i] as spec[i] says for i < n; on a failure release what was acquired and return -1 (exception set). */
static int acquire_all(PyObject *const *o, buf_t *b, const spec_t *spec, int n)
{
    memset(b, 0, sizeof(buf_t) * (size_t)n);
    for (int i = 0; i < n; i++) {
        const spec_t *sp = spec + i;
        if (!sp->name)
            continue;
        if (acquire(o[i], &b[i], sp->count, 8, sp->writable, sp->name)
            || (sp->kind == F64 ? check_float(&b[i], sp->name) : check_index(&b[i], sp->name, sp->bound))) {
            release_all(b, n);
            return -1;
        }
    }
    return 0;
}

/* Item count of an object's buffer (to size the others from the inputs). */
static Py_ssize_t item_count(PyObject *obj, const char *name)
{
    Py_buffer v;
    if (PyObject_GetBuffer(obj, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous array", name);
        return -1;
    }
    Py_ssize_t n = v.itemsize == 8 ? v.len / 8 : -1;
    PyBuffer_Release(&v);
    if (n < 0)
        PyErr_Format(PyExc_ValueError, "%s must have 8-byte items", name);
    return n;
}

PyDoc_STRVAR(joint_frames_doc,
"joint_frames(Jt, ang_v_index, R, pos)\n\n"
"World rotations R (nb, 3, 3) and origins pos (nb, 3) of spherical (and free-flyer) joint frames from the\n"
"transposed WORLD joint Jacobian Jt (nv, 6). Joint j's three angular columns c = ang_v_index[j] (nb, 3) are\n"
"[p x R; R] (R: its world rotation, p: its origin), so R[:, k] = J_ang[:, c_k] and p is read off\n"
"[p]x = J_lin R^T: p_x = (J_lin R^T)[2, 1], p_y = [0, 2], p_z = [1, 0].");

static PyObject *joint_frames(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o[4];
    if (objects(args, o, 4, "joint_frames"))
        return NULL;
    Py_ssize_t n6 = item_count(o[0], "Jt"), n3 = item_count(o[1], "ang_v_index");
    if (n6 < 0 || n3 < 0)
        return NULL;
    Py_ssize_t nv = n6 / 6, nb = n3 / 3;
    if (n6 != 6 * nv || n3 != 3 * nb) {
        PyErr_SetString(PyExc_ValueError, "Jt must be (nv, 6) and ang_v_index (nb, 3)");
        return NULL;
    }
    const spec_t spec[] = {
        {"Jt", 6 * nv, 0, F64, 0},
        {"ang_v_index", 3 * nb, 0, IDX, nv},
        {"R", 9 * nb, 1, F64, 0},
        {"pos", 3 * nb, 1, F64, 0},
    };
    buf_t b[4];
    if (acquire_all(o, b, spec, 4))
        return NULL;
    const double *Jt = b[0].view.buf;
    const int64_t *cols = b[1].view.buf;
    double *R = b[2].view.buf, *pos = b[3].view.buf;
    for (Py_ssize_t j = 0; j < nb; j++) {
        const double *c0 = Jt + 6 * cols[3 * j], *c1 = Jt + 6 * cols[3 * j + 1], *c2 = Jt + 6 * cols[3 * j + 2];
        const double *c[3] = {c0, c1, c2};
        double *Rj = R + 9 * j;
        for (int r = 0; r < 3; r++)
            for (int k = 0; k < 3; k++)
                Rj[3 * r + k] = c[k][3 + r];
        /* [p]x = J_lin R^T: entry (a, b) = sum_k J_lin[a, c_k] R[b, k] = sum_k c_k[a] c_k[3 + b] */
        double px = 0.0, py = 0.0, pz = 0.0;
        for (int k = 0; k < 3; k++) {
            px += c[k][2] * c[k][4];
            py += c[k][0] * c[k][5];
            pz += c[k][1] * c[k][3];
        }
        pos[3 * j] = px;
        pos[3 * j + 1] = py;
        pos[3 * j + 2] = pz;
    }
    release_all(b, 4);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(point_terms_doc,
"point_terms(Jt, dJt, v, body_mask, R, pos, parents, point_body, point_local, pd_joints,\n"
"            R_local, P, Jp, Vp, Vb, Ap)\n\n"
"The kinematic terms of the physics step at (q, v, ddq = 0), WORLD frame, SI units. Inputs: Jt, dJt (nv, 6) the\n"
"transposed WORLD joint Jacobian and its time derivative (Pinocchio's data.J.T, data.dJ.T after\n"
"computeJointJacobiansTimeVariation), v (nv,), body_mask (nb, nv) 1.0 on the DoFs that move body b (its\n"
"support), R (nb, 3, 3) / pos (nb, 3) the joint frames, parents (nb - 1,) the parent of bodies 1..nb-1,\n"
"point_body (k,) / point_local (k, 3) the tracked points (body and offset in its frame), pd_joints (n,) the\n"
"joints whose origins (points 0..nb-1 are the joint origins) get classical accelerations.\n"
"Outputs:\n"
"  R_local (nb, 3, 3)  R[parent]^T R (R_local[0] = R[0])\n"
"  P (k, 3)            point positions pos[b] + R[b] local\n"
"  Jp (k, 3, nv)       LOCAL_WORLD_ALIGNED point Jacobians mask_b * ([I | -[p]x] J)\n"
"  Vp (k, 3)           point velocities Jp v\n"
"  Vb (nb, 6)          body spatial velocities [v_O; w] (WORLD, at the world origin): (mask_b * v) . J\n"
"  Ap (n, 3)           classical accelerations at ddq = 0 of the pd_joints origins: a_O + alpha x p + w x v_p\n"
"                      with [a_O; alpha] = (mask_b * v) . dJ (the spatial acceleration bias).");

static PyObject *point_terms(PyObject *self, PyObject *args)
{
    (void)self;
    enum { NB = 16 };
    PyObject *o[NB];
    if (objects(args, o, NB, "point_terms"))
        return NULL;
    Py_ssize_t nv = item_count(o[2], "v"), nb9 = item_count(o[4], "R"), k = item_count(o[7], "point_body"),
               npd = item_count(o[9], "pd_joints");
    if (nv < 0 || nb9 < 0 || k < 0 || npd < 0)
        return NULL;
    Py_ssize_t nb = nb9 / 9;
    if (nb9 != 9 * nb || nb < 1 || k < nb) {
        PyErr_SetString(PyExc_ValueError, "R must be (nb, 3, 3) and point_body list at least nb points");
        return NULL;
    }
    const spec_t spec[] = {
        {"Jt", 6 * nv, 0, F64, 0},
        {"dJt", 6 * nv, 0, F64, 0},
        {"v", nv, 0, F64, 0},
        {"body_mask", nb * nv, 0, F64, 0},
        {"R", 9 * nb, 0, F64, 0},
        {"pos", 3 * nb, 0, F64, 0},
        {"parents", nb - 1, 0, IDX, nb},
        {"point_body", k, 0, IDX, nb},
        {"point_local", 3 * k, 0, F64, 0},
        {"pd_joints", npd, 0, IDX, nb},
        {"R_local", 9 * nb, 1, F64, 0},
        {"P", 3 * k, 1, F64, 0},
        {"Jp", 3 * k * nv, 1, F64, 0},
        {"Vp", 3 * k, 1, F64, 0},
        {"Vb", 6 * nb, 1, F64, 0},
        {"Ap", 3 * npd, 1, F64, 0},
    };
    buf_t b[16];
    if (acquire_all(o, b, spec, 16))
        return NULL;
    const double *Jt = b[0].view.buf, *dJt = b[1].view.buf, *v = b[2].view.buf, *mask = b[3].view.buf;
    const double *R = b[4].view.buf, *pos = b[5].view.buf, *local = b[8].view.buf;
    const int64_t *parents = b[6].view.buf, *pbody = b[7].view.buf, *pd = b[9].view.buf;
    double *R_local = b[10].view.buf, *P = b[11].view.buf, *Jp = b[12].view.buf, *Vp = b[13].view.buf;
    double *Vb = b[14].view.buf, *Ap = b[15].view.buf;

    /* local rotations */
    for (int e = 0; e < 9; e++)
        R_local[e] = R[e];
    for (Py_ssize_t j = 1; j < nb; j++) {
        const double *A = R + 9 * parents[j - 1], *B = R + 9 * j;
        double *C = R_local + 9 * j;
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++)
                C[3 * r + c] = A[r] * B[c] + A[3 + r] * B[3 + c] + A[6 + r] * B[6 + c];
    }
    /* points, their Jacobians and velocities */
    for (Py_ssize_t p = 0; p < k; p++) {
        const double *Rb = R + 9 * pbody[p], *o_ = pos + 3 * pbody[p], *l = local + 3 * p;
        const double *m = mask + nv * pbody[p];
        double x = o_[0] + Rb[0] * l[0] + Rb[1] * l[1] + Rb[2] * l[2];
        double y = o_[1] + Rb[3] * l[0] + Rb[4] * l[1] + Rb[5] * l[2];
        double z = o_[2] + Rb[6] * l[0] + Rb[7] * l[1] + Rb[8] * l[2];
        P[3 * p] = x;
        P[3 * p + 1] = y;
        P[3 * p + 2] = z;
        double *J0 = Jp + 3 * nv * p, *J1 = J0 + nv, *J2 = J1 + nv;
        double v0 = 0.0, v1 = 0.0, v2 = 0.0;
        for (Py_ssize_t i = 0; i < nv; i++) {
            if (m[i] == 0.0) {          /* a DoF that does not move this body (most of them) */
                J0[i] = J1[i] = J2[i] = 0.0;
                continue;
            }
            const double *c = Jt + 6 * i;
            double a = m[i] * (c[0] + (z * c[4] - y * c[5]));
            double bb = m[i] * (c[1] + (x * c[5] - z * c[3]));
            double cc = m[i] * (c[2] + (y * c[3] - x * c[4]));
            J0[i] = a;
            J1[i] = bb;
            J2[i] = cc;
            v0 += a * v[i];
            v1 += bb * v[i];
            v2 += cc * v[i];
        }
        Vp[3 * p] = v0;
        Vp[3 * p + 1] = v1;
        Vp[3 * p + 2] = v2;
    }
    /* body spatial velocities */
    for (Py_ssize_t j = 0; j < nb; j++) {
        const double *m = mask + nv * j;
        double s[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
        for (Py_ssize_t i = 0; i < nv; i++) {
            if (m[i] == 0.0)
                continue;
            double w = m[i] * v[i];
            const double *c = Jt + 6 * i;
            for (int r = 0; r < 6; r++)
                s[r] += w * c[r];
        }
        for (int r = 0; r < 6; r++)
            Vb[6 * j + r] = s[r];
    }
    /* classical accelerations of the pd_joints origins */
    for (Py_ssize_t n = 0; n < npd; n++) {
        Py_ssize_t j = pd[n];
        const double *m = mask + nv * j;
        double s[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
        for (Py_ssize_t i = 0; i < nv; i++) {
            if (m[i] == 0.0)
                continue;
            double w = m[i] * v[i];
            const double *c = dJt + 6 * i;
            for (int r = 0; r < 6; r++)
                s[r] += w * c[r];
        }
        const double *w_ = Vb + 6 * j + 3, *p_ = P + 3 * j, *vp = Vp + 3 * j, *al = s + 3;
        Ap[3 * n] = s[0] + (al[1] * p_[2] - al[2] * p_[1]) + (w_[1] * vp[2] - w_[2] * vp[1]);
        Ap[3 * n + 1] = s[1] + (al[2] * p_[0] - al[0] * p_[2]) + (w_[2] * vp[0] - w_[0] * vp[2]);
        Ap[3 * n + 2] = s[2] + (al[0] * p_[1] - al[1] * p_[0]) + (w_[0] * vp[1] - w_[1] * vp[0]);
    }
    release_all(b, NB);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(rotation_log_doc,
"rotation_log(R, R_ref, near, out, theta) -> count\n\n"
"out[k] = log(R[k]^T R_ref[k]) (k, 3) in closed form: theta = arccos((tr E - 1) / 2), axis * theta =\n"
"theta / (2 sin theta) * vee(E - E^T) (exactly 1/2 at theta = 0), theta (k,) the angles (rad). Returns how many\n"
"rows have theta > near: the closed form loses accuracy there (the caller recomputes those rows robustly).");

static PyObject *rotation_log(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o[5];
    double near;
    if (!PyArg_ParseTuple(args, "OOdOO", &o[0], &o[1], &near, &o[3], &o[4]))
        return NULL;
    Py_ssize_t k9 = item_count(o[0], "R");
    if (k9 < 0)
        return NULL;
    Py_ssize_t k = k9 / 9;
    if (k9 != 9 * k) {
        PyErr_SetString(PyExc_ValueError, "R must be (k, 3, 3)");
        return NULL;
    }
    const spec_t spec[] = {
        {"R", 9 * k, 0, F64, 0},
        {"R_ref", 9 * k, 0, F64, 0},
        {NULL, 0, 0, F64, 0},
        {"out", 3 * k, 1, F64, 0},
        {"theta", k, 1, F64, 0},
    };
    buf_t b[5];
    if (acquire_all(o, b, spec, 5))
        return NULL;
    const double *R = b[0].view.buf, *Rr = b[1].view.buf;
    double *out = b[3].view.buf, *th = b[4].view.buf;
    Py_ssize_t count = 0;
    for (Py_ssize_t n = 0; n < k; n++) {
        const double *A = R + 9 * n, *B = Rr + 9 * n;
        double E[9];                                  /* E = A^T B, row-major */
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++)
                E[3 * r + c] = A[r] * B[c] + A[3 + r] * B[3 + c] + A[6 + r] * B[6 + c];
        double cs = 0.5 * (E[0] + E[4] + E[8] - 1.0);
        cs = cs < -1.0 ? -1.0 : (cs > 1.0 ? 1.0 : cs);
        double t = acos(cs), tm = t > 1e-300 ? t : 1e-300, g = 0.5 * tm / sin(tm);
        out[3 * n] = g * (E[7] - E[5]);
        out[3 * n + 1] = g * (E[2] - E[6]);
        out[3 * n + 2] = g * (E[3] - E[1]);
        th[n] = t;
        count += t > near;
    }
    release_all(b, 5);
    return PyLong_FromSsize_t(count);
}

/* Determinant of a row-major 3x3 matrix. */
static double det3(const double *A)
{
    return A[0] * (A[4] * A[8] - A[5] * A[7]) - A[1] * (A[3] * A[8] - A[5] * A[6]) + A[2] * (A[3] * A[7] - A[4] * A[6]);
}

PyDoc_STRVAR(rotation_check_doc,
"rotation_check(R) -> (orthogonality, min_det)\n\n"
"max |R[k]^T R[k] - I| over all k and entries, and min det R[k], for (k, 3, 3) matrices; (inf, nan) when an\n"
"entry is not finite.");

static PyObject *rotation_check(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o;
    if (!PyArg_ParseTuple(args, "O", &o))
        return NULL;
    Py_ssize_t k9 = item_count(o, "R");
    if (k9 < 0)
        return NULL;
    Py_ssize_t k = k9 / 9;
    if (k9 != 9 * k) {
        PyErr_SetString(PyExc_ValueError, "R must be (k, 3, 3)");
        return NULL;
    }
    const spec_t spec[] = {{"R", 9 * k, 0, F64, 0}};
    buf_t b;
    if (acquire_all(&o, &b, spec, 1))
        return NULL;
    const double *R = b.view.buf;
    double orth = 0.0, dmin = INFINITY;
    int finite = 1;
    for (Py_ssize_t n = 0; n < k && finite; n++) {
        const double *A = R + 9 * n;
        for (int e = 0; e < 9; e++)
            if (!isfinite(A[e]))
                finite = 0;
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++) {
                double g = A[r] * A[c] + A[3 + r] * A[3 + c] + A[6 + r] * A[6 + c] - (r == c ? 1.0 : 0.0);
                g = fabs(g);
                orth = g > orth ? g : orth;
            }
        double det = det3(A);
        dmin = det < dmin ? det : dmin;
    }
    release_all(&b, 1);
    if (!finite)
        return Py_BuildValue("(dd)", INFINITY, NAN);
    return Py_BuildValue("(dd)", orth, dmin);
}

PyDoc_STRVAR(foot_rows_doc,
"foot_rows(Jp, Vp, Vb, Jang_z, ankle_mask, R, R_ref, leg_chain, ankles, corners, anchors, prob, corner_z,\n"
"          heel_minus_toe, params, G, lo, hi, cur, G_spare, spare)\n\n"
"The 12 foot velocity rows of the physics QP (optimizer.py, step 4; per foot f rows 6f..6f+5 = [x, y, yaw, z, z,\n"
"z]): next-step velocity v+ = v + dt G' ddq with G = dt G' written into G (12, nv), and lo <= v+ <= hi in terms\n"
"of the raw bounds lo, hi (12,) and the current velocities cur (12,) of the same rows (the QP bounds are\n"
"lo - cur, hi - cur). Inputs: Jp (k, 3, nv) point Jacobians and Vp (k, 3) point velocities, Vb (nb, 6) body\n"
"velocities, Jang_z (nv,) the z row of the angular WORLD Jacobian, ankle_mask (2, nv), R (nb, 3, 3) current and\n"
"R_ref (nb, 3, 3) reference LOCAL rotations (root: world), leg_chain (2, 3) hip, knee, ankle per leg, ankles\n"
"(2,), corners (2, 4) the sole-corner points (heel, heel, toe, toe), anchors (2,) the anchor points, prob (2,)\n"
"contact probabilities, corner_z (2, 4) corner heights, heel_minus_toe (3,) in the ankle frame, params =\n"
"[probability floor, probability cap, lock speed, yaw radius, pivot rate, pivot angle, roll speed, roll height,\n"
"slack, dt].\n"
"  th = -ln(clip(p, floor, cap) / cap) + lock speed; x, y of the anchor in [-th, th]; yaw in [-th/r, th/r]\n"
"  widened towards the reference heading by pivot rate * clip(wrapped heading error / pivot angle, -1, 1);\n"
"  z at the three corners predicted lowest after the step (ties: the later corner dropped) in\n"
"  [-z/dt, max(th + roll speed * up, -z/dt) + slack], up = max(+-roll, 0) for the heel (toe) corners,\n"
"  roll = clip(reference heel-minus-toe height / roll height, -1, 1) (0 when roll height <= 0).\n"
"The dropped corner's row of foot f, with the same bounds, goes to row f of G_spare (2, nv) and spare (2, 4) =\n"
"[lo, hi, cur, corner index 0..3] per foot (the optimizer swaps it in when the solution takes that corner below\n"
"the floor).");

static void mat3_mul(const double *A, const double *B, double *C)
{
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            C[3 * r + c] = A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c];
}

static PyObject *foot_rows(PyObject *self, PyObject *args)
{
    (void)self;
    enum { NB = 21 };
    PyObject *o[NB];
    if (objects(args, o, NB, "foot_rows"))
        return NULL;
    Py_ssize_t nv = item_count(o[3], "Jang_z"), k3 = item_count(o[1], "Vp"), nb6 = item_count(o[2], "Vb");
    if (nv < 0 || k3 < 0 || nb6 < 0)
        return NULL;
    Py_ssize_t k = k3 / 3, nb = nb6 / 6;
    if (k3 != 3 * k || nb6 != 6 * nb) {
        PyErr_SetString(PyExc_ValueError, "Vp must be (k, 3) and Vb (nb, 6)");
        return NULL;
    }
    const spec_t spec[] = {
        {"Jp", 3 * k * nv, 0, F64, 0},
        {"Vp", 3 * k, 0, F64, 0},
        {"Vb", 6 * nb, 0, F64, 0},
        {"Jang_z", nv, 0, F64, 0},
        {"ankle_mask", 2 * nv, 0, F64, 0},
        {"R", 9 * nb, 0, F64, 0},
        {"R_ref", 9 * nb, 0, F64, 0},
        {"leg_chain", 6, 0, IDX, nb},
        {"ankles", 2, 0, IDX, nb},
        {"corners", 8, 0, IDX, k},
        {"anchors", 2, 0, IDX, k},
        {"prob", 2, 0, F64, 0},
        {"corner_z", 8, 0, F64, 0},
        {"heel_minus_toe", 3, 0, F64, 0},
        {"params", 10, 0, F64, 0},
        {"G", 12 * nv, 1, F64, 0},
        {"lo", 12, 1, F64, 0},
        {"hi", 12, 1, F64, 0},
        {"cur", 12, 1, F64, 0},
        {"G_spare", 2 * nv, 1, F64, 0},
        {"spare", 8, 1, F64, 0},
    };
    buf_t b[NB];
    if (acquire_all(o, b, spec, NB))
        return NULL;
    const double *Jp = b[0].view.buf, *Vp = b[1].view.buf, *Vb = b[2].view.buf, *Jz = b[3].view.buf;
    const double *amask = b[4].view.buf, *R = b[5].view.buf, *Rr = b[6].view.buf, *prob = b[11].view.buf;
    const double *cz = b[12].view.buf, *hmt = b[13].view.buf, *par = b[14].view.buf;
    const int64_t *chain = b[7].view.buf, *ankles = b[8].view.buf, *corners = b[9].view.buf;
    const int64_t *anchors = b[10].view.buf;
    double *G = b[15].view.buf, *lo = b[16].view.buf, *hi = b[17].view.buf, *cur = b[18].view.buf;
    double *Gs = b[19].view.buf, *spare = b[20].view.buf;
    const double floor_ = par[0], cap = par[1], lock = par[2], radius = par[3], pivot_rate = par[4];
    const double pivot_angle = par[5], roll_speed = par[6], roll_height = par[7], slack = par[8], dt = par[9];
    for (int f = 0; f < 2; f++) {
        /* the reference foot's world rotation: root, hip, knee, ankle */
        double A[9], B[9], Gr[9];
        mat3_mul(Rr, Rr + 9 * chain[3 * f], A);
        mat3_mul(A, Rr + 9 * chain[3 * f + 1], B);
        mat3_mul(B, Rr + 9 * chain[3 * f + 2], Gr);
        double p = prob[f];
        double c = p < floor_ ? floor_ : (p > cap ? cap : p);
        double th = -log(c / cap) + lock, ty = th / radius, ylo = -ty, yhi = ty;
        if (pivot_rate > 0.0) {
            const double *Rc = R + 9 * ankles[f];
            double d = atan2(Gr[3], Gr[0]) - atan2(Rc[3], Rc[0]);     /* reference minus current heading */
            double m = fmod(d + PI_, 2.0 * PI_);
            if (m < 0.0)
                m += 2.0 * PI_;
            double e = (m - PI_) / pivot_angle;
            e = e < -1.0 ? -1.0 : (e > 1.0 ? 1.0 : e);
            ylo -= pivot_rate * (e < 0.0 ? -e : 0.0);
            yhi += pivot_rate * (e > 0.0 ? e : 0.0);
        }
        double roll = 0.0;
        if (roll_height > 0.0) {
            roll = (Gr[6] * hmt[0] + Gr[7] * hmt[1] + Gr[8] * hmt[2]) / roll_height;
            roll = roll < -1.0 ? -1.0 : (roll > 1.0 ? 1.0 : roll);
        }
        Py_ssize_t row = 6 * f, an = anchors[f];
        for (int a = 0; a < 2; a++) {                             /* anchor x, y */
            const double *src = Jp + nv * (3 * an + a);
            for (Py_ssize_t i = 0; i < nv; i++)
                G[nv * (row + a) + i] = dt * src[i];
            lo[row + a] = -th;
            hi[row + a] = th;
            cur[row + a] = Vp[3 * an + a];
        }
        for (Py_ssize_t i = 0; i < nv; i++)                      /* yaw */
            G[nv * (row + 2) + i] = dt * (Jz[i] * amask[nv * f + i]);
        lo[row + 2] = ylo;
        hi[row + 2] = yhi;
        cur[row + 2] = Vb[6 * ankles[f] + 5];
        /* vertical rows at the three corners predicted lowest after the step at the current velocity: three
         * points fix a rigid sole's height, roll and pitch (full rank; four would not be). They do not keep the
         * fourth above the floor (a rigid sole's corner heights satisfy z0 + z3 = z1 + z2): its row is returned as
         * the spare one. */
        const int64_t *cp = corners + 4 * f;
        const double *z = cz + 4 * f;
        int drop = 0;
        double best = -INFINITY;
        for (int i = 0; i < 4; i++) {
            double pred = z[i] + dt * Vp[3 * cp[i] + 2];
            if (pred >= best) {
                best = pred;
                drop = i;
            }
        }
        Py_ssize_t r = row + 3;
        for (int i = 0; i < 4; i++) {
            const double *src = Jp + nv * (3 * cp[i] + 2);
            double *g = i == drop ? Gs + nv * f : G + nv * r;
            for (Py_ssize_t j = 0; j < nv; j++)
                g[j] = dt * src[j];
            /* the edge leaving the floor may rise: the heel corners (0, 1) when the reference heel is up, the
             * toe corners when its toe is */
            double zlo = -z[i] / dt, up = i < 2 ? (roll > 0.0 ? roll : 0.0) : (roll < 0.0 ? -roll : 0.0);
            double top = th + roll_speed * up;
            double *bounds = i == drop ? spare + 4 * f : NULL;
            if (bounds) {
                bounds[0] = zlo;
                bounds[1] = (top > zlo ? top : zlo) + slack;
                bounds[2] = Vp[3 * cp[i] + 2];
                bounds[3] = (double)i;
                continue;
            }
            lo[r] = zlo;
            hi[r] = (top > zlo ? top : zlo) + slack;
            cur[r] = Vp[3 * cp[i] + 2];
            r++;
        }
    }
    release_all(b, NB);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(joint_state_doc,
"joint_state(local_rot, angular_velocity, joint_torque, joints, axes, damping, min_det, position, velocity, effort)\n\n"
"Spherical joints as three revolute joints (the URDF's): for each n, joint j = joints[n] with intrinsic axes\n"
"(i, k2, k3) = axes[n] (0 = x, 1 = y, 2 = z, all different): local_rot[j] = R_i(a) R_k2(b) R_k3(c) with\n"
"b in [-pi/2, pi/2], a, c in (-pi, pi] (c = 0 at gimbal lock, cos b < 1e-9); position[n] = (a, b, c). With\n"
"E = [R_k3(c)^T R_k2(b)^T e_i, R_k3(c)^T e_k2, e_k3] (child-frame angular velocity = E * rates):\n"
"velocity[n] = E^-1 angular_velocity[j] where |det E| = cos b >= min_det, else the damped\n"
"(E^T E + damping I)^-1 E^T angular_velocity[j]; effort[n] = E^T joint_torque[j].\n"
"local_rot (nb, 3, 3), angular_velocity, joint_torque (nb, 3), joints (m,), axes (m, 3) int64; outputs (m, 3).");

static void axis_rot(int axis, double angle, double *M)
{
    double c = cos(angle), s = sin(angle);
    int u = (axis + 1) % 3, w = (axis + 2) % 3;
    memset(M, 0, 9 * sizeof(double));
    M[4 * axis] = 1.0;
    M[3 * u + u] = c;
    M[3 * w + w] = c;
    M[3 * u + w] = -s;
    M[3 * w + u] = s;
}

/* x = A^-1 b for a 3x3 A (adjugate over determinant; det != 0) */
static void solve3(const double *A, const double *b, double *x)
{
    double C[9];
    C[0] = A[4] * A[8] - A[5] * A[7];
    C[1] = A[2] * A[7] - A[1] * A[8];
    C[2] = A[1] * A[5] - A[2] * A[4];
    C[3] = A[5] * A[6] - A[3] * A[8];
    C[4] = A[0] * A[8] - A[2] * A[6];
    C[5] = A[2] * A[3] - A[0] * A[5];
    C[6] = A[3] * A[7] - A[4] * A[6];
    C[7] = A[1] * A[6] - A[0] * A[7];
    C[8] = A[0] * A[4] - A[1] * A[3];
    double det = A[0] * C[0] + A[1] * C[3] + A[2] * C[6];
    for (int r = 0; r < 3; r++)
        x[r] = (C[3 * r] * b[0] + C[3 * r + 1] * b[1] + C[3 * r + 2] * b[2]) / det;
}

static PyObject *joint_state(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o[10];
    double damping, min_det;
    if (!PyArg_ParseTuple(args, "OOOOOddOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &damping, &min_det, &o[7], &o[8],
                          &o[9]))
        return NULL;
    Py_ssize_t nb9 = item_count(o[0], "local_rot"), m = item_count(o[3], "joints");
    if (nb9 < 0 || m < 0)
        return NULL;
    Py_ssize_t nb = nb9 / 9;
    if (nb9 != 9 * nb) {
        PyErr_SetString(PyExc_ValueError, "local_rot must be (nb, 3, 3)");
        return NULL;
    }
    const spec_t spec[] = {
        {"local_rot", 9 * nb, 0, F64, 0},
        {"angular_velocity", 3 * nb, 0, F64, 0},
        {"joint_torque", 3 * nb, 0, F64, 0},
        {"joints", m, 0, IDX, nb},
        {"axes", 3 * m, 0, IDX, 3},
        {NULL, 0, 0, F64, 0},
        {NULL, 0, 0, F64, 0},
        {"position", 3 * m, 1, F64, 0},
        {"velocity", 3 * m, 1, F64, 0},
        {"effort", 3 * m, 1, F64, 0},
    };
    buf_t b[10];
    if (acquire_all(o, b, spec, 10))
        return NULL;
    const int64_t *joints = b[3].view.buf, *axes = b[4].view.buf;
    for (Py_ssize_t n = 0; n < m; n++) {
        const int64_t *ax = axes + 3 * n;
        if (ax[0] == ax[1] || ax[1] == ax[2] || ax[0] == ax[2]) {
            PyErr_Format(PyExc_ValueError, "axes[%zd] is not a Tait-Bryan sequence", n);
            release_all(b, 10);
            return NULL;
        }
    }
    const double *R = b[0].view.buf, *W = b[1].view.buf, *Tq = b[2].view.buf;
    double *pos = b[7].view.buf, *vel = b[8].view.buf, *eff = b[9].view.buf;
    for (Py_ssize_t n = 0; n < m; n++) {
        const double *M = R + 9 * joints[n];
        int i = (int)axes[3 * n], j = (int)axes[3 * n + 1], k = (int)axes[3 * n + 2];
        double s = ((j - i + 3) % 3 == 1) ? 1.0 : -1.0;             /* +1 for the cyclic orders xyz, yzx, zxy */
        double cb = sqrt(M[3 * i + i] * M[3 * i + i] + M[3 * i + j] * M[3 * i + j]);
        double bb = atan2(s * M[3 * i + k], cb), aa, cc;
        if (cb >= 1e-9) {
            aa = atan2(-s * M[3 * j + k], M[3 * k + k]);
            cc = atan2(-s * M[3 * i + j], M[3 * i + i]);
        } else {                                                     /* gimbal lock: the third angle is 0 */
            aa = atan2(s * M[3 * k + j], M[3 * j + j]);
            cc = 0.0;
        }
        pos[3 * n] = aa;
        pos[3 * n + 1] = bb;
        pos[3 * n + 2] = cc;
        double Rb[9], Rc[9], E[9], v0[3];
        axis_rot(j, bb, Rb);
        axis_rot(k, cc, Rc);
        for (int r = 0; r < 3; r++)                                  /* Rb^T e_i = row i of Rb */
            v0[r] = Rb[3 * i + r];
        for (int r = 0; r < 3; r++) {                                /* column 0: Rc^T v0; 1: Rc^T e_j; 2: e_k */
            E[3 * r] = Rc[r] * v0[0] + Rc[3 + r] * v0[1] + Rc[6 + r] * v0[2];
            E[3 * r + 1] = Rc[3 * j + r];
            E[3 * r + 2] = r == k ? 1.0 : 0.0;
        }
        const double *w = W + 3 * joints[n], *t = Tq + 3 * joints[n];
        double det = det3(E);
        if (fabs(det) >= min_det) {
            solve3(E, w, vel + 3 * n);
        } else {
            double N[9], rhs[3];
            for (int r = 0; r < 3; r++) {
                for (int c = 0; c < 3; c++)
                    N[3 * r + c] = E[r] * E[c] + E[3 + r] * E[3 + c] + E[6 + r] * E[6 + c] + (r == c ? damping : 0.0);
                rhs[r] = E[r] * w[0] + E[3 + r] * w[1] + E[6 + r] * w[2];
            }
            solve3(N, rhs, vel + 3 * n);
        }
        for (int r = 0; r < 3; r++)
            eff[3 * n + r] = E[r] * t[0] + E[3 + r] * t[1] + E[6 + r] * t[2];
    }
    release_all(b, 10);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(condensed_hessian_doc,
"condensed_hessian(M, h, sw, task_A, task_b, ddq_diag, ddq_linear, Jc, w_lambda, H, f)\n\n"
"Hessian H (ny, ny) and linear term f (ny,) of the condensed physics QP in y = [ddq (nv); lambda (n3)]\n"
"(solvers.condense): with Y = diag(sw) M, Z = [Y; task_A] and E = Jc diag(sw) (the eliminated torques' weights\n"
"sw = sqrt(w) per equation-of-motion row),\n"
"  H = [[Z^T Z + diag(ddq_diag), -(E Y)^T], [-E Y, E E^T + diag(w_lambda)]]   (exactly symmetric: the lower\n"
"      triangle is computed, the upper one is its copy)\n"
"  f = [Y^T (sw h) + ddq_linear - task_A^T task_b; -E (sw h)].\n"
"M (nv, nv) symmetric, task_A (kt, nv), Jc (n3, nv) the active contact rows, w_lambda (n3,).");

static PyObject *condensed_hessian(PyObject *self, PyObject *args)
{
    (void)self;
    enum { NB = 11 };
    PyObject *o[NB];
    if (objects(args, o, NB, "condensed_hessian"))
        return NULL;
    Py_ssize_t nv = item_count(o[1], "h"), kt = item_count(o[4], "task_b"), n3 = item_count(o[8], "w_lambda");
    if (nv < 0 || kt < 0 || n3 < 0)
        return NULL;
    Py_ssize_t ny = nv + n3, nz = nv + kt;
    const spec_t spec[] = {
        {"M", nv * nv, 0, F64, 0},
        {"h", nv, 0, F64, 0},
        {"sw", nv, 0, F64, 0},
        {"task_A", kt * nv, 0, F64, 0},
        {"task_b", kt, 0, F64, 0},
        {"ddq_diag", nv, 0, F64, 0},
        {"ddq_linear", nv, 0, F64, 0},
        {"Jc", n3 * nv, 0, F64, 0},
        {"w_lambda", n3, 0, F64, 0},
        {"H", ny * ny, 1, F64, 0},
        {"f", ny, 1, F64, 0},
    };
    buf_t b[11];
    if (acquire_all(o, b, spec, 11))
        return NULL;
    const double *M = b[0].view.buf, *h = b[1].view.buf, *sw = b[2].view.buf, *T = b[3].view.buf;
    const double *tb = b[4].view.buf, *dd = b[5].view.buf, *dl = b[6].view.buf, *Jc = b[7].view.buf;
    const double *wl = b[8].view.buf;
    double *H = b[9].view.buf, *f = b[10].view.buf;
    /* scratch: Z = [Y; task_A] row-major (nz x nv), i.e. the column-major Z^T, which puts the products in
     * no-transpose form (dsyrk 'N'; dgemm (N, T), measured about 1.5 x faster here than (T, N)); E column-major
     * (n3 x nv); z = [sw h; -task_b] (nz) */
    double *Z = PyMem_Malloc(sizeof(double) * (size_t)(nz * nv + n3 * nv + nz));
    if (!Z) {
        release_all(b, NB);
        return PyErr_NoMemory();
    }
    double *E = Z + nz * nv, *z = E + n3 * nv;
    for (Py_ssize_t r = 0; r < nv; r++)
        for (Py_ssize_t c = 0; c < nv; c++)
            Z[nv * r + c] = sw[r] * M[nv * r + c];
    memcpy(Z + nv * nv, T, sizeof(double) * (size_t)(kt * nv));
    for (Py_ssize_t r = 0; r < n3; r++)
        for (Py_ssize_t i = 0; i < nv; i++)
            E[r + n3 * i] = sw[i] * Jc[nv * r + i];
    for (Py_ssize_t r = 0; r < nv; r++)
        z[r] = sw[r] * h[r];
    for (Py_ssize_t r = 0; r < kt; r++)
        z[nv + r] = -tb[r];
    int inv = (int)nv, inz = (int)nz, iny = (int)ny, in3 = (int)n3, one = 1;
    double d1 = 1.0, d0 = 0.0, dm1 = -1.0;
    char cT = 'T', cN = 'N', cL = 'L';
    /* Exact symmetry by construction, whatever BLAS kernel the CPU gets: the diagonal blocks are computed in their
     * lower triangle only (dsyrk; a dgemm Z^T Z is not bitwise symmetric on every kernel, e.g. OpenBLAS' Haswell
     * one) and the off-diagonal block below the diagonal, then the lower triangle of H is copied above it. */
    /* H_qq = Z^T Z (lower), f_q = Z^T z (Z^T is the column-major Z buffer, nv x nz) */
    dsyrk_(&cL, &cN, &inv, &inz, &d1, Z, &inv, &d0, H, &iny);
    dgemv_(&cN, &inv, &inz, &d1, Z, &inv, z, &one, &d0, f, &one);
    for (Py_ssize_t i = 0; i < nv; i++) {
        H[(ny + 1) * i] += dd[i];
        f[i] += dl[i];
    }
    if (n3 > 0) {
        /* H_lq = -E Y (n3 x nv; Y^T is the first nv columns of the Z buffer) into rows nv.. of the column-major H */
        dgemm_(&cN, &cT, &in3, &inv, &inv, &dm1, E, &in3, Z, &inv, &d0, H + nv, &iny);
        /* H_ll = E E^T (lower) + diag(w_lambda); f_l = -E (sw h) */
        dsyrk_(&cL, &cN, &in3, &inv, &d1, E, &in3, &d0, H + nv + ny * nv, &iny);
        for (Py_ssize_t r = 0; r < n3; r++)
            H[(ny + 1) * (nv + r)] += wl[r];
        dgemv_(&cN, &in3, &inv, &dm1, E, &in3, z, &one, &d0, f + nv, &one);
    }
    for (Py_ssize_t c = 0; c < ny; c++)      /* the upper triangle: a copy of the lower one */
        for (Py_ssize_t r = c + 1; r < ny; r++)
            H[c + ny * r] = H[r + ny * c];
    PyMem_Free(Z);
    release_all(b, NB);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(least_distance_doc,
"least_distance(H, f, A, lo, hi, nv, mg, tol, big, y0, B, lo_s, hi_s) -> (info, feasible)\n\n"
"The least-distance form of min 1/2 y^T H y + f^T y s.t. lo <= A y <= hi (H (ny, ny) symmetric positive\n"
"definite, A (m, ny)): H = L L^T (LAPACK dpotrf, in place: afterwards H.T holds L in its lower triangle),\n"
"y0 = -H^-1 f, and, unless y0 satisfies every row within tol (then feasible = True and B is not written),\n"
"B = A L^-T with lo_s = max(lo - A y0, -big), hi_s = min(hi - A y0, big), so y = y0 + L^-T w for the w of\n"
"min 1/2 |w|^2 s.t. lo_s <= B w <= hi_s. Rows mg.. of A must be zero in the first nv columns (the friction rows:\n"
"their solve needs only the trailing block of L). info: dpotrf's (0 = factorised, > 0 = not positive definite,\n"
"then nothing else is written).");

static PyObject *least_distance(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o[13];
    Py_ssize_t nv, mg;
    double tol, big;
    if (!PyArg_ParseTuple(args, "OOOOOnnddOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &nv, &mg, &tol, &big, &o[9],
                          &o[10], &o[11], &o[12]))
        return NULL;
    Py_ssize_t ny = item_count(o[1], "f"), m = item_count(o[3], "lo");
    if (ny < 0 || m < 0)
        return NULL;
    if (nv < 0 || nv > ny || mg < 0 || mg > m) {
        PyErr_SetString(PyExc_ValueError, "need 0 <= nv <= ny and 0 <= mg <= m");
        return NULL;
    }
    const spec_t spec[] = {
        {"H", ny * ny, 1, F64, 0},
        {"f", ny, 0, F64, 0},
        {"A", m * ny, 0, F64, 0},
        {"lo", m, 0, F64, 0},
        {"hi", m, 0, F64, 0},
        {NULL, 0, 0, F64, 0},
        {NULL, 0, 0, F64, 0},
        {NULL, 0, 0, F64, 0},
        {NULL, 0, 0, F64, 0},
        {"y0", ny, 1, F64, 0},
        {"B", m * ny, 1, F64, 0},
        {"lo_s", m, 1, F64, 0},
        {"hi_s", m, 1, F64, 0},
    };
    buf_t b[13];
    if (acquire_all(o, b, spec, 13))
        return NULL;
    double *H = b[0].view.buf, *y0 = b[9].view.buf, *B = b[10].view.buf, *lo_s = b[11].view.buf;
    double *hi_s = b[12].view.buf;
    const double *f = b[1].view.buf, *A = b[2].view.buf, *lo = b[3].view.buf, *hi = b[4].view.buf;
    int iny = (int)ny, im = (int)m, one = 1, info = 0;
    char cL = 'L', cN = 'N', cT = 'T';
    double d1 = 1.0, d0 = 0.0;
    dpotrf_(&cL, &iny, H, &iny, &info);
    int feasible = 1;
    if (info == 0) {
        for (Py_ssize_t i = 0; i < ny; i++)
            y0[i] = -f[i];
        int pinfo = 0;
        dpotrs_(&cL, &iny, &one, H, &iny, y0, &iny, &pinfo);
        if (m > 0) {
            /* A y0: the row-major A is the column-major A^T (ny x m) */
            dgemv_(&cT, &iny, &im, &d1, (double *)A, &iny, y0, &one, &d0, lo_s, &one);
            for (Py_ssize_t r = 0; r < m; r++) {
                double ay = lo_s[r], l = lo[r] - ay, u = hi[r] - ay;
                if (l > tol || u < -tol)
                    feasible = 0;
                lo_s[r] = l > -big ? l : -big;
                hi_s[r] = u < big ? u : big;
            }
        }
        if (!feasible) {
            /* B^T = L^-1 A^T: the row-major B is the column-major B^T (ny x m) */
            memcpy(B, A, sizeof(double) * (size_t)(m * ny));
            int img = (int)mg, imf = (int)(m - mg), in3 = (int)(ny - nv);
            if (img > 0)
                dtrsm_(&cL, &cL, &cN, &cN, &iny, &img, &d1, H, &iny, B, &iny);
            if (imf > 0 && in3 > 0)
                dtrsm_(&cL, &cL, &cN, &cN, &in3, &imf, &d1, H + nv * (ny + 1), &iny, B + mg * ny + nv, &iny);
        }
    }
    release_all(b, 13);
    return Py_BuildValue("(iO)", info, (info == 0 && feasible) ? Py_True : Py_False);
}

static PyMethodDef methods[] = {
    {"joint_frames", joint_frames, METH_VARARGS, joint_frames_doc},
    {"point_terms", point_terms, METH_VARARGS, point_terms_doc},
    {"rotation_log", rotation_log, METH_VARARGS, rotation_log_doc},
    {"rotation_check", rotation_check, METH_VARARGS, rotation_check_doc},
    {"foot_rows", foot_rows, METH_VARARGS, foot_rows_doc},
    {"joint_state", joint_state, METH_VARARGS, joint_state_doc},
    {"condensed_hessian", condensed_hessian, METH_VARARGS, condensed_hessian_doc},
    {"least_distance", least_distance, METH_VARARGS, least_distance_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "Fixed-size kernels of the physics step (see kernels.py).", -1, methods, NULL, NULL, NULL, NULL,
};

/* The pointer of capsule `name` in module `modname`'s __pyx_capi__ (kept alive with the module). */
static void *capsule_fn(const char *modname, const char *name)
{
    PyObject *mod = PyImport_ImportModule(modname);
    if (!mod)
        return NULL;
    PyObject *capi = PyObject_GetAttrString(mod, "__pyx_capi__");
    Py_DECREF(mod);                 /* sys.modules keeps it */
    if (!capi)
        return NULL;
    PyObject *cap = PyDict_GetItemString(capi, name);
    void *fn = NULL;
    if (!cap)
        PyErr_Format(PyExc_ImportError, "%s has no %s", modname, name);
    else
        fn = PyCapsule_GetPointer(cap, PyCapsule_GetName(cap));
    Py_DECREF(capi);
    return fn;
}

PyMODINIT_FUNC PyInit__kernels(void)
{
    if (!(dgemm_ = (dgemm_t)capsule_fn("scipy.linalg.cython_blas", "dgemm"))
        || !(dgemv_ = (dgemv_t)capsule_fn("scipy.linalg.cython_blas", "dgemv"))
        || !(dsyrk_ = (dsyrk_t)capsule_fn("scipy.linalg.cython_blas", "dsyrk"))
        || !(dtrsm_ = (dtrsm_t)capsule_fn("scipy.linalg.cython_blas", "dtrsm"))
        || !(dpotrf_ = (dpotrf_t)capsule_fn("scipy.linalg.cython_lapack", "dpotrf"))
        || !(dpotrs_ = (dpotrs_t)capsule_fn("scipy.linalg.cython_lapack", "dpotrs")))
        return NULL;
    return PyModule_Create(&module);
}
