"""P1 Laplacian and harmonic extension, against closed forms, scikit-fem and the affine patch test."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import skfem
from scipy.sparse.linalg import spsolve
from skfem.models.poisson import laplace

from fem.generators import box_tet_mesh
from fem.laplace import DEFAULT_PENALTY_RATIO, HarmonicExtension, default_penalty_weight, p1_laplacian
from fem.mesh import TetMesh


def jittered_box(cells=(5, 4, 6), size=(1.0, 0.8, 1.2), seed=0) -> TetMesh:
    """Kuhn box with its interior vertices moved by up to 0.2 cell widths per axis, so no symmetry helps."""
    box = box_tet_mesh(cells, size)
    vertices = box.vertices.copy()
    interior = np.setdiff1d(np.arange(box.vertex_count), box.boundary_vertices)
    step = np.asarray(size) / np.asarray(cells)
    vertices[interior] += np.random.default_rng(seed).uniform(-0.2, 0.2, (len(interior), 3)) * step
    return TetMesh(vertices, box.tets, name="jittered box")


def skfem_laplacian(mesh: TetMesh) -> sp.csr_matrix:
    points = np.ascontiguousarray(mesh.vertices.T)
    skfem_mesh = skfem.MeshTet(points, np.ascontiguousarray(mesh.tets.T.astype(np.int64)))
    assert np.array_equal(skfem_mesh.p, points), "scikit-fem renumbered the vertices"
    return skfem.asm(laplace, skfem.Basis(skfem_mesh, skfem.ElementTetP1())).tocsr()


def barycentric(corners: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Weights lam (4,) with sum(lam) = 1 and lam @ corners = point, from the 4 x 4 system."""
    system = np.vstack([corners.T, np.ones(4)])
    return np.linalg.solve(system, np.append(point, 1.0))


def nonlinear_field(points: np.ndarray) -> np.ndarray:
    x, y, z = points.T
    return np.stack([np.sin(3 * x) * y, np.exp(z) * x * x, np.cos(2 * y + z)], axis=1)


def random_affine(seed: int):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((3, 3)), rng.standard_normal(3)


def relative_error(actual, expected) -> float:
    return float(np.abs(actual - expected).max() / np.abs(expected).max())


def embedded_points(mesh: TetMesh, count: int, seed: int):
    """Random points inside tets that touch the boundary: (surface_tets, weights, points [m])."""
    rng = np.random.default_rng(seed)
    candidates = np.flatnonzero(np.isin(mesh.tets, mesh.boundary_vertices).any(axis=1))
    surface_tets = rng.choice(candidates, count)
    corners = mesh.vertices[mesh.tets[surface_tets]]
    points = np.einsum("sc,scd->sd", rng.dirichlet(np.ones(4), count), corners)
    weights = np.array([barycentric(c, p) for c, p in zip(corners, points)])
    return surface_tets, weights, points


def points_at_boundary_vertices(mesh: TetMesh):
    """One surface point on each boundary vertex, as weight 1 on that corner of some incident tet."""
    boundary = mesh.boundary_vertices
    hits = np.argwhere(mesh.tets[:, :, None] == boundary[None, None, :])  # rows (i_tet, corner, i_boundary)
    hits = hits[np.unique(hits[:, 2], return_index=True)[1]]
    weights = np.zeros((len(boundary), 4))
    weights[hits[:, 2], hits[:, 1]] = 1.0
    surface_tets = np.empty(len(boundary), dtype=np.int64)
    surface_tets[hits[:, 2]] = hits[:, 0]
    return surface_tets, weights


# ---------------------------------------------------------------------------------------------------- Laplacian

def test_laplacian_of_unit_corner_tet_is_closed_form():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    # grad phi_0 = (-1, -1, -1), grad phi_i = e_i, V = 1/6.
    expected = np.array([[3, -1, -1, -1], [-1, 1, 0, 0], [-1, 0, 1, 0], [-1, 0, 0, 1]]) / 6.0
    np.testing.assert_allclose(p1_laplacian(vertices, [[0, 1, 2, 3]]).toarray(), expected, rtol=0, atol=1e-16)


def test_laplacian_of_general_tet_matches_cotangent_formula():
    # L_ij = -(1/6) l_kl cot(theta_kl): l_kl and theta_kl the length and dihedral angle of the edge opposite ij.
    vertices = np.array([[0.1, -0.2, 0.0], [1.3, 0.1, 0.2], [0.2, 0.9, -0.1], [0.4, 0.3, 1.1]])
    laplacian = p1_laplacian(vertices, [[0, 1, 2, 3]]).toarray()
    centroid = vertices.mean(axis=0)

    def outward_normal(face):
        a, b, c = vertices[list(face)]
        normal = np.cross(b - a, c - a)
        normal *= np.sign(np.dot(normal, a - centroid))
        return normal / np.linalg.norm(normal)

    expected = np.zeros((4, 4))
    for i in range(4):
        for j in range(i + 1, 4):
            k, l = [v for v in range(4) if v not in (i, j)]
            cos_theta = -np.dot(outward_normal((j, k, l)), outward_normal((i, k, l)))
            cot_theta = cos_theta / np.sqrt(1.0 - cos_theta ** 2)
            expected[i, j] = expected[j, i] = -np.linalg.norm(vertices[k] - vertices[l]) * cot_theta / 6.0
    expected[np.diag_indices(4)] = -expected.sum(axis=1)
    np.testing.assert_allclose(laplacian, expected, rtol=1e-13, atol=1e-15)


def test_laplacian_matches_scikit_fem_and_is_symmetric_psd_with_zero_row_sums():
    mesh = jittered_box((3, 3, 2))
    laplacian = p1_laplacian(mesh.vertices, mesh.tets)
    reference = skfem_laplacian(mesh)
    assert abs(reference).max() > 0.0
    assert abs(laplacian - reference).max() <= 1e-12 * abs(reference).max()
    dense = laplacian.toarray()
    np.testing.assert_array_equal(dense, dense.T)
    assert np.abs(dense.sum(axis=1)).max() <= 1e-15 * np.abs(dense).max()
    eigenvalues = np.linalg.eigvalsh(dense)
    assert eigenvalues[0] >= -1e-13 * eigenvalues[-1]
    assert eigenvalues[1] > 1e-6 * eigenvalues[-1]  # one connected part: only the constants are in the null space


def test_laplacian_ignores_tet_orientation():
    mesh = jittered_box((2, 2, 2))
    flipped = mesh.tets[:, [0, 1, 3, 2]]
    difference = p1_laplacian(mesh.vertices, flipped) - p1_laplacian(mesh.vertices, mesh.tets)
    assert abs(difference).max() <= 1e-15


# ---------------------------------------------------------------------------------------------------- conforming

def test_conforming_reproduces_affine_fields_and_holds_the_boundary():
    mesh = jittered_box()
    extension = HarmonicExtension.conforming(mesh)
    boundary = mesh.boundary_vertices
    assert 0 < len(boundary) < mesh.vertex_count
    matrix, offset = random_affine(1)
    expected = mesh.vertices @ matrix.T + offset
    result = extension.extend(expected[boundary])
    assert relative_error(result, expected) <= 1e-12
    np.testing.assert_array_equal(result[boundary], expected[boundary])


def test_conforming_is_discrete_harmonic_and_matches_scikit_fem_dirichlet_solve():
    mesh = jittered_box()
    extension = HarmonicExtension.conforming(mesh)
    boundary = mesh.boundary_vertices
    interior = np.setdiff1d(np.arange(mesh.vertex_count), boundary)
    values = nonlinear_field(mesh.vertices[boundary])
    result = extension.extend(values)
    np.testing.assert_array_equal(result[boundary], values)
    laplacian = skfem_laplacian(mesh)
    residual = laplacian @ result
    # The field is not affine, so the boundary rows carry flux: the interior zeros are not trivially zero.
    assert np.abs(residual[boundary]).max() > 1e-3 * abs(laplacian).max() * np.abs(values).max()
    assert np.abs(residual[interior]).max() <= 1e-10 * abs(laplacian).max() * np.abs(values).max()
    reference = np.zeros_like(result)
    for axis in range(3):
        field = np.zeros(mesh.vertex_count)
        field[boundary] = values[:, axis]
        reference[:, axis] = skfem.solve(*skfem.condense(laplacian, np.zeros(mesh.vertex_count), x=field,
                                                         D=boundary))
    assert relative_error(result, reference) <= 1e-10


def test_conforming_with_given_surface_vertices_in_their_order():
    mesh = jittered_box((3, 3, 3))
    interior = np.setdiff1d(np.arange(mesh.vertex_count), mesh.boundary_vertices)
    surface = np.random.default_rng(2).permutation(np.concatenate([mesh.boundary_vertices, interior[:3]]))
    matrix, offset = random_affine(3)
    expected = mesh.vertices @ matrix.T + offset
    result = HarmonicExtension.conforming(mesh, surface).extend(expected[surface])
    assert relative_error(result, expected) <= 1e-12
    np.testing.assert_array_equal(result[surface], expected[surface])


def test_conforming_with_every_vertex_on_the_surface_returns_the_input():
    mesh = TetMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float), [[0, 1, 2, 3]])
    values = np.random.default_rng(4).standard_normal((4, 3))
    np.testing.assert_array_equal(HarmonicExtension.conforming(mesh).extend(values), values)
    order = [2, 0, 3, 1]
    result = HarmonicExtension.conforming(mesh, order).extend(values)
    np.testing.assert_array_equal(result[order], values)


# ---------------------------------------------------------------------------------------------------- embedded

def test_embedded_reproduces_affine_and_rigid_motion():
    mesh = jittered_box()
    surface_tets, weights, points = embedded_points(mesh, 150, seed=5)
    extension = HarmonicExtension.embedded(mesh, surface_tets, weights)
    matrix, offset = random_affine(6)
    result = extension.extend(points @ matrix.T + offset)
    assert relative_error(result, mesh.vertices @ matrix.T + offset) <= 1e-12
    angle = 2.0  # a large rotation about a tilted axis, plus a translation: displacement = (R - I) X + t
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rotation = np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross
    translation = np.array([0.3, -1.0, 2.0])
    expected = mesh.vertices @ (rotation - np.eye(3)).T + translation
    result = extension.extend(points @ (rotation - np.eye(3)).T + translation)
    assert relative_error(result, expected) <= 1e-12


def test_embedded_solves_the_documented_penalty_system():
    # Independent re-derivation: scikit-fem's L, numpy's least-squares affine fit, scipy's sparse LU.
    mesh = jittered_box((3, 3, 3))
    surface_tets, weights, points = embedded_points(mesh, 60, seed=7)
    extension = HarmonicExtension.embedded(mesh, surface_tets, weights, weight=3.0)
    displacements = nonlinear_field(points)
    rows = np.repeat(np.arange(len(points)), 4)
    embedding = sp.csr_matrix((weights.ravel(), (rows, mesh.tets[surface_tets].ravel())),
                              shape=(len(points), mesh.vertex_count))
    fit = np.linalg.lstsq(np.hstack([points, np.ones((len(points), 1))]), displacements, rcond=None)[0]
    affine = np.hstack([mesh.vertices, np.ones((mesh.vertex_count, 1))]) @ fit
    laplacian = skfem_laplacian(mesh)
    system = (laplacian + 3.0 * embedding.T @ embedding).tocsc()
    reference = spsolve(system, 3.0 * embedding.T @ displacements + laplacian @ affine)
    assert relative_error(extension.extend(displacements), reference) <= 1e-10


def test_embedded_approaches_conforming_as_the_weight_grows():
    mesh = jittered_box()
    surface_tets, weights = points_at_boundary_vertices(mesh)
    values = nonlinear_field(mesh.vertices[mesh.boundary_vertices])
    conforming = HarmonicExtension.conforming(mesh).extend(values)
    default = HarmonicExtension.embedded(mesh, surface_tets, weights)
    # L's scale at the surface: the default weight without its ratio.
    scale = default_penalty_weight(p1_laplacian(mesh.vertices, mesh.tets), default.surface_matrix)
    scale /= DEFAULT_PENALTY_RATIO
    gaps = []
    for ratio in (1e2, 1e4, 1e6):
        extension = HarmonicExtension.embedded(mesh, surface_tets, weights, weight=ratio * scale)
        gaps.append(relative_error(extension.extend(values), conforming))
    assert gaps[0] > 1e-4, gaps  # the weakest penalty is visibly soft, so the decrease below means something
    for weaker, stronger in zip(gaps, gaps[1:]):
        assert 50.0 < weaker / stronger < 200.0, gaps  # ~1 / w: each 100x in w takes ~100x off the gap
    assert default.weight == pytest.approx(DEFAULT_PENALTY_RATIO * scale, rel=1e-14)
    assert relative_error(default.extend(values), conforming) <= 1e-3


# ---------------------------------------------------------------------------------------------------- batching, rest

@pytest.mark.parametrize("kind", ["conforming", "embedded"])
def test_batch_equals_separate_calls_and_rest_maps_to_zero(kind):
    mesh = jittered_box((3, 4, 3))
    if kind == "conforming":
        extension = HarmonicExtension.conforming(mesh)
    else:
        surface_tets, weights, _ = embedded_points(mesh, 80, seed=8)
        extension = HarmonicExtension.embedded(mesh, surface_tets, weights)
    batch = np.random.default_rng(9).standard_normal((5, extension.surface_count, 3))
    together = extension.extend(batch)
    assert together.shape == (5, mesh.vertex_count, 3)
    for i, displacements in enumerate(batch):
        alone = extension.extend(displacements)
        assert alone.shape == (mesh.vertex_count, 3)
        assert np.abs(together[i] - alone).max() <= 1e-14 * np.abs(alone).max(), f"instance {i}"
    np.testing.assert_array_equal(extension.extend(np.zeros((extension.surface_count, 3))), 0.0)
    np.testing.assert_array_equal(extension.extend(np.zeros((3, extension.surface_count, 3))), 0.0)
    assert extension.extend(np.zeros((0, extension.surface_count, 3))).shape == (0, mesh.vertex_count, 3)


# ---------------------------------------------------------------------------------------------------- errors

def two_boxes() -> TetMesh:
    first = box_tet_mesh((2, 2, 2), (1.0, 1.0, 1.0))
    second = box_tet_mesh((2, 2, 2), (1.0, 1.0, 1.0), origin=(3.0, 0.0, 0.0))
    return TetMesh(np.vstack([first.vertices, second.vertices]),
                   np.vstack([first.tets, second.tets + first.vertex_count]), name="two boxes")


def test_conforming_rejects_bad_surface_vertices():
    mesh = jittered_box((2, 2, 2))
    count = mesh.vertex_count
    with pytest.raises(ValueError, match=rf"surface_vertices\[1\] = {count}, expected 0 <= index < "):
        HarmonicExtension.conforming(mesh, [0, count])
    with pytest.raises(ValueError, match=r"surface_vertices\[0\] = -1"):
        HarmonicExtension.conforming(mesh, [-1, 2])
    with pytest.raises(ValueError, match="surface_vertices repeats a vertex"):
        HarmonicExtension.conforming(mesh, [0, 1, 1])
    with pytest.raises(ValueError, match="surface_vertices must be integer"):
        HarmonicExtension.conforming(mesh, [0.0, 1.0])
    with pytest.raises(ValueError, match="surface_vertices must be integer"):
        HarmonicExtension.conforming(mesh, [[0, 1]])
    with pytest.raises(ValueError, match="surface_vertices: 1 connected part"):
        HarmonicExtension.conforming(mesh, [])
    boxes = two_boxes()
    first_boundary = boxes.boundary_vertices[boxes.boundary_vertices < boxes.vertex_count // 2]
    with pytest.raises(ValueError, match="surface_vertices: 1 connected part.*no surface vertex"):
        HarmonicExtension.conforming(boxes, first_boundary)


def test_embedded_rejects_bad_surface_points():
    mesh = jittered_box((2, 2, 2))
    surface_tets, weights, _ = embedded_points(mesh, 10, seed=10)
    with pytest.raises(ValueError, match=r"surface_weights\[3\] sums to"):
        bad = weights.copy()
        bad[3, 0] += 1e-6
        HarmonicExtension.embedded(mesh, surface_tets, bad)
    with pytest.raises(ValueError, match=r"surface_weights must have shape \(10, 4\)"):
        HarmonicExtension.embedded(mesh, surface_tets, weights[:, :3])
    with pytest.raises(ValueError, match=r"surface_weights\[0\] = .* is not finite"):
        bad = weights.copy()
        bad[0, 0] = np.nan
        HarmonicExtension.embedded(mesh, surface_tets, bad)
    with pytest.raises(ValueError, match=rf"surface_tets\[2\] = {mesh.tet_count}, expected 0 <= index < "):
        bad = surface_tets.copy()
        bad[2] = mesh.tet_count
        HarmonicExtension.embedded(mesh, bad, weights)
    with pytest.raises(ValueError, match="surface_tets must have shape"):
        HarmonicExtension.embedded(mesh, surface_tets[:, None], weights)
    with pytest.raises(ValueError, match="surface_tets must hold integer"):
        HarmonicExtension.embedded(mesh, surface_tets.astype(float), weights)
    for weight in (0.0, -1.0, np.inf):
        with pytest.raises(ValueError, match="weight must be a finite number > 0"):
            HarmonicExtension.embedded(mesh, surface_tets, weights, weight=weight)
    boxes = two_boxes()
    with pytest.raises(ValueError, match="surface_tets: 1 connected part.*no surface point"):
        HarmonicExtension.embedded(boxes, [0, 1], [[0.25] * 4] * 2)


def test_extend_rejects_bad_displacements():
    mesh = jittered_box((2, 2, 2))
    extension = HarmonicExtension.conforming(mesh)
    count = extension.surface_count
    for shape in [(count + 1, 3), (count, 2), (count,), (2, count, 3, 1), (2, count - 1, 3)]:
        with pytest.raises(ValueError, match=rf"displacements must have shape \({count}, 3\) or \(k, {count}, 3\)"):
            extension.extend(np.zeros(shape))
    bad = np.zeros((2, count, 3))
    bad[1, 4, 2] = np.inf
    with pytest.raises(ValueError, match=r"displacements\[1, 4, 2\] is not finite"):
        extension.extend(bad)
    with pytest.raises(ValueError, match=r"displacements\[4, 2\] is not finite"):
        extension.extend(bad[1])


def test_laplacian_rejects_bad_tets():
    with pytest.raises(ValueError, match="tets"):
        p1_laplacian(np.zeros((4, 3)), [[0, 1, 2, 4]])
