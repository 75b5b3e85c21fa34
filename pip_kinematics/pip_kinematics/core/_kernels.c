/* C kernels of pip_kinematics (module pip_kinematics.core._kernels):
 *
 * - forward_kinematics, used by skeleton.forward_kinematics, which prepares every array (C-contiguous float64,
 *   int64 parents). One frame is 23 3x3 products and 23 offsets: numpy's per-call cost (~70 us a frame) dwarfs
 *   the arithmetic (~1 us), and the kinematics node runs it on every frame.
 * - matrix_to_quat, used by rotations.matrix_to_quat for rotations (scipy's formula; 1.7 us for a pose of 24
 *   joints against scipy's 47 us, and both nodes convert a pose on every frame).
 * - rnn_step, one time step of one RNN block with int8 LSTM matrices, and frame_input / frame_output, the
 *   frame around the networks: the estimator's "int8" backend (step_int8.py prepares the arrays). The LSTM
 *   matrices do not fit in L2 and are read on every frame, so they are stored as int8 with one float scale per
 *   row and widened on the fly; the activations stay float32 (weight-only quantisation). The product has a
 *   plain C version, an AVX2 and an AVX-512 one, picked at import: the one the environment variable
 *   PIP_INT8_PATH names (generic, avx2 or avx512f; any other value, or one the CPU lacks, fails the import with
 *   a ValueError naming the available ones), else the widest the CPU has. set_int8_path switches it later.
 *
 * No allocation and no numpy C API; the one piece of state is which int8 product is in use.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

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

/* --- one RNN block step, int8 LSTM matrices -------------------------------------------------------------- */

/* y[0:m] += sum_c x[c] W[c, 0:m], W (n, m) row-major float32 (the small input and output layers). */
static void accumulate_f32(float *restrict y, const float *restrict x, const float *restrict w, Py_ssize_t n,
                           Py_ssize_t m)
{
    for (Py_ssize_t c = 0; c < n; c++) {
        const float xc = x[c];
        const float *restrict wc = w + c * m;
        for (Py_ssize_t r = 0; r < m; r++)
            y[r] += xc * wc[r];
    }
}

/* The int8 matrices come in blocks of ROW_BLOCK output rows, q[b][c][l] = Q[c, b ROW_BLOCK + l] (rows padded
 * with zeros to whole blocks), so that one block is read as one sequential stream and its 64 sums stay in
 * registers: y[b ROW_BLOCK + l] = sum_c x[c] q[b][c][l] for b < nb. */
#define ROW_BLOCK 64

static void gemv_i8_generic(float *restrict y, const float *restrict x, const int8_t *restrict q, Py_ssize_t n,
                            Py_ssize_t nb)
{
    for (Py_ssize_t b = 0; b < nb; b++) {
        float acc[ROW_BLOCK] = {0.0f};
        const int8_t *qb = q + b * n * ROW_BLOCK;
        for (Py_ssize_t c = 0; c < n; c++) {
            const float xc = x[c];
            const int8_t *qc = qb + c * ROW_BLOCK;
            for (int l = 0; l < ROW_BLOCK; l++)
                acc[l] += xc * (float)qc[l];
        }
        for (int l = 0; l < ROW_BLOCK; l++)
            y[b * ROW_BLOCK + l] = acc[l];
    }
}

#if defined(__GNUC__) && defined(__x86_64__)
#include <immintrin.h>
#define PIP_HAVE_AVX512_PATH 1   /* and the AVX2 one */

__attribute__((target("avx512f"))) static void gemv_i8_avx512(float *restrict y, const float *restrict x,
                                                               const int8_t *restrict q, Py_ssize_t n,
                                                               Py_ssize_t nb)
{
    for (Py_ssize_t b = 0; b < nb; b++) {
        __m512 a0 = _mm512_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
        const int8_t *qc = q + b * n * ROW_BLOCK;
        for (Py_ssize_t c = 0; c < n; c++, qc += ROW_BLOCK) {
            const __m512 xc = _mm512_set1_ps(x[c]);
            a0 = _mm512_fmadd_ps(_mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(_mm_loadu_si128((const __m128i *)qc))),
                                 xc, a0);
            a1 = _mm512_fmadd_ps(
                _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(_mm_loadu_si128((const __m128i *)(qc + 16)))), xc, a1);
            a2 = _mm512_fmadd_ps(
                _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(_mm_loadu_si128((const __m128i *)(qc + 32)))), xc, a2);
            a3 = _mm512_fmadd_ps(
                _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(_mm_loadu_si128((const __m128i *)(qc + 48)))), xc, a3);
        }
        float *yb = y + b * ROW_BLOCK;
        _mm512_storeu_ps(yb, a0);
        _mm512_storeu_ps(yb + 16, a1);
        _mm512_storeu_ps(yb + 32, a2);
        _mm512_storeu_ps(yb + 48, a3);
    }
}

__attribute__((target("avx2,fma"))) static void gemv_i8_avx2(float *restrict y, const float *restrict x,
                                                              const int8_t *restrict q, Py_ssize_t n,
                                                              Py_ssize_t nb)
{
    for (Py_ssize_t b = 0; b < nb; b++) {
        __m256 a[8];
        for (int k = 0; k < 8; k++)
            a[k] = _mm256_setzero_ps();
        const int8_t *qc = q + b * n * ROW_BLOCK;
        for (Py_ssize_t c = 0; c < n; c++, qc += ROW_BLOCK) {
            const __m256 xc = _mm256_set1_ps(x[c]);
            for (int k = 0; k < 8; k++)
                a[k] = _mm256_fmadd_ps(
                    _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(_mm_loadl_epi64((const __m128i *)(qc + 8 * k)))), xc,
                    a[k]);
        }
        for (int k = 0; k < 8; k++)
            _mm256_storeu_ps(y + b * ROW_BLOCK + 8 * k, a[k]);
    }
}
#endif

typedef void (*gemv_i8_fn)(float *restrict, const float *restrict, const int8_t *restrict, Py_ssize_t,
                           Py_ssize_t);
static gemv_i8_fn gemv_i8 = gemv_i8_generic;   /* chosen once at import, by what the CPU has */
static const char *gemv_i8_path = "generic";

/* exp(x) for float32 in plain arithmetic, so that the gate loops vectorise (libm's expf is a call per
 * element, which made the gates as slow as the matrices). Cody-Waite reduction x = n ln2 + r, |r| <= ln2 / 2,
 * Cephes' degree-6 polynomial for exp(r), 2^n from the exponent bits; x is clamped to [-87, 88] (exp(-87) =
 * 1.6e-38, so the gates saturate exactly) and NaN stays NaN. n is rounded with the 1.5 * 2^23 trick, exact in
 * IEEE float arithmetic. The tests hold the gates to float64 within 2e-5. */
static inline float exp_f32(float x)
{
    const int is_nan = x != x;
    float xc = is_nan ? 0.0f : x;
    xc = xc < -87.0f ? -87.0f : (xc > 88.0f ? 88.0f : xc);
    const float n = (xc * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
    float r = xc - n * 0.693359375f;
    r = r - n * -2.12194440e-4f;
    float p = 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * r * r + r + 1.0f;
    const int32_t bits = ((int32_t)n + 127) << 23;
    float two_n;
    memcpy(&two_n, &bits, sizeof two_n);
    return is_nan ? x : p * two_n;
}

/* v = sigmoid(v) in place; with twice = 1, v = tanh(v) = 2 sigmoid(2 v) - 1 */
static void sigmoid_inplace(float *restrict v, Py_ssize_t n, int twice)
{
    const float k = twice ? 2.0f : 1.0f;
    for (Py_ssize_t i = 0; i < n; i++)
        v[i] = k / (1.0f + exp_f32(-k * v[i])) - (k - 1.0f);
}

/* One LSTM layer: g = scale * (u Q) + bias over u = [input (h), h_prev (h)], gates i, f, g, o (PyTorch order);
 * c = f c + i tanh(g), h = o tanh(c), in place; g holds the padded gate rows. */
static void lstm_layer(float *restrict u, float *restrict g, const int8_t *q, const float *scale,
                       const float *bias, float *restrict h, float *restrict c, Py_ssize_t hn)
{
    gemv_i8(g, u, q, 2 * hn, (4 * hn + ROW_BLOCK - 1) / ROW_BLOCK);
    for (Py_ssize_t r = 0; r < 4 * hn; r++)
        g[r] = g[r] * scale[r] + bias[r];
    sigmoid_inplace(g, 2 * hn, 0);
    sigmoid_inplace(g + 2 * hn, hn, 1);
    sigmoid_inplace(g + 3 * hn, hn, 0);
    float *tc = u;  /* u is read by the product only: reuse it for tanh(c) */
    for (Py_ssize_t k = 0; k < hn; k++) {
        c[k] = g[hn + k] * c[k] + g[k] * g[2 * hn + k];
        tc[k] = c[k];
    }
    sigmoid_inplace(tc, hn, 1);
    for (Py_ssize_t k = 0; k < hn; k++)
        h[k] = g[3 * hn + k] * tc[k];
}

PyDoc_STRVAR(rnn_step_doc,
"rnn_step(x, w_in, b_in, q0, s0, b0, q1, s1, b1, w_out, b_out, state, work, out)\n\n"
"One step of an RNN block (Linear + ReLU, 2-layer LSTM of width h, Linear), float32 except q0, q1 (int8):\n"
"z = relu(x w_in + b_in) with x (n_in,), w_in (n_in, h); layer k: gates = s_k * ([in_k, h_k] Q_k) + b_k, in_0 = z,\n"
"in_1 = h_0, PyTorch gate order i, f, g, o; out = h_1 w_out + b_out with w_out (h, n_out). Q_k (2h, 4h) is the\n"
"transposed [W_ih W_hh], passed as q_k (nb, 2h, 64) in blocks of 64 gate rows, nb = ceil(4h / 64), padded with\n"
"zeros; s_k, b_k (64 nb,). state (4, h) = h_0, c_0, h_1, c_1, updated in place; work: >= 2h + 64 nb floats.\n"
"state, work and out must not overlap each other or the inputs. A NaN input gives NaN outputs (as in torch).");

static PyObject *rnn_step(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer x, w_in, b_in, q0, s0, b0, q1, s1, b1, w_out, b_out, st, wk, out;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*y*y*y*y*w*w*w*", &x, &w_in, &b_in, &q0, &s0, &b0, &q1, &s1, &b1,
                          &w_out, &b_out, &st, &wk, &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t fs = (Py_ssize_t)sizeof(float);
    const Py_ssize_t hn = b_in.len / fs, n_in = x.len / fs, n_out = out.len / fs;
    const Py_ssize_t rows = ROW_BLOCK * ((4 * hn + ROW_BLOCK - 1) / ROW_BLOCK);   /* padded gate rows */
    if (hn < 1 || n_in < 1 || n_out < 1 || b_in.len != fs * hn || x.len != fs * n_in || out.len != fs * n_out
        || w_in.len != fs * n_in * hn || q0.len != 2 * hn * rows || q1.len != 2 * hn * rows
        || s0.len != fs * rows || b0.len != fs * rows || s1.len != fs * rows || b1.len != fs * rows
        || w_out.len != fs * hn * n_out || b_out.len != fs * n_out || st.len != fs * 4 * hn
        || wk.len < fs * (2 * hn + rows)) {
        PyErr_SetString(PyExc_ValueError, "rnn_step: array sizes do not match one block (see the docstring)");
        goto done;
    }
    float *state = st.buf, *u = wk.buf, *g = (float *)wk.buf + 2 * hn, *y = out.buf;
    float *h0 = state, *c0 = state + hn, *h1 = state + 2 * hn, *c1 = state + 3 * hn;
    const float *bi = b_in.buf, *bo = b_out.buf;
    for (Py_ssize_t k = 0; k < hn; k++)
        u[k] = bi[k];
    accumulate_f32(u, x.buf, w_in.buf, n_in, hn);
    for (Py_ssize_t k = 0; k < hn; k++) {
        u[k] = u[k] < 0.0f ? 0.0f : u[k];   /* ReLU that keeps NaN, as torch.relu */
        u[hn + k] = h0[k];
    }
    lstm_layer(u, g, q0.buf, s0.buf, b0.buf, h0, c0, hn);
    for (Py_ssize_t k = 0; k < hn; k++) {
        u[k] = h0[k];
        u[hn + k] = h1[k];
    }
    lstm_layer(u, g, q1.buf, s1.buf, b1.buf, h1, c1, hn);
    for (Py_ssize_t k = 0; k < n_out; k++)
        y[k] = bo[k];
    accumulate_f32(y, h1, w_out.buf, hn, n_out);
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&x);
    PyBuffer_Release(&w_in);
    PyBuffer_Release(&b_in);
    PyBuffer_Release(&q0);
    PyBuffer_Release(&s0);
    PyBuffer_Release(&b0);
    PyBuffer_Release(&q1);
    PyBuffer_Release(&s1);
    PyBuffer_Release(&b1);
    PyBuffer_Release(&w_out);
    PyBuffer_Release(&b_out);
    PyBuffer_Release(&st);
    PyBuffer_Release(&wk);
    PyBuffer_Release(&out);
    return result;
}

/* --- the frame around the networks ------------------------------------------------------------------------- */

PyDoc_STRVAR(frame_input_doc,
"frame_input(orientation, acceleration, x)\n\n"
"The network input x (72,) float32 (network_io.py's layout) of one frame: orientation (6, 3, 3) and\n"
"acceleration (6, 3) float64, world, root (pelvis) last: x[0:15] = R^T (a_i - a_root), x[15:18] = R^T a_root,\n"
"x[18:63] = R^T R_i (row-major), x[63:72] = R, with R = orientation[5].");

static PyObject *frame_input(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer ori, acc, xb;
    if (!PyArg_ParseTuple(args, "y*y*w*", &ori, &acc, &xb))
        return NULL;
    PyObject *result = NULL;
    if (ori.len != 54 * 8 || acc.len != 18 * 8 || xb.len != 72 * 4) {
        PyErr_SetString(PyExc_ValueError, "frame_input: expected (6, 3, 3), (6, 3) float64 and (72,) float32");
        goto done;
    }
    const double *o = ori.buf, *a = acc.buf, *r = o + 45, *ar = a + 15;
    float *x = xb.buf;
    for (int i = 0; i < 6; i++)
        for (int c = 0; c < 3; c++) {   /* (R^T v)_c = sum_k R[k][c] v[k] */
            double s = 0.0;
            for (int k = 0; k < 3; k++)
                s += r[3 * k + c] * (i < 5 ? a[3 * i + k] - ar[k] : ar[k]);
            x[3 * i + c] = (float)s;
        }
    for (int i = 0; i < 5; i++)
        for (int row = 0; row < 3; row++)
            for (int col = 0; col < 3; col++) {
                double s = 0.0;
                for (int k = 0; k < 3; k++)
                    s += r[3 * k + row] * o[9 * i + 3 * k + col];
                x[18 + 9 * i + 3 * row + col] = (float)s;
            }
    for (int e = 0; e < 9; e++)
        x[63 + e] = (float)r[e];
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&ori);
    PyBuffer_Release(&acc);
    PyBuffer_Release(&xb);
    return result;
}

PyDoc_STRVAR(frame_output_doc,
"frame_output(orientation, leaf, joints, sixd, velocity, logits, vel_scale, parents, reduced, ignored, out)\n\n"
"The estimator's outputs of one frame from the networks' (float32: leaf (15,), joints (69,), sixd (6 nr,),\n"
"velocity (72,), logits (2,)) and orientation (6, 3, 3) float64 (R = orientation[5]). 6D -> matrices: columns\n"
"a = normalise(s[0:3]), b = normalise(s[3:6] - (a.s[3:6]) a), a x b; global (root frame) rotations G = I except\n"
"G[reduced[k]]; local[j] = G[parents[j]]^T G[j], I for the ignored joints, then local[0] = R. out (530,) float64 holds,\n"
"in KinematicsOutput order: local (24, 3, 3), R v, R p, sigmoid(logits), leaf (5, 3), p, v, R, with\n"
"v = vel_scale velocity (24, 3) and p = [0, joints] (24, 3) in the root frame. parents (24,) (the root's\n"
"entry unused), reduced (nr,), ignored int64.");

static PyObject *frame_output(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer ori, lf, jt, sx, vl, lg, par, red, ign, ob;
    double vel_scale;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*dy*y*y*w*", &ori, &lf, &jt, &sx, &vl, &lg, &vel_scale, &par, &red,
                          &ign, &ob))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t nr = red.len / 8, ni = ign.len / 8;
    if (ori.len != 54 * 8 || lf.len != 15 * 4 || jt.len != 69 * 4 || vl.len != 72 * 4 || lg.len != 2 * 4
        || par.len != 24 * 8 || sx.len != 24 * nr || red.len != 8 * nr || ign.len != 8 * ni || ob.len != 530 * 8) {
        PyErr_SetString(PyExc_ValueError, "frame_output: array sizes do not match (see the docstring)");
        goto done;
    }
    const int64_t *parents = par.buf, *reduced = red.buf, *ignored = ign.buf;
    for (Py_ssize_t j = 1; j < 24; j++)
        if (parents[j] < 0 || parents[j] >= 24) {
            PyErr_SetString(PyExc_ValueError, "frame_output: a parent index is out of range");
            goto done;
        }
    for (Py_ssize_t k = 0; k < nr + ni; k++) {
        const int64_t v = k < nr ? reduced[k] : ignored[k - nr];
        if (v < 0 || v >= 24) {
            PyErr_SetString(PyExc_ValueError, "frame_output: a reduced or ignored joint index is out of range");
            goto done;
        }
    }
    const double *o = ori.buf, *r = o + 45;
    const float *leaf = lf.buf, *joints = jt.buf, *six = sx.buf, *vel = vl.buf, *logits = lg.buf;
    double *out = ob.buf, *local = out, *vw = out + 216, *pw = out + 288, *contact = out + 360, *lo = out + 362;
    double *pr = out + 377, *vr = out + 449, *ro = out + 521;
    double glob[24][9];
    for (int j = 0; j < 24; j++)
        for (int e = 0; e < 9; e++)
            glob[j][e] = (e % 4 == 0);
    for (Py_ssize_t k = 0; k < nr; k++) {
        const float *s = six + 6 * k;
        double a[3] = {s[0], s[1], s[2]}, b[3] = {s[3], s[4], s[5]}, c[3];
        const double na = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
        for (int e = 0; e < 3; e++)
            a[e] /= na;
        const double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        for (int e = 0; e < 3; e++)
            b[e] -= d * a[e];
        const double nb = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
        for (int e = 0; e < 3; e++)
            b[e] /= nb;
        c[0] = a[1] * b[2] - a[2] * b[1];
        c[1] = a[2] * b[0] - a[0] * b[2];
        c[2] = a[0] * b[1] - a[1] * b[0];
        double *g = glob[reduced[k]];
        for (int row = 0; row < 3; row++) {
            g[3 * row] = a[row];
            g[3 * row + 1] = b[row];
            g[3 * row + 2] = c[row];
        }
    }
    for (Py_ssize_t j = 1; j < 24; j++) {
        const double *gp = glob[parents[j]], *gj = glob[j];
        for (int row = 0; row < 3; row++)
            for (int col = 0; col < 3; col++)
                local[9 * j + 3 * row + col] = gp[row] * gj[col] + gp[3 + row] * gj[3 + col]
                                               + gp[6 + row] * gj[6 + col];
    }
    for (Py_ssize_t k = 0; k < ni; k++)
        for (int e = 0; e < 9; e++)
            local[9 * ignored[k] + e] = (e % 4 == 0);
    for (int e = 0; e < 9; e++)
        local[e] = r[e];
    for (int j = 0; j < 24; j++)
        for (int e = 0; e < 3; e++) {
            vr[3 * j + e] = vel_scale * vel[3 * j + e];
            pr[3 * j + e] = j == 0 ? 0.0 : joints[3 * (j - 1) + e];
        }
    for (int j = 0; j < 24; j++)
        for (int row = 0; row < 3; row++) {
            const double *rr = r + 3 * row;
            vw[3 * j + row] = rr[0] * vr[3 * j] + rr[1] * vr[3 * j + 1] + rr[2] * vr[3 * j + 2];
            pw[3 * j + row] = rr[0] * pr[3 * j] + rr[1] * pr[3 * j + 1] + rr[2] * pr[3 * j + 2];
        }
    for (int e = 0; e < 2; e++)
        contact[e] = 1.0 / (1.0 + exp(-(double)logits[e]));
    for (int e = 0; e < 15; e++)
        lo[e] = leaf[e];
    for (int e = 0; e < 9; e++)
        ro[e] = r[e];
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&ori);
    PyBuffer_Release(&lf);
    PyBuffer_Release(&jt);
    PyBuffer_Release(&sx);
    PyBuffer_Release(&vl);
    PyBuffer_Release(&lg);
    PyBuffer_Release(&par);
    PyBuffer_Release(&red);
    PyBuffer_Release(&ign);
    PyBuffer_Release(&ob);
    return result;
}

PyDoc_STRVAR(set_int8_path_doc,
"set_int8_path(name) -> previous\n\n"
"Select the int8 product of rnn_step: \"avx512f\" or \"avx2\" (AVX2 + FMA), when the CPU has them, or\n"
"\"generic\" (plain C). Import picks the one PIP_INT8_PATH names, else the first the CPU has. For tests and\n"
"comparisons; returns the previous name. ValueError (naming the available ones) for any other name.");

/* The int8 products, widest first; the names of set_int8_path, int8_paths and PIP_INT8_PATH. */
static const char *const int8_names[] = {"avx512f", "avx2", "generic"};

static PyObject *int8_path(PyObject *self, PyObject *args)
{
    (void)self;
    (void)args;
    return PyUnicode_FromString(gemv_i8_path);
}

/* The product of int8_names[k] when this build and CPU have it, else NULL. */
static gemv_i8_fn int8_product(int k)
{
#ifdef PIP_HAVE_AVX512_PATH
    if (k == 0 && __builtin_cpu_supports("avx512f"))
        return gemv_i8_avx512;
    if (k == 1 && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"))
        return gemv_i8_avx2;
#endif
    return k == 2 ? gemv_i8_generic : NULL;
}

/* Switch the int8 product to ``name`` when this build and CPU have it; returns 0 when they do not. */
static int select_int8_path(const char *name)
{
    for (int k = 0; k < 3; k++)
        if (strcmp(name, int8_names[k]) == 0 && int8_product(k)) {
            gemv_i8 = int8_product(k);
            gemv_i8_path = int8_names[k];
            return 1;
        }
    return 0;
}

/* "avx2, generic": the available products, widest first, into buf (64 bytes is enough). */
static const char *available_int8_paths(char *buf, size_t size)
{
    buf[0] = '\0';
    for (int k = 0; k < 3; k++)
        if (int8_product(k)) {
            if (buf[0])
                strncat(buf, ", ", size - strlen(buf) - 1);
            strncat(buf, int8_names[k], size - strlen(buf) - 1);
        }
    return buf;
}

static PyObject *int8_paths(PyObject *self, PyObject *args)
{
    (void)self;
    (void)args;
    Py_ssize_t n = 0;
    for (int k = 0; k < 3; k++)
        n += int8_product(k) != NULL;
    PyObject *out = PyTuple_New(n);
    for (int k = 0, i = 0; k < 3 && out; k++)
        if (int8_product(k)) {
            PyObject *name = PyUnicode_FromString(int8_names[k]);
            if (!name) {
                Py_DECREF(out);
                return NULL;
            }
            PyTuple_SET_ITEM(out, i++, name);
        }
    return out;
}

static PyObject *set_int8_path(PyObject *self, PyObject *args)
{
    (void)self;
    const char *name;
    if (!PyArg_ParseTuple(args, "s", &name))
        return NULL;
    const char *previous = gemv_i8_path;
    if (!select_int8_path(name)) {
        char buf[64];
        PyErr_Format(PyExc_ValueError, "set_int8_path: %s is not an int8 product of this CPU (available: %s)",
                     name, available_int8_paths(buf, sizeof buf));
        return NULL;
    }
    return PyUnicode_FromString(previous);
}

/* --- rotation matrix -> quaternion --------------------------------------------------------------------------- */

PyDoc_STRVAR(matrix_to_quat_doc,
"matrix_to_quat(r, q) -> bool\n\n"
"q[n] (x, y, z, w), w >= 0, of the rotation matrices r[n] (n, 3, 3) float64 into q (n, 4) float64, by the\n"
"largest of the four candidates (diagonal entries and trace; Shepperd / Markley), normalised. Returns False,\n"
"leaving q partly written, as soon as a matrix is not a rotation within 1e-9 (|R R^T - I| entries, det > 0, or\n"
"not finite): the caller then converts the batch another way (rotations.py falls back to scipy, which projects\n"
"such matrices onto the rotations).");

static PyObject *matrix_to_quat(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer rb, qb;
    if (!PyArg_ParseTuple(args, "y*w*", &rb, &qb))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = rb.len / 72;
    if (rb.len != 72 * n || qb.len != 32 * n) {
        PyErr_SetString(PyExc_ValueError, "matrix_to_quat: expected r (n, 3, 3) and q (n, 4) float64");
        goto done;
    }
    const double *R = rb.buf;
    double *Q = qb.buf;
    int ok = 1;
    for (Py_ssize_t f = 0; f < n && ok; f++) {
        const double *m = R + 9 * f;
        double *q = Q + 4 * f;
        for (int i = 0; i < 3 && ok; i++)
            for (int j = i; j < 3; j++) {
                const double d = m[3 * i] * m[3 * j] + m[3 * i + 1] * m[3 * j + 1] + m[3 * i + 2] * m[3 * j + 2]
                                 - (i == j);
                if (!(fabs(d) <= 1e-9)) {   /* also catches NaN */
                    ok = 0;
                    break;
                }
            }
        const double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
                           + m[2] * (m[3] * m[7] - m[4] * m[6]);
        if (!ok || !(det > 0.0)) {
            ok = 0;
            break;
        }
        /* the first largest of (m00, m11, m22, trace), in that order (as scipy's from_matrix picks it) */
        const double tr = m[0] + m[4] + m[8];
        int c = 0;
        double best = m[0];
        for (int i = 1; i < 4; i++) {
            const double v = i < 3 ? m[4 * i] : tr;
            if (v > best) {
                best = v;
                c = i;
            }
        }
        if (c == 3) {
            q[0] = m[7] - m[5];
            q[1] = m[2] - m[6];
            q[2] = m[3] - m[1];
            q[3] = 1.0 + tr;
        } else {
            const int i = c, j = (i + 1) % 3, k = (j + 1) % 3;
            q[i] = 1.0 - tr + 2.0 * m[4 * i];
            q[j] = m[3 * j + i] + m[3 * i + j];
            q[k] = m[3 * k + i] + m[3 * i + k];
            q[3] = m[3 * k + j] - m[3 * j + k];
        }
        const double s = (q[3] < 0.0 ? -1.0 : 1.0) / sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
        for (int e = 0; e < 4; e++)
            q[e] *= s;
    }
    result = PyBool_FromLong(ok);
done:
    PyBuffer_Release(&rb);
    PyBuffer_Release(&qb);
    return result;
}

static PyMethodDef methods[] = {
    {"forward_kinematics", forward_kinematics, METH_VARARGS, forward_kinematics_doc},
    {"matrix_to_quat", matrix_to_quat, METH_VARARGS, matrix_to_quat_doc},
    {"rnn_step", rnn_step, METH_VARARGS, rnn_step_doc},
    {"frame_input", frame_input, METH_VARARGS, frame_input_doc},
    {"frame_output", frame_output, METH_VARARGS, frame_output_doc},
    {"set_int8_path", set_int8_path, METH_VARARGS, set_int8_path_doc},
    {"int8_path", int8_path, METH_NOARGS, "int8_path() -> the int8 product rnn_step uses: \"avx512f\", \"avx2\" or \"generic\"."},
    {"int8_paths", int8_paths, METH_NOARGS, "int8_paths() -> the int8 products this CPU has, widest first (\"generic\" always)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels", "Forward kinematics and the int8 RNN step (see skeleton.py, step_int8.py).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
#ifdef PIP_HAVE_AVX512_PATH
    __builtin_cpu_init();
#endif
    const char *forced = getenv("PIP_INT8_PATH");   /* unset or empty: the widest product the CPU has */
    if (forced && forced[0]) {
        if (!select_int8_path(forced)) {
            char buf[64];
            /* ValueError, not ImportError: the build is fine, the setting is not (native.py reports an
             * ImportError as a missing build) */
            PyErr_Format(PyExc_ValueError, "PIP_INT8_PATH=%s is not an int8 product of this CPU (available: %s)",
                         forced, available_int8_paths(buf, sizeof buf));
            return NULL;
        }
    } else {
        for (int k = 0; k < 3 && !select_int8_path(int8_names[k]); k++)
            ;
    }
    return PyModule_Create(&module);
}
