"""The direct launch of :mod:`fem.launch`: the same kernel with the same arguments as Taichi's own call.

Each test checks the kernel's effect against numpy (the reference), and that the direct launch actually ran
(``direct_calls``), so a cache that silently fell back to Taichi's call, or launched a stale entry, fails.
"""

import gc

import numpy as np
import pytest
import taichi as ti

from fem import launch
from fem.backend import kernel_object


@launch.kernel
def axpy(a: float, x: ti.template(), y: ti.template(), offset: ti.i32, weights: ti.types.ndarray(ndim=1),
         scale: ti.types.ndarray(ndim=1)) -> ti.i32:
    """y[i] = a x[i + offset] weights[i] + scale[0] over y; returns how many y[i] are negative."""
    negative = 0
    for i in range(y.shape[0]):
        y[i] = a * x[i + offset] * weights[i] + scale[0]
        if y[i] < 0.0:
            negative += 1
    return negative


@launch.kernel
def fill(holder: ti.template(), value: float, flag: ti.template()):
    for i in range(holder.values.shape[0]):
        holder.values[i] = value if ti.static(flag) else -value


@launch.kernel
def add_pair(pair: ti.template(), value: float):
    for i in range(pair[0].shape[0]):
        pair[1][i] = pair[0][i] + value


@kernel_object
class Holder:
    def __init__(self, n):
        self.values = ti.field(float, n)


def _fields(rng, n):
    x, y = ti.field(float, n + 3), ti.field(float, n)
    x.from_numpy(rng.normal(size=n + 3))
    return x, y


def test_direct_launches_match_numpy_with_every_argument_kind(taichi_f64):
    """Floats, integers, fields, a numpy array and a Taichi ndarray as arguments, and an i32 result: each call
    after the first launches directly, with the values of that call."""
    rng = np.random.default_rng(0)
    n = 37
    x, y = _fields(rng, n)
    scale = ti.ndarray(float, 1)
    before = axpy.direct_calls
    for call in range(5):
        a, offset = float(rng.normal()), int(call % 4)
        weights = rng.normal(size=n)
        scale.from_numpy(np.array([rng.normal()]))
        negative = axpy(a, x, y, offset, weights, scale)
        expected = a * x.to_numpy()[offset:offset + n] * weights + scale.to_numpy()[0]
        np.testing.assert_array_equal(y.to_numpy(), expected)
        assert negative == int((expected < 0.0).sum())
    assert axpy.direct_calls - before == 4


def test_each_set_of_objects_launches_its_own_kernel(taichi_f64):
    """Alternating between two pairs of fields writes each pair's own result (no entry launched with another
    pair's fields)."""
    rng = np.random.default_rng(1)
    n = 20
    pairs = [_fields(rng, n), _fields(rng, n)]
    weights, scale = np.ones(n), ti.ndarray(float, 1)
    scale.fill(0.0)
    before = axpy.direct_calls
    for call in range(6):
        x, y = pairs[call % 2]
        axpy(2.0 + call, x, y, 0, weights, scale)
        np.testing.assert_array_equal(y.to_numpy(), (2.0 + call) * x.to_numpy()[:n])
    assert axpy.direct_calls - before == 4


def test_a_plain_template_value_selects_its_kernel(taichi_f64):
    holder = Holder(8)
    for call in range(4):
        flag = call % 2 == 0
        fill(holder, 1.5, flag)
        np.testing.assert_array_equal(holder.values.to_numpy(), np.full(8, 1.5 if flag else -1.5))
    assert fill.direct_calls >= 2


def test_an_entry_is_dropped_with_its_object(taichi_f64):
    """The cache holds weak references only: when an object of an entry is collected, the entry goes, so a
    new object at the same address can never be launched with the old one's compiled kernel."""
    fill(Holder(4), 1.0, True)  # warm: the first call of any new holder goes through Taichi
    gc.collect()
    entries = len(fill._entries)
    holder = Holder(5)
    fill(holder, 2.0, True)
    fill(holder, 3.0, True)
    assert len(fill._entries) == entries + 1
    np.testing.assert_array_equal(holder.values.to_numpy(), np.full(5, 3.0))
    del holder
    gc.collect()
    assert len(fill._entries) == entries


def test_strided_arrays_take_taichis_call_and_views_launch_directly(taichi_f64):
    """A strided numpy array goes through Taichi's own call, which refuses it; a contiguous view into a larger
    array launches directly, reading from the view's first element."""
    rng = np.random.default_rng(2)
    n = 6
    x, y = _fields(rng, n)
    scale = ti.ndarray(float, 1)
    scale.fill(0.5)
    axpy(1.0, x, y, 0, np.ones(n), scale)  # warm
    taichi_calls, direct_calls = axpy.taichi_calls, axpy.direct_calls
    with pytest.raises(ValueError, match="contiguous"):
        axpy(1.0, x, y, 0, rng.normal(size=2 * n)[::2], scale)
    assert axpy.taichi_calls - taichi_calls == 1
    weights = rng.normal(size=3 * n)[n:2 * n]
    axpy(1.0, x, y, 0, weights, scale)
    np.testing.assert_array_equal(y.to_numpy(), x.to_numpy()[:n] * weights + 0.5)
    assert axpy.direct_calls - direct_calls == 1


def test_wrong_scalar_types_are_refused_as_taichi_refuses_them(taichi_f64):
    rng = np.random.default_rng(3)
    n = 4
    x, y = _fields(rng, n)
    scale = ti.ndarray(float, 1)
    axpy(1.0, x, y, 0, np.ones(n), scale)  # warm: the next calls launch directly
    with pytest.raises(TypeError):
        axpy("1.0", x, y, 0, np.ones(n), scale)
    with pytest.raises(TypeError):
        axpy(1.0, x, y, 1.0, np.ones(n), scale)
    # Taichi's call refuses it too, though its message fails for a ``float`` annotation (AttributeError in
    # taichi 1.7.4's error path: ``float`` has no ``to_string``).
    with pytest.raises((TypeError, AttributeError)):
        axpy.taichi_kernel("1.0", x, y, 0, np.ones(n), scale)


def test_taichi_calls_only_makes_every_call_taichis_own(taichi_f64):
    holder = Holder(4)
    fill(holder, 1.0, True)
    direct, taichi = fill.direct_calls, fill.taichi_calls
    with launch.taichi_calls_only():
        fill(holder, 2.0, False)
        fill(holder, 2.0, False)
    np.testing.assert_array_equal(holder.values.to_numpy(), np.full(4, -2.0))
    assert (fill.direct_calls, fill.taichi_calls) == (direct, taichi + 2)
    fill(holder, 3.0, True)
    assert fill.direct_calls == direct + 1


def test_a_tuple_of_fields_always_takes_taichis_call(taichi_f64):
    """A tuple cannot be weakly referenced, so an entry for it could outlive it: the kernel gives up the
    direct launch and every call (right) is Taichi's own."""
    a, b = ti.field(float, 3), ti.field(float, 3)
    a.from_numpy(np.array([1.0, 2.0, 3.0]))
    for value in (1.0, 2.0, 3.0):
        add_pair((a, b), value)
        np.testing.assert_array_equal(b.to_numpy(), np.array([1.0, 2.0, 3.0]) + value)
    assert add_pair.direct_calls == 0 and add_pair.taichi_calls == 3 and add_pair._plan is False


def test_a_solver_steps_the_same_bits_either_way(taichi_f64):
    """Whole substeps (lane and scalar elastic passes, the damping CG, a plane collider with friction, target
    springs) launched directly and through Taichi's own call end in the same bits, and the direct launch did
    run."""
    from collision import ColliderPlane
    from fem.generators import bcc_tet_mesh, box_tet_mesh
    from fem.materials import Corotated, StableNeoHookean
    from fem.model import ModelBuilder
    from fem.solver import Solver

    def run():
        builder = ModelBuilder()
        builder.add_body(box_tet_mesh((3, 2, 2), (0.3, 0.2, 0.2), origin=(0.0, 0.002, 0.0)),
                         StableNeoHookean(youngs_modulus=1e5, poisson_ratio=0.45, density=900.0), name="a",
                         damping=0.02)
        builder.add_body(bcc_tet_mesh((2, 2, 2), 0.1, origin=(0.5, 0.001, 0.0)),
                         Corotated(youngs_modulus=1e5, poisson_ratio=0.3, density=1000.0), name="b",
                         damping=0.01, damping_model="diagonal")
        model = builder.finalize()
        solver = Solver(model)
        state, control = model.state(), model.control()
        rng = np.random.default_rng(5)
        n = model.vertex_count
        state.set(positions=model.host_rest_positions + 0.003 * rng.standard_normal((n, 3)),
                  velocities=0.2 * rng.standard_normal((n, 3)) + [0.3, -1.2, 0.0])
        control.set_targets(positions=model.host_rest_positions, velocities=np.zeros((n, 3)),
                            stiffness=np.full(n, 50.0), damping=2.0)
        floor = ColliderPlane(friction=0.6)
        contacts = 0
        for _ in range(10):
            solver.step(state, state, control, 5e-4, colliders=[floor])
            contacts += solver.contact_count
        return state.positions(), state.velocities(), contacts

    before = launch.call_counts()[0]
    x_direct, v_direct, contacts = run()
    assert launch.call_counts()[0] > before and contacts > 0
    with launch.taichi_calls_only():
        before = launch.call_counts()[0]
        x_taichi, v_taichi, contacts_taichi = run()
        assert launch.call_counts()[0] == before
    assert contacts == contacts_taichi
    np.testing.assert_array_equal(x_direct, x_taichi)
    np.testing.assert_array_equal(v_direct, v_taichi)


def test_a_new_runtime_clears_the_cache(taichi_f64):
    """After fem.backend.reset and init the old entries are gone and the kernel runs on the new runtime."""
    from fem import backend

    holder = Holder(3)
    fill(holder, 1.0, True)
    fill(holder, 1.0, True)
    backend.reset()
    backend.init(arch="cpu", precision="f64", threads=2)
    holder = Holder(3)
    direct = fill.direct_calls
    fill(holder, 4.0, True)
    assert fill.direct_calls == direct  # compiled anew through Taichi's call
    fill(holder, 5.0, True)
    assert fill.direct_calls == direct + 1
    np.testing.assert_array_equal(holder.values.to_numpy(), np.full(3, 5.0))
