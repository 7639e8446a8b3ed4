/* One call of a generated export from Python without ctypes: the trackers' common case.
 *
 * call(spec, memory, t, t_last, *arrays) copies each array into the export's memory block,
 * writes t, calls the export and returns a new float64 array of its output, or None where the
 * caller's full path must decide (time went back or is not a number, an array that is not a
 * C-contiguous native float64 ndarray of the expected shape, a nonzero status). That path
 * raises the right error, so nothing here raises for bad input.
 *
 * spec (int64): fn address, t offset (-1: none), output offset, output size, array count, then
 * per array: offset, size, ndim, dims. Offsets count doubles from the start of memory.
 */
#define PY_SSIZE_T_CLEAN
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <Python.h>
#include <numpy/arrayobject.h>
#include <stdint.h>
#include <string.h>

typedef int (*step_fn)(double *);

static int as_double(PyObject *x, double *out) {
    *out = PyFloat_AsDouble(x);
    if (*out == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    return 1;
}

static PyObject *call(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs < 4 || !PyArray_CheckExact(args[0]) || !PyArray_CheckExact(args[1])) {
        PyErr_SetString(PyExc_TypeError, "call(spec, memory, t, t_last, *arrays)");
        return NULL;
    }
    const npy_int64 *s = (const npy_int64 *)PyArray_DATA((PyArrayObject *)args[0]);
    double *m = (double *)PyArray_DATA((PyArrayObject *)args[1]);
    double t, t_last;
    if (!as_double(args[2], &t) || !as_double(args[3], &t_last) || !(t >= t_last)) Py_RETURN_NONE;
    if (nargs - 4 != s[4]) Py_RETURN_NONE;
    const npy_int64 *p = s + 5;
    for (Py_ssize_t i = 0; i < s[4]; ++i) {
        PyObject *o = args[4 + i];
        if (!PyArray_CheckExact(o)) Py_RETURN_NONE;
        PyArrayObject *a = (PyArrayObject *)o;
        int ndim = (int)p[2];
        if (PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_ISNOTSWAPPED(a) || !PyArray_IS_C_CONTIGUOUS(a) ||
            PyArray_NDIM(a) != ndim)
            Py_RETURN_NONE;
        const npy_intp *dims = PyArray_DIMS(a);
        for (int k = 0; k < ndim; ++k)
            if (dims[k] != p[3 + k]) Py_RETURN_NONE;
        memcpy(m + p[0], PyArray_DATA(a), (size_t)p[1] * sizeof(double));
        p += 3 + ndim;
    }
    if (s[1] >= 0) m[s[1]] = t;
    step_fn fn = (step_fn)(intptr_t)s[0];
    if (fn(m)) Py_RETURN_NONE;
    npy_intp n = (npy_intp)s[3];
    PyObject *out = PyArray_SimpleNew(1, &n, NPY_DOUBLE);
    if (out == NULL) return NULL;
    memcpy(PyArray_DATA((PyArrayObject *)out), m + s[2], (size_t)n * sizeof(double));
    return out;
}

static PyMethodDef methods[] = {
    {"call", (PyCFunction)(void (*)(void))call, METH_FASTCALL, "call(spec, memory, t, t_last, *arrays)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "homtrack_fastcall", NULL, -1, methods,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit_homtrack_fastcall(void) {
    import_array();
    return PyModule_Create(&module);
}
