# cython: boundscheck=False, wraparound=False, cdivision=True
"""Kernels of the pipeline's guidance clean-up: occlusion proposal and the guided filter.

Validation, allocation and borders live in :mod:`hrstereo.pipeline.occlusion` and
:mod:`hrstereo.pipeline.guided_filter`; these loops trust their arguments.
"""
from cython.parallel import prange
from libc.math cimport isnan, INFINITY

cimport numpy as cnp

cnp.import_array()

cdef int _num_threads = 1


def set_num_threads(int n):
    """Threads of these kernels' parallel loops (hrstereo.sgbmp.set_num_threads sets it)."""
    global _num_threads
    _num_threads = max(1, n)


def get_num_threads():
    return _num_threads


def occlusion_proposal(const float[:, ::1] y, unsigned char[:, ::1] out, float tolerance):
    """Forward-project each row of ``y``; mark left pixels claimed by a nearer pixel on the right.

    Scans every row right to left keeping ``lowest``, the leftmost right-image position
    ``x' - y(x')`` reached by any pixel ``x' > x``. Pixel ``x`` (target ``t = x - y(x)``) is
    occluded when ``lowest < t + tolerance`` (a pixel further right, hence with a larger
    disparity, lands on or left of its column) or when ``t < -0.5`` (off the right image).
    NaN pixels are neither occluded nor claim anything.
    """
    cdef Py_ssize_t h = y.shape[0], w = y.shape[1], j, k
    cdef float lowest, t
    with nogil:
        for j in prange(h, schedule="static", num_threads=_num_threads):
            lowest = INFINITY
            for k in range(w - 1, -1, -1):
                if isnan(y[j, k]):
                    out[j, k] = 0
                    continue
                t = k - y[j, k]
                out[j, k] = (lowest < t + tolerance) or (t < -0.5)
                if t < lowest:
                    lowest = t


cdef inline unsigned char _median3(unsigned char a, unsigned char b, unsigned char c) noexcept nogil:
    # median of three 0/1 values is their majority
    return (a + b + c) >= 2


def guided_filter_rows(float[:, ::1] y, unsigned char[:, ::1] m):
    """Algorithm 1, horizontal: for k = 1 .. W-2 in order, in place (rows in parallel)."""
    cdef Py_ssize_t h = y.shape[0], w = y.shape[1], j, k
    cdef unsigned char med
    with nogil:
        for j in prange(h, schedule="static", num_threads=_num_threads):
            for k in range(1, w - 1):
                med = _median3(m[j, k - 1], m[j, k], m[j, k + 1])
                if m[j, k] != med:
                    y[j, k] = 0.5 * y[j, k - 1] + 0.5 * y[j, k + 1]
                    m[j, k] = med


def guided_filter_cols(float[:, ::1] y, unsigned char[:, ::1] m, int block):
    """Algorithm 1, vertical: for j = 1 .. H-2 in order, in place.

    Columns are independent, so blocks of ``block`` columns run in parallel and each block walks
    down the rows, keeping memory access along rows.
    """
    cdef Py_ssize_t h = y.shape[0], w = y.shape[1], j, k, b, k0, k1
    cdef Py_ssize_t nb = (w + block - 1) // block
    cdef unsigned char med
    with nogil:
        for b in prange(nb, schedule="static", num_threads=_num_threads):
            k0 = b * block
            k1 = min(k0 + block, w)
            for j in range(1, h - 1):
                for k in range(k0, k1):
                    med = _median3(m[j - 1, k], m[j, k], m[j + 1, k])
                    if m[j, k] != med:
                        y[j, k] = 0.5 * y[j - 1, k] + 0.5 * y[j + 1, k]
                        m[j, k] = med
