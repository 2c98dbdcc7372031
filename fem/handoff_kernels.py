"""Two tiny kernels that measure what handing a loop to Taichi's CPU worker threads costs
(:func:`fem.backend.handoff_seconds`): the same two loops over a few elements, parallel and serial."""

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
