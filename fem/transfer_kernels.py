"""Copies between numpy arrays and the arena's fields, and between fields, that run serially in a small
arena (``serial``, a Model's ``serial_vertices`` or ``serial_tets``).

Taichi's own ``from_numpy``, ``to_numpy`` and ``copy_from`` always hand their loop to the worker threads;
a shot does a handful of them every substep, and in a small arena the hand-off costs more than the copy
(docs/performance.md). Arrays are numpy arrays of the kernel precision, shapes as the fields.
"""

import taichi as ti

from . import launch


@launch.kernel
def upload_vectors(values: ti.types.ndarray(ndim=2), out: ti.template(), serial: ti.template()):
    """out[i] = values[i] for a 3-vector field, values shape (n, 3)."""
    ti.loop_config(serialize=serial)
    for i in range(out.shape[0]):
        out[i] = ti.Vector([values[i, 0], values[i, 1], values[i, 2]])


@launch.kernel
def download_vectors(field: ti.template(), out: ti.types.ndarray(ndim=2), serial: ti.template()):
    """out[i] = field[i] for a 3-vector field, out shape (n, 3)."""
    ti.loop_config(serialize=serial)
    for i in range(field.shape[0]):
        for d in ti.static(range(3)):
            out[i, d] = field[i][d]


@launch.kernel
def copy_vector_pairs(source_a: ti.template(), source_b: ti.template(), out_a: ti.template(), out_b: ti.template(),
                      serial: ti.template()):
    """out_a[i] = source_a[i] and out_b[i] = source_b[i], four 3-vector fields of one length, in one launch."""
    ti.loop_config(serialize=serial)
    for i in range(out_a.shape[0]):
        out_a[i] = source_a[i]
        out_b[i] = source_b[i]


@launch.kernel
def download_vector_pairs(field_a: ti.template(), field_b: ti.template(), out: ti.types.ndarray(ndim=3),
                          serial: ti.template()):
    """out[0, i] = field_a[i] and out[1, i] = field_b[i] for two 3-vector fields of one length, out shape
    (2, n, 3), in one launch."""
    ti.loop_config(serialize=serial)
    for i in range(field_a.shape[0]):
        for d in ti.static(range(3)):
            out[0, i, d] = field_a[i][d]
            out[1, i, d] = field_b[i][d]


@launch.kernel
def upload_vector_pairs(values: ti.types.ndarray(ndim=3), out_a: ti.template(), out_b: ti.template(),
                        serial: ti.template()):
    """out_a[i] = values[0, i] and out_b[i] = values[1, i] for two 3-vector fields, values shape (2, n, 3),
    in one launch."""
    ti.loop_config(serialize=serial)
    for i in range(out_a.shape[0]):
        out_a[i] = ti.Vector([values[0, i, 0], values[0, i, 1], values[0, i, 2]])
        out_b[i] = ti.Vector([values[1, i, 0], values[1, i, 1], values[1, i, 2]])


@launch.kernel
def pack_vectors(source: ti.template(), out: ti.types.ndarray(ndim=1), serial: ti.template()):
    """out[3 i + d] = source[i][d] for a 3-vector field: the flat layout of the SIMD-lane kernels."""
    ti.loop_config(serialize=serial)
    for i in range(source.shape[0]):
        for d in ti.static(range(3)):
            out[3 * i + d] = source[i][d]
