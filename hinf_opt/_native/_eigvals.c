/* hinf_opt._native._eigvals: the CPython extension module around the kernel of eigvals.c.
 *
 *     eigvals(a, wr, wi) -> int
 *
 * a: a C-contiguous float64 buffer of shape (N, n, n) (read only); wr, wi: writable
 * C-contiguous float64 buffers of shape (N, n) that receive the real and imaginary parts.
 * Returns the number of matrices whose eigenvalues are NaN (a non-finite entry, or no QR
 * convergence).  Any object with the buffer protocol works (numpy arrays in hinf_opt.native);
 * numpy's headers are not needed to build.  The GIL is released during the computation. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdlib.h>
#include <string.h>

#include "eigvals.h"

#define KERNEL_API 1  /* hinf_opt.native refuses a module built for another calling convention */
#define MAX_DIM 4096  /* far beyond any served size; keeps n * n + 2n in int and size_t */

static int is_double(const Py_buffer *b)
{
    const char *f = b->format;
    if (f == NULL) return 0;
    if (f[0] == '@' || f[0] == '=') f++;
#if PY_LITTLE_ENDIAN
    else if (f[0] == '<') f++;
#else
    else if (f[0] == '>' || f[0] == '!') f++;
#endif
    return f[0] == 'd' && f[1] == '\0' && b->itemsize == (Py_ssize_t)sizeof(double);
}

static int get(PyObject *obj, Py_buffer *b, int writable, int ndim, const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, b, flags) < 0) return -1;
    if (!is_double(b) || b->ndim != ndim) {
        PyErr_Format(PyExc_ValueError, "%s: expected a C-contiguous float64 array of %d "
                     "dimensions, got format '%s' with %d dimensions", name, ndim,
                     b->format ? b->format : "B", b->ndim);
        PyBuffer_Release(b);
        return -1;
    }
    return 0;
}

static int overlap(const Py_buffer *x, const Py_buffer *y)
{
    const char *a = x->buf, *b = y->buf;
    return x->len > 0 && y->len > 0 && a < b + y->len && b < a + x->len;
}

static PyObject *eigvals(PyObject *self, PyObject *args)
{
    PyObject *oa, *owr, *owi;
    Py_buffer a, wr, wi;
    if (!PyArg_ParseTuple(args, "OOO:eigvals", &oa, &owr, &owi)) return NULL;
    if (get(oa, &a, 0, 3, "a") < 0) return NULL;
    if (get(owr, &wr, 1, 2, "wr") < 0) { PyBuffer_Release(&a); return NULL; }
    if (get(owi, &wi, 1, 2, "wi") < 0) {
        PyBuffer_Release(&a); PyBuffer_Release(&wr); return NULL;
    }
    PyObject *result = NULL;
    Py_ssize_t N = a.shape[0], n = a.shape[1];
    if (a.shape[2] != n || n > MAX_DIM) {
        PyErr_Format(PyExc_ValueError, "a: expected a (N, n, n) stack with n <= %d, got "
                     "(%zd, %zd, %zd)", MAX_DIM, a.shape[0], a.shape[1], a.shape[2]);
    } else if (wr.shape[0] != N || wr.shape[1] != n || wi.shape[0] != N || wi.shape[1] != n) {
        PyErr_Format(PyExc_ValueError, "wr, wi: expected shape (%zd, %zd), got (%zd, %zd) and "
                     "(%zd, %zd)", N, n, wr.shape[0], wr.shape[1], wi.shape[0], wi.shape[1]);
    } else if (overlap(&a, &wr) || overlap(&a, &wi) || overlap(&wr, &wi)) {
        PyErr_SetString(PyExc_ValueError, "a, wr, wi: the buffers must not overlap");
    } else if (N == 0 || n == 0) {
        result = PyLong_FromLong(0);
    } else {
        double *work = malloc(sizeof(double) * (size_t)(n * n + 2 * n));
        if (work == NULL) {
            PyErr_NoMemory();
        } else {
            ptrdiff_t failed;
            Py_BEGIN_ALLOW_THREADS
            failed = hinf_eigvals(N, (int)n, a.buf, wr.buf, wi.buf, work);
            Py_END_ALLOW_THREADS
            free(work);
            result = PyLong_FromSsize_t(failed);
        }
    }
    PyBuffer_Release(&a);
    PyBuffer_Release(&wr);
    PyBuffer_Release(&wi);
    return result;
}

static PyMethodDef methods[] = {
    {"eigvals", eigvals, METH_VARARGS,
     "eigvals(a, wr, wi) -> int\n\nEigenvalues of a C-contiguous float64 (N, n, n) stack into "
     "the (N, n) float64 buffers wr (real parts) and wi (imaginary parts); returns the number "
     "of matrices left as NaN (non-finite entries or no convergence).  Releases the GIL."},
    {NULL, NULL, 0, NULL}
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_eigvals",
    "Eigenvalues of stacks of small real matrices (dgebal-style balancing, Householder "
    "Hessenberg reduction, Francis double-shift QR); see hinf_opt.native.", -1, methods,
    NULL, NULL, NULL, NULL
};

PyMODINIT_FUNC PyInit__eigvals(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    if (PyModule_AddIntConstant(m, "KERNEL_API", KERNEL_API) < 0) { Py_DECREF(m); return NULL; }
    return m;
}
