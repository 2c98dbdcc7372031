"""Small kernels about Taichi's CPU worker threads: two that measure what handing a loop to them costs
(:func:`fem.backend.handoff_seconds`: the same two loops over a few elements, parallel and serial), and one
that keeps them busy so they can be found (:func:`fem.affinity.find_worker_threads`)."""

import taichi as ti


@ti.kernel
def probe_parallel(a: ti.template()):
    for i in range(a.shape[0]):
        a[i] += 1.0
    for i in range(a.shape[0]):
        a[i] *= 0.5


@ti.kernel
def probe_serial(a: ti.template()):
    ti.loop_config(serialize=True)
    for i in range(a.shape[0]):
        a[i] += 1.0
    ti.loop_config(serialize=True)
    for i in range(a.shape[0]):
        a[i] *= 0.5


@ti.kernel
def spin(a: ti.types.ndarray(dtype=ti.f32, ndim=1), rounds: ti.i32):
    """Busy work for :func:`fem.affinity.find_worker_threads`: ``rounds`` dependent multiply-adds per
    element, the elements shared out between the worker threads."""
    for i in range(a.shape[0]):
        value = a[i]
        for _ in range(rounds):
            value = value * 0.999 + 0.001
        a[i] = value
