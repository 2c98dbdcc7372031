"""Copies between numpy arrays and the arena's fields, and between fields, that run serially in a small
arena (``serial``, a Model's ``serial_vertices`` or ``serial_tets``).

Taichi's own ``from_numpy``, ``to_numpy`` and ``copy_from`` always hand their loop to the worker threads;
a shot does a handful of them every substep, and in a small arena the hand-off costs more than the copy
(docs/performance.md). Arrays are numpy arrays of the kernel precision, shapes as the fields.
"""

import taichi as ti


@ti.kernel
def upload_vectors(values: ti.types.ndarray(ndim=2), out: ti.template(), serial: ti.template()):
    """out[i] = values[i] for a 3-vector field, values shape (n, 3)."""
    ti.loop_config(serialize=serial)
    for i in range(out.shape[0]):
        out[i] = ti.Vector([values[i, 0], values[i, 1], values[i, 2]])


@ti.kernel
def upload_matrices(values: ti.types.ndarray(ndim=3), out: ti.template(), serial: ti.template()):
    """out[i] = values[i] for a 3x3-matrix field, values shape (n, 3, 3)."""
    ti.loop_config(serialize=serial)
    for i in range(out.shape[0]):
        out[i] = ti.Matrix([[values[i, r, c] for c in ti.static(range(3))] for r in ti.static(range(3))])


@ti.kernel
def download_vectors(field: ti.template(), out: ti.types.ndarray(ndim=2), serial: ti.template()):
    """out[i] = field[i] for a 3-vector field, out shape (n, 3)."""
    ti.loop_config(serialize=serial)
    for i in range(field.shape[0]):
        for d in ti.static(range(3)):
            out[i, d] = field[i][d]


@ti.kernel
def copy_vectors(source: ti.template(), out: ti.template(), serial: ti.template()):
    """out[i] = source[i] for two 3-vector fields of the same length."""
    ti.loop_config(serialize=serial)
    for i in range(out.shape[0]):
        out[i] = source[i]


@ti.kernel
def pack_vectors(source: ti.template(), out: ti.types.ndarray(ndim=1), serial: ti.template()):
    """out[3 i + d] = source[i][d] for a 3-vector field: the flat layout of the SIMD-lane kernels."""
    ti.loop_config(serialize=serial)
    for i in range(source.shape[0]):
        for d in ti.static(range(3)):
            out[3 * i + d] = source[i][d]
