"""TetMesh geometry, generators and file I/O checked against analytic values and conservation laws."""

from __future__ import annotations

import itertools
import re

import meshio
import numpy as np
import pytest

from fem.generators import bcc_tet_mesh, box_tet_mesh
from fem.mesh import (TetMesh, boundary_faces, deformation_gradients, lumped_vertex_masses, tet_min_altitudes,
                      tet_quality, tet_signed_volumes, vertex_tet_incidence)
from fem.mesh_io import read_tet_mesh, read_tet_mesh_with_data, write_tet_mesh


def regular_tet(edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Regular tet with the given edge [m], positively oriented (checked with numpy's det)."""
    vertices = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float) * edge / np.sqrt(8.0)
    tets = np.array([[0, 1, 2, 3]])
    if np.linalg.det((vertices[1:] - vertices[0]).T) < 0:
        tets = tets[:, [0, 1, 3, 2]]
    return vertices, tets


def check_closed_outward(mesh: TetMesh) -> None:
    faces = mesh.boundary_faces
    # Closed and consistently wound: each directed edge appears once and its reverse once.
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed_set = {tuple(edge) for edge in directed.tolist()}
    assert len(directed_set) == len(directed)
    assert all((b, a) in directed_set for a, b in directed_set)
    x = mesh.vertices[faces]
    area_normals = 0.5 * np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    centroids = x.mean(axis=1)
    # Divergence theorem with the field x (div = 3): volume = (1/3) * sum over faces of centroid . n A.
    enclosed = np.einsum("ij,ij->", centroids, area_normals) / 3.0
    assert enclosed == pytest.approx(mesh.total_volume, rel=1e-12)
    scale = np.abs(area_normals).sum()
    assert np.abs(area_normals.sum(axis=0)).max() <= 1e-13 * scale


def dihedral_angles_deg(corners: np.ndarray) -> np.ndarray:
    """The 6 dihedral angles [deg] of a tet given its corners, shape (4, 3)."""
    normals = []
    for i_opposite in range(4):
        a, b, c = corners[[k for k in range(4) if k != i_opposite]]
        n = np.cross(b - a, c - a)
        if np.dot(n, corners[i_opposite] - a) > 0:
            n = -n
        normals.append(n / np.linalg.norm(n))
    return np.array([180.0 - np.degrees(np.arccos(np.clip(np.dot(normals[i], normals[j]), -1.0, 1.0)))
                     for i, j in itertools.combinations(range(4), 2)])


# ---------------------------------------------------------------------------------------------- volumes


def test_box_volume_and_kuhn_tets():
    cells, size = (2, 3, 4), (0.5, 1.2, 2.0)
    mesh = box_tet_mesh(cells, size, origin=(-1.0, 2.0, 0.25))
    assert mesh.vertex_count == 3 * 4 * 5
    assert mesh.tet_count == 6 * 24
    assert mesh.reoriented_count == 0
    assert mesh.total_volume == pytest.approx(0.5 * 1.2 * 2.0, rel=1e-12)
    cell_volume = (0.5 / 2) * (1.2 / 3) * (2.0 / 4)
    np.testing.assert_allclose(mesh.rest_volumes, cell_volume / 6.0, rtol=1e-12)
    np.testing.assert_allclose(tet_signed_volumes(mesh.vertices, mesh.tets), mesh.rest_volumes, rtol=0)
    low, high = mesh.bounds
    np.testing.assert_allclose(low, [-1.0, 2.0, 0.25], rtol=0, atol=0)
    np.testing.assert_allclose(high, [-0.5, 3.2, 2.25], rtol=1e-15)
    # x fastest: vertex 1 is one step along x, vertex nx+1 one step along y.
    np.testing.assert_allclose(mesh.vertices[1] - mesh.vertices[0], [0.25, 0, 0], atol=1e-15)
    np.testing.assert_allclose(mesh.vertices[3] - mesh.vertices[0], [0, 0.4, 0], atol=1e-15)


def test_bcc_volume_and_counts():
    cells, spacing = (3, 2, 4), 0.3
    mesh = bcc_tet_mesh(cells, spacing, origin=(1.0, -2.0, 0.5))
    nx, ny, nz = cells
    interior_faces = (nx - 1) * ny * nz + nx * (ny - 1) * nz + nx * ny * (nz - 1)
    box_faces = 2 * (nx * ny + ny * nz + nx * nz)
    assert mesh.vertex_count == (nx + 1) * (ny + 1) * (nz + 1) + nx * ny * nz
    assert mesh.tet_count == 4 * interior_faces + 2 * box_faces
    assert mesh.reoriented_count == 0
    assert np.all(mesh.rest_volumes > 0)
    assert mesh.total_volume == pytest.approx(nx * ny * nz * spacing ** 3, rel=1e-12)


def test_negative_tets_are_reoriented():
    box = box_tet_mesh((2, 2, 1), (1.0, 1.0, 1.0))
    tets = box.tets.copy()
    flipped = np.arange(0, box.tet_count, 3)
    tets[flipped] = tets[flipped][:, [1, 0, 2, 3]]
    assert np.all(tet_signed_volumes(box.vertices, tets)[flipped] < 0)
    mesh = TetMesh(box.vertices, tets)
    assert mesh.reoriented_count == len(flipped)
    assert np.all(mesh.rest_volumes > 0)
    assert mesh.total_volume == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_array_equal(np.sort(mesh.tets, axis=1), np.sort(tets, axis=1))
    assert not mesh.vertices.flags.writeable and not mesh.tets.flags.writeable


# ---------------------------------------------------------------------------------------------- boundary


@pytest.mark.parametrize("make", [lambda: box_tet_mesh((3, 2, 2), (1.0, 0.7, 2.0), origin=(0.3, -1.0, 2.0)),
                                  lambda: bcc_tet_mesh((2, 3, 2), 0.4, origin=(-0.5, 0.1, 1.0))])
def test_boundary_is_closed_and_outward(make):
    check_closed_outward(make())


def test_box_boundary_counts():
    nx, ny, nz = 3, 4, 2
    mesh = box_tet_mesh((nx, ny, nz), (1.0, 1.0, 1.0))
    assert len(mesh.boundary_faces) == 2 * (2 * nx * ny + 2 * ny * nz + 2 * nx * nz)
    interior_vertex_count = (nx - 1) * (ny - 1) * (nz - 1)
    assert len(mesh.boundary_vertices) == mesh.vertex_count - interior_vertex_count
    on_box = np.any((mesh.vertices == 0.0) | (mesh.vertices == 1.0), axis=1)
    np.testing.assert_array_equal(mesh.boundary_vertices, np.flatnonzero(on_box))
    keys = np.sort(mesh.boundary_faces, axis=1)
    # Sorted lexicographically by the sorted triple (lexsort's last key is the primary one).
    np.testing.assert_array_equal(np.lexsort(keys.T[::-1]), np.arange(len(keys)))


def test_single_tet_faces_point_out():
    vertices, tets = regular_tet(1.0)
    faces = boundary_faces(tets)
    assert faces.shape == (4, 3)
    x = vertices[faces]
    normals = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    centre = vertices.mean(axis=0)
    assert np.all(np.einsum("ij,ij->i", normals, x.mean(axis=1) - centre) > 0)


def test_non_manifold_face_is_an_error():
    tets = np.array([[0, 1, 2, 3], [0, 2, 1, 4], [0, 1, 2, 5]])
    with pytest.raises(ValueError, match=r"tets: face \[0, 1, 2\] is shared by 3 tets"):
        boundary_faces(tets)


# ---------------------------------------------------------------------------------------------- masses


def test_masses_conserve_total():
    mesh = bcc_tet_mesh((2, 2, 3), 0.25)
    masses = mesh.vertex_masses(1100.0)
    assert masses.sum() == pytest.approx(1100.0 * mesh.total_volume, rel=1e-12)
    assert np.all(masses > 0)
    densities = np.linspace(500.0, 1500.0, mesh.tet_count)
    masses = lumped_vertex_masses(mesh.vertices, mesh.tets, densities)
    assert masses.sum() == pytest.approx(np.dot(densities, mesh.rest_volumes), rel=1e-12)


def test_single_tet_masses():
    vertices = np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0], [0, 0, 4]], dtype=float)  # V = 2*3*4/6 = 4 m^3
    mesh = TetMesh(vertices, [[0, 1, 2, 3]])
    np.testing.assert_allclose(mesh.vertex_masses(1000.0), [1000.0] * 4, rtol=1e-15)


def test_bad_density_names_field():
    mesh = box_tet_mesh((1, 1, 1), (1.0, 1.0, 1.0), name="arm")
    with pytest.raises(ValueError, match=r"TetMesh 'arm': density must be a scalar or have shape \(6,\)"):
        mesh.vertex_masses(np.ones(5))
    with pytest.raises(ValueError, match=r"density\[0\] is -1.0"):
        mesh.vertex_masses(-1.0)


# ---------------------------------------------------------------------------------------------- shape measures


def test_regular_tet_altitude_and_quality():
    edge = 0.37
    vertices, tets = regular_tet(edge)
    np.testing.assert_allclose(tet_min_altitudes(vertices, tets), edge * np.sqrt(2.0 / 3.0), rtol=1e-12)
    np.testing.assert_allclose(tet_quality(vertices, tets), 1.0, rtol=0, atol=1e-12)
    inverted = tets[:, [1, 0, 2, 3]]
    np.testing.assert_allclose(tet_quality(vertices, inverted), -1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tet_min_altitudes(vertices, inverted), edge * np.sqrt(2.0 / 3.0), rtol=1e-12)


def test_kuhn_tet_altitude_by_planes():
    x = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]], dtype=float)
    # Opposite faces lie in the planes x = 1, x - y = 0, y - z = 0, z = 0 (normal n, offset d: n.p = d).
    planes = [(np.array([1.0, 0, 0]), 1.0), (np.array([1.0, -1, 0]), 0.0),
              (np.array([0, 1.0, -1]), 0.0), (np.array([0, 0, 1.0]), 0.0)]
    distances = [abs(np.dot(n, x[i]) - d) / np.linalg.norm(n) for i, (n, d) in enumerate(planes)]
    assert min(distances) == pytest.approx(1.0 / np.sqrt(2.0), rel=1e-15)
    np.testing.assert_allclose(tet_min_altitudes(x, [[0, 1, 2, 3]]), min(distances), rtol=1e-12)
    # Every Kuhn tet of a cubic cell is congruent to this one.
    mesh = box_tet_mesh((2, 2, 2), (0.5, 0.5, 0.5))
    np.testing.assert_allclose(mesh.min_altitudes, 0.25 * min(distances), rtol=1e-12)


def test_flat_tet_quality_near_zero():
    x = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 1e-7]])
    quality = tet_quality(x, [[0, 1, 2, 3]])
    assert 0 < quality[0] < 1e-5
    assert tet_quality(x[[0, 1, 2, 2]], [[0, 1, 2, 3]])[0] == 0.0


# ---------------------------------------------------------------------------------------------- incidence, F


def test_incidence_lists_exactly_each_vertex_corners():
    mesh = bcc_tet_mesh((2, 1, 2), 1.0)
    offsets, entries = mesh.vertex_tet_incidence
    assert offsets.dtype == np.int32 and entries.dtype == np.int32
    assert offsets[0] == 0 and offsets[-1] == 4 * mesh.tet_count == len(entries)
    for i_vertex in range(mesh.vertex_count):
        expected = [i_tet * 4 + c for i_tet in range(mesh.tet_count) for c in range(4)
                    if mesh.tets[i_tet, c] == i_vertex]
        assert entries[offsets[i_vertex]:offsets[i_vertex + 1]].tolist() == expected
    pure = vertex_tet_incidence(mesh.tets, mesh.vertex_count)
    np.testing.assert_array_equal(pure[0], offsets)
    np.testing.assert_array_equal(pure[1], entries)


def test_affine_deformation_gives_constant_gradient():
    mesh = bcc_tet_mesh((2, 2, 2), 0.5)
    rng = np.random.default_rng(7)
    a = np.eye(3) + 0.4 * rng.standard_normal((3, 3))
    b = rng.standard_normal(3)
    positions = mesh.vertices @ a.T + b
    expected = np.broadcast_to(a, (mesh.tet_count, 3, 3))
    np.testing.assert_allclose(mesh.deformation_gradients(positions), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(deformation_gradients(mesh.vertices, mesh.tets, positions), expected,
                               rtol=0, atol=1e-12)
    identity = np.broadcast_to(np.eye(3), (mesh.tet_count, 3, 3))
    np.testing.assert_allclose(mesh.rest_edge_matrices @ mesh.rest_inverse, identity, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"positions must have shape \(35, 3\)"):
        mesh.deformation_gradients(positions[:-1])


# ---------------------------------------------------------------------------------------------- validation

_TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)


@pytest.mark.parametrize("vertices, tets, message", [
    (np.zeros((4, 2)), [[0, 1, 2, 3]], r"vertices must have shape \(vertex_count, 3\), got \(4, 2\)"),
    (np.zeros(12), [[0, 1, 2, 3]], r"vertices must have shape"),
    (_TET, [[0, 1, 2]], r"tets must have shape \(tet_count, 4\), got \(1, 3\)"),
    (_TET, [[0.0, 1.0, 2.0, 3.0]], r"tets must hold integer vertex indices"),
    (np.zeros((0, 3)), np.zeros((0, 4), dtype=int), r"mesh is empty"),
    (_TET, np.zeros((0, 4), dtype=int), r"mesh is empty"),
    (np.vstack([_TET[:2], [[np.nan, 0, 0]], _TET[3:]]), [[0, 1, 2, 3]], r"vertices\[2\] = .* is not finite"),
    (_TET, [[0, 1, 2, 3], [0, 1, 2, 7]], r"tets\[1\] has vertex index 7, expected 0 <= index < 4"),
    (_TET, [[0, 1, -1, 3]], r"tets\[0\] has vertex index -1"),
    (_TET, [[0, 1, 2, 1]], r"tets\[0\] = \[0, 1, 2, 1\] repeats a vertex"),
    (np.vstack([_TET, [[1, 1, 0]]]), [[0, 1, 2, 3], [0, 1, 2, 4]], r"tets\[1\] has zero volume.*1 degenerate"),
    (np.vstack([_TET, [[5, 5, 5]]]), [[0, 1, 2, 3]], r"1 vertices are used by no tet \(first: vertices\[4\]\)"),
])
def test_invalid_meshes_raise_naming_the_field(vertices, tets, message):
    with pytest.raises(ValueError, match="TetMesh 'arm': " + message):
        TetMesh(vertices, tets, name="arm")


def test_near_flat_but_valid_tet_is_kept():
    mesh = TetMesh(np.vstack([_TET[:3], [[0.2, 0.2, 1e-9]]]), [[0, 1, 2, 3]])
    assert mesh.rest_volumes[0] == pytest.approx(1e-9 / 6, rel=1e-6)


# ---------------------------------------------------------------------------------------------- file I/O


def _data_for(mesh: TetMesh):
    rng = np.random.default_rng(3)
    point_data = {"velocity": rng.standard_normal((mesh.vertex_count, 3))}
    cell_data = {"stiffness": rng.uniform(1e4, 1e6, mesh.tet_count),
                 "material": np.arange(mesh.tet_count) % 3}
    return point_data, cell_data


@pytest.mark.parametrize("suffix", [".vtu", ".msh"])
def test_round_trip_keeps_mesh_and_data(tmp_path, suffix):
    mesh = bcc_tet_mesh((2, 1, 1), 0.1, origin=(0.123456789, -0.1, np.pi))
    point_data, cell_data = _data_for(mesh)
    path = tmp_path / f"body{suffix}"
    write_tet_mesh(path, mesh, point_data=point_data, cell_data=cell_data)
    back, back_points, back_cells = read_tet_mesh_with_data(path)
    assert back.name == "body"
    np.testing.assert_array_equal(back.vertices, mesh.vertices)
    np.testing.assert_array_equal(back.tets, mesh.tets)
    assert back.reoriented_count == 0
    np.testing.assert_array_equal(back_points["velocity"], point_data["velocity"])
    for key, value in cell_data.items():
        np.testing.assert_array_equal(back_cells[key], value)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_medit_round_trip_and_positions(tmp_path):
    mesh = box_tet_mesh((2, 2, 1), (0.3, 0.2, 0.1), origin=(1 / 3, 0.0, 0.0))
    path = tmp_path / "box.mesh"
    write_tet_mesh(path, mesh)
    back = read_tet_mesh(path, name="again")
    assert back.name == "again"
    np.testing.assert_array_equal(back.vertices, mesh.vertices)
    np.testing.assert_array_equal(back.tets, mesh.tets)
    moved = mesh.vertices * 2.0 + 1.0
    write_tet_mesh(path, mesh, positions=moved)
    np.testing.assert_array_equal(read_tet_mesh(path).vertices, moved)


def test_reads_gmsh22(tmp_path):
    path = tmp_path / "one.msh"
    path.write_text("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n4\n"
                    "1 0 0 0\n2 2 0 0\n3 0 3 0\n4 0 0 4\n$EndNodes\n$Elements\n2\n"
                    "1 2 2 0 1 1 2 3\n2 4 2 7 1 1 2 3 4\n$EndElements\n")
    mesh, _, cell_data = read_tet_mesh_with_data(path)
    np.testing.assert_array_equal(mesh.tets, [[0, 1, 2, 3]])
    assert mesh.total_volume == pytest.approx(4.0, rel=1e-15)
    np.testing.assert_array_equal(cell_data["gmsh:physical"], [7])


def test_unreadable_missing_and_tetless_files(tmp_path):
    junk = tmp_path / "junk.msh"
    junk.write_bytes(np.random.default_rng(0).bytes(512))
    with pytest.raises(ValueError, match=re.escape(f"{junk}: cannot read tet mesh")):
        read_tet_mesh(junk)
    missing = tmp_path / "missing.vtu"
    with pytest.raises(ValueError, match=re.escape(f"{missing}: cannot read tet mesh: file not found")):
        read_tet_mesh(missing)
    surface = tmp_path / "surface.vtu"
    meshio.write(surface, meshio.Mesh(_TET, [("triangle", np.array([[0, 1, 2], [0, 1, 3]]))]))
    with pytest.raises(ValueError, match=re.escape(f"{surface}: cannot read tet mesh: no 'tetra' cells, "
                                                   f"found ['triangle']")):
        read_tet_mesh(surface)


def test_invalid_file_mesh_names_path(tmp_path):
    path = tmp_path / "flat.vtu"
    meshio.write(path, meshio.Mesh(np.vstack([_TET[:3], [[1, 1, 0]]]), [("tetra", np.array([[0, 1, 2, 3]]))]))
    with pytest.raises(ValueError, match=re.escape(f"{path}: TetMesh 'flat': tets[0] has zero volume")):
        read_tet_mesh(path)


def test_failed_write_leaves_nothing(tmp_path):
    mesh = box_tet_mesh((1, 1, 1), (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "box.unknown"))):
        write_tet_mesh(tmp_path / "box.unknown", mesh)
    with pytest.raises(ValueError, match=r"cell_data\['k'\] must have first dimension 6"):
        write_tet_mesh(tmp_path / "box.vtu", mesh, cell_data={"k": np.ones(5)})
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------- BCC quality


def test_bcc_is_conforming_with_good_angles():
    mesh = bcc_tet_mesh((3, 2, 2), 0.2)
    faces = np.sort(mesh.tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    assert set(counts.tolist()) == {1, 2}
    assert np.sum(counts == 1) == len(mesh.boundary_faces)
    check_closed_outward(mesh)
    corner_count = 4 * 3 * 3
    interior = (mesh.tets >= corner_count).sum(axis=1) == 2
    assert interior.sum() == 4 * (2 * 2 * 2 + 3 * 1 * 2 + 3 * 2 * 1)
    angles = np.array([dihedral_angles_deg(mesh.vertices[tet]) for tet in mesh.tets[interior]])
    assert angles.min() > 45.0
    np.testing.assert_allclose(np.sort(angles, axis=1), np.broadcast_to([60, 60, 60, 60, 90, 90], angles.shape),
                               atol=1e-9)
    assert mesh.quality.min() > 0.5


@pytest.mark.parametrize("call, message", [
    (lambda: box_tet_mesh((1, 0, 1), (1, 1, 1)), r"box_tet_mesh: cells must be 3 positive integers"),
    (lambda: box_tet_mesh((1, 1.5, 1), (1, 1, 1)), r"box_tet_mesh: cells must be 3 positive integers"),
    (lambda: box_tet_mesh((1, 1, 1), (1, -1, 1)), r"box_tet_mesh: size must be 3 finite numbers > 0"),
    (lambda: bcc_tet_mesh((1, 1), 1.0), r"bcc_tet_mesh: cells must be 3 positive integers"),
    (lambda: bcc_tet_mesh((1, 1, 1), 0.0), r"bcc_tet_mesh: spacing must be a finite number > 0"),
])
def test_generator_arguments_are_checked(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_implicit_sphere_volume_converges():
    from fem.generators import implicit_tet_mesh

    radius = 0.5
    errors = []
    for spacing in (0.125, 0.0625):
        mesh = implicit_tet_mesh(lambda p: np.linalg.norm(p, axis=1) < radius, (-0.6,) * 3, (0.6,) * 3, spacing)
        assert (mesh.rest_volumes > 0).all() and mesh.reoriented_count == 0
        assert np.linalg.norm(mesh.vertices, axis=1).max() < radius + spacing
        errors.append(abs(mesh.total_volume - 4.0 / 3.0 * np.pi * radius ** 3) / (4.0 / 3.0 * np.pi * radius ** 3))
    assert errors[1] < 0.03 and errors[1] < errors[0]


def test_implicit_mesh_rejects_empty_shape():
    from fem.generators import implicit_tet_mesh

    with pytest.raises(ValueError, match="no lattice tet"):
        implicit_tet_mesh(lambda p: np.zeros(len(p), bool), (0, 0, 0), (1, 1, 1), 0.25)
