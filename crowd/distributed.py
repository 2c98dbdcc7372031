"""One crowd shot across MPI ranks: the ranks, and the contact between characters simulated on different ranks.

Each rank simulates its own characters (:mod:`crowd.partition`) in its own arena with its own threads; the
only coupling is contact. Per substep, after every rank has stepped its arena:

1. every rank computes the bounding boxes of its characters (the same kernel as the single-process
   broadphase) and all ranks gather all boxes, so every rank finds the same candidate pairs
   (:func:`collision.broadphase.candidate_pairs`, what :class:`collision.BodyContact` finds alone);
2. the pairs join characters into contact islands; a rank needs every character of every island that holds
   one of its own, so the tet states (positions and velocities, in the kernel precision) of the characters in
   islands spanning several ranks are gathered by all ranks;
3. every rank resolves contact in a *contact arena* holding all characters in the single-process layout,
   with the pairs of its islands only, and keeps its own characters' velocities.

The contact response is a Gauss-Seidel sweep in arena order; islands share no vertex, so sweeping only some
islands gives their vertices exactly the single-process result, and each rank's characters end the substep
with the same bits as in one process (tested with ``mpiexec -n 2``). The substep count is agreed by a min
over ranks of the CFL limit and a max of the strain rate, both exact.

:func:`world` gives the ranks of this process: an MPI communicator under ``mpiexec`` (mpi4py, the ``mpi``
extra), else a single local rank. Only this module imports mpi4py.
"""

from __future__ import annotations

import os
import time

import numpy as np

from .outputs import MissingExtraError

#: Environment variables an MPI launcher sets with the world size (MPICH/Hydra, Open MPI, Slurm's PMI).
SIZE_VARIABLES = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_SIZE")


class LocalRanks:
    """A shot in one process: rank 0 of 1; every collective returns its own input."""

    rank, size = 0, 1

    def allgather(self, value) -> list:
        return [value]

    def gather(self, value) -> list:
        return [value]

    def bcast(self, value):
        return value

    def min(self, value: float) -> float:
        return value

    def max(self, value: float) -> float:
        return value

    def sum(self, value):
        return value

    def barrier(self) -> None:
        pass

    def abort(self, code: int = 1) -> None:
        raise SystemExit(code)


class MPIRanks(LocalRanks):
    """The ranks of ``MPI.COMM_WORLD`` (mpi4py): collectives on Python objects (pickled; the arrays a shot
    exchanges are small) and exact min / max / sum reductions of numbers."""

    def __init__(self, comm):
        self.comm = comm
        self.rank, self.size = comm.Get_rank(), comm.Get_size()
        self.bytes_sent = 0

    def allgather(self, value) -> list:
        self.bytes_sent += _nbytes(value)
        return self.comm.allgather(value)

    def gather(self, value) -> list | None:
        self.bytes_sent += _nbytes(value)
        return self.comm.gather(value, root=0)

    def bcast(self, value):
        return self.comm.bcast(value, root=0)

    def min(self, value: float) -> float:
        """The smallest value of any rank (NaN when any rank's is NaN, so every rank sees a blow-up)."""
        values = np.array(self.comm.allgather(value), dtype=np.float64)
        return float("nan") if np.isnan(values).any() else float(values.min())

    def max(self, value: float) -> float:
        """The largest value of any rank (NaN when any rank's is NaN)."""
        values = np.array(self.comm.allgather(value), dtype=np.float64)
        return float("nan") if np.isnan(values).any() else float(values.max())

    def sum(self, value):
        values = self.comm.allgather(value)
        return sum(values[1:], values[0])

    def barrier(self) -> None:
        self.comm.Barrier()

    def abort(self, code: int = 1) -> None:
        self.comm.Abort(code)


def _nbytes(value) -> int:
    if isinstance(value, np.ndarray):
        return value.nbytes
    if isinstance(value, (list, tuple)):
        return sum(_nbytes(v) for v in value)
    if isinstance(value, dict):
        return sum(_nbytes(v) for v in value.values())
    return 8


def launched_size() -> int:
    """The world size an MPI launcher gave this process (1 when not launched by one)."""
    for name in SIZE_VARIABLES:
        value = os.environ.get(name)
        if value and value.isdigit():
            return int(value)
    return 1


def world():
    """The ranks of this process: :class:`MPIRanks` when launched by ``mpiexec`` with more than one rank, else
    :class:`LocalRanks`. MissingExtraError when launched with several ranks and mpi4py is missing."""
    if launched_size() <= 1:
        return LocalRanks()
    try:
        from mpi4py import MPI
    except ImportError:
        raise MissingExtraError("running on several MPI ranks needs mpi4py and an MPI library: "
                                "pip install 'crowdsim[mpi]' (mpi4py with the mpich wheel)") from None
    return MPIRanks(MPI.COMM_WORLD)


def islands(body_count: int, pairs: np.ndarray) -> np.ndarray:
    """Island label (its smallest body index) of every body under the contact ``pairs`` (P, 2)."""
    parent = np.arange(body_count)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in pairs:
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    return np.array([find(i) for i in range(body_count)])


class DistributedContact:
    """Contact between all characters of a shot whose characters live on several ranks.

    full_model: the arena of every character in the single-process layout (only its contact kernels run).
    local_model: this rank's arena. owned: global body index of each local body, ascending. owner: the rank
    of every global body (body_count,). ranks: :func:`world`. friction: Coulomb coefficient between bodies.
    After :meth:`resolve`: ``exchanged_bytes`` and ``exchange_seconds`` accumulate what the exchange cost.
    """

    def __init__(self, full_model, local_model, owned, owner, ranks, *, friction: float):
        import taichi as ti

        from collision import BodyContact

        self.full_model, self.local_model = full_model, local_model
        self.owned = np.asarray(owned, dtype=np.int64)
        self.owner = np.asarray(owner, dtype=np.int64)
        self.ranks = ranks
        self.contact = BodyContact(full_model, friction=friction)
        self.state = full_model.state()
        starts, counts = full_model.host_body_vertex_start, full_model.host_body_vertex_count
        self.slices = [slice(int(a), int(a + n)) for a, n in zip(starts, counts)]
        local_starts, local_counts = local_model.host_body_vertex_start, local_model.host_body_vertex_count
        self.local_slices = [slice(int(a), int(a + n)) for a, n in zip(local_starts, local_counts)]
        self.x = self.state.x.to_numpy()
        self.v = self.state.v.to_numpy()
        surface_body = self.contact._surface_body.to_numpy()
        self.owned_surface = np.isin(surface_body, self.owned)
        self._bounds = ti.Vector.field(3, float, (local_model.body_count, 2))
        self.exchanged_bytes = 0
        self.exchange_seconds = 0.0
        #: Substeps in which some contact island held characters of more than one rank.
        self.cross_rank_substeps = 0
        self.pairs = np.zeros((0, 2), np.int32)

    def resolve(self, local_state, dt: float) -> tuple[int, float]:
        """Contact on this substep's stepped state: impulses applied to ``local_state.v`` for this rank's
        characters. Returns (contacts on this rank's characters' vertices, the deepest of them [m]); the
        shot's totals are the sum and max over ranks."""
        from collision import broadphase_kernels as bk
        from collision.broadphase import candidate_pairs

        started = time.perf_counter()
        bk.body_bounds(self.local_model, local_state.x, self._bounds)
        bounds = self._bounds.to_numpy().astype(np.float64)
        gathered = self.ranks.allgather((self.owned, bounds))
        B = self.full_model.body_count
        lower, upper = np.zeros((B, 3)), np.zeros((B, 3))
        for owned, b in gathered:
            lower[owned], upper[owned] = b[:, 0], b[:, 1]
        pairs = candidate_pairs(lower, upper)
        x, v = local_state.x.to_numpy(), local_state.v.to_numpy()
        for k, body in enumerate(self.owned):
            self.x[self.slices[body]] = x[self.local_slices[k]]
            self.v[self.slices[body]] = v[self.local_slices[k]]
        if len(pairs) == 0:
            self.pairs = pairs
            self.exchange_seconds += time.perf_counter() - started
            return 0, 0.0
        label = islands(B, pairs)
        ranks_of_island: dict[int, set] = {}
        for body, island in enumerate(label):
            ranks_of_island.setdefault(int(island), set()).add(int(self.owner[body]))
        mine = {int(label[b]) for b in self.owned}
        shared = {island for island, ranks in ranks_of_island.items() if len(ranks) > 1}
        self.cross_rank_substeps += bool(shared)
        send = [int(b) for b in self.owned if int(label[b]) in shared]
        payload = [(b, x[self.local_slices[k]], v[self.local_slices[k]])
                   for k, b in enumerate(self.owned) if int(b) in send]
        self.exchanged_bytes += sum(a.nbytes + c.nbytes for _, a, c in payload)
        for received in self.ranks.allgather(payload):
            for body, bx, bv in received:
                if int(label[body]) in mine and self.owner[body] != self.ranks.rank:
                    self.x[self.slices[body]], self.v[self.slices[body]] = bx, bv
        self.state.x.from_numpy(self.x)
        self.state.v.from_numpy(self.v)
        present = np.isin(label, list(mine))
        self.pairs = pairs[present[pairs[:, 0]] & present[pairs[:, 1]]]
        self.exchange_seconds += time.perf_counter() - started
        if len(self.pairs) == 0:
            return 0, 0.0
        self.contact.resolve(self.state, dt, pairs=self.pairs)
        self.v = self.state.v.to_numpy()
        for k, body in enumerate(self.owned):
            v[self.local_slices[k]] = self.v[self.slices[body]]
        local_state.v.from_numpy(v)
        records = self.contact._rec_tet.to_numpy()
        mine_records = (records >= 0) & self.owned_surface
        depth = float(self.contact._rec_depth.to_numpy()[mine_records].max()) if mine_records.any() else 0.0
        return int(mine_records.sum()), depth
