/* spjctl._native: the simulator's float64 truth of one iteration in one C call.
 *
 * The same numbers as the Python path, bit for bit (spjctl/native.py checks it at first use and
 * falls back to Python when it does not hold):
 *   - the DH walk and eJe (22) as spjctl.kinematics writes them on Python floats: each operation
 *     rounded on its own, left to right (compiled with -ffp-contract=off: no fused multiply-adds
 *     the Python code does not have; -fno-builtin: libm's sin and cos, as Python's math module);
 *   - NumPy's 4x4, 3x3-by-3 and 4x3-by-3x3 products as OpenBLAS computes them: a zero accumulator
 *     and one fused multiply-add per term, in index order (measured bit-identical, signed zeros
 *     included, on 1,000 random products of each shape; native.py re-checks on the machine).
 * Inputs are float64 C-contiguous arrays (anything else: TypeError, and the Python path runs).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>
#include <string.h>

#define MAX_JOINTS 32

/* One product term as OpenBLAS's kernels accumulate it. */
static inline double dot_fma(const double *a, Py_ssize_t sa, const double *b, Py_ssize_t sb, int n) {
    double acc = 0.0;
    for (int k = 0; k < n; k++) acc = fma(a[k * sa], b[k * sb], acc);
    return acc;
}

/* C = A B for row-major 4x4 (NumPy's A @ B). */
static void mat44(const double *A, const double *B, double *C) {
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++) C[4 * i + j] = dot_fma(A + 4 * i, 1, B + j, 4, 4);
}

/* geometry.inv_h: [R^T, (-R^T) t; 0 0 0 1]. */
static void inv_h(const double *M, double *out) {
    double nRT[9], t[3] = {M[3], M[7], M[11]};
    for (int i = 0; i < 3; i++)
        for (int k = 0; k < 3; k++) {
            out[4 * i + k] = M[4 * k + i];
            nRT[3 * i + k] = -M[4 * k + i];
        }
    for (int i = 0; i < 3; i++) out[4 * i + 3] = dot_fma(nRT + 3 * i, 1, t, 1, 3);
    out[12] = 0.0; out[13] = 0.0; out[14] = 0.0; out[15] = 1.0;
}

typedef struct {
    double R[9], p[3];
    int n;
    double cols[MAX_JOINTS][6]; /* each joint's z axis (signed) and origin, base frame */
} Walk;

/* DHChain._walk: params = base R (9, row-major), base p (3), then per joint (sign, offset, a, d,
 * cos alpha, sin alpha). Returns -1 with ValueError set for an infinite theta (math.cos raises). */
static int walk(const double *params, int n, const double *q, Walk *w) {
    double r00 = params[0], r01 = params[1], r02 = params[2];
    double r10 = params[3], r11 = params[4], r12 = params[5];
    double r20 = params[6], r21 = params[7], r22 = params[8];
    double px = params[9], py = params[10], pz = params[11];
    w->n = n;
    for (int i = 0; i < n; i++) {
        const double *row = params + 12 + 6 * i;
        double sg = row[0], off = row[1], a = row[2], d = row[3], ca = row[4], sa = row[5];
        double *c = w->cols[i];
        c[0] = r02 * sg; c[1] = r12 * sg; c[2] = r22 * sg; c[3] = px; c[4] = py; c[5] = pz;
        double th = sg * q[i] + off;
        if (isinf(th)) {
            PyErr_SetString(PyExc_ValueError, "math domain error");
            return -1;
        }
        double ct = cos(th), st = sin(th);
        double ox = a * ct, oy = a * st, oz = d;
        double npx = px + r00 * ox + r01 * oy + r02 * oz;
        double npy = py + r10 * ox + r11 * oy + r12 * oz;
        double npz = pz + r20 * ox + r21 * oy + r22 * oz;
        px = npx; py = npy; pz = npz;
        double yx = -st * ca, yy = ct * ca, zx = st * sa, zy = -ct * sa;
        double n0, n1, n2;
        n0 = r00 * ct + r01 * st; n1 = r00 * yx + r01 * yy + r02 * sa; n2 = r00 * zx + r01 * zy + r02 * ca;
        r00 = n0; r01 = n1; r02 = n2;
        n0 = r10 * ct + r11 * st; n1 = r10 * yx + r11 * yy + r12 * sa; n2 = r10 * zx + r11 * zy + r12 * ca;
        r10 = n0; r11 = n1; r12 = n2;
        n0 = r20 * ct + r21 * st; n1 = r20 * yx + r21 * yy + r22 * sa; n2 = r20 * zx + r21 * zy + r22 * ca;
        r20 = n0; r21 = n1; r22 = n2;
    }
    double R[9] = {r00, r01, r02, r10, r11, r12, r20, r21, r22};
    memcpy(w->R, R, sizeof R);
    w->p[0] = px; w->p[1] = py; w->p[2] = pz;
    return 0;
}

/* kinematics._pose_and_jacobian: fMe = [R p] tool, eJe rows (6, n) row-major. */
static void pose_and_jacobian(const Walk *w, const double *tool, double *fMe, double *eJe) {
    double T[16] = {w->R[0], w->R[1], w->R[2], w->p[0], w->R[3], w->R[4], w->R[5], w->p[1],
                    w->R[6], w->R[7], w->R[8], w->p[2], 0.0, 0.0, 0.0, 1.0};
    mat44(T, tool, fMe);
    double a00 = fMe[0], a01 = fMe[1], a02 = fMe[2], ex = fMe[3];
    double a10 = fMe[4], a11 = fMe[5], a12 = fMe[6], ey = fMe[7];
    double a20 = fMe[8], a21 = fMe[9], a22 = fMe[10], ez = fMe[11];
    int n = w->n;
    for (int i = 0; i < n; i++) {
        const double *c = w->cols[i];
        double zx = c[0], zy = c[1], zz = c[2];
        double dx = ex - c[3], dy = ey - c[4], dz = ez - c[5];
        double vx = zy * dz - zz * dy, vy = zz * dx - zx * dz, vz = zx * dy - zy * dx;
        eJe[0 * n + i] = a00 * vx + a10 * vy + a20 * vz;
        eJe[1 * n + i] = a01 * vx + a11 * vy + a21 * vz;
        eJe[2 * n + i] = a02 * vx + a12 * vy + a22 * vz;
        eJe[3 * n + i] = a00 * zx + a10 * zy + a20 * zz;
        eJe[4 * n + i] = a01 * zx + a11 * zy + a21 * zz;
        eJe[5 * n + i] = a02 * zx + a12 * zy + a22 * zz;
    }
}

/* A float64 C-contiguous array of exactly `size` numbers (and `ndim` dimensions unless -1), or NULL
 * with TypeError set. */
static const double *shaped(PyObject *o, Py_ssize_t size, int ndim, const char *what) {
    if (!PyArray_Check(o)) {
        PyErr_Format(PyExc_TypeError, "%s: not an ndarray", what);
        return NULL;
    }
    PyArrayObject *a = (PyArrayObject *)o;
    if (PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_IS_C_CONTIGUOUS(a) || !PyArray_ISALIGNED(a) ||
        PyArray_SIZE(a) != size || (ndim >= 0 && PyArray_NDIM(a) != ndim)) {
        PyErr_Format(PyExc_TypeError, "%s: not a C-contiguous float64 array of %zd numbers", what, size);
        return NULL;
    }
    return (const double *)PyArray_DATA(a);
}

static const double *doubles(PyObject *o, Py_ssize_t size, const char *what) {
    return shaped(o, size, -1, what);
}

static PyObject *new_array(int nd, npy_intp d0, npy_intp d1, double **data) {
    npy_intp dims[2] = {d0, d1};
    PyObject *a = PyArray_SimpleNew(nd, dims, NPY_DOUBLE);
    if (a != NULL) *data = (double *)PyArray_DATA((PyArrayObject *)a);
    return a;
}

/* The chain's joint count from its params array (12 + 6 n numbers). */
static int chain_joints(PyObject *params_o, const double **params) {
    if (!PyArray_Check(params_o)) {
        PyErr_SetString(PyExc_TypeError, "params: not an ndarray");
        return -1;
    }
    Py_ssize_t size = PyArray_SIZE((PyArrayObject *)params_o);
    if (size < 18 || (size - 12) % 6 != 0 || (size - 12) / 6 > MAX_JOINTS) {
        PyErr_SetString(PyExc_TypeError, "params: not a DH chain's 12 + 6 n numbers");
        return -1;
    }
    *params = doubles(params_o, size, "params");
    return *params == NULL ? -1 : (int)((size - 12) / 6);
}

PyDoc_STRVAR(fk_jacobian_doc,
"fk_jacobian(params, q, tool) -> (fMe (4, 4), eJe (6, n)): DHChain.fMe_eJe in one call.");

static PyObject *fk_jacobian(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "fk_jacobian(params, q, tool)");
        return NULL;
    }
    const double *params;
    int n = chain_joints(args[0], &params);
    if (n < 0) return NULL;
    const double *q = shaped(args[1], n, 1, "q"), *tool = q ? doubles(args[2], 16, "tool") : NULL;
    if (tool == NULL) return NULL;
    Walk w;
    if (walk(params, n, q, &w) < 0) return NULL;
    double *fMe, *eJe;
    PyObject *a = new_array(2, 4, 4, &fMe);
    PyObject *b = a ? new_array(2, 6, n, &eJe) : NULL;
    if (b == NULL) {
        Py_XDECREF(a);
        return NULL;
    }
    pose_and_jacobian(&w, tool, fMe, eJe);
    return Py_BuildValue("(NN)", a, b);
}

PyDoc_STRVAR(view_doc,
"view(params, q, tool, eMc, fMo, points, scale, offset)\n"
"-> (eJe (6, n), fMc (4, 4), cMo (4, 4), s (k, 2), Z (k,), uv (k, 2))\n\n"
"One simulated iteration's truth: fMc = fMe(q) eMc, cMo = inv_h(fMc) fMo, the points projected\n"
"(spjctl.target.project: s = (x/z, y/z), Z = z) and in pixels uv = s scale + offset.");

static PyObject *view(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "view(params, q, tool, eMc, fMo, points, scale, offset)");
        return NULL;
    }
    const double *params;
    int n = chain_joints(args[0], &params);
    if (n < 0) return NULL;
    if (!PyArray_Check(args[5]) || PyArray_NDIM((PyArrayObject *)args[5]) != 2 ||
        PyArray_DIM((PyArrayObject *)args[5], 1) != 3) {
        PyErr_SetString(PyExc_TypeError, "points: not a (k, 3) array");
        return NULL;
    }
    npy_intp k = PyArray_DIM((PyArrayObject *)args[5], 0);
    const double *q, *tool, *eMc, *fMo, *pts, *scale, *offset;
    if (!(q = shaped(args[1], n, 1, "q")) || !(tool = doubles(args[2], 16, "tool")) ||
        !(eMc = doubles(args[3], 16, "eMc")) || !(fMo = doubles(args[4], 16, "fMo")) ||
        !(pts = doubles(args[5], 3 * k, "points")) || !(scale = doubles(args[6], 2, "scale")) ||
        !(offset = doubles(args[7], 2, "offset")))
        return NULL;
    Walk w;
    if (walk(params, n, q, &w) < 0) return NULL;
    double fMe[16], inv[16], *eJe, *fMc, *cMo, *s, *Z, *uv;
    PyObject *o[6] = {NULL};
    o[0] = new_array(2, 6, n, &eJe);
    if (o[0]) o[1] = new_array(2, 4, 4, &fMc);
    if (o[1]) o[2] = new_array(2, 4, 4, &cMo);
    if (o[2]) o[3] = new_array(2, k, 2, &s);
    if (o[3]) o[4] = new_array(1, k, 0, &Z);
    if (o[4]) o[5] = new_array(2, k, 2, &uv);
    if (o[5] == NULL) {
        for (int i = 0; i < 6; i++) Py_XDECREF(o[i]);
        return NULL;
    }
    pose_and_jacobian(&w, tool, fMe, eJe);
    mat44(fMe, eMc, fMc);
    inv_h(fMc, inv);
    mat44(inv, fMo, cMo);
    for (npy_intp i = 0; i < k; i++) {
        const double *P = pts + 3 * i;
        /* points @ cMo[:3, :3].T + cMo[:3, 3]: the product, then the translation (two roundings) */
        double x = dot_fma(P, 1, cMo + 0, 1, 3) + cMo[3];
        double y = dot_fma(P, 1, cMo + 4, 1, 3) + cMo[7];
        double z = dot_fma(P, 1, cMo + 8, 1, 3) + cMo[11];
        Z[i] = z;
        s[2 * i] = x / z;
        s[2 * i + 1] = y / z;
        uv[2 * i] = s[2 * i] * scale[0] + offset[0];
        uv[2 * i + 1] = s[2 * i + 1] * scale[1] + offset[1];
    }
    return Py_BuildValue("(NNNNNN)", o[0], o[1], o[2], o[3], o[4], o[5]);
}

PyDoc_STRVAR(mat44_doc, "mat44(A, B) -> A @ B for 4x4 float64 arrays, as native.py checks it against NumPy.");

static PyObject *py_mat44(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "mat44(A, B)");
        return NULL;
    }
    const double *A = doubles(args[0], 16, "A"), *B = A ? doubles(args[1], 16, "B") : NULL;
    if (B == NULL) return NULL;
    double *C;
    PyObject *c = new_array(2, 4, 4, &C);
    if (c != NULL) mat44(A, B, C);
    return c;
}

PyDoc_STRVAR(inv_h_doc, "inv_h(M) -> geometry.inv_h(M) for a 4x4 float64 array.");

static PyObject *py_inv_h(PyObject *self, PyObject *arg) {
    const double *M = doubles(arg, 16, "M");
    if (M == NULL) return NULL;
    double *C;
    PyObject *c = new_array(2, 4, 4, &C);
    if (c != NULL) inv_h(M, C);
    return c;
}

PyDoc_STRVAR(pose_checked_doc,
"pose_checked(uv, rvec, tvec, R, points, K, max_px) -> cMo (4, 4) or None\n\n"
"drivers.cameras.PoseSolver's look at one solvePnP answer (R = Rodrigues(rvec)), without lens\n"
"distortion: None when the answer is not finite or reprojects a point farther than max_px (or\n"
"behind the camera), else [R t; 0 0 0 1]. The same operations in the same order as the Python.");

static PyObject *pose_checked(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "pose_checked(uv, rvec, tvec, R, points, K, max_px)");
        return NULL;
    }
    if (!PyArray_Check(args[4]) || PyArray_NDIM((PyArrayObject *)args[4]) != 2 ||
        PyArray_DIM((PyArrayObject *)args[4], 1) != 3) {
        PyErr_SetString(PyExc_TypeError, "points: not a (k, 3) array");
        return NULL;
    }
    npy_intp k = PyArray_DIM((PyArrayObject *)args[4], 0);
    const double *uv, *rv, *tv, *R, *pts, *K;
    if (!(uv = doubles(args[0], 2 * k, "uv")) || !(rv = doubles(args[1], 3, "rvec")) ||
        !(tv = doubles(args[2], 3, "tvec")) || !(R = doubles(args[3], 9, "R")) ||
        !(pts = doubles(args[4], 3 * k, "points")) || !(K = doubles(args[5], 9, "K")))
        return NULL;
    double max_px = PyFloat_AsDouble(args[6]);
    if (max_px == -1.0 && PyErr_Occurred()) return NULL;
    if (!isfinite(rv[0] + rv[1] + rv[2] + tv[0] + tv[1] + tv[2])) Py_RETURN_NONE;
    /* _reprojection_px: pin-hole, the largest squared distance, its square root */
    double fx = K[0], sk = K[1], cx = K[2], fy = K[4], cy = K[5], worst = 0.0;
    for (npy_intp i = 0; i < k; i++) {
        double px = pts[3 * i], py = pts[3 * i + 1], pz = pts[3 * i + 2];
        double z = R[6] * px + R[7] * py + R[8] * pz + tv[2];
        if (!(z > 0.0)) Py_RETURN_NONE; /* a point behind the camera: the error is inf */
        double x = (R[0] * px + R[1] * py + R[2] * pz + tv[0]) / z;
        double y = (R[3] * px + R[4] * py + R[5] * pz + tv[1]) / z;
        double du = fx * x + sk * y + cx - uv[2 * i], dv = fy * y + cy - uv[2 * i + 1];
        double d2 = du * du + dv * dv;
        if (d2 > worst) worst = d2;
    }
    if (!(sqrt(worst) <= max_px)) Py_RETURN_NONE;
    double *M;
    PyObject *m = new_array(2, 4, 4, &M);
    if (m == NULL) return NULL;
    double rows[16] = {R[0], R[1], R[2], tv[0], R[3], R[4], R[5], tv[1], R[6], R[7], R[8], tv[2], 0.0, 0.0, 0.0, 1.0};
    memcpy(M, rows, sizeof rows);
    return m;
}

static PyMethodDef methods[] = {
    {"pose_checked", (PyCFunction)(void (*)(void))pose_checked, METH_FASTCALL, pose_checked_doc},
    {"fk_jacobian", (PyCFunction)(void (*)(void))fk_jacobian, METH_FASTCALL, fk_jacobian_doc},
    {"view", (PyCFunction)(void (*)(void))view, METH_FASTCALL, view_doc},
    {"mat44", (PyCFunction)(void (*)(void))py_mat44, METH_FASTCALL, mat44_doc},
    {"inv_h", (PyCFunction)py_inv_h, METH_O, inv_h_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "spjctl._native",
                                    "The simulator's float64 truth in C (see spjctl/native.py).", -1, methods};

PyMODINIT_FUNC PyInit__native(void) {
    import_array();
    return PyModule_Create(&module);
}
