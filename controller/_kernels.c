/* The controller's scalar and element-wise kernels, compiled: the same statements as the Python
 * functions they repeat, in the same order, so that every result is the same double, bit for bit.
 *   - the relinearisation: the prediction model's Jacobians and derivative (controller/model.py
 *     `discretize`: `_jacobian_rows`, `derivatives`), the running sums of `Prediction.build`
 *     (numpy.cumsum's in both), the rows of Theta a condensed QP takes (`Prediction.output_row`),
 *     the LTR rows' place in the constraint matrix (`CondensedQP.set_model`) and the Hessian's
 *     values from its Gram matrices (`CondensedQP.set_cost`), all in controller/mpc.py;
 *   - the QP's input bounds, errors, gradient and clipped bounds (`_QPBase.input_bounds`,
 *     `CondensedQP.solve`, `_QPBase._update`), the measured state derivative
 *     (controller/model.py `with_measured_offset`), the decision layer's YI and RI over the
 *     predicted horizon (controller/decision.py `assess_held`) and the lower-level allocation and
 *     its force limits (controller/allocator.py `allocate`, `wheel_force_limits`).
 *
 * The Python functions are the reference and their docstrings the documentation (eqs. 13, 15,
 * 17, 19, 20, Appendix A; Sections 3.4-3.6). This file repeats their arithmetic only;
 * `tests/test_controller_compiled.py` holds the two equal. What keeps the bits equal (as in
 * sim_ecu/_plant_deriv.c):
 *   - every operation is a C double operation in the Python expression's order (CPython's and
 *     numpy's float64 element-wise operations are the same IEEE operations; no fused
 *     multiply-adds: setup.py passes -ffp-contract=off);
 *   - math.sin and math.cos are CPython's calls of the C library's functions, and x ** 2 its
 *     call of pow(x, 2.0) (not x * x: `py_square`), called here the same way; Python's min and
 *     max and numpy's max are written out;
 *   - nothing here is a sum of products numpy would hand to BLAS (those stay numpy's).
 * Arrays come and go as buffers (numpy's own, no numpy headers needed): float64 or int64,
 * C-contiguous, of the size the caller's Python function would use. Anything else (another
 * type, a size that does not fit, an index out of range, an input or result that is not finite,
 * a zero the Python function would divide by) returns False or None before or instead of a
 * result, and the caller runs its Python function, which does what it does. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#ifndef KERNELS_SOURCE_SHA256 /* setup.py defines it: the SHA-256 of this file when built */
#define KERNELS_SOURCE_SHA256 ""
#endif

/* The vehicle constants `discretize` reads, in the order of `fields()` */
enum { K_kf, K_kr, K_a, K_b, K_m, K_iz, K_ix, K_ms, K_hs, K_k_phi, K_c_phi, K_bs, K_G, K_COUNT };

/* -- buffers ------------------------------------------------------------------------------ */

/* A C-contiguous buffer of n items of one of the struct formats given ("d": float64, "lq":
 * int64), 8 bytes each; writable if asked. Returns 1 with the view held (release it), else 0
 * with no view and no error set. */
static int get_view(PyObject *o, Py_buffer *view, Py_ssize_t n, const char *codes, int writable)
{
    if (PyObject_GetBuffer(o, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Clear();
        return 0;
    }
    const char *f = view->format != NULL ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@')
        f++;
    if (view->itemsize != 8 || strlen(f) != 1 || strchr(codes, *f) == NULL || view->len != n * 8) {
        PyBuffer_Release(view);
        return 0;
    }
    return 1;
}

static void release(Py_buffer *views, int count)
{
    for (int i = 0; i < count; i++)
        PyBuffer_Release(&views[i]);
}

/* The length in 8-byte items of a C-contiguous buffer whose size the caller works out from it
 * (the views taken after check it exactly); -1 (no error set) for anything else. */
static Py_ssize_t items_of(PyObject *o)
{
    Py_buffer probe;
    if (PyObject_GetBuffer(o, &probe, PyBUF_C_CONTIGUOUS) < 0) {
        PyErr_Clear();
        return -1;
    }
    Py_ssize_t n = probe.len / 8;
    PyBuffer_Release(&probe);
    return n;
}

static int get_index(PyObject *o, Py_ssize_t *out)
{
    if (!PyLong_CheckExact(o))
        return 0;
    *out = PyLong_AsSsize_t(o);
    if (*out == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    return 1;
}

/* A Python float (numpy's float64 is one) as a double; 0 for anything else. */
static int get_float(PyObject *o, double *out)
{
    if (!PyFloat_Check(o))
        return 0;
    *out = PyFloat_AS_DOUBLE(o);
    return 1;
}

/* A Python float or int as a double (an int as Python's arithmetic converts it); 0 for anything
 * else or an int too large for a double (no error set). */
static int get_number(PyObject *o, double *out)
{
    if (PyFloat_Check(o)) {
        *out = PyFloat_AS_DOUBLE(o);
        return 1;
    }
    if (!PyLong_CheckExact(o))
        return 0;
    *out = PyLong_AsDouble(o);
    if (*out == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    return 1;
}

/* A tuple of exactly four numbers (`get_number` each) as doubles; 0 for anything else. */
static int get_quad(PyObject *t, double out[4])
{
    if (!PyTuple_CheckExact(t) || PyTuple_GET_SIZE(t) != 4)
        return 0;
    for (int i = 0; i < 4; i++)
        if (!get_number(PyTuple_GET_ITEM(t, i), &out[i]))
            return 0;
    return 1;
}

static PyObject *float_tuple4(const double *v)
{
    return Py_BuildValue("(dddd)", v[0], v[1], v[2], v[3]);
}

static int all_finite(const double *v, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

/* -- controller/model.py -------------------------------------------------------------------- */

/* x ** 2 as CPython computes it: the C library's pow(x, 2.0), which need not round as x * x
 * does (the compiler would write pow(x, 2.0) as x * x: the exponent is hidden from it). */
static double py_square(double x)
{
    volatile double two = 2.0;
    return pow(x, two);
}

/* `slip_angles` */
static void slip_angles(double vx, double beta, double yaw_rate, double delta_f, double a, double b, double *af,
                        double *ar)
{
    *af = beta + a * yaw_rate / vx - delta_f;
    *ar = beta - b * yaw_rate / vx;
}

/* `derivatives` (eq. 17 with the linear axle tyres of eq. 19) into f[5] */
static void derivatives(const double *k, const double *x, const double *u, double delta_f, double *f)
{
    const double vx = x[0], beta = x[1], r = x[2], p = x[3], phi = x[4];
    const double u_fl = u[0], u_fr = u[1], u_rl = u[2], u_rr = u[3];
    const double G = k[K_G], ms = k[K_ms], hs = k[K_hs], m = k[K_m];
    double c = cos(delta_f), s = sin(delta_f);
    double alpha_f, alpha_r;
    slip_angles(vx, beta, r, delta_f, k[K_a], k[K_b], &alpha_f, &alpha_r);
    double fyf = k[K_kf] * alpha_f, fyr = k[K_kr] * alpha_r;
    double fx_front = u_fl + u_fr;
    double sum_fy = fyf * c + fyr + fx_front * s;
    double sum_fx = fx_front * c + u_rl + u_rr - fyf * s;
    double mz = (u_fr - u_fl) * 0.5 * k[K_bs] * c + (u_rr - u_rl) * 0.5 * k[K_bs] + fx_front * k[K_a] * s
                + fyf * k[K_a] * c - fyr * k[K_b];
    double roll = ms * G * hs * sin(phi) - k[K_k_phi] * phi - k[K_c_phi] * p;
    double den = m * k[K_ix] - py_square(ms * hs);
    f[0] = r * vx * beta - ms * hs * r * p / m + sum_fx / m;
    f[1] = (k[K_ix] * sum_fy + ms * hs * roll) / (den * vx) - r;
    f[2] = mz / k[K_iz];
    f[3] = (ms * hs * sum_fy + m * roll) / den;
    f[4] = p;
}

/* `_jacobian_rows`: df/dx into jx[25], df/du into ju[20] (row-major) */
static void jacobian_rows(const double *k, const double *x, const double *u, double delta_f, double *jx,
                          double *ju)
{
    const double vx = x[0], beta = x[1], r = x[2], p = x[3], phi = x[4];
    const double u_fl = u[0], u_fr = u[1];
    const double G = k[K_G];
    double c = cos(delta_f), s = sin(delta_f);
    const double kf = k[K_kf], kr = k[K_kr], a = k[K_a], b = k[K_b];
    const double m = k[K_m], iz = k[K_iz], ix = k[K_ix];
    double alpha_f, alpha_r;
    slip_angles(vx, beta, r, delta_f, a, b, &alpha_f, &alpha_r);
    double fyf = kf * alpha_f, fyr = kr * alpha_r;
    double fx_front = u_fl + u_fr;
    double sum_fy = fyf * c + fyr + fx_front * s;
    double roll = k[K_ms] * G * k[K_hs] * sin(phi) - k[K_k_phi] * phi - k[K_c_phi] * p;
    double den = m * ix - py_square(k[K_ms] * k[K_hs]);
    double mshs = k[K_ms] * k[K_hs];

    double daf0 = -a * r / py_square(vx), daf1 = 1.0, daf2 = a / vx;
    double dar0 = b * r / py_square(vx), dar1 = 1.0, dar2 = -b / vx;
    double kfc = kf * c, kfs = kf * s, kfac = kf * a * c, krb = kr * b;
    double dfy0 = kfc * daf0 + kr * dar0, dfy1 = kfc * daf1 + kr * dar1, dfy2 = kfc * daf2 + kr * dar2;
    double dfx0 = -kfs * daf0, dfx1 = -kfs * daf1, dfx2 = -kfs * daf2;
    double dmz0 = kfac * daf0 - krb * dar0, dmz1 = kfac * daf1 - krb * dar1, dmz2 = kfac * daf2 - krb * dar2;
    double droll_p = -k[K_c_phi];
    double droll_phi = mshs * G * cos(phi) - k[K_k_phi];

    double den_vx = den * vx;
    double num = ix * sum_fy + mshs * roll;
    const double row_x[25] = {
        r * beta + dfx0 / m, r * vx + dfx1 / m, vx * beta - mshs * p / m + dfx2 / m, -mshs * r / m, 0.0,
        ix * dfy0 / den_vx - num / (den * vx * vx), ix * dfy1 / den_vx, ix * dfy2 / den_vx - 1.0,
        mshs * droll_p / den_vx, mshs * droll_phi / den_vx,
        dmz0 / iz, dmz1 / iz, dmz2 / iz, 0.0, 0.0,
        mshs * dfy0 / den, mshs * dfy1 / den, mshs * dfy2 / den, m * droll_p / den, m * droll_phi / den,
        0.0, 0.0, 0.0, 1.0, 0.0};
    memcpy(jx, row_x, sizeof row_x);

    double half = 0.5 * k[K_bs];
    double dmz_fl = -half * c + a * s, dmz_fr = half * c + a * s;
    double sy = ix * s / den_vx;
    double sphi = mshs * s / den;
    const double row_u[20] = {
        c / m, c / m, 1.0 / m, 1.0 / m,
        sy, sy, ix * 0.0 / den_vx, ix * 0.0 / den_vx,
        dmz_fl / iz, dmz_fr / iz, -half / iz, half / iz,
        sphi, sphi, mshs * 0.0 / den, mshs * 0.0 / den,
        0.0, 0.0, 0.0, 0.0};
    memcpy(ju, row_u, sizeof row_u);
}

/* discretize(k, x, u, delta_f, dt, ad, bd, f0) -> bool: `discretize` (eq. 20) into the buffers
 * ad (5x5), bd (5x4), f0 (5); k the constants of `fields()` (float64). */
static PyObject *discretize(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "discretize(k, x, u, delta_f, dt, ad, bd, f0)");
        return NULL;
    }
    double delta_f, dt;
    if (!get_float(args[3], &delta_f) || !get_float(args[4], &dt))
        Py_RETURN_FALSE;
    Py_buffer v[6];
    const Py_ssize_t sizes[6] = {K_COUNT, 5, 4, 25, 20, 5};
    const PyObject *objs[6] = {args[0], args[1], args[2], args[5], args[6], args[7]};
    int held = 0;
    for (; held < 6; held++)
        if (!get_view((PyObject *)objs[held], &v[held], sizes[held], "d", held >= 3)) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    const double *k = v[0].buf, *x = v[1].buf, *u = v[2].buf;
    double *ad = v[3].buf, *bd = v[4].buf, *f0 = v[5].buf;
    double jx[25], ju[20], f[5];
    const double den = k[K_m] * k[K_ix] - py_square(k[K_ms] * k[K_hs]);
    /* Python's division by zero (vx, den) and its errors on inf/nan (math.sin) stay Python's */
    int ok = all_finite(k, K_COUNT) && all_finite(x, 5) && all_finite(u, 4) && isfinite(delta_f) && isfinite(dt)
             && x[0] != 0.0 && den != 0.0 && den * x[0] != 0.0 && den * x[0] * x[0] != 0.0 && k[K_iz] != 0.0
             && k[K_m] != 0.0;
    if (ok) {
        jacobian_rows(k, x, u, delta_f, jx, ju);
        derivatives(k, x, u, delta_f, f);
        ok = all_finite(jx, 25) && all_finite(ju, 20) && all_finite(f, 5);
    }
    if (ok) {
        /* ad = I + dt * jx and bd = dt * ju, as `discretize` rounds them: (jx * dt) + I */
        for (int i = 0; i < 25; i++)
            ad[i] = jx[i] * dt + ((i % 6 == 0) ? 1.0 : 0.0);
        for (int i = 0; i < 20; i++)
            bd[i] = ju[i] * dt;
        memcpy(f0, f, sizeof f);
        ok = all_finite(ad, 25) && all_finite(bd, 20);
    }
    release(v, 6);
    return PyBool_FromLong(ok);
}

/* -- controller/mpc.py ---------------------------------------------------------------------- */

/* prefix_sums(pw, m2, cs, gw, free_z) -> bool: `Prediction.build`'s sums over the samples and
 * copies, from the powers pw = [I, Ad, .., Ad^Np] (Np+1, 5, 5) and m2 = [Ad^n Bd] (Np, 5, 4):
 * the cumulative sums S[n] = sum_(m<=n) of each (as numpy.cumsum: a running sum from the
 * first), rows 1..4 of S[n-1] into cs[n] (Np+1, 4, 4) and gw[n] (Np+1, 4, 5) for n = 1..Np, and
 * free_z = pw[:, 1:, :] (Np+1, 4, 5). cs[0] and gw[0] are left as they are (zero). */
static PyObject *prefix_sums(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "prefix_sums(pw, m2, cs, gw, free_z)");
        return NULL;
    }
    Py_ssize_t pw_items = items_of(args[0]);
    Py_ssize_t np_ = pw_items / 25 - 1;
    if (pw_items < 0 || np_ < 1)
        Py_RETURN_FALSE;
    Py_buffer v[5];
    const Py_ssize_t sizes[5] = {(np_ + 1) * 25, np_ * 20, (np_ + 1) * 16, (np_ + 1) * 20, (np_ + 1) * 20};
    int held = 0;
    for (; held < 5; held++)
        if (!get_view(args[held], &v[held], sizes[held], "d", held >= 2)) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    const double *pw = v[0].buf, *m2 = v[1].buf;
    double *cs = v[2].buf, *gw = v[3].buf, *free_z = v[4].buf;
    double run_m[20], run_p[25];
    for (Py_ssize_t n = 0; n < np_; n++) {
        const double *mb = m2 + 20 * n, *pb = pw + 25 * n;
        for (int i = 0; i < 20; i++)
            run_m[i] = n == 0 ? mb[i] : run_m[i] + mb[i];
        for (int i = 0; i < 25; i++)
            run_p[i] = n == 0 ? pb[i] : run_p[i] + pb[i];
        memcpy(cs + 16 * (n + 1), run_m + 4, 16 * sizeof(double)); /* rows 1..4 of (5, 4) */
        memcpy(gw + 20 * (n + 1), run_p + 5, 20 * sizeof(double)); /* rows 1..4 of (5, 5) */
    }
    for (Py_ssize_t n = 0; n <= np_; n++)
        memcpy(free_z + 20 * n, pw + 25 * n + 5, 20 * sizeof(double));
    release(v, 5);
    Py_RETURN_TRUE;
}

/* pair_differences(cs, pair_hi, pair_lo, out) -> bool: out[p] = cs[hi[p]] - cs[lo[p]], the
 * distinct blocks of Theta (`Prediction.output_row`); cs (samples, 16), out (pairs, 16). */
static PyObject *pair_differences(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "pair_differences(cs, pair_hi, pair_lo, out)");
        return NULL;
    }
    Py_ssize_t pairs = items_of(args[1]), cs_items = items_of(args[0]);
    if (pairs < 0 || cs_items < 0)
        Py_RETURN_FALSE;
    Py_ssize_t samples = cs_items / 16;
    Py_buffer v[4];
    if (!get_view(args[0], &v[0], samples * 16, "d", 0))
        Py_RETURN_FALSE;
    if (!get_view(args[1], &v[1], pairs, "lq", 0)) {
        release(v, 1);
        Py_RETURN_FALSE;
    }
    if (!get_view(args[2], &v[2], pairs, "lq", 0)) {
        release(v, 2);
        Py_RETURN_FALSE;
    }
    if (!get_view(args[3], &v[3], pairs * 16, "d", 1)) {
        release(v, 3);
        Py_RETURN_FALSE;
    }
    const double *cs = v[0].buf;
    const long long *hi = v[1].buf, *lo = v[2].buf;
    double *out = v[3].buf;
    int ok = 1;
    for (Py_ssize_t p = 0; p < pairs && ok; p++)
        ok = hi[p] >= 0 && hi[p] < samples && lo[p] >= 0 && lo[p] < samples;
    if (ok)
        for (Py_ssize_t p = 0; p < pairs; p++) {
            const double *a = cs + 16 * hi[p], *b = cs + 16 * lo[p];
            for (int i = 0; i < 16; i++)
                out[16 * p + i] = a[i] - b[i];
        }
    release(v, 4);
    return PyBool_FromLong(ok);
}

/* output_row(diff, r, c0, c1, gather, src, out) -> bool: row r of Theta from the pair
 * differences diff (pairs, 4, 4): src[p] = diff[p, r] (r = 0, 1) or diff[p, 2] c0 + diff[p, 3] c1
 * (r = 2, the LTR), then out[i] = src.flat[gather[i]] (`Prediction.output_row`). */
static PyObject *output_row(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 7 || !PyLong_CheckExact(args[1])) {
        PyErr_SetString(PyExc_TypeError, "output_row(diff, r, c0, c1, gather, src, out)");
        return NULL;
    }
    long r = PyLong_AsLong(args[1]);
    double c0, c1;
    if (r < 0 || r > 2 || !get_float(args[2], &c0) || !get_float(args[3], &c1)) {
        PyErr_Clear();
        Py_RETURN_FALSE;
    }
    Py_ssize_t src_items = items_of(args[5]), n_out = items_of(args[4]);
    if (src_items < 0 || n_out < 0)
        Py_RETURN_FALSE;
    Py_ssize_t pairs = src_items / 4;
    Py_buffer v[4];
    if (!get_view(args[0], &v[0], pairs * 16, "d", 0))
        Py_RETURN_FALSE;
    if (!get_view(args[4], &v[1], n_out, "lq", 0)) {
        release(v, 1);
        Py_RETURN_FALSE;
    }
    if (!get_view(args[5], &v[2], pairs * 4, "d", 1)) {
        release(v, 2);
        Py_RETURN_FALSE;
    }
    if (!get_view(args[6], &v[3], n_out, "d", 1)) {
        release(v, 3);
        Py_RETURN_FALSE;
    }
    const double *d = v[0].buf;
    const long long *gather = v[1].buf;
    double *src = v[2].buf, *out = v[3].buf;
    int ok = 1;
    for (Py_ssize_t i = 0; i < n_out && ok; i++)
        ok = gather[i] >= 0 && gather[i] < pairs * 4;
    if (ok) {
        for (Py_ssize_t p = 0; p < pairs; p++)
            for (int c = 0; c < 4; c++)
                src[4 * p + c] = r < 2 ? d[16 * p + 4 * r + c] : d[16 * p + 8 + c] * c0 + d[16 * p + 12 + c] * c1;
        for (Py_ssize_t i = 0; i < n_out; i++)
            out[i] = src[gather[i]];
    }
    release(v, 4);
    return PyBool_FromLong(ok);
}

/* place_scaled(rows, scale, lt, gather, pos, ax) -> bool: lt = rows * scale, then
 * ax[pos[j]] = lt.flat[gather[j]] (`CondensedQP.set_model`: the LTR rows in kN into A's values). */
static PyObject *place_scaled(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "place_scaled(rows, scale, lt, gather, pos, ax)");
        return NULL;
    }
    double scale;
    if (!get_float(args[1], &scale))
        Py_RETURN_FALSE;
    Py_ssize_t len[4];
    const int which[4] = {0, 3, 4, 5};
    for (int i = 0; i < 4; i++)
        if ((len[i] = items_of(args[which[i]])) < 0)
            Py_RETURN_FALSE;
    Py_ssize_t n = len[0], n_gather = len[1], n_ax = len[3];
    if (len[2] != n_gather)
        Py_RETURN_FALSE;
    Py_buffer v[5];
    const PyObject *objs[5] = {args[0], args[2], args[3], args[4], args[5]};
    const Py_ssize_t sizes[5] = {n, n, n_gather, n_gather, n_ax};
    const char *codes[5] = {"d", "d", "lq", "lq", "d"};
    const int writable[5] = {0, 1, 0, 0, 1};
    int held = 0;
    for (; held < 5; held++)
        if (!get_view((PyObject *)objs[held], &v[held], sizes[held], codes[held], writable[held])) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    const double *rows = v[0].buf;
    double *lt = v[1].buf, *ax = v[4].buf;
    const long long *gather = v[2].buf, *pos = v[3].buf;
    int ok = 1;
    for (Py_ssize_t j = 0; j < n_gather && ok; j++)
        ok = gather[j] >= 0 && gather[j] < n && pos[j] >= 0 && pos[j] < n_ax;
    if (ok) {
        for (Py_ssize_t i = 0; i < n; i++)
            lt[i] = rows[i] * scale;
        for (Py_ssize_t j = 0; j < n_gather; j++)
            ax[pos[j]] = lt[gather[j]];
    }
    release(v, 5);
    return PyBool_FromLong(ok);
}

/* hessian_values(h, terms, move_diag, w_fx, null_blocks, w_null, p_flat, scale, px) -> bool:
 * `CondensedQP.set_cost`'s P from its Gram matrices: h = sum q_r gram_r over terms (a tuple of
 * (gram, q_r), in order: the first product, then each added), h's diagonal += w_fx move_diag,
 * h += w_null null_blocks where w_null is not zero, then px[j] = h.flat[p_flat[j]] * scale.
 * h, every gram and null_blocks (nu, nu); move_diag (nu). */
static PyObject *hessian_values(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 9 || !PyTuple_CheckExact(args[1]) || PyTuple_GET_SIZE(args[1]) > 3) {
        PyErr_SetString(PyExc_TypeError, "hessian_values(h, terms, move_diag, w_fx, null_blocks, w_null, p_flat, scale, px)");
        return NULL;
    }
    double w_fx, w_null, scale;
    if (!get_float(args[3], &w_fx) || !get_float(args[5], &w_null) || !get_float(args[7], &scale))
        Py_RETURN_FALSE;
    Py_ssize_t n_terms = PyTuple_GET_SIZE(args[1]);
    double q[3];
    PyObject *gram_objs[3];
    for (Py_ssize_t t = 0; t < n_terms; t++) {
        PyObject *term = PyTuple_GET_ITEM(args[1], t);
        if (!PyTuple_CheckExact(term) || PyTuple_GET_SIZE(term) != 2 || !get_float(PyTuple_GET_ITEM(term, 1), &q[t]))
            Py_RETURN_FALSE;
        gram_objs[t] = PyTuple_GET_ITEM(term, 0);
    }
    Py_ssize_t nu = items_of(args[2]), n_p = items_of(args[6]);
    if (nu < 0 || n_p < 0)
        Py_RETURN_FALSE;
    Py_buffer v[8];
    const PyObject *objs[5] = {args[0], args[2], args[4], args[6], args[8]};
    const Py_ssize_t sizes[5] = {nu * nu, nu, nu * nu, n_p, n_p};
    const char *codes[5] = {"d", "d", "d", "lq", "d"};
    const int writable[5] = {1, 0, 0, 0, 1};
    int held = 0;
    for (; held < 5; held++)
        if (!get_view((PyObject *)objs[held], &v[held], sizes[held], codes[held], writable[held])) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    for (Py_ssize_t t = 0; t < n_terms; t++, held++)
        if (!get_view(gram_objs[t], &v[held], nu * nu, "d", 0)) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    double *h = v[0].buf, *px = v[4].buf;
    const double *move_diag = v[1].buf, *null_blocks = v[2].buf;
    const long long *p_flat = v[3].buf;
    int ok = 1;
    for (Py_ssize_t j = 0; j < n_p && ok; j++)
        ok = p_flat[j] >= 0 && p_flat[j] < nu * nu;
    if (ok) {
        const Py_ssize_t nn = nu * nu;
        if (n_terms == 0)
            memset(h, 0, (size_t)nn * sizeof(double));
        for (Py_ssize_t t = 0; t < n_terms; t++) {
            const double *g = v[5 + t].buf;
            if (t == 0)
                for (Py_ssize_t i = 0; i < nn; i++)
                    h[i] = g[i] * q[0];
            else
                for (Py_ssize_t i = 0; i < nn; i++)
                    h[i] = h[i] + g[i] * q[t];
        }
        for (Py_ssize_t i = 0; i < nu; i++)
            h[i * nu + i] = h[i * nu + i] + w_fx * move_diag[i];
        if (w_null != 0.0) /* Python's `if w_null:` (NaN included) */
            for (Py_ssize_t i = 0; i < nn; i++)
                h[i] = h[i] + w_null * null_blocks[i];
        for (Py_ssize_t j = 0; j < n_p; j++)
            px[j] = h[p_flat[j]] * scale;
    }
    release(v, held);
    return PyBool_FromLong(ok);
}

/* numpy.maximum / numpy.minimum of two doubles: NaN if either is NaN. *tie is set where the two
 * are zeros of different signs (which of them numpy returns is its implementation's choice):
 * the caller then hands the call back. */
static double np_maximum(double a, double b, int *tie)
{
    if (isnan(a))
        return a;
    if (isnan(b))
        return b;
    if (a == b && signbit(a) != signbit(b))
        *tie = 1;
    return a >= b ? a : b;
}

static double np_minimum(double a, double b, int *tie)
{
    if (isnan(a))
        return a;
    if (isnan(b))
        return b;
    if (a == b && signbit(a) != signbit(b))
        *tie = 1;
    return a <= b ? a : b;
}

/* input_bounds(limits, u_prev, r0, du_max, scale, l, u, rb, nu, r_rate_end, lo0, hi0, prev) -> bool:
 * the input rows of the QP's bounds (`_QPBase.input_bounds`): lo = -limits, hi = limits; prev =
 * u_prev within them, lo0 = max(lo, prev - r0), hi0 = min(hi, prev + r0) (numpy's maximum and
 * minimum; into the buffers lo0, hi0, prev of four); then in l and u the box of every move
 * (rows rb .. rb + nu: lo, hi times scale), the first move's window (rows rb .. rb + 4: lo0, hi0
 * times scale) and the rate rows rb + nu .. r_rate_end (-du_max, du_max times scale). */
static PyObject *input_bounds(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError,
                        "input_bounds(limits, u_prev, r0, du_max, scale, l, u, rb, nu, r_rate_end, lo0, hi0, prev)");
        return NULL;
    }
    double lim[4], r0, du_max, scale;
    Py_ssize_t rb, nu, r_end;
    if (!PyTuple_CheckExact(args[0]) || PyTuple_GET_SIZE(args[0]) != 4)
        Py_RETURN_FALSE;
    for (int i = 0; i < 4; i++)
        if (!get_float(PyTuple_GET_ITEM(args[0], i), &lim[i])) /* an int limit: -0 is not -0.0 in numpy */
            Py_RETURN_FALSE;
    if (!get_float(args[2], &r0) || !get_float(args[3], &du_max) || !get_float(args[4], &scale)
        || !get_index(args[7], &rb) || !get_index(args[8], &nu) || !get_index(args[9], &r_end))
        Py_RETURN_FALSE;
    Py_ssize_t m = items_of(args[5]);
    if (m < 0 || rb < 0 || nu < 4 || nu % 4 != 0 || rb + nu > r_end || r_end > m)
        Py_RETURN_FALSE;
    Py_buffer v[6];
    const PyObject *objs[6] = {args[1], args[5], args[6], args[10], args[11], args[12]};
    const Py_ssize_t sizes[6] = {4, m, m, 4, 4, 4};
    int held = 0;
    for (; held < 6; held++)
        if (!get_view((PyObject *)objs[held], &v[held], sizes[held], "d", held >= 1)) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    const double *u_prev = v[0].buf;
    double *l = v[1].buf, *u = v[2].buf, *lo0 = v[3].buf, *hi0 = v[4].buf, *prev = v[5].buf;
    double lo[4], hi[4], a[4], b[4], p[4];
    int tie = 0;
    for (int i = 0; i < 4; i++) {
        lo[i] = -lim[i];
        hi[i] = lim[i];
        p[i] = np_minimum(np_maximum(u_prev[i], lo[i], &tie), hi[i], &tie);
        a[i] = np_maximum(lo[i], p[i] - r0, &tie);
        b[i] = np_minimum(hi[i], p[i] + r0, &tie);
    }
    if (!tie) {
        for (int i = 0; i < 4; i++) {
            lo0[i] = a[i];
            hi0[i] = b[i];
            prev[i] = p[i];
        }
        for (Py_ssize_t k = 0; k < nu; k++) {
            l[rb + k] = lo[k % 4] * scale;
            u[rb + k] = hi[k % 4] * scale;
        }
        for (int i = 0; i < 4; i++) {
            l[rb + i] = a[i] * scale;
            u[rb + i] = b[i] * scale;
        }
        double l_rate = -du_max * scale, u_rate = du_max * scale;
        for (Py_ssize_t k = rb + nu; k < r_end; k++) {
            l[k] = l_rate;
            u[k] = u_rate;
        }
    }
    release(v, 6);
    return PyBool_FromLong(!tie);
}

/* qp_errors(free, c0, c1, yaw_rate_ref, ltr_samples, ltr_max, err, l, u, r_hi, r_lo) -> bool: the
 * vectors of `CondensedQP.solve` before its products, from the free response free (Np+1, 4):
 * err (3, Np) = [beta, yaw rate - yaw_rate_ref, LTR = c0 phi_dot + c1 phi] at samples 1..Np,
 * then the LTR bounds (`set_ltr_bounds`): u[r_hi + j] = ltr_max - LTR[ltr_samples[j]],
 * l[r_lo + j] = -ltr_max - LTR[ltr_samples[j]], j < r_lo - r_hi. */
static PyObject *qp_errors(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 11) {
        PyErr_SetString(PyExc_TypeError, "qp_errors(free, c0, c1, yaw_rate_ref, ltr_samples, ltr_max, err, l, u, r_hi, r_lo)");
        return NULL;
    }
    double c0, c1, ref, ltr_max;
    Py_ssize_t r_hi, r_lo;
    if (!get_float(args[1], &c0) || !get_float(args[2], &c1) || !get_float(args[3], &ref)
        || !get_float(args[5], &ltr_max) || !get_index(args[9], &r_hi) || !get_index(args[10], &r_lo))
        Py_RETURN_FALSE;
    Py_ssize_t np_ = items_of(args[0]) / 4 - 1, n_ltr = r_lo - r_hi, m = items_of(args[7]);
    if (np_ < 1 || n_ltr < 0 || r_hi < 0 || r_lo + n_ltr > m || items_of(args[4]) != n_ltr)
        Py_RETURN_FALSE;
    Py_buffer v[5];
    const PyObject *objs[5] = {args[0], args[4], args[6], args[7], args[8]};
    const Py_ssize_t sizes[5] = {(np_ + 1) * 4, n_ltr, 3 * np_, m, m};
    const char *codes[5] = {"d", "lq", "d", "d", "d"};
    int held = 0;
    for (; held < 5; held++)
        if (!get_view((PyObject *)objs[held], &v[held], sizes[held], codes[held], held >= 2)) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    const double *free_ = v[0].buf;
    const long long *samples = v[1].buf;
    double *err = v[2].buf, *l = v[3].buf, *u = v[4].buf;
    int ok = 1;
    for (Py_ssize_t j = 0; j < n_ltr && ok; j++)
        ok = samples[j] >= 0 && samples[j] < np_;
    if (ok) {
        for (Py_ssize_t i = 0; i < np_; i++) {
            const double *y = free_ + 4 * (i + 1);
            err[i] = y[0];
            err[np_ + i] = y[1] - ref;
            err[2 * np_ + i] = y[2] * c0 + y[3] * c1;
        }
        for (Py_ssize_t j = 0; j < n_ltr; j++) {
            double ltr = err[2 * np_ + samples[j]];
            u[r_hi + j] = ltr_max - ltr;
            l[r_lo + j] = -ltr_max - ltr;
        }
    }
    release(v, 5);
    return PyBool_FromLong(ok);
}

/* qp_gradient(qu, move_weight, ur, slack_linear, q) -> bool: `CondensedQP.solve`'s gradient after
 * its product qu = S Theta^T Q (y - y_d) (the first nu entries of q): qu[4 j + c] -=
 * move_weight[j] ur[c] (ur = u_ref R), qu *= 2, q[nu] = slack_linear. */
static PyObject *qp_gradient(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "qp_gradient(qu, move_weight, ur, slack_linear, q)");
        return NULL;
    }
    double slack_linear;
    if (!get_float(args[3], &slack_linear))
        Py_RETURN_FALSE;
    Py_ssize_t nc = items_of(args[1]), n = items_of(args[4]);
    if (nc < 1 || n != 4 * nc + 1)
        Py_RETURN_FALSE;
    Py_buffer v[3];
    const PyObject *objs[3] = {args[1], args[2], args[4]};
    const Py_ssize_t sizes[3] = {nc, 4, n};
    int held = 0;
    for (; held < 3; held++)
        if (!get_view((PyObject *)objs[held], &v[held], sizes[held], "d", held == 2)) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    const double *mw = v[0].buf, *ur = v[1].buf;
    double *q = v[2].buf;
    for (Py_ssize_t j = 0; j < nc; j++)
        for (int c = 0; c < 4; c++)
            q[4 * j + c] = (q[4 * j + c] - mw[j] * ur[c]) * 2.0;
    q[4 * nc] = slack_linear;
    release(v, 3);
    Py_RETURN_TRUE;
}

/* clip_bounds(l, u, l_c, u_c, inf) -> bool: l_c = numpy.minimum(numpy.maximum(l, -inf), inf), the
 * same of u into u_c (`_QPBase._update`: OSQP's bounds within +-OSQP_INFTY). */
static PyObject *clip_bounds(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "clip_bounds(l, u, l_c, u_c, inf)");
        return NULL;
    }
    double inf;
    if (!get_float(args[4], &inf) || !(inf > 0.0))
        Py_RETURN_FALSE;
    Py_ssize_t m = items_of(args[0]);
    if (m < 0)
        Py_RETURN_FALSE;
    Py_buffer v[4];
    int held = 0;
    for (; held < 4; held++)
        if (!get_view(args[held], &v[held], m, "d", held >= 2)) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    int tie = 0; /* cannot be set: -inf and inf are not zeros */
    for (int k = 0; k < 2; k++) {
        const double *src = v[k].buf;
        double *dst = v[2 + k].buf;
        for (Py_ssize_t i = 0; i < m; i++)
            dst[i] = np_minimum(np_maximum(src[i], -inf, &tie), inf, &tie);
    }
    release(v, 4);
    Py_RETURN_TRUE;
}

/* -- controller/decision.py, controller/allocator.py ---------------------------------------- */

/* numpy.max of n doubles: the largest, NaN if any is NaN */
static double np_max(const double *v, Py_ssize_t n)
{
    double m = v[0];
    for (Py_ssize_t i = 1; i < n; i++) {
        if (isnan(m))
            break;
        if (isnan(v[i]) || v[i] > m)
            m = v[i];
    }
    return m;
}

/* horizon_indices(held, dt_inv, beta_dot0, k1, phi_den, phi_dot_den, yi, ri) -> (yi_max, ri_max)
 * or None: the decision layer over a predicted trajectory held (Np+1, 4) of [beta, yaw rate,
 * phi_dot, phi] (`decision.assess_held`, Section 3.4): beta_dot by forward differences times
 * dt_inv, its sample 0 beta_dot0; YI = |beta_dot + k1 beta| at samples 0..Np-1 into yi (eq. 13),
 * RI = |phi|/phi_den + |phi_dot|/phi_dot_den at 0..Np into ri (eq. 15), and their numpy maxima. */
static PyObject *horizon_indices(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "horizon_indices(held, dt_inv, beta_dot0, k1, phi_den, phi_dot_den, yi, ri)");
        return NULL;
    }
    double dt_inv, beta_dot0, k1, phi_den, phi_dot_den;
    if (!get_float(args[1], &dt_inv) || !get_float(args[2], &beta_dot0) || !get_float(args[3], &k1)
        || !get_float(args[4], &phi_den) || !get_float(args[5], &phi_dot_den))
        Py_RETURN_NONE;
    Py_ssize_t samples = items_of(args[7]); /* Np + 1 */
    if (samples < 2)
        Py_RETURN_NONE;
    Py_buffer v[3];
    if (!get_view(args[0], &v[0], samples * 4, "d", 0))
        Py_RETURN_NONE;
    if (!get_view(args[6], &v[1], samples - 1, "d", 1)) {
        release(v, 1);
        Py_RETURN_NONE;
    }
    if (!get_view(args[7], &v[2], samples, "d", 1)) {
        release(v, 2);
        Py_RETURN_NONE;
    }
    const double *held = v[0].buf;
    double *yi = v[1].buf, *ri = v[2].buf;
    for (Py_ssize_t i = 0; i + 1 < samples; i++) {
        double beta = held[4 * i];
        double beta_dot = i == 0 ? beta_dot0 : (held[4 * (i + 1)] - beta) * dt_inv;
        yi[i] = fabs(beta_dot + k1 * beta);
    }
    for (Py_ssize_t i = 0; i < samples; i++)
        ri[i] = fabs(held[4 * i + 3]) / phi_den + fabs(held[4 * i + 2]) / phi_dot_den;
    double yi_max = np_max(yi, samples - 1), ri_max = np_max(ri, samples);
    release(v, 3);
    return Py_BuildValue("(dd)", yi_max, ri_max);
}

static double py_max2(double a, double b) { return b > a ? b : a; } /* Python's max(a, b) */
static double py_min2(double a, double b) { return b < a ? b : a; } /* Python's min(a, b) */

/* wheel_force_limits(fz, mu, wheel_speed, available, peak_speed, peak_torque, peak_power, rw) ->
 * the four limits or None: `allocator.wheel_force_limits` (Section 3.6) with
 * `MotorParams.torque_limit`; fz and wheel_speed tuples of four numbers, available None or a
 * tuple of four bools. */
static PyObject *wheel_force_limits(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError,
                        "wheel_force_limits(fz, mu, wheel_speed, available, peak_speed, peak_torque, peak_power, rw)");
        return NULL;
    }
    double fz[4], ws[4], mu, peak_speed, peak_torque, peak_power, rw;
    int avail[4] = {1, 1, 1, 1};
    if (!get_float(args[1], &mu) || !get_float(args[4], &peak_speed) || !get_float(args[5], &peak_torque)
        || !get_float(args[6], &peak_power) || !get_float(args[7], &rw) || rw == 0.0)
        Py_RETURN_NONE;
    if (!get_quad(args[0], fz) || !get_quad(args[2], ws))
        Py_RETURN_NONE;
    if (args[3] != Py_None) {
        if (!PyTuple_CheckExact(args[3]) || PyTuple_GET_SIZE(args[3]) != 4)
            Py_RETURN_NONE;
        for (int i = 0; i < 4; i++) {
            PyObject *a = PyTuple_GET_ITEM(args[3], i);
            if (!PyBool_Check(a))
                Py_RETURN_NONE;
            avail[i] = a == Py_True;
        }
    }
    double out[4];
    for (int i = 0; i < 4; i++) {
        double friction = mu * fz[i];
        if (!avail[i] || !(friction > 0.0)) {
            out[i] = 0.0;
            continue;
        }
        double w = fabs(ws[i]), t; /* MotorParams.torque_limit */
        if (w >= peak_speed)
            t = 0.0;
        else if (w <= 1e-9)
            t = peak_torque;
        else
            t = py_min2(peak_torque, peak_power / w);
        out[i] = py_min2(friction, t / rw);
    }
    return float_tuple4(out);
}

/* measured_derivative(x, f_model, ay, ax, ms_hs, ix, out) -> bool: out = f_model +
 * `model.measured_offset(x, f_model, ay, ax, vehicle)` (ms_hs = vehicle.ms * vehicle.hs, ix =
 * vehicle.ix), x and f_model of five. */
static PyObject *measured_derivative(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "measured_derivative(x, f_model, ay, ax, ms_hs, ix, out)");
        return NULL;
    }
    double ay, ax, ms_hs, ix;
    if (!get_float(args[2], &ay) || !get_float(args[3], &ax) || !get_float(args[4], &ms_hs)
        || !get_float(args[5], &ix))
        Py_RETURN_FALSE;
    Py_buffer v[3];
    const PyObject *objs[3] = {args[0], args[1], args[6]};
    int held = 0;
    for (; held < 3; held++)
        if (!get_view((PyObject *)objs[held], &v[held], 5, "d", held == 2)) {
            release(v, held);
            Py_RETURN_FALSE;
        }
    const double *x = v[0].buf, *f = v[1].buf;
    double *out = v[2].buf;
    double vx = x[0], r = x[2];
    int ok = vx != 0.0 && ix != 0.0; /* Python divides by them */
    if (ok) {
        double ay_model = vx * (f[1] + r);
        double e = ay - ay_model;
        double d[5] = {ax - f[0], e / vx, 0.0, ms_hs * e / ix, 0.0};
        for (int i = 0; i < 5; i++)
            out[i] = f[i] + d[i];
    }
    release(v, 3);
    return PyBool_FromLong(ok);
}

/* allocator `_clip` */
static double clip(double x, double lo, double hi) { return x < lo ? lo : x > hi ? hi : x; }

/* allocator `_side`; 0 where Python would divide by zero (c) */
static int side(double g, double c, double h_front, double h_rear, double w_front, double w_rear, double *f1_out,
                double *f2_out)
{
    if (c == 0.0)
        return 0;
    double lo = py_max2(-h_front, (g - h_rear) / c);
    double hi = py_min2(h_front, (g + h_rear) / c);
    double den = w_rear + c * c * w_front;
    double f1 = den > 0.0 ? c * g * w_front / den : 0.0;
    if (lo > hi)
        lo = hi = 0.5 * (lo + hi);
    f1 = clip(clip(f1, lo, hi), -h_front, h_front);
    *f1_out = f1;
    *f2_out = clip(g - c * f1, -h_rear, h_rear);
    return 1;
}

/* allocate(fd, dm, delta_f, fz, mu, limits, bs, force_first) -> (f_fl, f_fr, f_rl, f_rr, fx_total,
 * mz, residual_fx, residual_mz, limited) or None: `allocator.allocate` (Section 3.6), the yaw
 * moment first (force_first False, priority "yaw") or the force; fz and limits tuples of four
 * numbers (the loads may be ints, as decoded: Python converts them in the products too). */
static PyObject *allocate(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "allocate(fd, dm, delta_f, fz, mu, limits, bs, force_first)");
        return NULL;
    }
    double fd, dm, delta_f, mu, bs, fz[4], h[4];
    if (!get_float(args[0], &fd) || !get_float(args[1], &dm) || !get_float(args[2], &delta_f)
        || !get_float(args[4], &mu) || !get_float(args[6], &bs) || !PyBool_Check(args[7]))
        Py_RETURN_NONE;
    if (!get_quad(args[3], fz) || !get_quad(args[5], h))
        Py_RETURN_NONE;
    if (bs == 0.0 || !isfinite(delta_f)) /* Python's division by zero, math.cos(inf)'s error */
        Py_RETURN_NONE;
    double c = cos(delta_f);
    double gl_max = c * h[0] + h[2];
    double gr_max = c * h[1] + h[3];
    double m = 2.0 * dm / bs;
    double m_ach, f_ach;
    if (args[7] == Py_False) {
        m_ach = clip(m, -(gl_max + gr_max), gl_max + gr_max);
        double f_lo = py_max2(m_ach - 2.0 * gl_max, -m_ach - 2.0 * gr_max);
        double f_hi = py_min2(m_ach + 2.0 * gl_max, 2.0 * gr_max - m_ach);
        f_ach = clip(fd, f_lo, f_hi);
    } else {
        f_ach = clip(fd, -(gl_max + gr_max), gl_max + gr_max);
        double m_lo = py_max2(-2.0 * gr_max - f_ach, f_ach - 2.0 * gl_max);
        double m_hi = py_min2(2.0 * gr_max - f_ach, f_ach + 2.0 * gl_max);
        m_ach = clip(m, m_lo, m_hi);
    }
    double g_left = 0.5 * (f_ach - m_ach);
    double g_right = 0.5 * (f_ach + m_ach);
    double mu2 = mu * mu;
    double f_fl, f_fr, f_rl, f_rr;
    if (!side(g_left, c, h[0], h[2], mu2 * fz[0] * fz[0], mu2 * fz[2] * fz[2], &f_fl, &f_rl)
        || !side(g_right, c, h[1], h[3], mu2 * fz[1] * fz[1], mu2 * fz[3] * fz[3], &f_fr, &f_rr))
        Py_RETURN_NONE;
    double fx_total = (f_fl + f_fr) * c + f_rl + f_rr;
    double mz = ((f_fr - f_fl) * c + f_rr - f_rl) * 0.5 * bs;
    return Py_BuildValue("(ddddddddO)", f_fl, f_fr, f_rl, f_rr, fx_total, mz, fd - fx_total, dm - mz,
                         (m_ach != m || f_ach != fd) ? Py_True : Py_False);
}

static PyObject *fields(PyObject *module, PyObject *unused)
{
    static const char *names[] = {"kf", "kr", "a", "b", "m", "iz", "ix", "ms", "hs", "k_phi", "c_phi", "bs", "G"};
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
    {"discretize", (PyCFunction)(void (*)(void))discretize, METH_FASTCALL,
     "discretize(k, x, u, delta_f, dt, ad, bd, f0) -> bool: controller.model.discretize into the buffers."},
    {"prefix_sums", (PyCFunction)(void (*)(void))prefix_sums, METH_FASTCALL,
     "prefix_sums(pw, m2, cs, gw, free_z) -> bool: Prediction.build's sums over the samples and copies."},
    {"pair_differences", (PyCFunction)(void (*)(void))pair_differences, METH_FASTCALL,
     "pair_differences(cs, pair_hi, pair_lo, out) -> bool: Theta's distinct blocks (Prediction.output_row)."},
    {"output_row", (PyCFunction)(void (*)(void))output_row, METH_FASTCALL,
     "output_row(diff, r, c0, c1, gather, src, out) -> bool: a row of Theta (Prediction.output_row)."},
    {"place_scaled", (PyCFunction)(void (*)(void))place_scaled, METH_FASTCALL,
     "place_scaled(rows, scale, lt, gather, pos, ax) -> bool: the LTR rows into A (CondensedQP.set_model)."},
    {"hessian_values", (PyCFunction)(void (*)(void))hessian_values, METH_FASTCALL,
     "hessian_values(h, terms, move_diag, w_fx, null_blocks, w_null, p_flat, scale, px) -> bool: P's values "
     "(CondensedQP.set_cost)."},
    {"input_bounds", (PyCFunction)(void (*)(void))input_bounds, METH_FASTCALL,
     "input_bounds(limits, u_prev, r0, du_max, scale, l, u, rb, nu, r_rate_end, lo0, hi0, prev) -> bool "
     "(_QPBase.input_bounds)."},
    {"qp_errors", (PyCFunction)(void (*)(void))qp_errors, METH_FASTCALL,
     "qp_errors(free, c0, c1, yaw_rate_ref, ltr_samples, ltr_max, err, l, u, r_hi, r_lo) -> bool (CondensedQP.solve)."},
    {"qp_gradient", (PyCFunction)(void (*)(void))qp_gradient, METH_FASTCALL,
     "qp_gradient(qu, move_weight, ur, slack_linear, q) -> bool (CondensedQP.solve)."},
    {"clip_bounds", (PyCFunction)(void (*)(void))clip_bounds, METH_FASTCALL,
     "clip_bounds(l, u, l_c, u_c, inf) -> bool (_QPBase._update)."},
    {"horizon_indices", (PyCFunction)(void (*)(void))horizon_indices, METH_FASTCALL,
     "horizon_indices(held, dt_inv, beta_dot0, k1, phi_den, phi_dot_den, yi, ri) -> (yi_max, ri_max) or None "
     "(decision.assess_held)."},
    {"wheel_force_limits", (PyCFunction)(void (*)(void))wheel_force_limits, METH_FASTCALL,
     "wheel_force_limits(fz, mu, wheel_speed, available, peak_speed, peak_torque, peak_power, rw) -> the limits "
     "or None (allocator.wheel_force_limits)."},
    {"measured_derivative", (PyCFunction)(void (*)(void))measured_derivative, METH_FASTCALL,
     "measured_derivative(x, f_model, ay, ax, ms_hs, ix, out) -> bool (f_model + model.measured_offset)."},
    {"allocate", (PyCFunction)(void (*)(void))allocate, METH_FASTCALL,
     "allocate(fd, dm, delta_f, fz, mu, limits, bs, force_first) -> the allocation's values or None "
     "(allocator.allocate)."},
    {"fields", fields, METH_NOARGS, "The vehicle constants' names, in the order `discretize` takes them."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_kernels",
                                       "The controller's scalar and element-wise kernels, compiled "
                                       "(controller/_kernels.c).",
                                       -1, methods};

PyMODINIT_FUNC PyInit__kernels(void)
{
    PyObject *m = PyModule_Create(&moduledef);
    if (m == NULL)
        return NULL;
    if (PyModule_AddStringConstant(m, "source_sha256", KERNELS_SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
