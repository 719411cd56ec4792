/* The checked frame encoder of hil/protocol/fastcodec.py (`encoder(info, checked=True)`)
 * compiled: for one message, encode(values, counter) -> (payload, (signals, counter, True)),
 * the same bytes and the same values, of the same types, as the generated Python function.
 *
 * The generated Python function is the reference and its module docstring the documentation;
 * this file repeats its arithmetic for the usual case and calls that function for everything
 * else, so every call gives what the Python function gives:
 *   - `values` a dict with exactly the message's signals (bar counter and CRC), each a float
 *     (or a float subclass: numpy.float64) or an int of magnitude at most 2^53, inside its DBC
 *     range; anything else (a missing or extra signal, NaN, a bool, a choice name, a value out
 *     of range, a huge int) goes to the Python function, which returns None or the frame;
 *   - each raw value is the Python expression's: IEEE double operations in its order (setup.py
 *     passes -ffp-contract=off), Python's int -> float conversions (exact below 2^53, which is
 *     all this file converts), round() as nearbyint (ties to even), cantools' integer
 *     conversion (divmod, then exact quotient or true division) on small ints;
 *   - the bits packed little-endian into the payload, the counter, the table CRC-8 or CRC-16
 *     (CCITT, the CAN FD protocol's) over the covered bytes with their masks and a fixed data
 *     ID folded in, as `hil.protocol.fastcodec._crc_lines` unrolls them;
 *   - the physical values as the generated `_physical` expressions compute them (raw * scale,
 *     plus the offset where the generator adds it), int where Python's result is an int.
 * `tests/test_fastframe.py` holds the two equal, frame for frame and value for value.
 *
 * encoder(spec, fallback) returns the callable; spec is built and checked by
 * `hil.protocol.fastcodec._frame_spec`. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#ifndef FASTFRAME_SOURCE_SHA256 /* setup.py defines it: the SHA-256 of this file when built */
#define FASTFRAME_SOURCE_SHA256 ""
#endif

#define MAX_SIGNALS 64
#define MAX_LENGTH 64
#define EXACT (9007199254740992.0) /* 2^53: ints up to this convert to double exactly */

enum { ROLE_GIVEN = 0, ROLE_COUNTER = 1, ROLE_CRC = 2 };
enum { CONV_IDENTITY = 0, CONV_LINEAR = 1, CONV_LINEAR_INT = 2 };

typedef struct {
    PyObject *name;      /* interned str */
    int role, start, length, is_signed, conv;
    double lo, hi;       /* the DBC range, exactly as doubles */
    int64_t raw_lo, raw_hi;
    int sc_int, of_int;  /* scale / offset are Python ints (else floats) */
    double sc, of;
    int64_t sci, ofi;
    int enc_of;          /* the encoder subtracts the offset (the generator leaves a zero out) */
    int phys_of;         /* the physical value adds the offset */
} Signal;

typedef struct {
    PyObject_HEAD
    int length, nsig, ngiven;
    Signal sig[MAX_SIGNALS];
    int has_counter;
    uint64_t cmask;
    int cshift;
    int crc_kind;        /* 0 none, 8 table CRC-8, 16 CRC-16 CCITT */
    unsigned c0, xor_out;
    uint64_t crc_mask;
    int crc_shift;
    int ncov;
    int cov_index[MAX_LENGTH];
    unsigned cov_mask[MAX_LENGTH];
    int nafter;
    unsigned after[MAX_LENGTH];
    uint16_t table[256];
    PyObject *fallback;
} Layout;

static void layout_dealloc(PyObject *self)
{
    Layout *l = (Layout *)self;
    for (int i = 0; i < l->nsig; i++)
        Py_XDECREF(l->sig[i].name);
    Py_XDECREF(l->fallback);
    PyObject_Free(self);
}

static PyTypeObject LayoutType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "hil.protocol._fastframe.Layout",
    .tp_basicsize = sizeof(Layout),
    .tp_dealloc = layout_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "One message's layout (bound to a compiled checked encoder).",
};

/* ---- building ------------------------------------------------------------------------------ */

static int as_exact_double(PyObject *o, double *out, int *is_int, int64_t *iout)
{
    if (PyLong_CheckExact(o)) {
        int overflow = 0;
        long long v = PyLong_AsLongLongAndOverflow(o, &overflow);
        if (overflow || (v == -1 && PyErr_Occurred()) || v > (long long)EXACT || v < -(long long)EXACT) {
            PyErr_Clear();
            PyErr_SetString(PyExc_ValueError, "fastframe: an int constant beyond 2^53");
            return -1;
        }
        *out = (double)v;
        *is_int = 1;
        if (iout) *iout = v;
        return 0;
    }
    if (PyFloat_CheckExact(o)) {
        *out = PyFloat_AS_DOUBLE(o);
        *is_int = 0;
        if (iout) *iout = 0;
        return 0;
    }
    PyErr_SetString(PyExc_TypeError, "fastframe: a constant that is neither int nor float");
    return -1;
}

static int get_i64(PyObject *t, Py_ssize_t i, int64_t *out)
{
    PyObject *o = PyTuple_GET_ITEM(t, i);
    if (!PyLong_CheckExact(o)) {
        PyErr_SetString(PyExc_TypeError, "fastframe: an int expected in the spec");
        return -1;
    }
    long long v = PyLong_AsLongLong(o);
    if (v == -1 && PyErr_Occurred()) return -1;
    *out = v;
    return 0;
}

static PyObject *encode_call(PyObject *self, PyObject *const *args, Py_ssize_t nargs);
static PyMethodDef encode_def = {"encode", (PyCFunction)(void (*)(void))encode_call, METH_FASTCALL,
                                 "encode(values, counter): the generated checked encoder's result."};

static PyObject *make_encoder(PyObject *module, PyObject *args)
{
    PyObject *spec, *fallback;
    if (!PyArg_ParseTuple(args, "O!O:encoder", &PyTuple_Type, &spec, &fallback)) return NULL;
    if (!PyCallable_Check(fallback)) {
        PyErr_SetString(PyExc_TypeError, "fastframe: the fallback must be callable");
        return NULL;
    }
    /* spec = (length, signals, counter, crc) */
    if (PyTuple_GET_SIZE(spec) != 4) {
        PyErr_SetString(PyExc_ValueError, "fastframe: spec is (length, signals, counter, crc)");
        return NULL;
    }
    Layout *l = PyObject_New(Layout, &LayoutType);
    if (l == NULL) return NULL;
    l->nsig = 0;
    l->fallback = NULL;
    int64_t v;
    PyObject *sigs = PyTuple_GET_ITEM(spec, 1), *counter = PyTuple_GET_ITEM(spec, 2), *crc = PyTuple_GET_ITEM(spec, 3);
    if (get_i64(spec, 0, &v) < 0) goto fail;
    if (v < 1 || v > MAX_LENGTH || !PyTuple_Check(sigs) || PyTuple_GET_SIZE(sigs) > MAX_SIGNALS) {
        PyErr_SetString(PyExc_ValueError, "fastframe: length 1..64 and at most 64 signals");
        goto fail;
    }
    l->length = (int)v;
    l->ngiven = 0;
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(sigs); i++) {
        PyObject *t = PyTuple_GET_ITEM(sigs, i);
        /* (name, role, start, length, signed, conv, lo, hi, raw_lo, raw_hi, scale, offset, enc_of, phys_of) */
        if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != 14 || !PyUnicode_CheckExact(PyTuple_GET_ITEM(t, 0))) {
            PyErr_SetString(PyExc_ValueError, "fastframe: a signal is a 14-tuple starting with its name");
            goto fail;
        }
        Signal *s = &l->sig[l->nsig];
        int64_t role, start, length, is_signed, conv, enc_of, phys_of;
        if (get_i64(t, 1, &role) < 0 || get_i64(t, 2, &start) < 0 || get_i64(t, 3, &length) < 0 ||
            get_i64(t, 4, &is_signed) < 0 || get_i64(t, 5, &conv) < 0 || get_i64(t, 8, &s->raw_lo) < 0 ||
            get_i64(t, 9, &s->raw_hi) < 0 || get_i64(t, 12, &enc_of) < 0 || get_i64(t, 13, &phys_of) < 0)
            goto fail;
        int lo_int, hi_int;
        if (as_exact_double(PyTuple_GET_ITEM(t, 6), &s->lo, &lo_int, NULL) < 0 ||
            as_exact_double(PyTuple_GET_ITEM(t, 7), &s->hi, &hi_int, NULL) < 0 ||
            as_exact_double(PyTuple_GET_ITEM(t, 10), &s->sc, &s->sc_int, &s->sci) < 0 ||
            as_exact_double(PyTuple_GET_ITEM(t, 11), &s->of, &s->of_int, &s->ofi) < 0)
            goto fail;
        if (role < 0 || role > 2 || conv < 0 || conv > 2 || length < 1 || length > 52 || start < 0 ||
            start + length > 8 * l->length || (conv == CONV_LINEAR_INT && (!s->sc_int || !s->of_int || s->sci == 0)) ||
            (conv == CONV_LINEAR && s->sc == 0.0)) {
            PyErr_SetString(PyExc_ValueError, "fastframe: a signal this encoder does not take");
            goto fail;
        }
        s->role = (int)role;
        s->start = (int)start;
        s->length = (int)length;
        s->is_signed = (int)is_signed;
        s->conv = (int)conv;
        s->enc_of = (int)enc_of;
        s->phys_of = (int)phys_of;
        s->name = PyTuple_GET_ITEM(t, 0);
        Py_INCREF(s->name);
        PyUnicode_InternInPlace(&s->name);
        l->nsig++;
        if (s->role == ROLE_GIVEN) l->ngiven++;
    }
    l->has_counter = counter != Py_None;
    if (l->has_counter) {
        int64_t m, sh;
        if (!PyTuple_Check(counter) || PyTuple_GET_SIZE(counter) != 2 || get_i64(counter, 0, &m) < 0 ||
            get_i64(counter, 1, &sh) < 0)
            goto fail;
        if (m < 0 || m >= ((int64_t)1 << 52) || sh < 0 || sh >= 8 * l->length) {
            PyErr_SetString(PyExc_ValueError, "fastframe: counter field");
            goto fail;
        }
        l->cmask = (uint64_t)m;
        l->cshift = (int)sh;
    }
    l->crc_kind = 0;
    l->ncov = l->nafter = 0;
    if (crc != Py_None) {
        /* (kind 8|16, c0, xor_out, mask, shift, covered ((index, mask), ...), after (bytes...), table) */
        int64_t kind, c0, xo, m, sh;
        if (!PyTuple_Check(crc) || PyTuple_GET_SIZE(crc) != 8 || get_i64(crc, 0, &kind) < 0 || get_i64(crc, 1, &c0) < 0 ||
            get_i64(crc, 2, &xo) < 0 || get_i64(crc, 3, &m) < 0 || get_i64(crc, 4, &sh) < 0)
            goto fail;
        PyObject *cov = PyTuple_GET_ITEM(crc, 5), *after = PyTuple_GET_ITEM(crc, 6), *table = PyTuple_GET_ITEM(crc, 7);
        if ((kind != 8 && kind != 16) || !PyTuple_Check(cov) || !PyTuple_Check(after) || !PyTuple_Check(table) ||
            PyTuple_GET_SIZE(cov) > MAX_LENGTH || PyTuple_GET_SIZE(after) > MAX_LENGTH || PyTuple_GET_SIZE(table) != 256 ||
            m < 0 || m >= ((int64_t)1 << 52) || sh < 0 || sh >= 8 * l->length) {
            PyErr_SetString(PyExc_ValueError, "fastframe: CRC field");
            goto fail;
        }
        l->crc_kind = (int)kind;
        l->c0 = (unsigned)c0;
        l->xor_out = (unsigned)xo;
        l->crc_mask = (uint64_t)m;
        l->crc_shift = (int)sh;
        for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(cov); i++) {
            PyObject *p = PyTuple_GET_ITEM(cov, i);
            int64_t idx, mk;
            if (!PyTuple_Check(p) || PyTuple_GET_SIZE(p) != 2 || get_i64(p, 0, &idx) < 0 || get_i64(p, 1, &mk) < 0)
                goto fail;
            if (idx < 0 || idx >= l->length || mk < 0 || mk > 255) {
                PyErr_SetString(PyExc_ValueError, "fastframe: covered byte");
                goto fail;
            }
            l->cov_index[i] = (int)idx;
            l->cov_mask[i] = (unsigned)mk;
            l->ncov++;
        }
        for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(after); i++) {
            int64_t b;
            if (get_i64(after, i, &b) < 0) goto fail;
            l->after[i] = (unsigned)(b & 0xFF);
            l->nafter++;
        }
        for (int i = 0; i < 256; i++) {
            int64_t e;
            if (get_i64(table, i, &e) < 0) goto fail;
            l->table[i] = (uint16_t)e;
        }
    }
    Py_INCREF(fallback);
    l->fallback = fallback;
    PyObject *f = PyCFunction_New(&encode_def, (PyObject *)l);
    Py_DECREF(l);
    return f;
fail:
    Py_DECREF(l);
    return NULL;
}

/* ---- encoding ------------------------------------------------------------------------------ */

static void or_bits(unsigned char *d, int length, int start, uint64_t bits)
{
    int byte = start >> 3;
    uint64_t v = bits << (start & 7); /* bits < 2^52: fits */
    while (v && byte < length) {
        d[byte++] |= (unsigned char)(v & 0xFF);
        v >>= 8;
    }
}

/* the value's raw integer as the generated line computes it; 0 ok, 1 hand back */
static int raw_of(const Signal *s, PyObject *x, int64_t *raw)
{
    double xd;
    int64_t xi = 0;
    int x_int;
    if (PyLong_CheckExact(x)) {
        int overflow = 0;
        long long v = PyLong_AsLongLongAndOverflow(x, &overflow);
        if (overflow || (v == -1 && PyErr_Occurred()) || v > (long long)EXACT || v < -(long long)EXACT) {
            PyErr_Clear();
            return 1;
        }
        xi = v;
        xd = (double)v;
        x_int = 1;
    } else if (PyFloat_Check(x)) {
        xd = PyFloat_AS_DOUBLE(x);
        x_int = 0;
    } else {
        return 1;
    }
    if (!(s->lo <= xd && xd <= s->hi)) return 1; /* NaN too */
    double q;
    switch (s->conv) {
    case CONV_IDENTITY:
        if (x_int) {
            *raw = xi;
            goto ranged;
        }
        q = xd;
        break;
    case CONV_LINEAR:
        if (!s->enc_of) {
            q = xd / s->sc;
        } else if (x_int && s->of_int) {
            int64_t diff = xi - s->ofi; /* Python: an exact int difference, converted once */
            if (diff > (int64_t)EXACT || diff < -(int64_t)EXACT) return 1;
            q = (double)diff / s->sc;
        } else {
            q = (xd - s->of) / s->sc;
        }
        break;
    default: { /* cantools' LinearIntegerConversion.numeric_scaled_to_raw */
        if (x_int) {
            int64_t diff = xi - s->ofi;
            if (diff > (int64_t)EXACT || diff < -(int64_t)EXACT) return 1;
            if (diff % s->sci == 0) {
                *raw = diff / s->sci;
                goto ranged;
            }
            q = (double)diff / (double)s->sci;
        } else {
            /* x - offset is a float; divmod's exact quotient, where the remainder is 0, equals
             * the true division, which is what is rounded otherwise */
            q = (xd - (double)s->ofi) / (double)s->sci;
        }
    }
    }
    if (!(fabs(q) < 4503599627370496.0)) return 1; /* 2^52; NaN and inf too */
    *raw = (int64_t)nearbyint(q);
ranged:
    if (*raw < s->raw_lo || *raw > s->raw_hi) return 1;
    return 0;
}

static PyObject *physical(const Signal *s, int64_t raw)
{
    if (s->conv == CONV_IDENTITY) return PyLong_FromLongLong(raw);
    if (s->sc_int) {
        int64_t prod;
        if (__builtin_mul_overflow(raw, s->sci, &prod)) return NULL;
        if (!s->phys_of) return PyLong_FromLongLong(prod);
        if (s->of_int) {
            int64_t sum;
            if (__builtin_add_overflow(prod, s->ofi, &sum)) return NULL;
            return PyLong_FromLongLong(sum);
        }
        if (prod > (int64_t)EXACT || prod < -(int64_t)EXACT) return NULL;
        return PyFloat_FromDouble((double)prod + s->of);
    }
    double prod = (double)raw * s->sc;
    if (!s->phys_of) return PyFloat_FromDouble(prod);
    return PyFloat_FromDouble(prod + s->of); /* an int offset converted exactly (checked at build) */
}

static PyObject *hand_back(Layout *l, PyObject *const *args)
{
    return PyObject_Vectorcall(l->fallback, args, 2, NULL);
}

static PyObject *encode_call(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Layout *l = (Layout *)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "encode(values, counter)");
        return NULL;
    }
    PyObject *values = args[0];
    if (!PyDict_CheckExact(values) || PyDict_GET_SIZE(values) != l->ngiven) return hand_back(l, args);
    int64_t raws[MAX_SIGNALS];
    unsigned char d[MAX_LENGTH];
    memset(d, 0, (size_t)l->length);
    for (int i = 0; i < l->nsig; i++) {
        const Signal *s = &l->sig[i];
        if (s->role != ROLE_GIVEN) continue;
        PyObject *x = PyDict_GetItemWithError(values, s->name);
        if (x == NULL) {
            if (PyErr_Occurred()) PyErr_Clear();
            return hand_back(l, args);
        }
        if (raw_of(s, x, &raws[i])) return hand_back(l, args);
        uint64_t bits = s->is_signed ? ((uint64_t)raws[i] & ((((uint64_t)1) << s->length) - 1)) : (uint64_t)raws[i];
        or_bits(d, l->length, s->start, bits);
    }
    int64_t cval = 0;
    if (l->has_counter) {
        PyObject *c = args[1];
        if (!PyLong_CheckExact(c)) return hand_back(l, args);
        int overflow = 0;
        long long cv = PyLong_AsLongLongAndOverflow(c, &overflow);
        if (overflow || (cv == -1 && PyErr_Occurred())) {
            PyErr_Clear();
            return hand_back(l, args);
        }
        cval = (int64_t)((uint64_t)cv & l->cmask); /* Python's & on a negative int: two's complement */
        or_bits(d, l->length, l->cshift, (uint64_t)cval);
    }
    int64_t crc = 0;
    if (l->crc_kind == 8) {
        unsigned c = l->c0;
        for (int i = 0; i < l->ncov; i++)
            c = l->table[(c ^ (d[l->cov_index[i]] & l->cov_mask[i])) & 0xFF];
        for (int i = 0; i < l->nafter; i++)
            c = l->table[(c ^ l->after[i]) & 0xFF];
        crc = (int64_t)(c ^ l->xor_out);
    } else if (l->crc_kind == 16) {
        unsigned c = l->c0;
        for (int i = 0; i < l->ncov; i++)
            c = ((c << 8) & 0xFFFF) ^ l->table[((c >> 8) ^ (d[l->cov_index[i]] & l->cov_mask[i])) & 0xFF];
        for (int i = 0; i < l->nafter; i++)
            c = ((c << 8) & 0xFFFF) ^ l->table[((c >> 8) ^ l->after[i]) & 0xFF];
        crc = (int64_t)c;
    }
    if (l->crc_kind) {
        crc &= (int64_t)l->crc_mask;
        or_bits(d, l->length, l->crc_shift, (uint64_t)crc);
    }
    PyObject *signals = PyDict_New();
    if (signals == NULL) return NULL;
    for (int i = 0; i < l->nsig; i++) {
        const Signal *s = &l->sig[i];
        PyObject *p;
        if (s->role == ROLE_COUNTER)
            p = PyLong_FromLongLong(cval);
        else if (s->role == ROLE_CRC)
            p = PyLong_FromLongLong(crc);
        else
            p = physical(s, raws[i]);
        if (p == NULL) {
            Py_DECREF(signals);
            if (PyErr_Occurred()) return NULL;
            return hand_back(l, args);
        }
        int rc = PyDict_SetItem(signals, s->name, p);
        Py_DECREF(p);
        if (rc < 0) {
            Py_DECREF(signals);
            return NULL;
        }
    }
    PyObject *data = PyBytes_FromStringAndSize((const char *)d, l->length);
    if (data == NULL) {
        Py_DECREF(signals);
        return NULL;
    }
    PyObject *cobj;
    if (l->has_counter) {
        cobj = PyLong_FromLongLong(cval);
        if (cobj == NULL) {
            Py_DECREF(signals);
            Py_DECREF(data);
            return NULL;
        }
    } else {
        cobj = Py_None;
        Py_INCREF(cobj);
    }
    PyObject *check = PyTuple_New(3);
    if (check == NULL) {
        Py_DECREF(signals);
        Py_DECREF(data);
        Py_DECREF(cobj);
        return NULL;
    }
    PyTuple_SET_ITEM(check, 0, signals);
    PyTuple_SET_ITEM(check, 1, cobj);
    Py_INCREF(Py_True);
    PyTuple_SET_ITEM(check, 2, Py_True);
    PyObject *out = PyTuple_New(2);
    if (out == NULL) {
        Py_DECREF(data);
        Py_DECREF(check);
        return NULL;
    }
    PyTuple_SET_ITEM(out, 0, data);
    PyTuple_SET_ITEM(out, 1, check);
    return out;
}

static PyMethodDef module_methods[] = {
    {"encoder", make_encoder, METH_VARARGS,
     "encoder(spec, fallback): the compiled checked encoder of one message (see the module's source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "_fastframe",
    "The checked frame encoder of hil.protocol.fastcodec compiled (hil/protocol/_fastframe.c).", -1,
    module_methods,
};

PyMODINIT_FUNC PyInit__fastframe(void)
{
    if (PyType_Ready(&LayoutType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module_def);
    if (m == NULL) return NULL;
    if (PyModule_AddStringConstant(m, "source_sha256", FASTFRAME_SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
