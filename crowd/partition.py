"""Which MPI rank simulates which character: contiguous runs of a space-filling order, balanced by tets.

Collisions are the only coupling between characters, so whole characters go to ranks (fem-anchors.md 2.6).
Neighbours should share a rank, so that most contacts stay inside one rank's arena and the state exchanged
each substep stays small: characters are ordered along a Hilbert curve through their start positions on the
ground plane (x, z), and the order is cut into ``ranks`` runs of nearly equal tet counts (a tet costs the
same everywhere; the cut minimises the largest run). Deterministic: the same characters, positions and rank
count give the same partition, so a resumed run can use another rank count and still find every character.
"""

from __future__ import annotations

import numpy as np

#: Bits per axis of the Hilbert grid (2^10 cells across the crowd's extent).
HILBERT_BITS = 10


def hilbert_index(x: np.ndarray, z: np.ndarray, bits: int = HILBERT_BITS) -> np.ndarray:
    """Hilbert curve index of integer grid points (x, z) in [0, 2^bits), shape (N,) int64."""
    x, z = np.array(x, dtype=np.int64), np.array(z, dtype=np.int64)
    index = np.zeros_like(x)
    s = 1 << (bits - 1)
    while s > 0:
        rx = (x & s) > 0
        rz = (z & s) > 0
        index += s * s * ((3 * rx) ^ rz)
        # rotate the quadrant so the curve stays continuous
        flip = ~rz
        swap_x = np.where(flip & rx, s - 1 - x, x)
        swap_z = np.where(flip & rx, s - 1 - z, z)
        x, z = np.where(flip, swap_z, swap_x), np.where(flip, swap_x, swap_z)
        s >>= 1
    return index


def partition(positions, tet_counts, ranks: int) -> list[np.ndarray]:
    """Character indices per rank (each sorted ascending), covering every character exactly once.

    positions: start positions [m], shape (N, 3) (y up; x and z order the curve). tet_counts: (N,) ints.
    ranks: >= 1. Raises ValueError when there are fewer characters than ranks.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    tets = np.asarray(tet_counts, dtype=np.int64).reshape(-1)
    n = len(positions)
    if len(tets) != n:
        raise ValueError(f"partition: {n} positions but {len(tets)} tet counts")
    if int(ranks) != ranks or ranks < 1:
        raise ValueError(f"partition: expected a rank count >= 1, got {ranks!r}")
    if n < ranks:
        raise ValueError(f"partition: {n} character(s) cannot be spread over {ranks} ranks (one at least each); "
                         f"use at most {n} ranks")
    ground = positions[:, [0, 2]]
    lower, extent = ground.min(axis=0), np.ptp(ground, axis=0).max()
    cells = (1 << HILBERT_BITS) - 1
    grid = np.zeros_like(ground, dtype=np.int64) if extent == 0 else \
        np.floor((ground - lower) / extent * cells).astype(np.int64)
    order = np.lexsort((np.arange(n), hilbert_index(grid[:, 0], grid[:, 1])))
    cuts = _balanced_cuts(tets[order], int(ranks))
    return [np.sort(order[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]


def _balanced_cuts(weights: np.ndarray, parts: int) -> list[int]:
    """Cut points 0 = c0 < c1 < ... < c_parts = len(weights), every part non-empty, the largest part's weight
    as small as a greedy fill allows (binary search on the bound)."""
    def greedy(bound: int) -> list[int]:
        cuts, total = [0], 0
        for i, w in enumerate(weights):
            if i > cuts[-1] and total + w > bound:
                cuts.append(i)
                total = 0
            total += int(w)
        return cuts + [len(weights)]

    low, high = int(weights.max()), int(weights.sum())
    while low < high:
        middle = (low + high) // 2
        if len(greedy(middle)) - 1 <= parts:
            high = middle
        else:
            low = middle + 1
    cuts = greedy(low)
    while len(cuts) - 1 < parts:  # fewer parts than ranks: halve the heaviest part that has two characters
        loads = [int(weights[a:b].sum()) if b - a > 1 else -1 for a, b in zip(cuts[:-1], cuts[1:])]
        k = int(np.argmax(loads))
        a, b = cuts[k], cuts[k + 1]
        running = np.cumsum(weights[a:b])
        cuts.insert(k + 1, a + 1 + int(np.argmin(np.abs(running[:-1] - running[-1] / 2))))
    return cuts
