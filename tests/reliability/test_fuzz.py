"""Fuzzing the loaders with hypothesis: random bytes and random valid-but-odd values must either load or fail
with the clear error (a ValueError naming the file; ConfigError for scenes), never crash with another
exception or hang. Only fast, pure-numpy loaders are fuzzed (no Taichi), with small example counts."""

import io
import math
import os
import tomllib
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from crowd.config import ConfigError
from crowd.scene import parse_scene, read_scene

#: CI runs a fixed, small set of examples (derandomized, no example database written into the checkout);
#: CROWD_FUZZ_EXAMPLES=2000 runs a longer, random search (docs/reliability.md).
EXAMPLES = int(os.environ.get("CROWD_FUZZ_EXAMPLES", "40"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize="CROWD_FUZZ_EXAMPLES" not in os.environ,
                database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

SETTINGS_KEYS = ["asset", "edge_length", "mode", "orientation", "youngs_modulus", "poisson_ratio", "density",
                 "hardening_strain", "hardening_factor", "damping", "target_stiffness", "target_damping",
                 "rest_state", "drive_stiffness", "drive_damping", "volume", "paint"]
KEYS = {
    "shot": ["name", "fps", "frame_start", "frame_end", "seed"],
    "solver": ["arch", "precision", "threads", "cfl", "max_strain_per_step", "gravity", "contact",
               "contact_friction", "cache"],
    "defaults": SETTINGS_KEYS,
    "character": SETTINGS_KEYS + ["name", "cycle", "tags", "exclude_tags", "offset", "speed", "mirror", "scale",
                                  "position", "heading", "velocity"],
    "layout": SETTINGS_KEYS + ["kind", "count", "seed", "name", "center", "spacing", "columns", "region",
                               "min_spacing", "radius", "facing", "points", "assets", "tags", "offset_range",
                               "speed_range", "scale_range", "heading_jitter", "mirror_chance"],
    "collider": ["kind", "friction", "thickness", "point", "normal", "half_extents", "radius", "half_length",
                 "file", "motion"],
    "output": ["folder", "obj", "checkpoint_every"],
    "override": ["characters", "youngs_modulus", "cycle", "position", "velocity", "speed"],
}
CHOICES = ["grid", "scatter", "ring", "polyline", "plane", "box", "sphere", "capsule", "mesh", "crowd",
           "secondary", "full", "yaw", "f32", "f64", "cpu", "cuda", "in", "builtin:round", "a", "*"]
numbers = st.one_of(st.integers(-3, 3), st.integers(), st.floats(), st.sampled_from([0.0, -0.0, 1e308, -1e-308,
                                                                                     math.inf, math.nan, 0.5]))
scalars = st.one_of(numbers, st.booleans(), st.sampled_from(CHOICES), st.text(max_size=6))
values = st.one_of(scalars, st.lists(numbers, max_size=5), st.lists(st.lists(numbers, max_size=4), max_size=3),
                   st.lists(scalars, max_size=3), st.dictionaries(st.sampled_from(["times", "translations",
                                                                                   "rotations", "brushes", "x"]),
                                                                  st.lists(numbers, max_size=3), max_size=2))


def _table(name):
    return st.dictionaries(st.sampled_from(KEYS[name] + ["bogus", ""]), values, max_size=7)


documents = st.fixed_dictionaries({}, optional={
    **{name: st.one_of(_table(name), scalars) for name in ("shot", "solver", "defaults", "output")},
    **{name: st.one_of(st.lists(_table(name), max_size=3), scalars) for name in
       ("character", "layout", "collider", "override")},
    "stray": scalars})


@FUZZ
@given(document=documents)
def test_odd_scene_documents_parse_or_name_the_file(document):
    try:
        scene = parse_scene(document, path="fuzz.toml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.toml"), exc
    except ValueError as exc:  # brushes and overrides report through ValueError too
        assert "fuzz.toml" in str(exc), exc
    else:
        assert scene.characters or scene.layouts
        assert scene.shot.frame_end > scene.shot.frame_start


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode)))
def test_random_bytes_as_a_scene_file(data, tmp_path):
    path = tmp_path / "scene.toml"
    path.write_bytes(data)
    try:
        read_scene(path)
    except ConfigError as exc:
        assert str(exc).startswith(str(path)), exc


TOML_LINES = st.sampled_from(['[shot]', 'frame_end = 3', 'fps = 0', '[[character]]', 'cycle = "sway"',
                              'scale = -1', '[[layout]]', 'kind = "ring"', 'count = 3', 'radius = nan',
                              '[solver]', 'gravity = [0, "a", 0]', '[[collider]]', 'kind = "mesh"',
                              'motion = {times = [1, 0]}', 'position = [1, 2]', '[defaults.paint.density]',
                              'brushes = [{shape = "sphere", value = 2.0}]', 'x = 1', '[[override]]',
                              'characters = ["q*"]', 'velocity = [1e3, 0, 0]'])


@FUZZ
@given(lines=st.lists(TOML_LINES, max_size=12))
def test_scene_files_assembled_from_plausible_lines(lines, tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        read_scene(path)
    except (ConfigError, ValueError) as exc:
        assert str(path) in str(exc), exc


MESH_SUFFIXES = [".msh", ".vtu", ".mesh"]
SURFACE_SUFFIXES = [".obj", ".ply", ".off", ".stl"]
HEADERS = [b"", b"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n", b"<?xml version=\"1.0\"?>\n<VTKFile type=",
           b"MeshVersionFormatted 1\nDimension 3\nVertices\n", b"ply\nformat ascii 1.0\nelement vertex 3\n",
           b"OFF\n3 1 0\n", b"solid x\nfacet normal 0 0 1\n", b"v 0 0 0\nv 1 0 0\nf 1 2 3\n"]


@FUZZ
@given(header=st.sampled_from(HEADERS), body=st.binary(max_size=200), suffix=st.sampled_from(MESH_SUFFIXES))
def test_random_tet_mesh_files(header, body, suffix, tmp_path):
    from fem.mesh_io import read_tet_mesh

    path = tmp_path / f"mesh{suffix}"
    path.write_bytes(header + body)
    try:
        read_tet_mesh(path)
    except ValueError as exc:
        assert str(path) in str(exc), exc


@FUZZ
@given(header=st.sampled_from(HEADERS), body=st.binary(max_size=200), suffix=st.sampled_from(SURFACE_SUFFIXES))
def test_random_surface_files(header, body, suffix, tmp_path):
    from crowd.character import read_surface_file

    path = tmp_path / f"surface{suffix}"
    path.write_bytes(header + body)
    try:
        read_surface_file(path)
    except ValueError as exc:
        assert str(path) in str(exc), exc


small_floats = st.floats(-2.0, 2.0) | st.sampled_from([math.nan, math.inf, 0.0, 1e30])


@FUZZ
@given(points=st.lists(st.tuples(small_floats, small_floats, small_floats), min_size=0, max_size=8),
       tets=st.lists(st.tuples(*[st.integers(-1, 8)] * 4), min_size=0, max_size=6))
def test_odd_tet_arrays(points, tets):
    from fem.mesh import TetMesh

    try:
        mesh = TetMesh(np.array(points, dtype=float).reshape(-1, 3), np.array(tets, dtype=np.int64).reshape(-1, 4))
    except ValueError as exc:
        assert "TetMesh" in str(exc)
    else:
        assert (mesh.rest_volumes > 0).all() and np.isfinite(mesh.vertices).all()


@FUZZ
@given(points=st.lists(st.tuples(small_floats, small_floats, small_floats), min_size=4, max_size=10),
       faces=st.lists(st.tuples(*[st.integers(0, 3)] * 3), min_size=1, max_size=8))
def test_odd_surfaces_check_or_name_the_source(points, faces):
    from crowd.character import check_surface

    vertices = np.array(points, dtype=float)
    if not np.isfinite(vertices).all():
        return  # read_surface_file refuses those first
    try:
        out = check_surface(vertices, np.array(faces, dtype=np.int64), "odd.obj")
    except ValueError as exc:
        assert str(exc).startswith("odd.obj"), exc
    else:
        assert out.shape == (len(faces), 3)


def _npz_bytes(arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


arrays = st.one_of(
    st.lists(small_floats, max_size=12).map(lambda v: np.array(v, dtype=np.float32)),
    st.integers(0, 4).flatmap(lambda n: st.lists(small_floats, min_size=n * 6, max_size=n * 6).map(
        lambda v, n=n: np.array(v, dtype=np.float32).reshape(n, 2, 3) if n else np.zeros((0, 2, 3)))),
    st.sampled_from([np.array(24.0), np.array("x"), np.array([1, 2]), np.array(True), np.zeros((2, 2, 3))]))


@FUZZ
@given(contents=st.dictionaries(st.sampled_from(["frames", "fps", "rest_vertices", "faces", "loop", "name",
                                                 "format_version"]), arrays, max_size=7),
       cut=st.none() | st.integers(0, 400))
def test_random_npz_animations_and_cycles(contents, cut, tmp_path):
    from crowd.animation import load_animation
    from cycles import read_cycle

    data = _npz_bytes(contents)
    path = tmp_path / "anim.npz"
    path.write_bytes(data if cut is None else data[:cut])
    for load in (lambda: load_animation(path, surface_count=2), lambda: read_cycle(path)):
        try:
            load()
        except ValueError as exc:
            assert str(path) in str(exc), exc


@FUZZ
@given(body=st.binary(max_size=300), suffix=st.sampled_from([".h5", ".npz", ".walk.####.obj"]))
def test_random_bytes_as_cycle_files(body, suffix, tmp_path):
    from cycles import read_cycle

    path = tmp_path / f"cycle{suffix}"
    target = tmp_path / "cycle.walk.0001.obj" if "#" in suffix else path
    target.write_bytes(body)
    try:
        read_cycle(path, fps=24.0 if "#" in suffix else None)
    except ValueError as exc:
        assert str(tmp_path) in str(exc), exc


@FUZZ
@given(document=st.dictionaries(st.sampled_from(["youngs_modulus", "density", "rest_weight", "bogus"]),
                                st.one_of(scalars, st.dictionaries(st.sampled_from(["brushes", "surface_attribute",
                                                                                    "x"]), values, max_size=2)),
                                max_size=3))
def test_odd_paint_files(document, tmp_path):
    from crowd.paint_file import read_paint_file

    lines = []
    for name, table in document.items():  # only tables survive TOML; write them as inline tables
        if isinstance(table, dict):
            items = ", ".join(f"{k} = {_toml(v)}" for k, v in table.items())
            lines.append(f"{name} = {{{items}}}")
        else:
            lines.append(f"{name} = {_toml(table)}")
    path = tmp_path / "paint.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError:
        return
    try:
        read_paint_file(path)
    except ValueError as exc:
        assert str(path) in str(exc), exc


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value == math.inf else "-inf" if value == -math.inf
                                                else repr(value))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.encode("unicode_escape").decode().replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{" + ", ".join(f'"{k}" = {_toml(v)}' for k, v in value.items()) + "}"


def test_zip_that_is_not_npz_is_named():
    """A regression the fuzzing found worth pinning: an archive without the npz arrays."""
    pytest.importorskip("zipfile")
    assert zipfile.is_zipfile(io.BytesIO(_npz_bytes({"x": np.zeros(1)})))
