"""How an arena's damping solves run: with every loop serial, a whole solve in one launch
(:func:`fem.solver_kernels.cg_solve`), or with the Model's own loops and a launch per CG iteration
(:func:`fem.solver_kernels.cg_begin`, :func:`fem.solver_kernels.cg_iteration`); chosen by timing the
arena's own solves in its first steps.

An iteration with parallel loops pays a launch and four hand-offs to the worker threads (tens of
microseconds each on a virtual machine) and gets the second core's share of its work back; which wins
depends on the machine and the arena. Measured on the 2-vCPU build machine (docs/performance.md, session
14), serial solves were the faster for 1 and 4 bench characters (1,647 and 8,392 tets: 85 against 241 us
and 318 against 372 us per iteration) and parallel for 10 and 30 (20,524 and 59,887 tets: 610 against
752 us and 1,451 against 2,188 us), where session 10's probe, a solve-shaped workload timed when the Model
was built, had chosen serial for 10 characters in 5 of 14 builds. Timing the real solves needs no model
of the iteration. Serial and parallel loops give the same bits, so the choice, and the steps taken each way
while it is measured, change only speed.

Only the solves switch: every other kernel keeps the Model's per-loop choice
(:func:`fem.backend.serial_loop`), which for a lone character runs the elastic pass's tet loop in parallel
(measured: its frames 12 % faster than with every loop serial, with the same serial solves).
"""

from __future__ import annotations

import numpy as np

from . import backend

#: Steps each way whose time is not counted (the first compiles the way's kernels).
WARMUP_STEPS = 1

#: Pairs of consecutive steps, one each way, timed before the first choice; the choice follows the median of
#: the last :data:`PAIRS_KEPT` pairs' ratios.
FIRST_PAIRS = 3
PAIRS_KEPT = 7

#: Once chosen, a pair is timed again this many steps after the last; the gap doubles, up to
#: :data:`MAX_RESAMPLE_STEPS`, each time a pair agrees with the way, and falls back when one does not (a step
#: the other way cost 4 % of a 30-character frame at one in 16: serial iterations are 1.7x the parallel there).
RESAMPLE_STEPS = 16
MAX_RESAMPLE_STEPS = 512


@backend.kernel_object
class SerialLoops:
    """``model`` with every loop class serial, for compiling a damping solve as one launch: the three loop
    flags (``serial_tets``, ``serial_vertices``, ``serial_sums``) are True, every other attribute is the
    model's (the same fields)."""

    def __init__(self, model):
        self._model = model
        self.serial_tets = self.serial_vertices = self.serial_sums = True

    def __getattr__(self, name):
        # Only reached for names this object lacks, i.e. when a kernel reads the model's fields and sizes
        # while it compiles.
        if name == "_model":
            raise AttributeError(name)
        return getattr(self._model, name)


class SolveLoops:
    """The way a :class:`fem.solver.Solver`'s damping solves run over ``model``.

    ``serial`` is True (every loop serial, a solve per launch, over :attr:`serial_model`), False (the
    Model's loops, a launch per iteration) or None before the first choice. It is measured only for a Model
    with ``loops="auto"`` on the CPU whose loops are not all serial already (:attr:`measured`); an all-serial
    Model solves serially, and one with ``loops="parallel"`` or on CUDA per iteration.

    Measuring: :data:`WARMUP_STEPS` steps each way are not counted; then pairs of consecutive steps, one
    each way, are timed in seconds per CG iteration, :data:`FIRST_PAIRS` of them back to back and then one
    pair every :data:`RESAMPLE_STEPS` steps or more (the gap doubles while pairs agree), and the way is the one faster in the median of the last
    :data:`PAIRS_KEPT` pairs. Pairs, because what an iteration costs changes along a shot (how many bodies
    are still iterating, how many are in contact; measured: 0.59 ms serial per iteration in a 10-character
    shot's first steps, 0.76 over its first frames), and two consecutive steps do nearly the same work.
    """

    def __init__(self, model):
        all_serial = model.serial_tets and model.serial_vertices and model.serial_sums
        #: Whether the way is timed (else fixed).
        self.measured = not all_serial and model.loops == "auto" and backend.config().arch == "cpu"
        self.serial: bool | None = True if all_serial else (None if self.measured else False)
        #: The Model, or its :class:`SerialLoops` view, that serial solves are compiled for (None when they
        #: never run).
        self.serial_model = model if all_serial else (SerialLoops(model) if self.measured else None)
        #: (serial, parallel) seconds per CG iteration of the last timed pairs.
        self.pairs: list[tuple[float, float]] = []
        self._steps = 0
        self._since_pair = 0
        self._gap = RESAMPLE_STEPS
        self._plan: list[bool] = []  # the ways of the coming timed steps
        self._pair: dict[bool, float] = {}

    def next_serial(self) -> bool:
        """Whether the next step's solves run serially."""
        if not self.measured:
            return bool(self.serial)
        if self._steps < 2 * WARMUP_STEPS:
            return self._steps % 2 == 0
        if not self._plan and (self.serial is None or self._since_pair >= self._gap):
            # Alternate which way goes first, so neither always follows the other.
            first = len(self.pairs) % 2 == 0
            self._plan = [first, not first]
            self._pair = {}
        return self._plan[0] if self._plan else bool(self.serial)

    def record(self, serial: bool, seconds: float, iterations: int) -> None:
        """The step just taken ran its solves serially or not (as :meth:`next_serial` said), in ``seconds``
        [s] for ``iterations`` CG iterations."""
        if not self.measured:
            return
        self._steps += 1
        if self._steps <= 2 * WARMUP_STEPS:
            return
        if not self._plan:
            self._since_pair += 1
            return
        self._plan.pop(0)
        if iterations > 0:
            self._pair[serial] = seconds / iterations
        if self._plan:
            return
        self._since_pair = 0
        if len(self._pair) == 2:
            serial_s, parallel_s = self._pair[True], self._pair[False]
            if self.serial is not None:
                agrees = (serial_s <= parallel_s) == self.serial
                self._gap = min(2 * self._gap, MAX_RESAMPLE_STEPS) if agrees else RESAMPLE_STEPS
            self.pairs = (self.pairs + [(serial_s, parallel_s)])[-PAIRS_KEPT:]
            if len(self.pairs) >= FIRST_PAIRS or self.serial is not None:
                self.serial = bool(np.median([s / p for s, p in self.pairs]) <= 1.0)

    def seconds_per_iteration(self) -> tuple[float, float] | None:
        """(serial, parallel) median seconds per CG iteration over the kept pairs, or None before any."""
        if not self.pairs:
            return None
        return tuple(float(np.median(values)) for values in zip(*self.pairs))
