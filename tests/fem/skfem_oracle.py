"""Independent linear-elastic references from scikit-fem on the same tet mesh as a :class:`fem.TetMesh`.

scikit-fem assembles the P1 (linear tet) stiffness of small-strain elasticity from its own quadrature and
basis functions; nothing here calls into ``fem`` except for reading the mesh arrays. Its degrees of freedom
are interleaved per vertex: ``basis.nodal_dofs`` has shape (3, vertex_count), row c holding the dof of
displacement component c at every vertex. :class:`P1Reference` hides that numbering behind
:meth:`P1Reference.to_dofs` / :meth:`P1Reference.to_nodal`, which convert to and from (vertex_count, 3).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import skfem
from scipy.sparse.linalg import eigsh
from skfem.models.elasticity import lame_parameters, linear_elasticity


class P1Reference:
    """scikit-fem P1 linear elasticity on the vertices and tets of ``mesh``.

    youngs_modulus: E [Pa]; poisson_ratio: nu. The Lame parameters come from scikit-fem's own
    ``lame_parameters`` (which returns (lambda, mu), in that order), not from ``fem.materials``.
    """

    def __init__(self, mesh, youngs_modulus: float, poisson_ratio: float):
        points = np.ascontiguousarray(np.asarray(mesh.vertices, dtype=np.float64).T)
        cells = np.ascontiguousarray(np.asarray(mesh.tets, dtype=np.int64).T)
        self.skfem_mesh = skfem.MeshTet(points, cells)
        # The dof map below is by vertex index, so scikit-fem must keep our vertex numbering.
        if not np.array_equal(self.skfem_mesh.p, points):
            raise AssertionError("scikit-fem renumbered the vertices; the nodal dof map would be wrong")
        self.basis = skfem.Basis(self.skfem_mesh, skfem.ElementVectorH1(skfem.ElementTetP1()))
        #: (vertex_count, 3): dof index of component c at vertex i.
        self.dofs = np.asarray(self.basis.nodal_dofs).T.copy()
        if self.dofs.shape != (mesh.vertex_count, 3) or self.basis.N != 3 * mesh.vertex_count:
            raise AssertionError(f"unexpected scikit-fem dof layout {self.dofs.shape}, N = {self.basis.N}")
        self.lam, self.mu = lame_parameters(youngs_modulus, poisson_ratio)
        self.stiffness = skfem.asm(linear_elasticity(self.lam, self.mu), self.basis).tocsr()

    def to_dofs(self, nodal: np.ndarray) -> np.ndarray:
        """(vertex_count, 3) -> flat scikit-fem dof vector (3 vertex_count,)."""
        flat = np.zeros(self.basis.N)
        flat[self.dofs] = nodal
        return flat

    def to_nodal(self, flat: np.ndarray) -> np.ndarray:
        """Flat scikit-fem dof vector -> (vertex_count, 3)."""
        return np.asarray(flat)[self.dofs]

    def stiffness_times(self, displacement: np.ndarray) -> np.ndarray:
        """K u as nodal vectors [N], shape (vertex_count, 3), for displacements u [m] of that shape."""
        return self.to_nodal(self.stiffness @ self.to_dofs(displacement))

    def clamped_modes(self, vertex_masses: np.ndarray, fixed_vertices: np.ndarray, count: int):
        """Lowest ``count`` modes of K phi = omega^2 M phi with a lumped (diagonal) M and clamped vertices.

        vertex_masses: [kg], shape (vertex_count,), used for all three components of each vertex.
        fixed_vertices: indices whose three dofs are removed (phi = 0 there).
        Returns (omega [rad/s], shape (count,), ascending; shapes, shape (count, vertex_count, 3),
        M-orthonormal, zero on the fixed vertices).
        """
        mass_dofs = self.to_dofs(np.repeat(np.asarray(vertex_masses, np.float64)[:, None], 3, axis=1))
        fixed = np.zeros(self.basis.N, dtype=bool)
        fixed[self.dofs[np.asarray(fixed_vertices)].ravel()] = True
        free = np.flatnonzero(~fixed)
        k_free = self.stiffness[free][:, free].tocsc()
        m_free = sp.diags(mass_dofs[free]).tocsc()
        # Shift-invert about 0 returns the eigenvalues closest to zero, i.e. the lowest modes.
        eigenvalues, vectors = eigsh(k_free, k=count, M=m_free, sigma=0.0, which="LM")
        order = np.argsort(eigenvalues)
        shapes = np.zeros((count, self.basis.N))
        shapes[:, free] = vectors[:, order].T
        return np.sqrt(eigenvalues[order]), np.stack([self.to_nodal(s) for s in shapes])
