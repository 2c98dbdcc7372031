"""A kinematic ground plane (deck, floor) with Coulomb friction."""

from __future__ import annotations

import numpy as np


class ColliderPlane:
    """Infinite plane through ``point`` [m] with outward unit ``normal``; bodies stay on the normal's side.

    friction: Coulomb coefficient mu >= 0 (static and kinetic). thickness: contact offset [m] >= 0 at
    which vertices rest above the plane. Use with :meth:`fem.solver.Solver.step` (``colliders=[plane]``).
    """

    def __init__(self, *, point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), friction: float = 0.5,
                 thickness: float = 0.0):
        point = np.asarray(point, dtype=np.float64).reshape(-1)
        normal = np.asarray(normal, dtype=np.float64).reshape(-1)
        if point.shape != (3,) or not np.isfinite(point).all():
            raise ValueError(f"ColliderPlane.point: expected 3 finite numbers, got {point.tolist()}")
        length = float(np.linalg.norm(normal)) if normal.shape == (3,) else 0.0
        if not (np.isfinite(length) and length > 0.0):
            raise ValueError(f"ColliderPlane.normal: expected a non-zero finite 3-vector, got {normal.tolist()}")
        if not (np.isfinite(friction) and friction >= 0.0):
            raise ValueError(f"ColliderPlane.friction: expected a finite coefficient >= 0, got {friction!r}")
        if not (np.isfinite(thickness) and thickness >= 0.0):
            raise ValueError(f"ColliderPlane.thickness: expected a finite distance >= 0 [m], got {thickness!r}")
        self.point = point
        self.normal = normal / length
        self.friction = float(friction)
        self.thickness = float(thickness)
        #: Vertices found in contact by the last :meth:`detect`.
        self.contact_count = 0

    def detect(self, model, constraints, x, w, dt: float) -> int:
        """Mark free vertices at ``x`` [m] whose predicted positions x + dt w reach the plane as contacts."""
        from . import plane_kernels as pk

        self.contact_count = int(pk.plane_detect(constraints, x, w, dt, *map(float, self.point),
                                                 *map(float, self.normal), self.friction, self.thickness))
        return self.contact_count

    def signed_distance(self, positions: np.ndarray) -> np.ndarray:
        """Signed distance [m] of points (N, 3) from the plane (positive on the normal's side)."""
        return (np.asarray(positions, np.float64) - self.point) @ self.normal
