"""``crowd secondary`` end to end: files in, surface cache and report out, and its bad-input errors."""

import json

import numpy as np
import pytest

from crowd.cli import main
from crowd.outputs import write_obj
from crowd.surface_cache import read_surface_cache
from fem.generators import bcc_tet_mesh, box_tet_mesh
from fem.mesh import TetMesh
from fem.mesh_io import write_tet_mesh

FRAMES = 7


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A tet-mesh bar, its surface animation (a slow sway) as .npz and as an OBJ sequence."""
    folder = tmp_path_factory.mktemp("secondary")
    mesh = bcc_tet_mesh((3, 1, 1), spacing=0.2, origin=(0.0, -0.1, -0.1), name="bar")
    write_tet_mesh(folder / "bar.vtu", mesh)
    surface = mesh.vertices[mesh.boundary_vertices]
    times = np.arange(FRAMES) / 24.0
    frames = np.stack([surface + [0.0, 0.0, 0.05 * np.sin(2 * np.pi * t)] for t in times])
    frames[:, :, 1] += 0.1 * (surface[:, 0] ** 2)[None] * np.sin(2 * np.pi * times)[:, None]
    np.savez(folder / "sway.npz", frames=frames, fps=24.0)
    remap = np.full(mesh.vertex_count, -1)
    remap[mesh.boundary_vertices] = np.arange(len(mesh.boundary_vertices))
    faces = remap[mesh.boundary_faces]
    for i, frame in enumerate(frames, start=1):
        write_obj(folder / f"sway.{i:04d}.obj", frame, faces)
    return folder, mesh, frames


def _run(capsys, *args):
    status = main(["secondary", *map(str, args), "--threads", "2"])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_secondary_writes_a_readable_cache_and_json_report(files, tmp_path, capsys, taichi_f64):
    folder, mesh, frames = files
    out = tmp_path / "run"
    status, stdout, stderr = _run(capsys, folder / "bar.vtu", folder / "sway.npz", "-o", out, "--json", "--obj")
    assert status == 0, stderr
    report = json.loads(stdout)  # stdout is only the JSON document
    cache = read_surface_cache(out / "surface.h5")
    assert cache["complete"] and cache["frames_done"] == FRAMES == report["frames"]
    assert cache["points"].shape == (FRAMES, len(mesh.boundary_vertices), 3)
    # Frame 0 is the animation's first pose; later frames stay close to the (slow) animation.
    np.testing.assert_allclose(cache["points"][0], frames[0], atol=1e-6)
    deviation = np.linalg.norm(cache["points"].astype(np.float64) - frames, axis=2)
    np.testing.assert_allclose(cache["max_deviation"], deviation.max(axis=1), atol=1e-6)
    assert [row["max_deviation"] for row in report["per_frame"]] == pytest.approx(cache["max_deviation"].tolist())
    assert 0.0 < report["max_deviation"] < 0.05 * report["size"]
    assert report["correspondence"] == "conforming" and report["substeps"] == cache["substeps"].sum()
    assert (out / "report.json").is_file() and (out / f"surface_{FRAMES:04d}.obj").is_file()
    # The text report: the same run again into the same folder needs --overwrite.
    status, _, stderr = _run(capsys, folder / "bar.vtu", folder / "sway.npz", "-o", out)
    assert status == 2 and "--overwrite" in stderr


def test_secondary_reads_an_obj_sequence_with_fps(files, tmp_path, capsys, taichi_f64):
    folder, mesh, frames = files
    out = tmp_path / "seq"
    status, stdout, stderr = _run(capsys, folder / "bar.vtu", folder / "sway.####.obj", "-o", out, "--fps", "24")
    assert status == 0, stderr
    assert "deviation from the animation" in stdout and "frame" in stdout
    assert read_surface_cache(out / "surface.h5")["frames_done"] == FRAMES


def test_secondary_blow_up_exits_3_and_keeps_the_frames_before(files, tmp_path, capsys, taichi_f64):
    """A material far too stiff for its density (E = 1e12 Pa at 1 kg/m^3) needs more than 20000 substeps a
    frame: exit 3 with the blow-up message at the first simulated frame, the first frame kept in surface.h5
    (readable, incomplete) and no report."""
    folder, mesh, frames = files
    out = tmp_path / "stiff"
    status, _, stderr = _run(capsys, folder / "bar.vtu", folder / "sway.npz", "-o", out, "--youngs-modulus", "1e12",
                             "--density", "1")
    assert status == 3, stderr
    assert "crowd secondary: simulation blew up: bar: the simulation blew up at frame 2" in stderr, stderr
    assert len(stderr.strip().splitlines()) == 1 and "more than 20000" in stderr
    cache = read_surface_cache(out / "surface.h5")
    assert cache["frames_done"] == 1 and not cache["complete"]
    np.testing.assert_allclose(cache["points"][0], frames[0], atol=1e-6)
    assert not (out / "report.json").exists()


def _bad_npz(folder, name, **arrays):
    path = folder / name
    np.savez(path, **arrays)
    return path


def _truncated(source, path):
    path.write_bytes(source.read_bytes()[:300])
    return path


def test_bad_inputs_name_the_file_and_write_nothing(files, tmp_path, capsys):
    folder, mesh, frames = files
    bar = folder / "bar.vtu"
    nan = frames.copy()
    nan[3, 5, 1] = np.nan
    cases = [
        (bar, _bad_npz(tmp_path, "count.npz", frames=frames[:, :-1], fps=24.0),
         f"{frames.shape[1] - 1} vertices per frame, expected {frames.shape[1]}"),
        (bar, _bad_npz(tmp_path, "nan.npz", frames=nan, fps=24.0), r"frames\[3\] vertex 5 is not finite"),
        (bar, _bad_npz(tmp_path, "one.npz", frames=frames[:1], fps=24.0), "1 frame"),
        (bar, _bad_npz(tmp_path, "fps.npz", frames=frames, fps=0.0), "fps: expected a finite frame rate > 0"),
        (bar, _bad_npz(tmp_path, "nofps.npz", frames=frames), "missing key 'fps'"),
        (bar, tmp_path / "missing.npz", "animation file not found"),
        (bar, _truncated(folder / "sway.npz", tmp_path / "cut.npz"), "not a readable npz file|cannot read an array"),
        (tmp_path / "missing.vtu", folder / "sway.npz", "character file not found"),
    ]
    # A tet mesh with no interior vertex, and one whose boundary is not a closed manifold (two cubes that
    # share only an edge).
    write_tet_mesh(tmp_path / "thin.vtu", box_tet_mesh((2, 1, 1), size=(0.2, 0.1, 0.1)))
    cases.append((tmp_path / "thin.vtu", folder / "sway.npz", "no interior vertices"))
    cube = bcc_tet_mesh((1, 1, 1), spacing=0.1)
    vertices = np.concatenate([cube.vertices, cube.vertices + [0.1, 0.1, 0.0]])
    unique, inverse = np.unique(np.round(vertices, 9), axis=0, return_inverse=True)
    tets = inverse.reshape(-1)[np.concatenate([cube.tets, cube.tets + cube.vertex_count])]
    write_tet_mesh(tmp_path / "pinched.vtu", TetMesh(unique, tets))
    cases.append((tmp_path / "pinched.vtu", folder / "sway.npz", "boundary surface is not closed"))
    for i, (character, animation, message) in enumerate(cases):
        out = tmp_path / f"out{i}"
        status, _, stderr = _run(capsys, character, animation, "-o", out)
        assert status == 2, (message, stderr)
        assert "Traceback" not in stderr
        named = animation if "animation" in message or "fps" in message or "frame" in message else character
        assert str(named) in stderr or str(character) in stderr or str(animation) in stderr, stderr
        assert pytest.importorskip("re").search(message, stderr), (message, stderr)
        assert not out.exists()  # inputs are checked before anything is written


def test_paint_file_and_mesh_attribute_paint_the_character(tmp_path):
    """A paint file reads a vertex attribute of the mesh file (diffused from the surface) and brushes."""
    from crowd.character import load_character
    from crowd.paint_file import read_paint_file
    from crowd.secondary import PaintSpec, SecondarySettings, painted_values

    mesh = bcc_tet_mesh((3, 1, 1), spacing=0.2, origin=(0.0, -0.1, -0.1))
    follow = 0.25 + mesh.vertices[:, 0]  # affine: the diffusion from the surface must reproduce it inside
    write_tet_mesh(tmp_path / "bar.vtu", mesh, point_data={"follow": follow})
    (tmp_path / "paint.toml").write_text(
        '[rest_weight]\nsurface_attribute = "follow"\n\n'
        '[youngs_modulus]\nbrushes = [{shape = "sphere", center = [0.6, 0.0, 0.0], radius = 0.15, value = 3, '
        'mode = "multiply"}]\n')
    character = load_character(tmp_path / "bar.vtu")
    paint = painted_values(character, SecondarySettings(paint=read_paint_file(tmp_path / "paint.toml")))
    np.testing.assert_allclose(paint["rest_weight"], follow[mesh.tets].mean(axis=1), atol=1e-12)
    corner_e = np.where(np.linalg.norm(mesh.vertices - [0.6, 0.0, 0.0], axis=1) <= 0.15, 9e4, 3e4)
    np.testing.assert_allclose(paint["youngs_modulus"], corner_e[mesh.tets].mean(axis=1), rtol=1e-14)
    for text, message in [('[stiffness]\n', r"\[stiffness\]: not a paintable parameter"),
                          ('[damping]\ncolour = 1\n', "unknown key 'colour'"),
                          ('[damping]\nbrushes = [{shape = "sphere", value = 1}]\n',
                           r"\[damping\]\.brushes\[0\]: Brush.radius"),
                          ('[damping\n', "not valid TOML")]:
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(ValueError, match=message):
            read_paint_file(tmp_path / "bad.toml")
    with pytest.raises(ValueError, match="no vertex attribute 'missing'"):
        painted_values(character, SecondarySettings(paint={"rest_weight": PaintSpec(surface_attribute="missing")}))


def test_secondary_meshes_and_embeds_a_surface_character(tmp_path, capsys, taichi_f64):
    """An OBJ character is tet-meshed (cached next to the output) and its own vertices are the output."""
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
    ball.export(tmp_path / "ball.obj")
    times = np.arange(5) / 24.0
    frames = ball.vertices[None] + (0.05 * np.sin(2 * np.pi * times))[:, None, None] * np.array([0.0, 1.0, 0.0])
    np.savez(tmp_path / "bob.npz", frames=frames, fps=24.0)
    status, stdout, stderr = _run(capsys, tmp_path / "ball.obj", tmp_path / "bob.npz", "-o", tmp_path / "out",
                                  "--edge-length", "0.1", "--json")
    assert status == 0, stderr
    report = json.loads(stdout)
    assert report["correspondence"] == "embedded" and report["surface_points"] == len(ball.vertices)
    cache = read_surface_cache(tmp_path / "out" / "surface.h5")
    np.testing.assert_array_equal(cache["faces"], ball.faces)
    # Frame 0 is the animation's first pose: the tets start on their targets, and what the embedding cannot
    # show is transferred from the animation.
    np.testing.assert_allclose(cache["points"][0], frames[0], atol=1e-6)
    assert report["max_deviation"] < 0.05 * 0.4
    assert any((tmp_path / ".crowd-cache").iterdir())  # the tet mesh was cached for the next run


@pytest.mark.parametrize("suffix", [".npz", ".h5"])
def test_fps_that_replaces_a_stored_rate_is_warned_about(files, tmp_path, caplog, suffix):
    """--fps replacing the rate the file stores (24) retimes the animation: a warning says so and by how much;
    the same rate, or a sequence (which stores none), gives none."""
    import logging

    from crowd.animation import load_animation
    from cycles import Cycle, write_cycle

    folder, mesh, frames = files
    path = folder / "sway.npz"
    if suffix == ".h5":
        path = tmp_path / "sway.h5"
        remap = np.full(mesh.vertex_count, -1)
        remap[mesh.boundary_vertices] = np.arange(len(mesh.boundary_vertices))
        write_cycle(path, Cycle(frames[0], remap[mesh.boundary_faces], frames, fps=24.0, loop=False, name="sway"))
    count = frames.shape[1]
    with caplog.at_level(logging.WARNING, logger="crowd.animation"):
        retimed = load_animation(path, surface_count=count, fps=30.0)
        assert retimed.fps == 30.0
        np.testing.assert_allclose(retimed.frames, frames, atol=1e-6)
        assert [r.getMessage() for r in caplog.records] == [
            f"{path}: --fps 30 replaces the frame rate the file stores (24 fps): the animation plays 1.25x as fast "
            "as authored"]
        caplog.clear()
        assert load_animation(path, surface_count=count, fps=24.0).fps == 24.0
        assert load_animation(path, surface_count=count).fps == 24.0
        assert load_animation(folder / "sway.####.obj", surface_count=count, fps=30.0).fps == 30.0
        assert caplog.records == []
