"""Shot cache exports: USD (validated, reopened in a fresh process, frame by frame equal to the cache),
mesh sequences (read back with meshio), ``crowd export`` / ``crowd inspect`` and their user errors.

The caches are synthetic, written with the cache's own writer: three grid "characters" with names that are not
USD identifiers, and one collider of every kind, some keyed to move.
"""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from crowd.cli import main
from crowd.scene import parse_scene, scene_to_json
from crowd.shot_cache import ShotCacheWriter

FPS = 25.0
FRAME_START = 5
FRAME_COUNT = 6
#: Names that are not USD identifiers, and two that clash once sanitised.
NAMES = ("a b", "a_b", "1st")
#: A closed tetrahedron, wound outward, for the mesh collider.
PROP_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
COLLIDERS = [
    {"kind": "plane", "motion": {"times": [0.0, 0.2], "rotations": [[1, 0, 0, 0], [1, 0, 0, 20]]}},
    {"kind": "box", "half_extents": [0.3, 0.2, 0.1],
     "motion": {"times": [0.0], "translations": [[2.0, 0.5, 0.0]], "rotations": [[0, 1, 0, 30]]}},
    {"kind": "sphere", "radius": 0.5, "motion": {"times": [0.0, 0.2], "translations": [[0, 1, 0], [1, 1, 0]]}},
    {"kind": "capsule", "radius": 0.2, "half_length": 0.4},
    {"kind": "mesh", "file": "prop.obj"},
]
def grid_surface(n: int):
    """(rest points (n*n, 3), triangles (2 (n-1)^2, 3)) of an n x n grid in the xz plane, 1 m wide."""
    u = np.linspace(0.0, 1.0, n)
    x, z = np.meshgrid(u, u, indexing="ij")
    points = np.stack([x.ravel(), np.zeros(n * n), z.ravel()], axis=1)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return points, faces


def write_cache(folder: Path, *, frames_done: int = FRAME_COUNT, colliders=COLLIDERS, name: str = "shot.h5") -> Path:
    """A shot cache of three grid characters (5, 6, 7 points a side) wobbling above the origin, frames
    FRAME_START.. at FPS; ``frames_done`` < FRAME_COUNT leaves it incomplete."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "prop.obj").write_text(PROP_OBJ)
    scene = parse_scene({"shot": {"name": "synthetic", "fps": FPS, "frame_start": FRAME_START,
                                  "frame_end": FRAME_START + FRAME_COUNT - 1},
                         "character": [{"name": "placeholder", "asset": "builtin:round"}],
                         "collider": list(colliders)}, path=str(folder / "scene.toml"))
    rng = np.random.default_rng(7)
    characters = []
    for k, name_k in enumerate(NAMES):
        rest, faces = grid_surface(5 + k)
        characters.append({"name": name_k, "faces": faces, "rest_points": rest + [1.5 * k, 0.3, 0.0],
                           "asset": f"asset{k}", "cycle": f"cycle{k}", "mode": "crowd"})
    path = folder / name
    writer = ShotCacheWriter(path, characters=characters, fps=FPS, frame_start=FRAME_START,
                             frame_end=FRAME_START + FRAME_COUNT - 1, scene_json=scene_to_json(scene))
    for index in range(frames_done):
        rows = []
        for c in characters:
            points = c["rest_points"] + rng.normal(0.0, 0.05, c["rest_points"].shape) + [0.0, 0.1 * index, 0.0]
            rows.append((c["name"], points, points.mean(axis=0), 0.01 * index))
        writer.write_frame(index, rows)
    writer.close(complete=frames_done == FRAME_COUNT)
    return path


def cache_arrays(path) -> dict:
    """{name: (points (frames_done, V, 3) float32, faces (F, 3))} straight from the HDF5 file."""
    with h5py.File(path, "r") as f:
        done = int(f.attrs["frames_done"])
        return {name: (f["characters"][name]["points"][:done], f["characters"][name]["faces"][()])
                for name in json.loads(f.attrs["character_names"])}


#: Run in a fresh interpreter: everything a DCC would see of the exported stage, as JSON + npz.
READER = r"""
import json, sys
import numpy as np
from pxr import Usd, UsdGeom
stage = Usd.Stage.Open(sys.argv[1])
meta = {"up": str(UsdGeom.GetStageUpAxis(stage)), "mpu": UsdGeom.GetStageMetersPerUnit(stage),
        "tcps": stage.GetTimeCodesPerSecond(), "fps": stage.GetFramesPerSecond(),
        "start": stage.GetStartTimeCode(), "end": stage.GetEndTimeCode(),
        "default": str(stage.GetDefaultPrim().GetPath()), "layer": dict(stage.GetRootLayer().customLayerData),
        "meshes": {}}
arrays = {}
for prim in stage.Traverse():
    if not prim.IsA(UsdGeom.Mesh):
        continue
    mesh, key = UsdGeom.Mesh(prim), str(prim.GetPath())
    points = mesh.GetPointsAttr()
    times = points.GetTimeSamples() or [stage.GetStartTimeCode()]
    xf = UsdGeom.Xformable(prim)
    world = []
    for t in range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1):  # every frame
        m = np.array(xf.ComputeLocalToWorldTransform(t))
        world.append(np.asarray(points.Get(t), np.float64) @ m[:3, :3] + m[3, :3])
    meta["meshes"][key] = {
        "name": prim.GetCustomDataByKey("crowdsim:name"), "collider": prim.GetCustomDataByKey("crowdsim:collider"),
        "times": list(times), "extent_times": list(mesh.GetExtentAttr().GetTimeSamples()),
        "topology_samples": mesh.GetFaceVertexIndicesAttr().GetNumTimeSamples(),
        "orientation": str(mesh.GetOrientationAttr().Get()), "scheme": str(mesh.GetSubdivisionSchemeAttr().Get()),
        "kind": str(Usd.ModelAPI(prim.GetParent()).GetKind()),
        "xform_samples": UsdGeom.Xformable(prim.GetParent()).GetTimeSamples()}
    arrays[key + "|points"] = np.stack([np.asarray(points.Get(t), np.float32) for t in times])
    arrays[key + "|world"] = np.stack(world)
    arrays[key + "|extent"] = np.stack([np.asarray(mesh.GetExtentAttr().Get(t), np.float32) for t in times])
    arrays[key + "|counts"] = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    arrays[key + "|indices"] = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
np.savez(sys.argv[2] + ".npz", **arrays)
open(sys.argv[2] + ".json", "w").write(json.dumps(meta))
"""


def read_stage(usd_path, tmp_path):
    """(metadata dict, arrays) of an exported stage as a fresh Python process reads it."""
    out = tmp_path / f"read-{Path(usd_path).name}"
    subprocess.run([sys.executable, "-c", READER, str(usd_path), str(out)], check=True, timeout=120)
    return json.loads(Path(f"{out}.json").read_text()), dict(np.load(f"{out}.npz"))


def characters_of(meta):
    return {m["name"]: key for key, m in meta["meshes"].items() if m["name"] is not None}


def colliders_of(meta):
    return {m["collider"]: key for key, m in meta["meshes"].items() if m["collider"] is not None}


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    """(cache path, exported .usdc path, write_usd report, fresh-process metadata, arrays)."""
    pytest.importorskip("pxr")
    from crowd.usd_writer import write_usd

    folder = tmp_path_factory.mktemp("shot")
    cache = write_cache(folder)
    report = write_usd(cache, folder / "shot.usdc", batch_bytes=1)  # one frame per save: incremental saves
    meta, arrays = read_stage(folder / "shot.usdc", folder)
    return cache, folder / "shot.usdc", report, meta, arrays


# -- USD ------------------------------------------------------------------------------------------------------

def test_usd_passes_every_usd_core_validator(shot):
    from pxr import Usd, UsdValidation

    registry = UsdValidation.ValidationRegistry()
    validators = registry.GetOrLoadAllValidators()
    assert len(validators) >= 20  # the stage metadata, geometry, shading, skel, physics... suites
    stage = Usd.Stage.Open(str(shot[1]))
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert [e.GetErrorAsString() for e in errors] == []
    # ...and the same validators do flag a stage without the metadata, so the empty list means something.
    bare = Usd.Stage.CreateInMemory()
    names = {e.GetName() for e in UsdValidation.ValidationContext(validators).Validate(bare)}
    assert {"MissingMetersPerUnitMetadata", "MissingUpAxisMetadata", "MissingDefaultPrim"} <= names


def test_usd_stage_metadata_follows_the_recipe(shot):
    cache, _, report, meta, _ = shot
    assert meta["up"] == "Y" and meta["mpu"] == 1.0
    assert meta["tcps"] == meta["fps"] == FPS
    assert (meta["start"], meta["end"]) == (FRAME_START, FRAME_START + FRAME_COUNT - 1)
    assert meta["default"] == "/Shot"
    assert meta["layer"]["crowdsim:complete"] is True and meta["layer"]["crowdsim:framesDone"] == FRAME_COUNT
    assert report["frames"] == FRAME_COUNT and report["characters"] == 3 and report["warnings"] == []


def test_usd_points_equal_the_cache_every_frame_in_a_fresh_process(shot):
    cache, _, _, meta, arrays = shot
    expected = cache_arrays(cache)
    by_name = characters_of(meta)
    assert set(by_name) == set(NAMES)
    for name, (points, faces) in expected.items():
        key = by_name[name]
        m = meta["meshes"][key]
        assert m["times"] == list(range(FRAME_START, FRAME_START + FRAME_COUNT)), name
        assert np.array_equal(arrays[f"{key}|points"], points), name  # bit for bit, float32
        assert np.array_equal(arrays[f"{key}|world"], points.astype(np.float64)), name  # no transform above
        assert m["extent_times"] == m["times"], name
        assert np.array_equal(arrays[f"{key}|extent"], np.stack([points.min(axis=1), points.max(axis=1)], 1))
        assert np.array_equal(arrays[f"{key}|counts"], np.full(len(faces), 3))
        assert np.array_equal(arrays[f"{key}|indices"], faces.ravel())
        assert m["topology_samples"] == 0 and m["orientation"] == "rightHanded" and m["scheme"] == "none"
        assert m["kind"] == "component"


def test_usd_prim_names_are_valid_unique_identifiers(shot):
    from pxr import Sdf

    meta = shot[3]
    paths = list(characters_of(meta).values())
    assert len(set(paths)) == len(NAMES)
    for path in paths:
        parent, mesh = path.split("/")[-2:]
        assert Sdf.Path.IsValidIdentifier(parent) and mesh == f"{parent}_geo"  # unique mesh names (Blender)
    assert shot[2]["names"] == characters_of(meta)


def _pose(axis, degrees, translation):
    from collision.transform import axis_angle_quaternion, quaternion_to_matrix

    return quaternion_to_matrix(axis_angle_quaternion(axis, np.radians(degrees))), np.asarray(translation, float)


def _signed_volume(points, counts, indices):
    """Volume [m^3] enclosed by fan-triangulated polygons (positive when wound outward)."""
    total, at = 0.0, 0
    for n in counts:
        ring = points[indices[at:at + n]]
        for j in range(1, n - 1):
            total += np.dot(ring[0], np.cross(ring[j], ring[j + 1])) / 6.0
        at += n
    return total


def test_usd_colliders_are_posed_as_keyed_in_the_scene(shot):
    cache, _, report, meta, arrays = shot
    keys = colliders_of(meta)
    assert set(keys) == {"plane", "box", "sphere", "capsule", "mesh"} and report["colliders"] == 5
    times = (np.arange(FRAME_COUNT)) / FPS  # the shot's time of each frame: (frame - frame_start) / fps
    ramp = np.minimum(times / 0.2, 1.0)  # both moving colliders are keyed from 0 s to 0.2 s
    world = {kind: arrays[f"{key}|world"] for kind, key in keys.items()}
    # Sphere: translated linearly from (0, 1, 0) to (1, 1, 0); every vertex at the radius from the centre.
    assert meta["meshes"][keys["sphere"]]["xform_samples"] == list(range(FRAME_START, FRAME_START + FRAME_COUNT))
    for k in range(FRAME_COUNT):
        distance = np.linalg.norm(world["sphere"][k] - [ramp[k], 1.0, 0.0], axis=1)
        assert np.allclose(distance, 0.5, atol=1e-6), k
    # Capsule: static at the origin, every vertex at the radius from the y segment [-0.4, 0.4].
    p = world["capsule"][0]
    closest = np.stack([np.zeros(len(p)), np.clip(p[:, 1], -0.4, 0.4), np.zeros(len(p))], 1)
    assert np.allclose(np.linalg.norm(p - closest, axis=1), 0.2, atol=1e-6)
    # Box: static, rotated 30 degrees about y and moved to (2, 0.5, 0); the 8 corners exactly.
    R, c = _pose([0, 1, 0], 30.0, [2.0, 0.5, 0.0])
    corners = np.array([[sx * 0.3, sy * 0.2, sz * 0.1] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    assert meta["meshes"][keys["box"]]["xform_samples"] == []
    assert np.allclose(np.sort(world["box"][0], axis=0), np.sort(corners @ R.T + c, axis=0), atol=1e-6)
    # Mesh: the prop's own vertices, unposed.
    assert np.allclose(arrays[f"{keys['mesh']}|points"][0], [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    # Plane: tilts about x by up to 20 degrees; its quad lies in the tilted plane and covers the crowd.
    crowd = np.concatenate([pts.reshape(FRAME_COUNT, -1, 3) for pts, _ in cache_arrays(cache).values()], axis=1)
    for k in range(FRAME_COUNT):
        R, _ = _pose([1, 0, 0], 20.0 * ramp[k], [0, 0, 0])
        normal = R @ [0.0, 1.0, 0.0]
        quad = world["plane"][k]
        assert np.allclose(quad @ normal, 0.0, atol=1e-6), k
        e1, e2 = quad[1] - quad[0], quad[3] - quad[0]
        assert np.dot(np.cross(e1, e2), normal) > 0.0  # wound counter-clockwise seen from the normal's side
        rel = crowd[k] - quad[0]
        s, t = rel @ e1 / np.dot(e1, e1), rel @ e2 / np.dot(e2, e2)  # the quad is a rectangle
        assert (s > 0).all() and (s < 1).all() and (t > 0).all() and (t < 1).all(), k
    # Closed colliders are wound outward: positive volumes near the analytic ones.
    for kind, volume, rtol in (("box", 8 * 0.3 * 0.2 * 0.1, 1e-6), ("sphere", 4 / 3 * np.pi * 0.5**3, 0.05),
                               ("capsule", np.pi * 0.2**2 * (0.8 + 4 / 3 * 0.2), 0.05), ("mesh", 1 / 6, 1e-6)):
        key = keys[kind]
        v = _signed_volume(arrays[f"{key}|points"][0].astype(np.float64), arrays[f"{key}|counts"],
                           arrays[f"{key}|indices"])
        assert v == pytest.approx(volume, rel=rtol), kind


def test_usd_frame_range_and_usda(tmp_path):
    from crowd.usd_writer import write_usd

    pytest.importorskip("pxr")
    cache = write_cache(tmp_path)
    report = write_usd(cache, tmp_path / "part.usda", frame_start=FRAME_START + 1, frame_end=FRAME_START + 3,
                       colliders=False)
    assert (report["frame_start"], report["frame_end"], report["frames"], report["colliders"]) == \
        (FRAME_START + 1, FRAME_START + 3, 3, 0)
    assert (tmp_path / "part.usda").read_text().startswith("#usda 1.0")
    meta, arrays = read_stage(tmp_path / "part.usda", tmp_path)
    assert (meta["start"], meta["end"]) == (FRAME_START + 1, FRAME_START + 3)
    assert colliders_of(meta) == {}
    for name, (points, _) in cache_arrays(cache).items():
        key = characters_of(meta)[name]
        assert meta["meshes"][key]["times"] == [FRAME_START + 1, FRAME_START + 2, FRAME_START + 3]
        assert np.array_equal(arrays[f"{key}|points"], points[1:4]), name


def test_usd_of_an_incomplete_cache_exports_what_it_holds_and_says_so(tmp_path):
    from crowd.usd_writer import write_usd

    pytest.importorskip("pxr")
    cache = write_cache(tmp_path, frames_done=4)
    report = write_usd(cache, tmp_path / "partial.usdc")
    assert report["frames"] == 4 and report["frame_end"] == FRAME_START + 3 and report["complete"] is False
    assert any("incomplete" in w and "frames_done 4 of 6" in w for w in report["warnings"])
    meta, arrays = read_stage(tmp_path / "partial.usdc", tmp_path)
    assert meta["layer"]["crowdsim:complete"] is False and meta["end"] == FRAME_START + 3
    for name, (points, _) in cache_arrays(cache).items():
        assert len(points) == 4
        assert np.array_equal(arrays[f"{characters_of(meta)[name]}|points"], points)
    with pytest.raises(ValueError, match=r"frame_end \(--frame-end\) 10: the cache holds frames 5\.\.8 of 5\.\.10"):
        write_usd(cache, tmp_path / "more.usdc", frame_end=10)
    assert not (tmp_path / "more.usdc").exists()


def test_usd_mesh_collider_without_its_file_is_left_out_with_a_warning(tmp_path):
    from crowd.usd_writer import write_usd

    pytest.importorskip("pxr")
    cache = write_cache(tmp_path)
    (tmp_path / "prop.obj").unlink()
    report = write_usd(cache, tmp_path / "shot.usdc")
    assert report["colliders"] == 4
    (warning,) = report["warnings"]
    assert "collider 4 (mesh) left out" in warning and "prop.obj" in warning


def test_usd_user_errors_name_the_file_and_field(tmp_path):
    from crowd.usd_writer import write_usd

    pytest.importorskip("pxr")
    cache = write_cache(tmp_path)
    with pytest.raises(FileNotFoundError, match="missing.h5: shot cache not found"):
        write_usd(tmp_path / "missing.h5", tmp_path / "a.usdc")
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(ValueError, match="text.h5: not a readable HDF5 file"):
        write_usd(tmp_path / "text.h5", tmp_path / "a.usdc")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["format"] = "crowdsim.surface"
    with pytest.raises(ValueError, match="other.h5: not a crowdsim.shot cache"):
        write_usd(tmp_path / "other.h5", tmp_path / "a.usdc")
    with pytest.raises(ValueError, match=r"frame_start \(--frame-start\) 4: the cache holds frames 5\.\.10"):
        write_usd(cache, tmp_path / "a.usdc", frame_start=4)
    with pytest.raises(ValueError, match="frame_end .* 6 is before frame_start 8"):
        write_usd(cache, tmp_path / "a.usdc", frame_start=8, frame_end=6)
    with pytest.raises(ValueError, match=r"a.abc: output: expected a USD file name"):
        write_usd(cache, tmp_path / "a.abc")
    empty = write_cache(tmp_path / "empty", frames_done=0)
    with pytest.raises(ValueError, match="holds no frames yet"):
        write_usd(empty, tmp_path / "a.usdc")
    assert not (tmp_path / "a.usdc").exists()
    write_usd(cache, tmp_path / "a.usdc", colliders=False)
    before = (tmp_path / "a.usdc").read_bytes()
    with pytest.raises(FileExistsError, match="a.usdc: already exists; pass --overwrite"):
        write_usd(cache, tmp_path / "a.usdc")
    assert (tmp_path / "a.usdc").read_bytes() == before
    write_usd(cache, tmp_path / "a.usdc", overwrite=True)  # colliders now: a different, larger file
    assert len((tmp_path / "a.usdc").read_bytes()) > len(before)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporaries left


def test_usd_without_usd_core_names_the_extra(tmp_path, monkeypatch):
    from crowd.usd_writer import write_usd

    cache = write_cache(tmp_path)
    monkeypatch.setitem(sys.modules, "pxr", None)  # what an install without usd-core looks like to import
    with pytest.raises(ImportError, match=r"pip install 'crowdsim\[usd\]'"):
        write_usd(cache, tmp_path / "a.usdc")


# -- mesh sequences -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("fmt", ["ply", "obj", "vtu"])
def test_sequence_round_trips_through_meshio(tmp_path, fmt):
    import meshio

    from crowd.mesh_sequence import write_sequence

    cache = write_cache(tmp_path / "cache")
    report = write_sequence(cache, tmp_path / "seq", format=fmt, frame_start=FRAME_START + 2)
    frames = range(FRAME_START + 2, FRAME_START + FRAME_COUNT)
    stems = {"a b": "a_b", "a_b": "a_b_2", "1st": "1st"}
    assert report["names"] == stems and report["files"] == 3 * len(frames)
    expected_files = {f"{stems[n]}.{f:04d}.{fmt}" for n in NAMES for f in frames}
    assert {p.name for p in (tmp_path / "seq").iterdir()} == expected_files  # and no temporaries
    for name, (points, faces) in cache_arrays(cache).items():
        for frame in frames:
            mesh = meshio.read(tmp_path / "seq" / f"{stems[name]}.{frame:04d}.{fmt}")
            assert np.array_equal(mesh.points.astype(np.float32), points[frame - FRAME_START]), (name, frame)
            assert np.array_equal(mesh.cells_dict["triangle"], faces), (name, frame)


def test_sequence_refuses_existing_frames_unless_overwrite(tmp_path):
    from crowd.mesh_sequence import write_sequence

    cache = write_cache(tmp_path / "cache")
    write_sequence(cache, tmp_path / "seq", format="ply", frame_end=FRAME_START)
    first = tmp_path / "seq" / f"a_b.{FRAME_START:04d}.ply"
    stamp = first.stat().st_mtime_ns
    with pytest.raises(FileExistsError, match=f"a_b.{FRAME_START:04d}.ply: already exists"):
        write_sequence(cache, tmp_path / "seq", format="ply")
    assert first.stat().st_mtime_ns == stamp
    assert not (tmp_path / "seq" / f"a_b.{FRAME_START + 1:04d}.ply").exists()  # checked before writing any
    report = write_sequence(cache, tmp_path / "seq", format="ply", overwrite=True)
    assert report["files"] == 3 * FRAME_COUNT
    with pytest.raises(ValueError, match="format 'stl': expected one of ply, obj, vtu"):
        write_sequence(cache, tmp_path / "seq", format="stl")
    with pytest.raises(FileExistsError, match="is not a folder"):
        write_sequence(cache, first, format="ply")


# -- the command line -----------------------------------------------------------------------------------------

def test_export_cli_module_imports_nothing_heavy():
    code = ("import sys, crowd.export_cli as m; assert set(m.COMMANDS) == {'export', 'inspect'}; "
            "print(sorted({'h5py', 'pxr', 'meshio', 'taichi'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]"


def test_cli_export_usd_and_sequence(tmp_path, capsys):
    pytest.importorskip("pxr")
    cache = write_cache(tmp_path / "run", frames_done=3)
    out = tmp_path / "new" / "shot.usdc"  # the folder is created
    # The crowd run output folder works as CACHE too.
    assert main(["export", str(tmp_path / "run"), "-o", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["frames"] == 3 and report["path"] == str(out) and out.is_file()
    assert "warning:" in captured.err and "incomplete" in captured.err
    assert main(["export", str(cache), "-o", str(out)]) == 2
    assert f"{out}: already exists" in capsys.readouterr().err
    assert main(["export", str(cache), "-o", str(out), "--overwrite", "--frame-end", str(FRAME_START + 1)]) == 0
    assert f"frames {FRAME_START}..{FRAME_START + 1}" in capsys.readouterr().out
    assert main(["export", str(cache), "-o", str(tmp_path / "seq")]) == 2
    assert "--format: give one of usd, ply, obj, vtu" in capsys.readouterr().err
    assert main(["export", str(cache), "-o", str(tmp_path / "x.usdc"), "--format", "obj"]) == 2
    assert "--format obj writes a folder" in capsys.readouterr().err
    assert main(["export", str(cache), "-o", str(tmp_path / "seq"), "--format", "vtu"]) == 0
    assert len(list((tmp_path / "seq").glob("*.vtu"))) == 3 * 3
    assert main(["export", str(cache), "-o", str(tmp_path / "seq2"), "--format", "ply", "--frame-end", "99"]) == 2
    assert "frame_end (--frame-end) 99" in capsys.readouterr().err


def test_cli_inspect_reports_what_the_cache_holds(tmp_path, capsys):
    cache = write_cache(tmp_path, frames_done=4)
    with h5py.File(cache, "r+") as f:  # a group this version does not know of is listed too
        f.create_group("extra").create_dataset("numbers", data=np.arange(3))
        f.attrs["threads"] = 2
    assert main(["inspect", str(cache), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    with h5py.File(cache, "r") as f:
        assert r["extra_groups"] == {k: sorted(f[k].keys()) for k in f.keys() if k != "characters"}
        assert r["extra_groups"]["extra"] == ["numbers"]
        assert r["attributes"]["threads"] == 2
        assert r["frames_done"] == f.attrs["frames_done"] == 4 and r["frame_count"] == f.attrs["frame_count"]
        assert r["complete"] is False and r["fps"] == f.attrs["fps"] == FPS
        assert r["frames_written"] == [FRAME_START, FRAME_START + 3]
        for c in r["characters"]:
            g = f["characters"][c["name"]]
            assert c["vertex_count"] == len(g["rest_points"]) and c["face_count"] == len(g["faces"])
            assert (c["asset"], c["cycle"], c["mode"]) == (g.attrs["asset"], g.attrs["cycle"], g.attrs["mode"])
    assert [c["name"] for c in r["characters"]] == list(NAMES)
    assert r["shot"] == "synthetic" and (r["units"], r["up_axis"]) == ("m", "y")
    assert r["config"]["colliders"] == ["plane", "box", "sphere", "capsule", "mesh"]
    assert r["config"]["precision"] == "f64" and r["config"]["scene"] == str(tmp_path / "scene.toml")
    assert main(["inspect", str(cache)]) == 0
    text = capsys.readouterr().out
    assert "4 of 6 written (5..8), INCOMPLETE" in text and "group extra/: numbers" in text
    for name in NAMES:
        assert f"  {name} " in text
    assert main(["inspect", str(tmp_path / "nope.h5")]) == 2
    assert "nope.h5: shot cache not found" in capsys.readouterr().err
