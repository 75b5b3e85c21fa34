/* Forward kinematics of the body model in C (module pip_kinematics.core._kernels; used by
 * skeleton.forward_kinematics, which prepares every array: C-contiguous float64, int64 parents).
 *
 * One frame is 23 3x3 products and 23 offsets: numpy's per-call cost (~70 us a frame) dwarfs the arithmetic
 * (~1 us), and the kinematics node runs it on every frame. No allocation, no state, no numpy C API.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>

PyDoc_STRVAR(forward_kinematics_doc,
"forward_kinematics(local_rot, offsets, parents, root, glob, pos)\n\n"
"For n frames of nj joints: glob[f, 0] = local_rot[f, 0], pos[f, 0] = root[f]; for j >= 1 with p = parents[j - 1]\n"
"(p < j): glob[f, j] = glob[f, p] local_rot[f, j], pos[f, j] = pos[f, p] + glob[f, p] offsets[j]. Buffers:\n"
"local_rot, glob (n, nj, 3, 3), offsets (nj, 3), parents (nj - 1,) int64, root, (n, 3), pos (n, nj, 3).");

static PyObject *forward_kinematics(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer lr, off, par, root, glob, pos;
    if (!PyArg_ParseTuple(args, "y*y*y*y*w*w*", &lr, &off, &par, &root, &glob, &pos))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t nj = off.len / 24, n = root.len / 24;
    if (nj < 1 || off.len != 24 * nj || par.len != 8 * (nj - 1) || root.len != 24 * n || lr.len != 72 * nj * n
        || glob.len != lr.len || pos.len != 24 * nj * n) {
        PyErr_SetString(PyExc_ValueError, "forward_kinematics: array sizes do not match (n, nj, 3, 3)");
        goto done;
    }
    const int64_t *parents = par.buf;
    for (Py_ssize_t j = 1; j < nj; j++)
        if (parents[j - 1] < 0 || parents[j - 1] >= j) {
            PyErr_Format(PyExc_ValueError, "forward_kinematics: parent of joint %zd is %lld, not in [0, %zd)", j,
                         (long long)parents[j - 1], j);
            goto done;
        }
    const double *L = lr.buf, *O = off.buf, *T = root.buf;
    double *G = glob.buf, *P = pos.buf;
    for (Py_ssize_t f = 0; f < n; f++) {
        const double *Lf = L + 9 * nj * f;
        double *Gf = G + 9 * nj * f, *Pf = P + 3 * nj * f;
        for (int e = 0; e < 9; e++)
            Gf[e] = Lf[e];
        for (int e = 0; e < 3; e++)
            Pf[e] = T[3 * f + e];
        for (Py_ssize_t j = 1; j < nj; j++) {
            const double *A = Gf + 9 * parents[j - 1], *B = Lf + 9 * j, *o = O + 3 * j;
            const double *pp = Pf + 3 * parents[j - 1];
            double *C = Gf + 9 * j, *pj = Pf + 3 * j;
            for (int r = 0; r < 3; r++) {
                const double *a = A + 3 * r;
                for (int c = 0; c < 3; c++)
                    C[3 * r + c] = a[0] * B[c] + a[1] * B[3 + c] + a[2] * B[6 + c];
                pj[r] = pp[r] + (a[0] * o[0] + a[1] * o[1] + a[2] * o[2]);
            }
        }
    }
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&lr);
    PyBuffer_Release(&off);
    PyBuffer_Release(&par);
    PyBuffer_Release(&root);
    PyBuffer_Release(&glob);
    PyBuffer_Release(&pos);
    return result;
}

static PyMethodDef methods[] = {
    {"forward_kinematics", forward_kinematics, METH_VARARGS, forward_kinematics_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels", "Forward kinematics of the body model (see skeleton.py).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    return PyModule_Create(&module);
}
