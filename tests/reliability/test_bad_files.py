"""Bad mesh, surface, animation and cycle files: through ``crowd secondary`` / ``crowd validate`` in-process
(a non-zero exit, one line naming the file and what was expected, no output folder), and at the loaders
for the files that load with a warning (inside out, open, implausible size)."""

import logging

import meshio
import numpy as np
import pytest
import trimesh

from crowd.character import load_character
from crowd.outputs import write_obj
from fem.generators import box_tet_mesh
from fem.mesh_io import write_tet_mesh

from .conftest import assert_user_error, cli

SPHERE = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
V, F = np.asarray(SPHERE.vertices), np.asarray(SPHERE.faces)
BOX = box_tet_mesh((3, 3, 3), (0.4, 0.4, 0.4))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("files")
    write_obj(folder / "sphere.obj", V, F)
    frames = np.stack([V * (1.0 + 0.01 * k) for k in range(4)]).astype(np.float32)
    np.savez(folder / "good.npz", frames=frames, fps=24.0)
    for ext in ("msh", "vtu", "mesh"):
        write_tet_mesh(folder / f"box.{ext}", BOX)
    return folder, frames


def _secondary(capsys, tmp_path, character, animation, *extra):
    out = tmp_path / "out"
    status, _, err = cli(capsys, "secondary", character, animation, "-o", out, "--cache-dir", tmp_path / "cache",
                         "--edge-length", "0.12", *extra)
    assert not out.exists(), "a failed load must not create the output folder"
    return status, err


@pytest.mark.parametrize("ext", ["msh", "vtu", "mesh"])
@pytest.mark.parametrize("damage", ["truncated", "corrupt", "empty"])
def test_damaged_tet_mesh_files(ext, damage, files, tmp_path, capsys):
    folder, _ = files
    data = (folder / f"box.{ext}").read_bytes()
    bad = tmp_path / f"{damage}.{ext}"
    bad.write_bytes({"truncated": data[: len(data) // 2], "empty": b"",
                     "corrupt": bytes(np.random.default_rng(0).integers(0, 256, 2000, dtype=np.uint8))}[damage])
    status, err = _secondary(capsys, tmp_path, bad, folder / "good.npz")
    assert_user_error(status, err, str(bad), "cannot read tet mesh", "expected a complete tet mesh file")


def _tet_file(tmp_path, name, vertices, tets):
    path = tmp_path / f"{name}.vtu"
    meshio.write(path, meshio.Mesh(vertices, [("tetra", tets)]))
    return path


def _moved(i_vert, offset):
    v = BOX.vertices.copy()
    v[i_vert] += offset
    return v


INTERIOR = int(np.setdiff1d(np.arange(BOX.vertex_count), BOX.boundary_vertices)[0])
TET_CASES = [
    ("tangled (a vertex pushed through its neighbours)", _moved(INTERIOR, [0.5, 0.0, 0.0]), BOX.tets,
     ["the tet mesh is tangled", "inverted", "tets["]),
    ("degenerate tet", _moved(BOX.tets[0][3], BOX.vertices[BOX.tets[0][0]] - BOX.vertices[BOX.tets[0][3]]),
     BOX.tets, ["tets[", "zero volume"]),
    ("zero volume", BOX.vertices * [1.0, 0.0, 1.0], BOX.tets, ["zero volume"]),
    ("NaN point", _moved(0, [np.nan, 0.0, 0.0]), BOX.tets, ["vertices[0]", "not finite"]),
    ("index out of range", BOX.vertices, np.vstack([BOX.tets, [[0, 1, 2, 10 ** 6]]]),
     [f"tets[{BOX.tet_count}]", "expected 0 <= index <"]),
    ("repeated vertex", BOX.vertices, np.vstack([BOX.tets, [[0, 0, 1, 2]]]), ["repeats a vertex"]),
    ("unused vertex", np.vstack([BOX.vertices, [[9.0, 9.0, 9.0]]]), BOX.tets, ["used by no tet"]),
]


@pytest.mark.parametrize("case, vertices, tets, fragments", TET_CASES, ids=[c[0] for c in TET_CASES])
def test_invalid_tet_meshes(case, vertices, tets, fragments, files, tmp_path, capsys):
    path = _tet_file(tmp_path, "bad", vertices, tets)
    status, err = _secondary(capsys, tmp_path, path, files[0] / "good.npz")
    assert_user_error(status, err, str(path), *fragments)


def test_reindexed_inverted_tets_load_with_a_warning(tmp_path, caplog):
    tets = BOX.tets.copy()
    tets[:5] = tets[:5][:, [0, 1, 3, 2]]
    path = _tet_file(tmp_path, "mixed", BOX.vertices, tets)
    with caplog.at_level(logging.WARNING):
        character = load_character(path)
    assert (character.mesh.rest_volumes > 0).all() and character.mesh.reoriented_count == 5
    assert str(path) in caplog.text and "5 of 162 tets had negative orientation" in caplog.text


def _surface(tmp_path, name, vertices, faces):
    path = tmp_path / f"{name}.obj"
    write_obj(path, vertices, faces)
    return path


def test_damaged_and_empty_surfaces(files, tmp_path, capsys):
    folder, _ = files
    text = (folder / "sphere.obj").read_text()
    cases = {
        "truncated.obj": (text[: len(text) // 3], ["not a readable surface mesh", "expected a complete"]),
        "corrupt.ply": (b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\n"
                        b"end_header\n" + b"\0" * 64, ["not a readable surface mesh"]),
        "bad_index.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 99\n",
                          ["not a readable surface mesh"]),
        "tiny.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ["at least 4 vertices and 4 faces"]),
    }
    for name, (content, fragments) in cases.items():
        path = tmp_path / name
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
        status, err = _secondary(capsys, tmp_path, path, folder / "good.npz")
        assert_user_error(status, err, str(path), *fragments)
    for name, vertices in (("flat", V * [1.0, 0.0, 1.0]), ("line", np.outer(np.linspace(0, 1, len(V)), [1, 1, 1]))):
        path = _surface(tmp_path, name, vertices, F)
        status, err = _secondary(capsys, tmp_path, path, folder / "good.npz")
        assert_user_error(status, err, str(path), "encloses no volume", "expected a closed surface")


@pytest.mark.parametrize("case, vertices, faces, warning", [
    ("inside out", V, F[:, ::-1], "inside out"),
    ("open", V, F[:-6], "open edges"),
    ("non-manifold", np.vstack([V, [[0.0, 0.0, 1.0]]]), np.vstack([F, [[F[0, 0], F[0, 1], len(V)]]]),
     "shared by 3 or more"),
    ("degenerate triangles", V, np.vstack([F, [[0, 0, 1]]]), "degenerate"),
    ("millimetres", V * 1000.0, F, "Is the file in centimetres or millimetres"),
    ("microscopic", V * 1e-3, F, "expected 0.05..20 m"),
])
def test_odd_surfaces_load_with_a_warning_naming_the_file(case, vertices, faces, warning, tmp_path, caplog):
    path = _surface(tmp_path, "odd", vertices, faces)
    with caplog.at_level(logging.WARNING):
        character = load_character(path, edge_length=float(np.ptp(vertices, axis=0).max()) / 6.0)
    assert str(path) in caplog.text and warning in caplog.text, caplog.text
    if case == "inside out":  # flipped back: the render surface is outward
        from cycles.surface import signed_volume

        assert signed_volume(character.rest_surface, character.surface_faces) > 0.0


def test_tet_mesh_in_millimetres_is_warned_about(tmp_path, caplog):
    path = _tet_file(tmp_path, "box_mm", BOX.vertices * 1000.0, BOX.tets)
    with caplog.at_level(logging.WARNING):
        load_character(path)
    assert str(path) in caplog.text and "400 m across" in caplog.text


def _npz(tmp_path, name, **arrays):
    path = tmp_path / f"{name}.npz"
    np.savez(path, **arrays)
    return path


def test_bad_animations(files, tmp_path, capsys):
    folder, frames = files
    nan, inf = frames.copy(), frames.copy()
    nan[2, 5, 1], inf[3, 1, 0] = np.nan, np.inf
    cases = [
        (_npz(tmp_path, "nan", frames=nan, fps=24.0), ["frames[2] vertex 5", "not finite"]),
        (_npz(tmp_path, "inf", frames=inf, fps=24.0), ["frames[3] vertex 1", "not finite"]),
        (_npz(tmp_path, "count", frames=frames[:, :-3], fps=24.0), ["frames", f"expected {len(V)}"]),
        (_npz(tmp_path, "single", frames=frames[:1], fps=24.0), ["1 frame(s), expected at least 2"]),
        (_npz(tmp_path, "empty", frames=frames[:0], fps=24.0), ["0 frame(s), expected at least 2"]),
        (_npz(tmp_path, "fps0", frames=frames, fps=0.0), ["fps", "> 0"]),
        (_npz(tmp_path, "fps_text", frames=frames, fps="fast"), ["fps", "expected a number"]),
        (_npz(tmp_path, "no_fps", frames=frames), ["missing key 'fps'"]),
        (_npz(tmp_path, "shape", frames=frames[..., :2], fps=24.0), ["frames", "expected shape"]),
    ]
    data = (folder / "good.npz").read_bytes()
    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    cases.append((tmp_path / "truncated.npz", ["not a readable npz file"]))
    from cycles import Cycle, write_cycle

    write_cycle(tmp_path / "cycle.h5", Cycle(V, F, frames, fps=24.0))
    h5 = (tmp_path / "cycle.h5").read_bytes()
    (tmp_path / "truncated.h5").write_bytes(h5[: len(h5) // 2])
    cases.append((tmp_path / "truncated.h5", ["not a readable HDF5 file"]))
    (tmp_path / "missing.npz").unlink(missing_ok=True)
    cases.append((tmp_path / "missing.npz", ["not found"]))
    for path, fragments in cases:
        status, err = _secondary(capsys, tmp_path, folder / "sphere.obj", path)
        assert_user_error(status, err, str(path), *fragments)


def test_missing_usd_extra_is_named(files, tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pxr", None)  # as if usd-core were not installed
    (tmp_path / "walk.usdc").write_bytes(b"")
    status, err = _secondary(capsys, tmp_path, files[0] / "sphere.obj", tmp_path / "walk.usdc")
    assert_user_error(status, err, "walk.usdc", "pip install 'crowdsim[usd]'")


LIBRARY_CASES = [
    ("single-frame cycle", lambda f: f[:1], ["sway.npz", "1 frame(s), expected at least 2"]),
    ("empty cycle", lambda f: f[:0], ["sway.npz", "0 frame(s)"]),
    ("NaN in a cycle", lambda f: np.where(np.arange(len(f))[:, None, None] == 3, np.nan, f), ["sway.npz", "finite"]),
    ("vertex count mismatch", lambda f: f[:, :-1], ["sway.npz", "vertices, expected"]),
]


@pytest.mark.parametrize("case, change, fragments", LIBRARY_CASES, ids=[c[0] for c in LIBRARY_CASES])
def test_bad_cycles_in_a_library_fail_validate(case, change, fragments, blob_library, tmp_path, capsys):
    import shutil

    library = tmp_path / "lib"
    shutil.copytree(blob_library, library)
    with np.load(library / "sway.npz") as archive:
        arrays = {key: archive[key] for key in archive.files}
    frames = change(arrays["frames"].astype(np.float32))
    rest = arrays["rest_vertices"][:-1] if case == "vertex count mismatch" else arrays["rest_vertices"]
    faces = arrays["faces"][(arrays["faces"] < len(rest)).all(axis=1)]
    np.savez(library / "sway.npz", **{**arrays, "frames": frames, "rest_vertices": rest, "faces": faces})
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[solver]\ncache = "{tmp_path / "cache"}"\n[[character]]\nasset = "{library}"\n'
                     f'cycle = "sway"\n')
    assert_user_error(*cli(capsys, "validate", scene)[::2], str(scene), *fragments)


def test_missing_mpi_extra_is_named(monkeypatch):
    import sys

    from crowd.outputs import MissingExtraError

    distributed = pytest.importorskip("crowd.distributed")
    monkeypatch.setenv(distributed.SIZE_VARIABLES[0], "2")  # as if launched by mpiexec -n 2
    monkeypatch.setitem(sys.modules, "mpi4py", None)  # without mpi4py installed
    with pytest.raises(MissingExtraError, match=r"pip install 'crowdsim\[mpi\]'"):
        distributed.world()
