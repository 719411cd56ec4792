/* The lateral EKF's tyre forces and their gradients (controller/estimator.py, `LateralEKF.forces`
 * and the `_Tyres.fy` it calls three times per wheel) compiled: the same statements in the same
 * order, so that every result is the same double, bit for bit.
 *
 * The Python methods are the reference and their docstrings the documentation (the Magic
 * Formula with load sensitivity and combined slip, the finite-difference gradients). This file
 * repeats their arithmetic only; `tests/test_ekf_compiled.py` holds the two equal on random and
 * closed-loop inputs. What keeps the bits equal (as in sim_ecu/_plant_deriv.c):
 *   - every operation is a C double operation in the Python expression's order (CPython's and
 *     numpy's float64 scalar operations are the same IEEE operations; no fused multiply-adds:
 *     setup.py passes -ffp-contract=off);
 *   - math.sin, math.cos, math.atan, math.asin, math.tan are CPython's calls of the C library's
 *     functions, called here the same way; math.hypot is CPython's own algorithm, not the C
 *     library's, so it is called through the `math` module;
 *   - Python's min(a, b) is a unless b < a; max(a, b) is a unless b > a (written out).
 * Where Python could raise or numpy warn (a division by zero: a friction of zero) or a result is
 * not finite, the call is handed to `fallback`, the Python method, which does what it does.
 *
 * forces(constants, fallback) returns a callable f(vy, r, mu, vx, delta, fz, fx) -> (fy, mz,
 * fyf, fyr, gfy, gmz) with gfy and gmz lists of three, as the Python method returns them.
 * constants: the tuple of `fields()` (the tyre constants, then the wheel positions). */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#ifndef EKF_FORCES_SOURCE_SHA256 /* setup.py defines it: the SHA-256 of this file when built */
#define EKF_FORCES_SOURCE_SHA256 ""
#endif

enum {
    K_FZ0_0, K_FZ0_1, K_FZ0_2, K_FZ0_3, K_CPF_0, K_CPF_1, K_CPF_2, K_CPF_3, K_FNOM, K_CY, K_EY, K_CX,
    K_PDY2, K_PDX2, K_HAS_PKY2, K_PKY2, K_S0, K_UX_PEAK, K_UY_PEAK,
    K_X0, K_Y0, K_X1, K_Y1, K_X2, K_Y2, K_X3, K_Y3, K_COUNT
};

static PyObject *math_hypot; /* math.hypot */

typedef struct {
    PyObject_HEAD
    double k[K_COUNT];
    PyObject *fallback; /* the Python `LateralEKF.forces` of the same filter */
} Constants;

/* Garbage-collected: the fallback is a bound method of the filter that holds this function (a
 * cycle the collector must see through). */
static int constants_traverse(PyObject *self, visitproc visit, void *arg)
{
    Py_VISIT(((Constants *)self)->fallback);
    return 0;
}

static int constants_clear(PyObject *self)
{
    Py_CLEAR(((Constants *)self)->fallback);
    return 0;
}

static void constants_dealloc(PyObject *self)
{
    PyObject_GC_UnTrack(self);
    constants_clear(self);
    PyObject_GC_Del(self);
}

static PyTypeObject ConstantsType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "controller._ekf_forces.Constants",
    .tp_basicsize = sizeof(Constants),
    .tp_dealloc = constants_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_traverse = constants_traverse,
    .tp_clear = constants_clear,
    .tp_doc = "The EKF's tyre constants as doubles (bound to a compiled forces function).",
};

static int as_double(PyObject *o, double *v)
{
    *v = PyFloat_AsDouble(o);
    return !(*v == -1.0 && PyErr_Occurred());
}

/* math.hypot(a, b) as CPython computes it; 0 on an error (set). */
static int py_hypot(double a, double b, double *out)
{
    PyObject *args[2] = {PyFloat_FromDouble(a), PyFloat_FromDouble(b)};
    PyObject *r = NULL;
    if (args[0] != NULL && args[1] != NULL)
        r = PyObject_Vectorcall(math_hypot, args, 2, NULL);
    Py_XDECREF(args[0]);
    Py_XDECREF(args[1]);
    if (r == NULL)
        return 0;
    int ok = as_double(r, out);
    Py_DECREF(r);
    return ok;
}

static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

/* `_Tyres.fy`. Returns 0 on a Python error (set); *hand_back set where Python would divide by
 * zero. */
static int tyre_fy(const double *k, int i, double alpha, double fz, double mu, double fx, double *out,
                   int *hand_back)
{
    if (fz <= 1.0) {
        *out = 0.0;
        return 1;
    }
    double fz0 = k[K_FZ0_0 + i], fnom = k[K_FNOM], cpf = k[K_CPF_0 + i];
    double dfz = (fz - fnom) / fnom;
    double fy_fac = py_max(0.1, 1.0 + k[K_PDY2] * dfz);
    double fx_fac = py_max(0.1, 1.0 + k[K_PDX2] * dfz);
    double kk = k[K_HAS_PKY2] != 0.0 ? (fz0 / fz) * sin(2.0 * atan(fz / (k[K_PKY2] * fz0))) / k[K_S0] : 1.0;
    double den = mu * fz * fx_fac;
    double den_y = k[K_CY] * mu * k[K_UY_PEAK];
    if (den == 0.0 || den_y == 0.0) {
        *hand_back = 1;
        return 1;
    }
    double ratio = fx / den;
    ratio = py_max(-0.99, py_min(0.99, ratio));
    double sx = tan(asin(ratio) / k[K_CX]) / k[K_UX_PEAK];
    double sy = alpha * cpf * kk / den_y / fy_fac;
    double s;
    if (!py_hypot(sx, sy, &s))
        return 0;
    if (s < 1e-12) {
        *out = -cpf * kk * fz * alpha;
        return 1;
    }
    double uy = k[K_UY_PEAK] * s;
    double ey = k[K_EY];
    *out = -mu * fz / s * fy_fac * sin(k[K_CY] * atan(uy - ey * (uy - atan(uy)))) * sy;
    return 1;
}

static PyObject *call_fallback(Constants *c, PyObject *const *args, Py_ssize_t nargs)
{
    return PyObject_Vectorcall(c->fallback, args, nargs, NULL);
}

static int sequence4(PyObject *o, double *v)
{
    PyObject *seq = PySequence_Fast(o, "fz and fx: sequences of four numbers");
    if (seq == NULL)
        return 0;
    if (PySequence_Fast_GET_SIZE(seq) != 4) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "fz and fx: sequences of four numbers");
        return 0;
    }
    for (int i = 0; i < 4; i++) {
        if (!as_double(PySequence_Fast_GET_ITEM(seq, i), &v[i])) {
            Py_DECREF(seq);
            return 0;
        }
    }
    Py_DECREF(seq);
    return 1;
}

static PyObject *list3(const double *g)
{
    PyObject *l = PyList_New(3);
    if (l == NULL)
        return NULL;
    for (int j = 0; j < 3; j++) {
        PyObject *f = PyFloat_FromDouble(g[j]);
        if (f == NULL) {
            Py_DECREF(l);
            return NULL;
        }
        PyList_SET_ITEM(l, j, f);
    }
    return l;
}

/* `LateralEKF.forces`, statement for statement. */
static PyObject *call(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Constants *c = (Constants *)self;
    const double *k = c->k;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "forces(vy, r, mu, vx, delta, fz, fx)");
        return NULL;
    }
    double vy, r, mu, vx, delta, fz[4], fx[4];
    if (!as_double(args[0], &vy) || !as_double(args[1], &r) || !as_double(args[2], &mu) ||
        !as_double(args[3], &vx) || !as_double(args[4], &delta) || !sequence4(args[5], fz) ||
        !sequence4(args[6], fx)) {
        /* a type Python would take and this does not (or an error it raises too): Python's call */
        PyErr_Clear();
        return call_fallback(c, args, nargs);
    }
    double cd = cos(delta), sd = sin(delta);
    double fy_sum = 0.0, mz = 0.0, fyf = 0.0, fyr = 0.0;
    double gfy[3] = {0.0, 0.0, 0.0}, gmz[3] = {0.0, 0.0, 0.0};
    const double h_a = 1e-5, h_mu = 1e-4;
    int hand_back = 0;
    for (int i = 0; i < 4; i++) {
        double xi = k[K_X0 + 2 * i], yi = k[K_Y0 + 2 * i];
        double ux = vx - yi * r;
        double uy = vy + xi * r;
        double cs, sn;
        if (i < 2) {
            cs = cd;
            sn = sd;
        } else {
            cs = 1.0;
            sn = 0.0;
        }
        double vxw = ux * cs + uy * sn;
        double vyw = -ux * sn + uy * cs;
        if (vxw < 1.0)
            vxw = 1.0;
        double alpha = atan(vyw / vxw);
        double fzi = fz[i], fxi = fx[i], fyw, fa, fm;
        if (!tyre_fy(k, i, alpha, fzi, mu, fxi, &fyw, &hand_back) ||
            !tyre_fy(k, i, alpha + h_a, fzi, mu, fxi, &fa, &hand_back) ||
            !tyre_fy(k, i, alpha, fzi, mu + h_mu, fxi, &fm, &hand_back))
            return NULL;
        if (hand_back)
            return call_fallback(c, args, nargs);
        double dfa = (fa - fyw) / h_a;
        double dfm = (fm - fyw) / h_mu;
        double kq = 1.0 / (vxw * vxw + vyw * vyw);
        double da_vy = (cs * vxw - vyw * sn) * kq;
        double da_r = ((yi * sn + xi * cs) * vxw - vyw * (-yi * cs + xi * sn)) * kq;
        double fxb = fxi * cs - fyw * sn;
        double fyb = fxi * sn + fyw * cs;
        if (i < 2)
            fyf += fyb;
        else
            fyr += fyb;
        fy_sum += fyb;
        mz += xi * fyb - yi * fxb;
        double arm = xi * cs + yi * sn;
        double d[3] = {dfa * da_vy, dfa * da_r, dfm};
        for (int j = 0; j < 3; j++) {
            gfy[j] += cs * d[j];
            gmz[j] += arm * d[j];
        }
    }
    int finite = isfinite(fy_sum) && isfinite(mz) && isfinite(fyf) && isfinite(fyr);
    for (int j = 0; j < 3; j++)
        finite = finite && isfinite(gfy[j]) && isfinite(gmz[j]);
    if (!finite)
        return call_fallback(c, args, nargs);
    PyObject *lf = list3(gfy), *lm = list3(gmz);
    if (lf == NULL || lm == NULL) {
        Py_XDECREF(lf);
        Py_XDECREF(lm);
        return NULL;
    }
    return Py_BuildValue("(ddddNN)", fy_sum, mz, fyf, fyr, lf, lm);
}

static PyMethodDef call_def = {"forces", (PyCFunction)(void (*)(void))call, METH_FASTCALL,
                               "forces(vy, r, mu, vx, delta, fz, fx) -> (fy, mz, fyf, fyr, gfy, gmz), compiled."};

static PyObject *forces(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2 || !PyTuple_Check(args[0]) || PyTuple_GET_SIZE(args[0]) != K_COUNT || !PyCallable_Check(args[1])) {
        PyErr_Format(PyExc_TypeError, "forces(constants, fallback): constants the tuple of %d values", K_COUNT);
        return NULL;
    }
    Constants *c = PyObject_GC_New(Constants, &ConstantsType);
    if (c == NULL)
        return NULL;
    c->fallback = NULL;
    for (int i = 0; i < K_COUNT; i++) {
        if (!as_double(PyTuple_GET_ITEM(args[0], i), &c->k[i])) {
            PyObject_GC_Del(c);
            return NULL;
        }
    }
    Py_INCREF(args[1]);
    c->fallback = args[1];
    PyObject_GC_Track((PyObject *)c);
    PyObject *f = PyCFunction_New(&call_def, (PyObject *)c);
    Py_DECREF(c);
    return f;
}

static PyObject *fields(PyObject *module, PyObject *unused)
{
    static const char *names[] = {
        "fz0_0", "fz0_1", "fz0_2", "fz0_3", "c_per_fz_0", "c_per_fz_1", "c_per_fz_2", "c_per_fz_3", "fnom",
        "cy", "ey", "cx", "pdy2", "pdx2", "has_pky2", "pky2", "s0", "ux_peak", "uy_peak",
        "x_0", "y_0", "x_1", "y_1", "x_2", "y_2", "x_3", "y_3"};
    PyObject *t = PyTuple_New(K_COUNT);
    if (t == NULL)
        return NULL;
    for (int i = 0; i < K_COUNT; i++) {
        PyObject *s = PyUnicode_FromString(names[i]);
        if (s == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, s);
    }
    return t;
}

static PyMethodDef methods[] = {
    {"forces", (PyCFunction)(void (*)(void))forces, METH_FASTCALL,
     "forces(constants, fallback) -> the compiled `LateralEKF.forces` (constants in the order of fields())."},
    {"fields", fields, METH_NOARGS, "The constants' names, in the order `forces` takes them."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_ekf_forces",
                                       "The lateral EKF's tyre forces, compiled (controller/_ekf_forces.c).",
                                       -1, methods};

PyMODINIT_FUNC PyInit__ekf_forces(void)
{
    if (PyType_Ready(&ConstantsType) < 0)
        return NULL;
    PyObject *math = PyImport_ImportModule("math");
    if (math == NULL)
        return NULL;
    math_hypot = PyObject_GetAttrString(math, "hypot");
    Py_DECREF(math);
    if (math_hypot == NULL)
        return NULL;
    PyObject *m = PyModule_Create(&moduledef);
    if (m == NULL)
        return NULL;
    if (PyModule_AddStringConstant(m, "source_sha256", EKF_FORCES_SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
