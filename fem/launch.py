"""Kernel launches that skip Taichi's per-call argument matching: :func:`kernel` is ``ti.kernel`` with a cache.

taichi 1.7 matches every argument of every call against the kernel's signature in Python before it launches:
it builds the template key (a weak reference per Model, State or Control), looks the compiled kernel up, then
checks and sets each scalar. Measured here (docs/performance.md, session 17) that is 12-27 us a launch, and a
lone 2,000-tet character's substep launches about 25 kernels: over a quarter of its frame, and a fixed cost per
substep that a crowd's arena spreads over a hundred times the tets.

A kernel made by :func:`kernel` keeps, per set of template arguments (the objects themselves, by identity, and
plain values by value), the compiled kernel and how to set its scalar arguments, and launches it directly
through Taichi's program. The first call with new template arguments, and any call this cache does not cover,
goes through Taichi's own call unchanged (compiling where needed), so what runs is the same compiled kernel
with the same arguments: the bits cannot change. An entry is dropped when one of its objects is garbage
collected (so a new object at a reused address is never taken for the old one), and the whole cache when
Taichi's runtime is reset (:func:`fem.backend.reset`).

Covered: template arguments, scalar ``float`` and integer arguments, C-contiguous numpy arrays for ndarray
arguments of a scalar or unnamed dtype (keyed by dtype and dimension count, as Taichi compiles them), Taichi
ndarrays without gradients (keyed by identity), and no return value or one scalar. Not covered (Taichi's call
every time): other arrays, ndarray arguments of a matrix dtype, matrix and struct arguments, template
arguments that cannot be weakly referenced (tuples: the kernel then always makes Taichi's call), other
returns, kernels that print, keyword arguments, and autodiff (tapes, forward mode), which nothing here uses.

Written against taichi 1.7.4 (pinned in pyproject.toml); on another version every call is Taichi's own, and
so with ``CROWDSIM_DIRECT_LAUNCH=0`` in the environment or inside :func:`taichi_calls_only`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import weakref

import numpy as np
import taichi as ti
from taichi.lang import impl, runtime_ops
from taichi.lang._ndarray import Ndarray
from taichi.lang.exception import handle_exception_from_cpp
from taichi.types import ndarray_type, primitive_types

#: The taichi version the direct launch was written against; elsewhere every call is Taichi's own.
SUPPORTED_TAICHI = (1, 7, 4)

#: Template arguments keyed by value rather than identity (Taichi compiles one kernel per value).
_PLAIN = (bool, int, float, str)

#: Whether calls may launch directly (``CROWDSIM_DIRECT_LAUNCH=0``: never; :func:`taichi_calls_only`).
_direct = [os.environ.get("CROWDSIM_DIRECT_LAUNCH", "1").strip() != "0"]


#: Every kernel made by :func:`kernel` (for :func:`call_counts`).
_kernels: "weakref.WeakSet[CachedKernel]" = weakref.WeakSet()


def call_counts() -> tuple[int, int]:
    """(direct launches, Taichi's own calls) so far, over every kernel of this module's."""
    kernels = list(_kernels)
    return sum(k.direct_calls for k in kernels), sum(k.taichi_calls for k in kernels)


@contextlib.contextmanager
def taichi_calls_only():
    """Within the block every kernel of this module's makes Taichi's own call (benchmarks compare the two)."""
    saved = _direct[0]
    _direct[0] = False
    try:
        yield
    finally:
        _direct[0] = saved


class _Entry:
    """One compiled kernel for one set of template arguments, ready to launch: the C++ kernel, its compiled
    data, and weak references to the template objects (their callbacks drop the entry)."""

    __slots__ = ("kernel_cpp", "compiled", "refs")

    def __init__(self, kernel_cpp, compiled):
        self.kernel_cpp = kernel_cpp
        self.compiled = compiled
        self.refs = ()


class CachedKernel:
    """A ``ti.kernel`` whose calls launch directly once their template arguments have been seen (module doc).

    Called like the kernel; ``taichi_kernel`` is the plain ``ti.kernel`` (always Taichi's own call)."""

    def __init__(self, fn):
        self.taichi_kernel = ti.kernel(fn)
        self._primal = self.taichi_kernel._primal
        self._argument_count = len(self._primal.arguments)
        functools.update_wrapper(self, fn)
        self._runtime = None
        self._entries: dict = {}
        self._plan = None  # what _make_plan returns, once called
        #: Calls launched directly / through Taichi's call (for tests and benchmarks).
        self.direct_calls = 0
        self.taichi_calls = 0
        _kernels.add(self)

    def __call__(self, *args, **kwargs):
        runtime = impl.pytaichi
        if runtime is not self._runtime:  # a new runtime (fem.backend.reset): its kernels are compiled anew
            self._entries.clear()
            self._runtime = runtime
        plan = self._plan
        if plan is None:
            plan = self._plan = self._make_plan()
        if kwargs or plan is False or not _direct[0] or len(args) != self._argument_count:
            return self._taichi_call(args, kwargs)
        slots, scalars, arrays, result = plan
        key = [(type(a), a) if type(a) in _PLAIN else id(a) for a in (args[i] for i in slots)]
        for _, position in arrays:
            a = args[position]
            if type(a) is np.ndarray and a.flags.c_contiguous:
                key.append((a.dtype, a.ndim))  # Taichi compiles a kernel per dtype and dimension count
            elif isinstance(a, Ndarray) and a.grad is None:
                key.append(id(a))  # its dtype and dimensions are fixed: the object is the key
            else:  # Taichi's call copies or converts it
                return self._taichi_call(args, kwargs)
        key = tuple(key)
        entry = self._entries.get(key)
        if entry is None:
            value = self._taichi_call(args, kwargs)
            self._remember(key, args, plan)
            return value
        context = entry.kernel_cpp.make_launch_context()
        for index, setter, cast, position in scalars:
            getattr(context, setter)(index, cast(args[position]))
        for index, position in arrays:
            a = args[position]
            if type(a) is np.ndarray:
                context.set_arg_external_array_with_shape(index, a.ctypes.data, a.nbytes, a.shape, 0)
            else:
                context.set_arg_ndarray(index, a.arr)
        try:
            runtime.prog.launch_kernel(entry.compiled, context)
        except Exception as error:  # as Taichi's call reports it (debug-mode assertions, bounds)
            raise handle_exception_from_cpp(error) from None
        self.direct_calls += 1
        if result is None:
            return None
        runtime_ops.sync()
        return getattr(context, result)((0,))

    def _taichi_call(self, args, kwargs):
        self.taichi_calls += 1
        return self.taichi_kernel(*args, **kwargs)

    def _make_plan(self):
        """(template slots, scalars, arrays, result getter) from the kernel's signature, or False where a direct
        launch does not cover it. scalars: (launch-context index, setter name, cast, position in the call);
        arrays: (launch-context index, position) of the ndarray arguments of scalar or unnamed dtype."""
        primal = self._primal
        if ti.__version__ != SUPPORTED_TAICHI or primal.has_print:
            return False
        slots, scalars, arrays, index = [], [], [], 0
        for position, argument in enumerate(primal.arguments):
            annotation = argument.annotation
            if isinstance(annotation, ti.template):
                slots.append(position)
                continue
            if isinstance(annotation, ndarray_type.NdarrayType):
                if annotation.dtype is not None and id(annotation.dtype) not in primitive_types.type_ids:
                    return False  # a matrix element: Taichi strips its dimensions from the shape
                arrays.append(((index,), position))
            else:
                setter = _scalar_setter(annotation)
                if setter is None:
                    return False
                scalars.append(((index,), setter, _SCALAR_CAST[setter], position))
            index += 1
        result = None
        if primal.return_type is not None:
            if len(primal.return_type) != 1:
                return False
            result = _result_getter(primal.return_type[0])
            if result is None:
                return False
        return tuple(slots), tuple(scalars), tuple(arrays), result

    def _remember(self, key, args, plan) -> None:
        """Cache the launch of ``args``'s template arguments (compiled by the Taichi call just made)."""
        primal = self._primal
        if primal.runtime.target_tape or primal.runtime.fwd_mode_manager:
            return
        taichi_key = primal.ensure_compiled(*args)
        kernel_cpp = primal.compiled_kernels[taichi_key]
        prog = impl.pytaichi.prog
        compiled = prog.compile_kernel(prog.config(), prog.get_device_caps(), kernel_cpp)
        entry = _Entry(kernel_cpp, compiled)
        entries = self._entries

        def forget(_ref, key=key):
            entries.pop(key, None)

        refs = []
        objects = [args[i] for i in plan[0] if type(args[i]) not in _PLAIN]
        for a in objects + [args[p] for _, p in plan[2] if type(args[p]) is not np.ndarray]:
            try:
                refs.append(weakref.ref(a, forget))
            except TypeError:  # e.g. a tuple of fields: Taichi's call from now on, rather than matching twice
                self._plan = False
                return
        entry.refs = tuple(refs)
        entries[key] = entry


def _scalar_setter(annotation) -> str | None:
    """The launch context's setter for a scalar argument of ``annotation``, or None where not a scalar."""
    if id(annotation) in primitive_types.real_type_ids:
        return "set_arg_float"
    if id(annotation) in primitive_types.integer_type_ids:
        return "set_arg_int" if _is_signed(annotation) else "set_arg_uint"
    return None


def _result_getter(return_type) -> str | None:
    """The launch context's getter of a scalar kernel result, or None where not a scalar."""
    if id(return_type) in primitive_types.real_type_ids:
        return "get_struct_ret_float"
    if id(return_type) in primitive_types.integer_type_ids:
        return "get_struct_ret_int" if _is_signed(return_type) else "get_struct_ret_uint"
    return None


def _is_signed(dtype) -> bool:
    from taichi.lang.util import cook_dtype
    from taichi.types.utils import is_signed

    return bool(is_signed(cook_dtype(dtype)))


def _as_float(value) -> float:
    """``value`` for a float argument; refuses what Taichi's call refuses (strings, arrays)."""
    if type(value) is float:
        return value
    if isinstance(value, (int, np.integer, np.floating)):
        return float(value)
    raise TypeError(f"kernel argument: expected a number, got {value!r}")


def _as_int(value) -> int:
    """``value`` for an integer argument; refuses what Taichi's call refuses (floats, strings)."""
    if type(value) is int:
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    raise TypeError(f"kernel argument: expected an integer, got {value!r}")


_SCALAR_CAST = {"set_arg_float": _as_float, "set_arg_int": _as_int, "set_arg_uint": _as_int}


def kernel(fn) -> CachedKernel:
    """``ti.kernel`` with the direct launch of this module, for module-level kernel functions."""
    return CachedKernel(fn)
