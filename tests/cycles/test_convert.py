"""Conversions on load: z-up to y-up, units, and the repair of inside-out surfaces."""

import warnings

import numpy as np
import pytest
import trimesh

from cycles import Cycle, Z_UP_TO_Y_UP, read_cycle, signed_volume, vertex_areas, write_cycle
from cycles.surface import is_closed, is_inside_out

from .shapes import deformed_box, icosphere


def box_cycle(*, faces=None) -> Cycle:
    vertices, box_faces = deformed_box()
    frames = vertices[None] + np.linspace(0.0, 0.1, 4)[:, None, None] * np.array([0.3, 0.2, -0.1])
    return Cycle(vertices, box_faces if faces is None else faces, frames.astype(np.float32), fps=24, name="box",
                 root_translation=np.arange(12.0).reshape(4, 3), root_yaw=np.array([0.0, 0.1, 0.2, 0.3]))


def read_quietly(path, **options) -> Cycle:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return read_cycle(path, **options)


def test_z_up_matrix_is_a_proper_rotation_taking_z_to_y():
    np.testing.assert_array_equal(Z_UP_TO_Y_UP @ Z_UP_TO_Y_UP.T, np.eye(3))
    assert np.linalg.det(Z_UP_TO_Y_UP) == 1.0
    np.testing.assert_array_equal(Z_UP_TO_Y_UP @ [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(Z_UP_TO_Y_UP @ [1.0, 0.0, 0.0], [1.0, 0.0, 0.0])


def test_z_up_input_is_rotated_to_y_up(tmp_path):
    cycle = box_cycle()
    write_cycle(tmp_path / "box.npz", cycle)
    converted = read_quietly(tmp_path / "box.npz", up_axis="z")
    x, y, z = cycle.rest_vertices.T
    np.testing.assert_array_equal(converted.rest_vertices, np.stack([x, z, -y], axis=1))
    np.testing.assert_array_equal(converted.rest_vertices, cycle.rest_vertices @ Z_UP_TO_Y_UP.T)
    np.testing.assert_array_equal(converted.frames, (cycle.frames.astype(np.float64) @ Z_UP_TO_Y_UP.T))
    np.testing.assert_array_equal(converted.root_translation, cycle.root_translation @ Z_UP_TO_Y_UP.T)
    np.testing.assert_array_equal(converted.root_yaw, cycle.root_yaw)
    np.testing.assert_array_equal(converted.faces, cycle.faces)
    # A proper rotation keeps the orientation: the volume is unchanged, so nothing gets flipped.
    assert signed_volume(converted.rest_vertices, converted.faces) == pytest.approx(
        signed_volume(cycle.rest_vertices, cycle.faces), rel=1e-12)


def test_z_up_standing_figure_ends_up_standing_on_y(tmp_path):
    vertices, faces = deformed_box()
    lying = vertices[:, [0, 2, 1]] * np.array([1.0, -1.0, 1.0])  # height along +z: the z-up version
    frames = np.repeat(lying[None], 2, axis=0).astype(np.float32)
    write_cycle(tmp_path / "z.h5", Cycle(lying, faces, frames, fps=24))
    standing = read_quietly(tmp_path / "z.h5", up_axis="z")
    extents = np.ptp(standing.rest_vertices, axis=0)
    assert np.argmax(extents) == 1 and extents[1] == pytest.approx(np.ptp(vertices[:, 1]))


def test_scale_multiplies_positions_and_translation_only(tmp_path):
    cycle = box_cycle()
    write_cycle(tmp_path / "box.h5", cycle)
    scaled = read_quietly(tmp_path / "box.h5", scale=0.01)
    np.testing.assert_array_equal(scaled.rest_vertices, cycle.rest_vertices * 0.01)
    np.testing.assert_array_equal(scaled.frames, (cycle.frames.astype(np.float64) * 0.01).astype(np.float32))
    np.testing.assert_array_equal(scaled.root_translation, cycle.root_translation * 0.01)
    np.testing.assert_array_equal(scaled.root_yaw, cycle.root_yaw)
    assert scaled.fps == cycle.fps


@pytest.mark.parametrize("options, message", [
    ({"up_axis": "x"}, "up_axis must be one of y, z, got 'x'"),
    ({"scale": 0.0}, r"scale must be finite and > 0 \(metres per file unit\), got 0.0"),
    ({"scale": float("nan")}, "scale must be finite and > 0"),
    ({"scale": "cm"}, "scale must be a number"),
])
def test_conversion_option_errors(tmp_path, options, message):
    write_cycle(tmp_path / "box.npz", box_cycle())
    with pytest.raises(ValueError, match=message):
        read_cycle(tmp_path / "box.npz", **options)


def test_inside_out_closed_surface_is_flipped_with_a_warning(tmp_path):
    cycle = box_cycle()
    inside_out = cycle.replace(faces=cycle.faces[:, ::-1])
    assert signed_volume(inside_out.rest_vertices, inside_out.faces) < 0.0
    write_cycle(tmp_path / "inside_out.npz", inside_out)
    with pytest.warns(UserWarning, match=r"inside_out\.npz: the rest surface is inside out"):
        repaired = read_cycle(tmp_path / "inside_out.npz")
    # The independent oracle: trimesh's volume of the repaired surface is positive and equals the original's.
    mesh = trimesh.Trimesh(repaired.rest_vertices, repaired.faces, process=False)
    original = trimesh.Trimesh(cycle.rest_vertices, cycle.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0.0
    assert mesh.volume == pytest.approx(original.volume, rel=1e-12)
    np.testing.assert_array_equal(repaired.frames, cycle.frames)


def test_outward_surface_is_untouched(tmp_path):
    cycle = box_cycle()
    write_cycle(tmp_path / "box.npz", cycle)
    np.testing.assert_array_equal(read_quietly(tmp_path / "box.npz").faces, cycle.faces)


def test_open_surface_is_flipped_only_when_clearly_inside_out():
    vertices, faces = icosphere(subdivisions=2)
    # A sphere with a cap cut off (a hole), still mostly enclosing: its orientation is clear.
    centres = vertices[faces].mean(axis=1)
    open_faces = faces[centres[:, 1] < 0.35]
    assert not is_closed(open_faces)
    assert not is_inside_out(vertices, open_faces)
    assert is_inside_out(vertices, open_faces[:, ::-1])
    # A flat sheet encloses nothing, and a gently bent one too little to tell: never flipped either way.
    sheet = trimesh.creation.box(extents=(1, 1, 1)).subdivide().subdivide()
    top = sheet.faces[sheet.face_normals[:, 1] > 0.5]
    bent = np.asarray(sheet.vertices) + np.array([0.0, 1.0, 0.0]) * 0.05 * sheet.vertices[:, [0]] ** 2
    for sheet_vertices in (sheet.vertices, bent):
        assert not is_inside_out(sheet_vertices, top) and not is_inside_out(sheet_vertices, top[:, ::-1])
    # A deep bowl has a clear inside: its normals must point away from the hollow.
    bowl = faces[centres[:, 1] < -0.1]
    assert is_inside_out(vertices, bowl[:, ::-1]) and not is_inside_out(vertices, bowl)


def test_is_closed_and_vertex_areas_against_trimesh():
    vertices, faces = deformed_box()
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert is_closed(faces) and mesh.is_watertight
    assert not is_closed(faces[1:])
    flipped_one = faces.copy()
    flipped_one[0] = flipped_one[0, ::-1]
    assert not is_closed(flipped_one)
    areas = vertex_areas(vertices, faces)
    assert areas.sum() == pytest.approx(mesh.area, rel=1e-12)
    expected = np.zeros(len(vertices))
    for face, area in zip(faces, mesh.area_faces):
        expected[face] += area / 3.0
    np.testing.assert_allclose(areas, expected, rtol=1e-12)
    assert signed_volume(vertices, faces) == pytest.approx(mesh.volume, rel=1e-12)
