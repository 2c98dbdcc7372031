"""Kinematic colliders with keyed transforms and Coulomb friction: plane, sphere, box, capsule, triangle mesh.

Every collider is a shape in its local frame, posed by a :class:`~collision.transform.KeyedTransform` (none:
the local frame is the world frame). The solver knows no time, so the caller tells each collider where the
substep starts, ``collider.set_time(t)``, before ``solver.step(..., dt, colliders=[...])``
(:func:`collision.advance` does this). ``detect`` then poses the shape at t + dt, the end of the substep, so the
push-out puts vertices outside the surface where it will be, and takes the surface velocity of the keyed
motion at t + dt/2 (exact for the piecewise-constant velocity of linear/slerp keys inside a segment).

Hosted math is pure numpy (:mod:`collision.shapes`): ``signed_distance`` is the float64 oracle; ``query`` runs
the detection kernel's own distance function (:mod:`collision.collider_kernels`) on points.
"""

from __future__ import annotations

import numpy as np

from . import shapes
from .transform import KeyedTransform


def _finite_vector(value, label: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64).reshape(-1)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise ValueError(f"{label}: expected 3 finite numbers, got {np.asarray(value).tolist()}")
    return array


def _positive(value, label: str) -> float:
    if not (np.isfinite(value) and value > 0.0):
        raise ValueError(f"{label}: expected a finite number > 0 [m], got {value!r}")
    return float(value)


class Collider:
    """Base of the kinematic colliders: transform, friction, thickness and the substep time.

    transform: :class:`KeyedTransform` or None (static, local = world). friction: Coulomb coefficient mu >= 0
    (static and kinetic). thickness: contact offset [m] >= 0 at which vertices rest outside the surface.
    """

    shape_id = -1

    def __init__(self, *, transform: KeyedTransform | None = None, friction: float = 0.5,
                 thickness: float = 0.0):
        name = type(self).__name__
        if transform is not None and not isinstance(transform, KeyedTransform):
            raise TypeError(f"{name}.transform: expected a collision.KeyedTransform or None, "
                            f"got {type(transform).__name__}")
        if not (np.isfinite(friction) and friction >= 0.0):
            raise ValueError(f"{name}.friction: expected a finite coefficient >= 0, got {friction!r}")
        if not (np.isfinite(thickness) and thickness >= 0.0):
            raise ValueError(f"{name}.thickness: expected a finite distance >= 0 [m], got {thickness!r}")
        self.transform = transform
        self.friction = float(friction)
        self.thickness = float(thickness)
        #: Start time [s] of the current substep (set by the caller through :meth:`set_time`).
        self.time = 0.0
        #: Vertices found in contact in the last substep (by :meth:`detect` and its second look).
        self.contact_count = 0
        self._detect_parameters = None

    def set_time(self, t: float) -> None:
        """Tell the collider that the next substep starts at time t [s]."""
        if not np.isfinite(t):
            raise ValueError(f"{type(self).__name__}.set_time: expected a finite time [s], got {t!r}")
        self.time = float(t)
        self._detect_parameters = None

    # -- pose and motion ---------------------------------------------------------------------------------

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R, c): local-to-world rotation (3, 3) and origin [m] (3,) at time t [s]."""
        if self.transform is None:
            return np.eye(3), np.zeros(3)
        return self.transform.pose(t)

    def motion(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(v, omega): origin velocity [m/s] and angular velocity [rad/s] at time t [s]."""
        if self.transform is None:
            return np.zeros(3), np.zeros(3)
        return self.transform.velocity(t)

    def _parameters(self, t_pose: float, t_motion: float) -> np.ndarray:
        from . import collider_kernels as kk

        prm = np.zeros(kk.PARAMETER_COUNT)
        R, c = self.pose(t_pose)
        v, omega = self.motion(t_motion)
        prm[0:9], prm[9:12], prm[12:15], prm[15:18] = R.reshape(-1), c, v, omega
        prm[18:24] = self._shape_parameters()
        prm[24], prm[25] = self.friction, self.thickness
        return prm

    def _shape_parameters(self) -> np.ndarray:
        raise NotImplementedError

    def _local_sdf(self, local_points: np.ndarray):
        raise NotImplementedError

    # -- the solver hook -----------------------------------------------------------------------------------

    def detect(self, model, constraints, x, w, dt: float, *, again: bool = False) -> int:
        """Mark free vertices at ``x`` [m] whose predicted positions x + dt w [m/s] reach the collider posed at
        ``self.time + dt`` as contacts (fem.solver.VertexConstraints); returns how many this call marked.

        again: a second look in the same substep (the solver's, on the solved velocities, after a first on
        the explicit kick): reuses the first call's pose and adds to ``contact_count`` instead of replacing it.
        """
        from fem import backend

        from . import collider_kernels as kk

        if not again or self._detect_parameters is None:
            # In the kernel precision, so float32 runs do not narrow float64 parameters inside the kernel.
            self._detect_parameters = backend.to_real(self._parameters(self.time + dt, self.time + 0.5 * dt))
            self.contact_count = 0
        marked = int(self._detect(kk, model, constraints, x, w, float(dt), self._detect_parameters))
        self.contact_count += marked
        return marked

    def _detect(self, kk, model, constraints, x, w, dt, prm) -> int:
        return kk.analytic_detect(model, constraints, x, w, dt, self.shape_id, prm)

    # -- queries -------------------------------------------------------------------------------------------

    def signed_distance(self, points, t: float | None = None) -> np.ndarray:
        """Signed distance [m] of world points (N, 3) at time t (default ``self.time``), float64 numpy."""
        return self.closest(points, t)[0]

    def closest(self, points, t: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(phi (N,), outward normal (N, 3), surface velocity (N, 3) [m/s]) at world points, float64 numpy.
        """
        t = self.time if t is None else float(t)
        points = np.asarray(points, np.float64).reshape(-1, 3)
        R, c = self.pose(t)
        phi, normal_local = self._local_sdf((points - c) @ R)
        normal = normal_local @ R.T
        v, omega = self.motion(t)
        surface = points - phi[:, None] * normal
        return phi, normal, v + np.cross(omega, surface - c)

    def query(self, points, t: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Like :meth:`closest`, evaluated by the detection kernels' distance functions (kernel precision)."""
        from . import collider_kernels as kk

        t = self.time if t is None else float(t)
        points = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
        out = np.zeros((len(points), 7))
        self._query(kk, self._parameters(t, t), points, out)
        return out[:, 0], out[:, 1:4], out[:, 4:7]

    def _query(self, kk, prm, points, out) -> None:
        kk.analytic_query(self.shape_id, prm, points, out)


class ColliderPlane(Collider):
    """Infinite plane through ``point`` [m] with outward unit ``normal`` (local frame); bodies stay on the
    normal's side. A transform tilts or moves it (a deck)."""

    shape_id = 0

    def __init__(self, *, point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), **kwargs):
        super().__init__(**kwargs)
        self.point = _finite_vector(point, "ColliderPlane.point")
        normal = np.asarray(normal, dtype=np.float64).reshape(-1)
        length = float(np.linalg.norm(normal)) if normal.shape == (3,) else 0.0
        if not (np.isfinite(length) and length > 0.0):
            raise ValueError(f"ColliderPlane.normal: expected a non-zero finite 3-vector, got {normal.tolist()}")
        self.normal = normal / length

    def _shape_parameters(self):
        return np.concatenate([self.point, self.normal])

    def _local_sdf(self, p):
        return shapes.plane_sdf(p, self.point, self.normal)


class ColliderSphere(Collider):
    """Sphere of ``radius`` [m] about the local origin."""

    shape_id = 1

    def __init__(self, *, radius: float, **kwargs):
        super().__init__(**kwargs)
        self.radius = _positive(radius, "ColliderSphere.radius")

    def _shape_parameters(self):
        return np.array([self.radius, 0, 0, 0, 0, 0], np.float64)

    def _local_sdf(self, p):
        return shapes.sphere_sdf(p, self.radius)


class ColliderBox(Collider):
    """Box [-half_extents, half_extents] [m] about the local origin."""

    shape_id = 2

    def __init__(self, *, half_extents, **kwargs):
        super().__init__(**kwargs)
        h = _finite_vector(half_extents, "ColliderBox.half_extents")
        if (h <= 0).any():
            raise ValueError(f"ColliderBox.half_extents: expected 3 numbers > 0 [m], got {h.tolist()}")
        self.half_extents = h

    def _shape_parameters(self):
        return np.concatenate([self.half_extents, np.zeros(3)])

    def _local_sdf(self, p):
        return shapes.box_sdf(p, self.half_extents)


class ColliderCapsule(Collider):
    """Capsule of ``radius`` [m] around the local y segment from -half_length to +half_length [m]."""

    shape_id = 3

    def __init__(self, *, radius: float, half_length: float, **kwargs):
        super().__init__(**kwargs)
        self.radius = _positive(radius, "ColliderCapsule.radius")
        if not (np.isfinite(half_length) and half_length >= 0.0):
            raise ValueError(f"ColliderCapsule.half_length: expected a finite number >= 0 [m], "
                             f"got {half_length!r}")
        self.half_length = float(half_length)

    def _shape_parameters(self):
        return np.array([self.radius, self.half_length, 0, 0, 0, 0], np.float64)

    def _local_sdf(self, p):
        return shapes.capsule_sdf(p, self.radius, self.half_length)


class ColliderMesh(Collider):
    """Closed triangle mesh (a prop): ``vertices`` [m] (V, 3) in the local frame, ``faces`` (F, 3) wound
    outward. Inside/outside by the generalized winding number (robust to small holes; see
    :mod:`collision.shapes`). Detection is brute force over the faces for vertices inside the mesh's
    bounding box, O(F) per such vertex: meant for props of up to a few thousand triangles.
    """

    shape_id = 4

    def __init__(self, *, vertices, faces, **kwargs):
        super().__init__(**kwargs)
        vertices = np.asarray(vertices, np.float64)
        faces = np.asarray(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.isfinite(vertices).all():
            raise ValueError(f"ColliderMesh.vertices: expected finite shape (V, 3), got {vertices.shape}")
        if (faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0
                or not np.issubdtype(faces.dtype, np.integer) or faces.min() < 0
                or faces.max() >= len(vertices)):
            raise ValueError(f"ColliderMesh.faces: expected (F, 3) indices into {len(vertices)} vertices")
        self.vertices = vertices
        self.faces = faces.astype(np.int64)
        self._triangles = None

    def _shape_parameters(self):
        return np.zeros(6)

    def _local_sdf(self, p):
        return shapes.mesh_sdf(p, self.vertices, self.faces)

    def _field(self):
        import taichi as ti
        from fem import backend

        if self._triangles is None:
            self._triangles = ti.Vector.field(3, float, (len(self.faces), 3))
            self._triangles.from_numpy(backend.to_real(self.vertices[self.faces]))
        return self._triangles

    def _parameters(self, t_pose, t_motion):
        prm = super()._parameters(t_pose, t_motion)
        pad = self.thickness + 1e-9 * float(np.ptp(self.vertices, axis=0).max())
        prm[26:29] = self.vertices.min(axis=0) - pad
        prm[29:32] = self.vertices.max(axis=0) + pad
        return prm

    def _detect(self, kk, model, constraints, x, w, dt, prm) -> int:
        return kk.mesh_detect(model, constraints, x, w, dt, self._field(), prm)

    def _query(self, kk, prm, points, out) -> None:
        kk.mesh_query(self._field(), prm, points, out)
