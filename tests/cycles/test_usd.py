"""USD point caches (usd-core): exact round trips, stage metadata, foreign stages, mesh selection."""

import sys

import numpy as np
import pytest

from cycles import Cycle, read_cycle, signed_volume, write_cycle
from cycles.usd import fan_triangulate

from .shapes import deformed_box


@pytest.fixture
def pxr():
    return pytest.importorskip("pxr")


def walk_cycle() -> Cycle:
    vertices, faces = deformed_box()
    rng = np.random.default_rng(5)
    frames = vertices[None] + 0.02 * rng.standard_normal((4,) + vertices.shape)
    return Cycle(vertices + 1e-10 / 3, faces, frames.astype(np.float32), fps=29.97, loop=False, name="walk cycle",
                 root_translation=rng.standard_normal((4, 3)), root_yaw=np.array([0.0, 0.1, 0.25, 0.4]) / 3)


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd"])
def test_usd_round_trips_exactly(pxr, tmp_path, suffix):
    cycle = walk_cycle()
    write_cycle(tmp_path / f"walk{suffix}", cycle)
    back = read_cycle(tmp_path / f"walk{suffix}")
    for field in ("rest_vertices", "faces", "frames", "root_translation", "root_yaw"):
        np.testing.assert_array_equal(getattr(back, field), getattr(cycle, field), err_msg=field)
    assert (back.fps, back.loop, back.name) == (cycle.fps, cycle.loop, cycle.name)
    assert [path.name for path in tmp_path.iterdir()] == [f"walk{suffix}"]


def test_usd_stage_metadata(pxr, tmp_path):
    from pxr import Usd, UsdGeom

    cycle = walk_cycle()
    write_cycle(tmp_path / "walk.usda", cycle)
    stage = Usd.Stage.Open(str(tmp_path / "walk.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 29.97 and stage.GetFramesPerSecond() == 29.97
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 4.0)
    prim = stage.GetDefaultPrim()
    assert prim.GetPath() == "/walk_cycle" and prim.IsA(UsdGeom.Mesh)
    mesh = UsdGeom.Mesh(prim)
    assert mesh.GetPointsAttr().GetTimeSamples() == [1.0, 2.0, 3.0, 4.0]
    assert not mesh.GetFaceVertexIndicesAttr().GetTimeSamples()  # topology once, not per frame
    assert set(np.asarray(mesh.GetFaceVertexCountsAttr().Get())) == {3}
    extent = np.asarray(mesh.GetExtentAttr().Get(2.0))
    np.testing.assert_array_equal(extent, [cycle.frames[1].min(axis=0), cycle.frames[1].max(axis=0)])


def author_foreign_stage(path, *, up_axis="Z", meters_per_unit=0.01, orientation="rightHanded"):
    """A stage as a DCC might write it: z-up centimetres, a quad cube under a translated Xform, time codes
    101..103 at 24 per second, no rest primvar. Returns the cube's local points per frame."""
    from pxr import Gf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetTimeCodesPerSecond(24)
    root = UsdGeom.Xform.Define(stage, "/char")
    root.AddTranslateOp().Set(Gf.Vec3d(10.0, 20.0, 30.0))
    mesh = UsdGeom.Mesh.Define(stage, "/char/body")
    corners = np.array([[x, y, z] for x in (0, 50) for y in (0, 30) for z in (0, 170)], dtype=np.float32)
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    if orientation == "leftHanded":
        quads = quads[:, ::-1]
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * 6))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(quads.ravel().tolist()))
    mesh.CreateOrientationAttr(orientation)
    frames = [corners + np.float32(i) * np.array([1.0, 0.0, 2.0], dtype=np.float32) for i in range(3)]
    for i_frame, frame in enumerate(frames):
        mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(frame), 101.0 + i_frame)
    stage.GetRootLayer().Save()
    return frames


@pytest.mark.parametrize("orientation", ["rightHanded", "leftHanded"])
def test_foreign_z_up_centimetre_stage_is_converted(pxr, tmp_path, orientation):
    local = author_foreign_stage(tmp_path / "dcc.usda", orientation=orientation)
    cycle = read_cycle(tmp_path / "dcc.usda")
    world = [frame.astype(np.float64) + [10.0, 20.0, 30.0] for frame in local]
    expected = np.stack([np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1) * 0.01 for p in world])
    np.testing.assert_allclose(cycle.frames, expected, rtol=1e-6)
    np.testing.assert_allclose(cycle.rest_vertices, expected[0], rtol=1e-6)
    assert cycle.face_count == 12 and cycle.fps == 24.0 and cycle.name == "body" and cycle.loop
    assert signed_volume(cycle.rest_vertices, cycle.faces) == pytest.approx(0.5 * 0.3 * 1.7, rel=1e-6)
    assert np.ptp(cycle.rest_vertices[:, 1]) == pytest.approx(1.7, rel=1e-6)  # standing on +y


def test_explicit_options_override_the_stage_metadata(pxr, tmp_path):
    author_foreign_stage(tmp_path / "dcc.usda")
    cycle = read_cycle(tmp_path / "dcc.usda", up_axis="y", scale=1.0, fps=12)
    assert np.ptp(cycle.rest_vertices[:, 2]) == pytest.approx(170.0) and cycle.fps == 12.0


def test_mesh_selection_and_errors(pxr, tmp_path):
    from pxr import Usd, UsdGeom

    author_foreign_stage(tmp_path / "two.usda")
    stage = Usd.Stage.Open(str(tmp_path / "two.usda"))
    UsdGeom.Mesh.Define(stage, "/prop")
    stage.GetRootLayer().Save()
    with pytest.raises(ValueError, match=r"two\.usda: found 2 meshes, pass prim_path to choose one "
                                         r"\(meshes: /char/body, /prop\)"):
        read_cycle(tmp_path / "two.usda")
    assert read_cycle(tmp_path / "two.usda", prim_path="/char/body").frame_count == 3
    with pytest.raises(ValueError, match=r"prim_path /char is not a Mesh prim \(meshes: /char/body, /prop\)"):
        read_cycle(tmp_path / "two.usda", prim_path="/char")
    with pytest.raises(ValueError, match=r"two\.usda: /prop has 0 time-sampled points"):
        read_cycle(tmp_path / "two.usda", prim_path="/prop")
    with pytest.raises(FileNotFoundError, match=r"none\.usda: file not found"):
        read_cycle(tmp_path / "none.usda")
    (tmp_path / "junk.usda").write_text("not usd at all")
    with pytest.raises(ValueError, match=r"junk\.usda"):
        read_cycle(tmp_path / "junk.usda")


def test_polygons_are_fan_triangulated():
    counts = np.array([3, 4, 5])
    indices = np.array([0, 1, 2, 10, 11, 12, 13, 20, 21, 22, 23, 24])
    expected = [[0, 1, 2], [10, 11, 12], [10, 12, 13], [20, 21, 22], [20, 22, 23], [20, 23, 24]]
    np.testing.assert_array_equal(fan_triangulate(counts, indices), expected)
    with pytest.raises(ValueError, match=r"faceVertexCounts sum to 12, expected 11"):
        fan_triangulate(counts, indices[:-1])
    with pytest.raises(ValueError, match="faceVertexCounts must all be >= 3, found 2"):
        fan_triangulate(np.array([2, 3]), indices[:5])


def test_prim_path_is_only_for_usd(tmp_path):
    with pytest.raises(ValueError, match=r"walk\.npz: prim_path is only used for USD files"):
        read_cycle(tmp_path / "walk.npz", prim_path="/walk")


def test_missing_usd_core_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pxr", None)  # makes "from pxr import ..." raise ImportError
    with pytest.raises(ImportError, match=r"USD support needs the 'usd' extra: pip install 'crowdsim\[usd\]'"):
        write_cycle(tmp_path / "walk.usda", walk_cycle())
    assert not (tmp_path / "walk.usda").exists()
