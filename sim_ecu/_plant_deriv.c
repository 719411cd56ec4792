/* The plant's state derivative (sim_ecu/vehicle.py, `_derivative_model` and the part models it
 * calls: `_tyre_model`, `_vertical_load_model`, `_body_model`, `_lifted_roll_model`) compiled:
 * the same statements in the same order, so that every result is the same double, bit for bit.
 *
 * The Python functions are the reference and their docstrings the documentation (equations,
 * the paper's sections). This file repeats their arithmetic only; `tests/test_plant_compiled.py`
 * holds the two equal on random and closed-loop states. What keeps the bits equal:
 *   - every operation is a C double operation in the Python expression's order (CPython's float
 *     operations are the same IEEE operations; no contraction into fused multiply-adds:
 *     setup.py passes -ffp-contract=off to GCC and Clang);
 *   - math.sin, math.cos, math.atan, math.sqrt are CPython's calls of the C library's sin, cos,
 *     atan, sqrt, called here the same way;
 *   - Python's min(a, b) is a unless b < a; max(a, b) is a unless b > a (written out).
 * A derivative that is not finite is not returned from here: the caller recomputes it in Python,
 * which raises where Python raises (a division by zero, a domain error).
 *
 * derivative(constants, g, fallback) returns a callable with the signature of `deriv`,
 * f(vx, vy, r, q, qd, w0, w1, w2, w3, u, detail=None) -> its 19-tuple. It computes here what it
 * can (no friction brakes in u, a finite result) and hands the rest to `fallback`,
 * the Python `deriv` of the same constants. constants: the `_PlantConstants` values in the order
 * of `fields()`; g: the gravity of the Python module.
 *
 * rk4_step(f, dt, ...) runs `VehiclePlant.step` (its sub-step count and RK4 sub-steps) on such an
 * f in the usual case (below); the plant's whole step is then one call, not eight of f and the
 * loop's arithmetic in Python. `tests/test_plant_compiled.py` holds it to the Python loop bit for bit too. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#ifndef PLANT_DERIV_SOURCE_SHA256 /* setup.py defines it: the SHA-256 of this file when built */
#define PLANT_DERIV_SOURCE_SHA256 ""
#endif

enum {
    K_m, K_ms, K_hs, K_a, K_b, K_bs, K_rw, K_iz, K_ix, K_kphi, K_cphi, K_J, K_half, K_MSH, K_MSH2,
    K_MSG, K_HF0, K_HR0, K_HL, K_chi, K_HRA, K_MUH, K_inv_bs, K_IX1, K_MR, K_cf, K_cr, K_mu,
    K_ux_peak, K_uy_peak, K_CX, K_EX, K_CY, K_EY, K_CXF, K_KX, K_KYF, K_KYR, K_FZ0F, K_FZ0R,
    K_FNOM, K_PDY2, K_PDX2, K_PKY2, K_INV_S0, K_VMIN, K_FRR, K_VRR, K_AERO, K_HALF_D, K_HC,
    K_LOADSENS_K, K_COUNT
};

typedef struct {
    PyObject_HEAD
    double k[K_COUNT];
    double G;           /* the gravity the Python module uses (controller.params.G) */
    PyObject *fallback; /* the Python `deriv` of the same constants */
} Constants;

static void constants_dealloc(PyObject *self)
{
    Py_XDECREF(((Constants *)self)->fallback);
    PyObject_Free(self);
}

static PyTypeObject ConstantsType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "sim_ecu._plant_deriv.Constants",
    .tp_basicsize = sizeof(Constants),
    .tp_dealloc = constants_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The plant's constants as doubles (bound to a compiled derivative).",
};

/* `tyre` of `_tyre_model` */
static void tyre(const double *k, double vxw, double vyw, double w, double fz, double ky0, double cpf,
                 double fz0, double *fx_out, double *fy_out, double *kappa_out, double *alpha_out)
{
    double vden = vxw > 0.0 ? vxw : -vxw;
    if (vden < k[K_VMIN])
        vden = k[K_VMIN];
    double kappa = (w * k[K_rw] - vxw) / vden;
    double alpha = atan(vyw / vden);
    *kappa_out = kappa;
    *alpha_out = alpha;
    if (fz <= 0.0) {
        *fx_out = 0.0;
        *fy_out = 0.0;
        return;
    }
    double dfz = (fz - k[K_FNOM]) / k[K_FNOM];
    double fy_fac = 1.0 + k[K_PDY2] * dfz;
    if (fy_fac < 0.1)
        fy_fac = 0.1;
    double fx_fac = 1.0 + k[K_PDX2] * dfz;
    if (fx_fac < 0.1)
        fx_fac = 0.1;
    double kk = k[K_LOADSENS_K] != 0.0 ? (fz0 / fz) * sin(2.0 * atan(fz / (k[K_PKY2] * fz0))) * k[K_INV_S0] : 1.0;
    double sx = kappa * k[K_KX] / fx_fac;
    double sy = alpha * ky0 * kk / fy_fac;
    double s = sqrt(sx * sx + sy * sy);
    if (s < 1e-12) {
        *fx_out = k[K_CXF] * fz * kappa;
        *fy_out = -cpf * kk * fz * alpha;
        return;
    }
    double dd = k[K_mu] * fz / s;
    double ux = k[K_ux_peak] * s;
    double fx;
    if (k[K_EX] == 0.0)
        fx = dd * fx_fac * sin(k[K_CX] * atan(ux)) * sx;
    else
        fx = dd * fx_fac * sin(k[K_CX] * atan(ux - k[K_EX] * (ux - atan(ux)))) * sx;
    double uy = k[K_uy_peak] * s;
    double fy = -dd * fy_fac * sin(k[K_CY] * atan(uy - k[K_EY] * (uy - atan(uy)))) * sy;
    *fx_out = fx;
    *fy_out = fy;
}

/* `vertical_loads` of `_vertical_load_model` */
static void vertical_loads(const double *k, double q, double qd, double fxs, double fyf, double fyr,
                           double ay, long side, double *fz)
{
    double hf = k[K_HF0] - fxs * k[K_HL];
    double hr = k[K_HR0] + fxs * k[K_HL];
    if (hf < 0.0)
        hf = 0.0;
    if (hr < 0.0)
        hr = 0.0;
    if (side == 1) {
        fz[0] = 0.0; fz[1] = 2.0 * hf; fz[2] = 0.0; fz[3] = 2.0 * hr;
        return;
    }
    if (side == -1) {
        fz[0] = 2.0 * hf; fz[1] = 0.0; fz[2] = 2.0 * hr; fz[3] = 0.0;
        return;
    }
    double msusp = k[K_kphi] * q + k[K_cphi] * qd;
    double dff = (k[K_chi] * msusp + k[K_HRA] * fyf + k[K_MUH] * ay) * k[K_inv_bs];
    double dfr = ((1.0 - k[K_chi]) * msusp + k[K_HRA] * fyr + k[K_MUH] * ay) * k[K_inv_bs];
    double total = dff + dfr;
    if (dff > hf) {
        dff = hf;
        dfr = total - hf;
    } else if (dff < -hf) {
        dff = -hf;
        dfr = total + hf;
    }
    if (dfr > hr) {
        dfr = hr;
        double a = total - hr; /* min(total - hr, hf) */
        dff = (hf < a) ? hf : a;
    } else if (dfr < -hr) {
        dfr = -hr;
        double a = total + hr; /* max(total + hr, -hf) */
        double b = -hf;
        dff = (b > a) ? b : a;
    }
    fz[0] = hf - dff; fz[1] = hf + dff; fz[2] = hr - dfr; fz[3] = hr + dfr;
}

/* `lifted_roll_moment` of `_lifted_roll_model` */
static double lifted_roll_moment(const double *k, double g, double theta_out, double ay_out, double sin_phis_out)
{
    double dc = k[K_HALF_D] - k[K_MR] * k[K_hs] * sin_phis_out;
    double ct = cos(theta_out);
    double st = sin(theta_out);
    return k[K_m] * ay_out * (k[K_HC] * ct + dc * st) - k[K_m] * g * (dc * ct - k[K_HC] * st);
}

/* `body_accelerations` of `_body_model` */
static void body_accelerations(const double *k, double vx, double vy, double r, double phi, double phi_dot,
                               double FX, double FY, double MZ, int lifted, double sin_phis, double *out)
{
    const double MSH = k[K_MSH], MSH2 = k[K_MSH2], m = k[K_m], iz = k[K_iz];
    if (lifted) {
        double sp = sin_phis;
        double a12 = MSH * sp;
        double a22 = iz + MSH2 * sp * sp;
        double b1 = FX + m * r * vy;
        double b2 = MZ + MSH * sp * r * vy;
        double det = m * a22 - a12 * a12;
        out[0] = (b1 * a22 - a12 * b2) / det;
        out[1] = (FY - m * r * vx - MSH * sp * r * r) / m;
        out[2] = (m * b2 - a12 * b1) / det;
        out[3] = 0.0;
        return;
    }
    double sp = sin(phi);
    double cp = cos(phi);
    double a12 = MSH * sp;
    double a22 = iz + MSH2 * sp * sp;
    double b1 = FX + m * r * vy - 2.0 * MSH * r * cp * phi_dot;
    double b2 = MZ + MSH * sp * r * vy - 2.0 * MSH2 * r * sp * cp * phi_dot;
    double det = m * a22 - a12 * a12;
    double mc = MSH * cp;
    double c1 = FY - m * r * vx - MSH * sp * (phi_dot * phi_dot + r * r);
    double c2 = mc * r * vx + MSH2 * r * r * sp * cp + k[K_MSG] * sp - k[K_kphi] * phi - k[K_cphi] * phi_dot;
    double det2 = m * k[K_ix] - mc * mc;
    out[0] = (b1 * a22 - a12 * b2) / det;
    out[1] = (c1 * k[K_ix] + mc * c2) / det2;
    out[2] = (m * b2 - a12 * b1) / det;
    out[3] = (m * c2 + mc * c1) / det2;
}

static double rolling_factor(double rr)
{
    return rr > 1.0 ? 1.0 : (rr < -1.0 ? -1.0 : rr);
}

/* `deriv` of `_derivative_model`, without friction brakes; returns 0 when a result is not finite.
 * det (22 values, or NULL): what `deriv` puts in `detail`, flat: fz, kappa, alpha, fx, fy (four
 * each), the longitudinal and the lateral acceleration. */
static int deriv(const Constants *c, const double *x, const double *u, long side, double *res, double *det)
{
    const double *k = c->k;
    const double vx = x[0], vy = x[1], r = x[2], q = x[3], qd = x[4];
    const double w0 = x[5], w1 = x[6], w2 = x[7], w3 = x[8];
    const double t0 = u[0], t1 = u[1], t2 = u[2], t3 = u[3], cd = u[4], sd = u[5];
    const double a = k[K_a], b = k[K_b], half = k[K_half], rw = k[K_rw], m = k[K_m];
    double fz[4];
    vertical_loads(k, q, qd, u[6], u[7], u[8], u[9], side, fz);
    double rh = r * half;
    double vyf = vy + r * a;
    double vyr = vy - r * b;
    double vl = vx - rh;
    double vr = vx + rh;
    double vx0w = vl * cd + vyf * sd;
    double vy0w = -vl * sd + vyf * cd;
    double vx1w = vr * cd + vyf * sd;
    double vy1w = -vr * sd + vyf * cd;
    double fx0, fy0, k0, a0, fx1, fy1, k1, a1, fx2, fy2, k2, a2, fx3, fy3, k3, a3;
    tyre(k, vx0w, vy0w, w0, fz[0], k[K_KYF], k[K_cf], k[K_FZ0F], &fx0, &fy0, &k0, &a0);
    tyre(k, vx1w, vy1w, w1, fz[1], k[K_KYF], k[K_cf], k[K_FZ0F], &fx1, &fy1, &k1, &a1);
    tyre(k, vl, vyr, w2, fz[2], k[K_KYR], k[K_cr], k[K_FZ0R], &fx2, &fy2, &k2, &a2);
    tyre(k, vr, vyr, w3, fz[3], k[K_KYR], k[K_cr], k[K_FZ0R], &fx3, &fy3, &k3, &a3);
    double fxb0 = fx0 * cd - fy0 * sd;
    double fyb0 = fx0 * sd + fy0 * cd;
    double fxb1 = fx1 * cd - fy1 * sd;
    double fyb1 = fx1 * sd + fy1 * cd;
    double fxs = fxb0 + fxb1 + fx2 + fx3;
    double fyf = fyb0 + fyb1;
    double fyr = fy2 + fy3;
    double faero = -k[K_AERO] * vx * (vx > 0.0 ? vx : -vx);
    double FY = fyf + fyr;
    double MZ = a * fyf - b * fyr + half * (fxb1 - fxb0 + fx3 - fx2);
    double rr0 = w0 * rw / k[K_VRR];
    double rr1 = w1 * rw / k[K_VRR];
    double rr2 = w2 * rw / k[K_VRR];
    double rr3 = w3 * rw / k[K_VRR];
    double m0 = k[K_FRR] * fz[0] * rolling_factor(rr0);
    double m1 = k[K_FRR] * fz[1] * rolling_factor(rr1);
    double m2 = k[K_FRR] * fz[2] * rolling_factor(rr2);
    double m3 = k[K_FRR] * fz[3] * rolling_factor(rr3);
    double n0 = t0 - rw * fx0 - m0;
    double n1 = t1 - rw * fx1 - m1;
    double n2 = t2 - rw * fx2 - m2;
    double n3 = t3 - rw * fx3 - m3;
    double pbrake = 0.0;
    double acc[4], qdd, pdamp;
    if (side == 0) {
        body_accelerations(k, vx, vy, r, q, qd, fxs + faero, FY, MZ, 0, 0.0, acc);
        qdd = acc[3];
        pdamp = k[K_cphi] * qd * qd;
    } else {
        double sps = sin(u[10]);
        double ds = (double)side;
        body_accelerations(k, vx, vy, r, 0.0, 0.0, fxs + faero, FY, MZ, 1, sps, acc);
        qdd = ds * lifted_roll_moment(k, c->G, ds * q, ds * FY / m, ds * sps) / k[K_IX1];
        pdamp = 0.0;
    }
    double dvx = acc[0], dvy = acc[1], dr = acc[2];
    double ay = dvy + r * vx;
    if (det != NULL) {
        const double d[22] = {fz[0], fz[1], fz[2], fz[3], k0, k1, k2, k3, a0, a1, a2, a3,
                              fx0, fx1, fx2, fx3, fy0, fy1, fy2, fy3, dvx - r * vy, ay};
        for (int i = 0; i < 22; i++) {
            if (!isfinite(d[i]))
                return 0;
            det[i] = d[i];
        }
    }
    double pmotor = t0 * w0 + t1 * w1 + t2 * w2 + t3 * w3;
    double pslip = (fx0 * (w0 * rw - vx0w) - fy0 * vy0w + fx1 * (w1 * rw - vx1w) - fy1 * vy1w
                    + fx2 * (w2 * rw - vl) - fy2 * vyr + fx3 * (w3 * rw - vr) - fy3 * vyr);
    double prr = m0 * w0 + m1 * w1 + m2 * w2 + m3 * w3;
    const double J = k[K_J];
    res[0] = dvx; res[1] = dvy; res[2] = dr; res[3] = qd; res[4] = qdd;
    res[5] = n0 / J; res[6] = n1 / J; res[7] = n2 / J; res[8] = n3 / J;
    res[9] = fxs; res[10] = fyf; res[11] = fyr; res[12] = ay;
    res[13] = pmotor; res[14] = pslip; res[15] = prr; res[16] = -faero * vx; res[17] = pdamp; res[18] = pbrake;
    for (int i = 0; i < 19; i++)
        if (!isfinite(res[i]))
            return 0;
    return 1;
}

static int as_double(PyObject *o, double *out)
{
    if (PyFloat_CheckExact(o)) {
        *out = PyFloat_AS_DOUBLE(o);
        return 1;
    }
    double v = PyFloat_AsDouble(o);
    if (v == -1.0 && PyErr_Occurred())
        return 0;
    *out = v;
    return 1;
}

/* Exactly floats (and the lift side exactly an int): what the plant passes. Anything else, and
 * every case the compiled path leaves out, goes to the Python `deriv`, which then decides. */
static int exact_float(PyObject *o, double *out)
{
    if (!PyFloat_CheckExact(o))
        return 0;
    *out = PyFloat_AS_DOUBLE(o);
    return 1;
}

static PyObject *float_tuple(const double *v, int n)
{
    PyObject *t = PyTuple_New(n);
    if (t == NULL)
        return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

/* detail.extend((fz, kappa, alpha, fx, fy, ax, ay)) as `deriv` does: five 4-tuples, two floats */
static int append_detail(PyObject *detail, const double *det)
{
    for (int i = 0; i < 7; i++) {
        PyObject *item = i < 5 ? float_tuple(det + 4 * i, 4) : PyFloat_FromDouble(det[20 + (i - 5)]);
        if (item == NULL)
            return -1;
        int rc = PyList_Append(detail, item);
        Py_DECREF(item);
        if (rc < 0)
            return -1;
    }
    return 0;
}

static PyObject *call_deriv(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    const Constants *c = (const Constants *)self;
    double x[9], u[11], res[19], det[22];
    long side;
    PyObject *ut, *detail = NULL;
    if (nargs == 11 && args[10] != Py_None) {
        if (!PyList_CheckExact(args[10]))
            goto python;
        detail = args[10];
    } else if (nargs != 10 && nargs != 11) /* a wrong call: Python's own error */
        goto python;
    for (int i = 0; i < 9; i++)
        if (!exact_float(args[i], &x[i]))
            goto python;
    ut = args[9];
    if (!PyTuple_CheckExact(ut) || PyTuple_GET_SIZE(ut) != 13 || PyTuple_GET_ITEM(ut, 12) != Py_None)
        goto python; /* friction brakes (u[12]) */
    for (int i = 0; i < 10; i++)
        if (!exact_float(PyTuple_GET_ITEM(ut, i), &u[i]))
            goto python;
    if (!PyLong_CheckExact(PyTuple_GET_ITEM(ut, 10)) || !exact_float(PyTuple_GET_ITEM(ut, 11), &u[10]))
        goto python;
    side = PyLong_AsLong(PyTuple_GET_ITEM(ut, 10));
    if (side == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        goto python;
    }
    if (!deriv(c, x, u, side, res, detail != NULL ? det : NULL))
        goto python;
    if (detail != NULL && append_detail(detail, det) < 0)
        return NULL;
    return float_tuple(res, 19);
python:
    return PyObject_Vectorcall(c->fallback, args, (size_t)nargs, NULL);
}

static PyMethodDef call_def = {"deriv", (PyCFunction)(void (*)(void))call_deriv, METH_FASTCALL,
                               "The plant's state derivative (compiled; see sim_ecu/vehicle.py `deriv`)."};

/* `VehiclePlant._substeps` on the ground (lift side 0): the sub-step count for dt, from the
 * eigenvalue estimates of the wheel and lateral modes at the state x (vx, vy, r, q, qd, ...)
 * and the load-transfer means in u. 0 where Python's math.ceil would raise (not finite). */
static long substeps(const Constants *c, const double *x, const double *u, double dt, double lam_wheel,
                     double lam_lat, double vmin, double max_substep, double margin)
{
    const double *k = c->k;
    const double vx = x[0], vy = x[1], r = x[2], cd = u[4], sd = u[5];
    double rh = r * k[K_half];
    double vyf = vy + r * k[K_a];
    double vxs[4] = {fabs((vx - rh) * cd + vyf * sd), fabs((vx + rh) * cd + vyf * sd), fabs(vx - rh), fabs(vx + rh)};
    double fz[4];
    vertical_loads(k, x[3], x[4], u[6], u[7], u[8], u[9], 0, fz);
    double lam = 0.0, vden_min = INFINITY;
    for (int i = 0; i < 4; i++) {
        double vd = vxs[i] > vmin ? vxs[i] : vmin;
        if (vd < vden_min)
            vden_min = vd;
        double li = lam_wheel * fz[i] / vd;
        if (li > lam)
            lam = li;
    }
    double lat = lam_lat / vden_min; /* max(lam, lat) */
    if (lat > lam)
        lam = lat;
    double a = dt / max_substep - 1e-9;
    if (!isfinite(a))
        return 0;
    double n = ceil(a);
    if (lam > 0.0) {
        double b = dt * lam / margin - 1e-9;
        if (!isfinite(b))
            return 0;
        double nb = ceil(b);
        if (nb > n)
            n = nb;
    }
    if (100000.0 < n) /* max(1, min(n, 100000)) */
        n = 100000.0;
    if (!(n > 1.0))
        n = 1.0;
    return (long)n;
}

/* rk4_step(f, dt, lam_wheel, lam_lat, v_slip_min, max_substep, stability_margin, t0, t1, t2, t3,
 * cd, sd, fxs, fyf, fyr, ay, phi_s, vx, vy, r, q, qd, w0, w1, w2, w3, psi, X, Y): `VehiclePlant.step`
 * in its usual case (no friction brakes, all four wheels on the ground, not rolled over), the
 * same statements in the same order: the sub-step count (`_substeps`), then each RK4 sub-step,
 * every stage through `deriv` above, the stages combined as x1 + 2 (x2 + x3) + x4, the planar
 * kinematics' trapezoid, and after each sub-step the lift test of `_update_lift`. f: a
 * derivative made by `derivative` (its constants). Returns (n, vx, vy, r, q, qd, w0, w1, w2, w3,
 * psi, X, Y, fxs, fyf, fyr, ay, and the six power sums), or None where the Python step must run
 * instead (it then computes everything from the start; nothing was changed here): an f not
 * made by `derivative`, an input that is not exactly a float, a sub-step count Python could not
 * take, a stage whose derivative is not finite, or a sub-step after which both wheels of one
 * side carry no load (the lift logic stays in Python). */
static PyObject *rk4_step(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    enum { NARG = 30 };
    if (nargs != NARG) {
        PyErr_SetString(PyExc_TypeError, "rk4_step(f, dt, ...): f, then 29 floats");
        return NULL;
    }
    if (!PyCFunction_Check(args[0]) || PyCFunction_GET_FUNCTION(args[0]) != call_def.ml_meth)
        Py_RETURN_NONE; /* not a derivative of `derivative` (the loop calls whatever f is) */
    const Constants *c = (const Constants *)PyCFunction_GET_SELF(args[0]);
    double v[NARG - 1];
    for (int i = 0; i < NARG - 1; i++)
        if (!exact_float(args[i + 1], &v[i]))
            Py_RETURN_NONE;
    const double dt = v[0];
    double u[11] = {v[6], v[7], v[8], v[9], v[10], v[11], v[12], v[13], v[14], v[15], v[16]};
    double x[9] = {v[17], v[18], v[19], v[20], v[21], v[22], v[23], v[24], v[25]};
    double psi = v[26], X = v[27], Y = v[28];
    long n = substeps(c, x, u, dt, v[1], v[2], v[3], v[4], v[5]);
    if (n < 1)
        Py_RETURN_NONE;
    const double h = dt / (double)n, h2 = 0.5 * h, h6 = h / 6.0;
    double sums[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    double k1[19], k2[19], k3[19], k4[19], xs[9], fz[4];
    double c0 = cos(psi), s0 = sin(psi);
    for (long step = 0; step < n; step++) {
        if (!deriv(c, x, u, 0, k1, NULL))
            Py_RETURN_NONE;
        for (int i = 0; i < 9; i++)
            xs[i] = x[i] + h2 * k1[i];
        if (!deriv(c, xs, u, 0, k2, NULL))
            Py_RETURN_NONE;
        for (int i = 0; i < 9; i++)
            xs[i] = x[i] + h2 * k2[i];
        if (!deriv(c, xs, u, 0, k3, NULL))
            Py_RETURN_NONE;
        for (int i = 0; i < 9; i++)
            xs[i] = x[i] + h * k3[i];
        if (!deriv(c, xs, u, 0, k4, NULL))
            Py_RETURN_NONE;
        double d[19];
        for (int i = 0; i < 19; i++)
            d[i] = k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i];
        double nx[9];
        for (int i = 0; i < 9; i++)
            nx[i] = x[i] + h6 * d[i];
        u[6] = d[9] / 6.0;
        u[7] = d[10] / 6.0;
        u[8] = d[11] / 6.0;
        u[9] = d[12] / 6.0;
        for (int i = 0; i < 6; i++)
            sums[i] += d[13 + i];
        /* planar kinematics (trapezoid on the global velocity) */
        double npsi = psi + h2 * (x[2] + nx[2]);
        double c1 = cos(npsi), s1 = sin(npsi);
        X += h2 * ((x[0] * c0 - x[1] * s0) + (nx[0] * c1 - nx[1] * s1));
        Y += h2 * ((x[0] * s0 + x[1] * c0) + (nx[0] * s1 + nx[1] * c1));
        psi = npsi;
        c0 = c1;
        s0 = s1;
        for (int i = 0; i < 9; i++)
            x[i] = nx[i];
        /* `_update_lift` on the ground: a side with both wheels unloaded goes to Python */
        vertical_loads(c->k, x[3], x[4], u[6], u[7], u[8], u[9], 0, fz);
        if ((fz[0] <= 0.0 && fz[2] <= 0.0) || (fz[1] <= 0.0 && fz[3] <= 0.0))
            Py_RETURN_NONE;
    }
    double out[22] = {x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], psi, X, Y,
                      u[6], u[7], u[8], u[9], sums[0], sums[1], sums[2], sums[3], sums[4], sums[5]};
    PyObject *values = float_tuple(out, 22), *count = PyLong_FromLong(n);
    PyObject *res = (values != NULL && count != NULL) ? PyTuple_Pack(2, count, values) : NULL;
    Py_XDECREF(values);
    Py_XDECREF(count);
    return res;
}

static PyObject *derivative(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3 || !PyTuple_Check(args[0]) || PyTuple_GET_SIZE(args[0]) != K_COUNT || !PyCallable_Check(args[2])) {
        PyErr_Format(PyExc_TypeError, "derivative(constants, g, fallback): constants the tuple of %d values", K_COUNT);
        return NULL;
    }
    Constants *c = PyObject_New(Constants, &ConstantsType);
    if (c == NULL)
        return NULL;
    Py_INCREF(args[2]);
    c->fallback = args[2];
    for (int i = 0; i < K_COUNT; i++) {
        PyObject *o = PyTuple_GET_ITEM(args[0], i);
        double v;
        if (PyBool_Check(o))
            v = (o == Py_True) ? 1.0 : 0.0;
        else if (!as_double(o, &v)) {
            Py_DECREF(c);
            return NULL;
        }
        c->k[i] = v;
    }
    if (!as_double(args[1], &c->G)) {
        Py_DECREF(c);
        return NULL;
    }
    PyObject *f = PyCFunction_New(&call_def, (PyObject *)c);
    Py_DECREF(c);
    return f;
}

static PyObject *fields(PyObject *module, PyObject *unused)
{
    static const char *names[] = {
        "m", "ms", "hs", "a", "b", "bs", "rw", "iz", "ix", "kphi", "cphi", "J", "half", "MSH", "MSH2",
        "MSG", "HF0", "HR0", "HL", "chi", "HRA", "MUH", "inv_bs", "IX1", "MR", "cf", "cr", "mu",
        "ux_peak", "uy_peak", "CX", "EX", "CY", "EY", "CXF", "KX", "KYF", "KYR", "FZ0F", "FZ0R",
        "FNOM", "PDY2", "PDX2", "PKY2", "INV_S0", "VMIN", "FRR", "VRR", "AERO", "HALF_D", "HC",
        "LOADSENS_K"};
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
    {"derivative", (PyCFunction)(void (*)(void))derivative, METH_FASTCALL,
     "derivative(constants, g, fallback) -> the compiled `deriv` (constants in the order of fields())."},
    {"rk4_step", (PyCFunction)(void (*)(void))rk4_step, METH_FASTCALL,
     "The RK4 sub-steps of VehiclePlant.step in its usual case (or None: the Python loop runs them)."},
    {"fields", fields, METH_NOARGS, "The constants' field names, in the order `derivative` takes them."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_plant_deriv",
                                       "The plant's state derivative, compiled (sim_ecu/_plant_deriv.c).",
                                       -1, methods};

PyMODINIT_FUNC PyInit__plant_deriv(void)
{
    if (PyType_Ready(&ConstantsType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&moduledef);
    if (m == NULL)
        return NULL;
    if (PyModule_AddStringConstant(m, "source_sha256", PLANT_DERIV_SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
