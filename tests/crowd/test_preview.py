"""`crowd preview` and the diagnostics plot: the rasterizer against pinhole projection maths and known geometry
(colours where centroids project, occlusion, motion, a readable burnt-in frame number), the MP4 / PNG outputs
read back by independent decoders, the plot, and the command's errors."""

import json

import h5py
import numpy as np
import pytest
import trimesh

from crowd.cli import main
from crowd.render.camera import Camera, auto_camera, project
from crowd.render.font import GLYPH_HEIGHT, GLYPH_WIDTH, GLYPHS
from crowd.render.palette import GROUND, character_hue, hue_of
from crowd.render.preview import label_scale
from crowd.shot_cache import ShotCacheWriter

RADIUS = 0.3
SPHERE = trimesh.creation.icosphere(subdivisions=3, radius=RADIUS)


def _plane(**motion):
    keys = {"times": [0.0], "translations": [[0.0, 0.0, 0.0]], "rotations": [[0.0, 0.0, 1.0, 0.0]], **motion}
    return {"kind": "plane", "friction": 0.3, "thickness": 0.0,
            "parameters": [["point", [0.0, 0.0, 0.0]], ["normal", [0.0, 1.0, 0.0]]], **keys}


def _sphere_collider(centre, radius):
    return {"kind": "sphere", "friction": 0.3, "thickness": 0.0, "parameters": [["radius", radius]],
            "times": [0.0], "translations": [list(centre)], "rotations": [[0.0, 0.0, 1.0, 0.0]]}


def write_cache(path, centres, *, colliders=(), frame_start=1, frames=None):
    """A shot cache of icospheres of RADIUS: centres [m] (frame_count, characters, 3); ``frames``: the
    per-frame numbers {name: (frame_count,)} or None for none written."""
    centres = np.asarray(centres, float)
    count, chars = centres.shape[:2]
    names = [f"char{i}" for i in range(chars)]
    scene = {"path": str(path), "shot": {"frame_start": frame_start, "fps": 24.0}, "colliders": list(colliders)}
    characters = [{"name": n, "faces": SPHERE.faces, "rest_points": SPHERE.vertices, "asset": "ico", "cycle": "none",
                   "mode": "crowd"} for n in names]
    with ShotCacheWriter(path, characters=characters, fps=24.0, frame_start=frame_start,
                         frame_end=frame_start + count - 1, scene_json=scene) as cache:
        for k in range(count):
            rows = [(n, SPHERE.vertices + centres[k, i], centres[k, i], 0.01 * (i + 1) * k)
                    for i, n in enumerate(names)]
            cache.write_frame(k, rows, None if frames is None else {key: v[k] for key, v in frames.items()})
    return path


def _hue_distance(a, b):
    d = np.abs(np.asarray(a) - np.asarray(b)) % 360.0
    return np.minimum(d, 360.0 - d)


def _frames(cache, numbers, width=320, height=180, **options):
    from crowd.render.preview import render_frames
    from crowd.render.shot_scene import ShotFrames

    with ShotFrames(cache) as frames:
        bounds = frames.bounds()
        images = {f: image for f, image, _ in render_frames(frames, numbers, width=width, height=height, **options)}
    return images, bounds


def _read_label(image):
    """OCR of the burnt-in label: each 5 x 7 cell sampled at its font-pixel centres, matched to the font."""
    s = label_scale(image.shape[0])
    x0 = y0 = 2 * s + s
    inverse = {tuple(g.reshape(-1)): c for c, g in GLYPHS.items()}
    text = ""
    while x0 + GLYPH_WIDTH * s <= image.shape[1]:
        rows = y0 + s * np.arange(GLYPH_HEIGHT) + s // 2
        cols = x0 + s * np.arange(GLYPH_WIDTH) + s // 2
        cell = image[np.ix_(rows, cols)].min(axis=2) > 200
        if tuple(cell.reshape(-1)) not in inverse:
            break
        text += inverse[tuple(cell.reshape(-1))]
        x0 += (GLYPH_WIDTH + 1) * s
    return text.strip()


# -- the camera: pinhole maths ---------------------------------------------------------------------------------

def test_projection_is_the_pinhole_model():
    # Looking down -z from z = 5 with a 90 degree field of view: x_pixel = (x / depth + 1) / 2 * width.
    cam = Camera(eye=(0, 0, 5), target=(0, 0, 0), fov=90.0, near=0.1, far=100.0)
    pixels, depth = project(cam, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0, 0, 10.0]], 200, 100)
    # aspect 2: the horizontal half-extent at depth 5 is 10 m, the vertical one 5 m
    assert pixels[0] == pytest.approx([100.0 + 100.0 * 1.0 / 10.0, 50.0])
    assert pixels[1] == pytest.approx([100.0, 50.0 - 50.0 * 1.0 / 5.0])
    assert pixels[2] == pytest.approx([100.0, 50.0])
    assert -1.0 < depth[2] < 1.0 and np.isnan(depth[3])  # behind the eye


def test_auto_camera_frames_the_box_from_above_at_three_quarters():
    lower, upper = np.array([-3.0, 0.0, -1.0]), np.array([5.0, 2.0, 4.0])
    cam = auto_camera(lower, upper, 1280, 720)
    corners = np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1])
                        for z in (lower[2], upper[2])])
    pixels, depth = project(cam, corners, 1280, 720)
    assert (pixels >= 0).all() and (pixels[:, 0] <= 1280).all() and (pixels[:, 1] <= 720).all()
    assert (np.abs(depth) < 1.0).all()
    view = np.subtract(cam.eye, cam.target)
    assert np.allclose(cam.target, 0.5 * (lower + upper))
    assert 0.2 < view[1] / np.linalg.norm(view) < 0.8 and view[0] > 0 and view[2] > 0  # elevated, 3/4


# -- the rasterizer against known geometry ---------------------------------------------------------------------

def test_each_character_shows_its_colour_where_its_centroid_projects(tmp_path, taichi_f64):
    centres = [[[-1.0, 0.3, 0.0], [0.0, 0.3, 0.5], [1.0, 0.3, -0.5], [0.5, 0.3, 1.2]]]
    cache = write_cache(tmp_path / "shot.h5", centres, colliders=[_plane()])
    images, bounds = _frames(cache, [1])
    image = images[1]
    cam = auto_camera(*bounds, 320, 180)
    pixels, _ = project(cam, np.asarray(centres[0]), 320, 180)
    for i, (x, y) in enumerate(pixels.astype(int)):
        assert _hue_distance(hue_of(image[y, x]), character_hue(i)) < 4.0, f"character {i} at pixel {x, y}"
    # Not blank: many colours; the ground (grey, no hue) shows between and in front of the characters.
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50
    (gx, gy), = project(cam, [[0.0, 0.0, 2.5]], 320, 180)[0].astype(int)
    ground = image[gy, gx].astype(float)
    assert np.ptp(ground) < 6 and ground.mean() < 255 * max(GROUND) + 1


def test_colliders_are_rebuilt_from_the_resolved_scene(tmp_path, taichi_f64, caplog):
    # A sphere collider, and a mesh collider read from a file next to the scene; a missing file is skipped.
    trimesh.creation.box(extents=(0.6, 0.6, 0.6)).export(tmp_path / "crate.obj")
    mesh = {**_sphere_collider((-1.6, 0.4, -0.6), 1.0), "kind": "mesh", "parameters": [["file", "crate.obj"]]}
    lost = {**mesh, "parameters": [["file", "missing.obj"]]}
    centres = [[[-1.0, 0.3, 0.0], [1.0, 0.3, 0.0]]]
    cache = write_cache(tmp_path / "shot.h5", centres,
                        colliders=[_plane(), _sphere_collider((0.0, 0.5, 0.8), 0.4), mesh, lost])
    images, bounds = _frames(cache, [1])
    assert "collider 3 (mesh) is not drawn" in caplog.text and "missing.obj" in caplog.text
    bare, _ = _frames(write_cache(tmp_path / "bare.h5", centres, colliders=[_plane()]), [1])
    cam = auto_camera(*bounds, 320, 180)  # the same camera: it frames the characters only
    for centre in ((0.0, 0.5, 0.8), (-1.6, 0.4, -0.6)):
        (x, y), = project(cam, [centre], 320, 180)[0].astype(int)
        pixel = images[1][y, x].astype(float)
        assert np.ptp(pixel) < 30 and pixel.min() > 40, centre  # the neutral collider colour, no character hue
        assert np.abs(pixel - bare[1][y, x]).max() > 10, centre  # and not the ground seen without colliders


def test_the_depth_test_keeps_the_nearest_surface_whatever_the_draw_order(taichi_f64):
    from crowd.render.palette import character_colour
    from crowd.render.renderer import Material, Renderer

    cam = Camera(eye=(0.0, 1.0, 6.0), target=(0.0, 1.0, 0.0), fov=40.0, near=0.1, far=50.0)
    near = SPHERE.vertices * (0.5 / RADIUS) + [0.0, 1.0, 2.0]
    far = SPHERE.vertices * (1.5 / RADIUS) + [0.0, 1.0, -2.0]
    faces = np.concatenate([SPHERE.faces, SPHERE.faces + len(SPHERE.vertices)])
    material = np.repeat([0, 1], len(SPHERE.faces))
    renderer = Renderer(200, 200)
    for first, second, near_index in ((near, far, 0), (far, near, 1)):
        renderer.set_mesh(faces, material, [Material(tuple(character_colour(i))) for i in (0, 1)],
                          vertex_count=2 * len(SPHERE.vertices))
        image = renderer.render(np.concatenate([first, second]), cam)
        assert _hue_distance(hue_of(image[100, 100]), character_hue(near_index)) < 4.0
        # The far sphere's silhouette is bigger: a pixel inside it but outside the near one shows the far one.
        (x, y), = project(cam, [[0.0, 1.0 + 1.2, -2.0]], 200, 200)[0].astype(int)
        (_, y_near), = project(cam, [[0.0, 1.5, 2.0]], 200, 200)[0]
        assert y < y_near - 2
        assert _hue_distance(hue_of(image[y, x]), character_hue(1 - near_index)) < 4.0


def test_frames_change_where_the_characters_move(tmp_path, taichi_f64):
    centres = [[[-1.5 + 1.0 * k, 0.3, 0.0]] for k in range(4)]
    cache = write_cache(tmp_path / "shot.h5", centres, colliders=[_plane()])
    images, bounds = _frames(cache, [1, 4])
    cam = auto_camera(*bounds, 320, 180)
    pixels, _ = project(cam, [c[0] for c in centres], 320, 180)
    (x1, y1), (x4, y4) = pixels[0].astype(int), pixels[3].astype(int)
    assert _hue_distance(hue_of(images[1][y1, x1]), character_hue(0)) < 4.0
    assert _hue_distance(hue_of(images[4][y4, x4]), character_hue(0)) < 4.0
    assert np.isnan(hue_of(images[4][y1, x1])) or _hue_distance(hue_of(images[4][y1, x1]), character_hue(0)) > 30
    changed = np.any(images[1] != images[4], axis=2)
    assert changed[y1, x1] and changed[y4, x4] and changed.mean() > 0.005


def test_the_frame_number_is_burnt_in_and_reads_back(tmp_path, taichi_f64):
    cache = write_cache(tmp_path / "shot.h5", [[[0.0, 0.3, 0.0]]] * 12, colliders=[_plane()], frame_start=3)
    images, _ = _frames(cache, [3, 14], width=320, height=240)
    assert _read_label(images[3]) == "FRAME 3" and _read_label(images[14]) == "FRAME 14"
    # The scene is static: the frames differ only inside the label's box (top-left).
    rows, cols = np.nonzero(np.any(images[3] != images[14], axis=2))
    assert len(rows) > 0 and rows.max() < 12 * label_scale(240) and cols.max() < 9 * 6 * label_scale(240)


# -- the outputs, read back by independent decoders ------------------------------------------------------------

def test_mp4_decodes_back_with_the_frames_and_size(tmp_path, taichi_f64):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    centres = [[[-1.0 + 0.2 * k, 0.3, 0.0], [1.0, 0.3, 0.0]] for k in range(6)]
    cache = write_cache(tmp_path / "shot.h5", centres, colliders=[_plane()])
    out = tmp_path / "preview.mp4"
    assert main(["preview", str(cache), "-o", str(out), "--width", "320", "--height", "240"]) == 0
    reader = imageio.get_reader(out)
    decoded = [frame for frame in reader]
    assert reader.get_meta_data()["fps"] == pytest.approx(24.0)
    reader.close()
    assert len(decoded) == 6 and all(f.shape == (240, 320, 3) for f in decoded)
    with h5py.File(cache) as f:
        bounds = (np.min([f["characters"][n]["points"][()].min(axis=(0, 1)) for n in ("char0", "char1")], axis=0),
                  np.max([f["characters"][n]["points"][()].max(axis=(0, 1)) for n in ("char0", "char1")], axis=0))
    (x, y), = project(auto_camera(*bounds, 320, 240), [centres[5][1]], 320, 240)[0].astype(int)
    assert _hue_distance(hue_of(decoded[5][y, x]), character_hue(1)) < 15.0  # lossy yuv420p
    assert not (tmp_path / ".preview.partial.mp4").exists()


def test_png_still_and_folder_outputs(tmp_path, taichi_f64, capsys):
    imageio = pytest.importorskip("imageio.v3")
    cache = write_cache(tmp_path / "shot.h5", [[[0.2 * k, 0.3, 0.0]] for k in range(3)], colliders=[_plane()])
    still = tmp_path / "still.png"
    assert main(["preview", str(cache), "-o", str(still), "--still", "2", "--width", "160", "--height", "120"]) == 0
    images, _ = _frames(cache, [2], width=160, height=120)
    assert np.array_equal(imageio.imread(still), images[2])  # our PNG writer, read by pillow, bit for bit
    folder = tmp_path / "frames"
    assert main(["preview", str(cache), "-o", str(folder), "--frame-start", "2", "--width", "160",
                 "--height", "120"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["frame_0002.png", "frame_0003.png"]
    assert _read_label(imageio.imread(folder / "frame_0003.png")) == "FRAME 3"
    assert "frames 2..3" in capsys.readouterr().out


# -- the diagnostics plot --------------------------------------------------------------------------------------

def test_diagnostics_plot_shows_every_series(tmp_path):
    imageio = pytest.importorskip("imageio.v3")
    pytest.importorskip("matplotlib")
    from crowd.diagnostics import plot_diagnostics, read_diagnostics

    numbers = {"substeps": np.array([4, 4, 6, 5]), "contacts": np.array([0, 3, 12, 7]),
               "kinetic_energy": np.array([0.0, 1.5, 2.0, 1.0]), "elastic_energy": np.array([0.0, 0.2, 0.4, 0.3]),
               "seconds": np.array([0.1, 0.2, 0.3, 0.2])}
    cache = write_cache(tmp_path / "shot.h5", [[[0, 0.3, 0], [1, 0.3, 0]]] * 4, frames=numbers, frame_start=10)
    data = read_diagnostics(cache)
    assert data["frames"].tolist() == [10, 11, 12, 13] and data["missing"] == []
    assert data["series"]["contacts"].tolist() == [0, 3, 12, 7]
    assert np.allclose(data["local_deviation"][1], 0.02 * np.arange(4))
    summary = plot_diagnostics(cache, tmp_path / "plot.png", width=900, height=800)
    assert summary["missing"] == [] and "kinetic_energy" in summary["plotted"]
    image = imageio.imread(tmp_path / "plot.png")
    assert image.shape[:2] == (800, 900) and image[..., :3].std() > 5.0


def test_diagnostics_plot_names_what_an_older_cache_lacks(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    cache = write_cache(tmp_path / "shot.h5", [[[0, 0.3, 0]]] * 3)
    with h5py.File(cache, "r+") as f:
        del f["frames"]
    assert main(["preview", str(cache), "--plot", str(tmp_path / "plot.png")]) == 0
    out = capsys.readouterr().out
    assert "not in the cache: kinetic_energy, elastic_energy, contacts, substeps, seconds" in out
    assert (tmp_path / "plot.png").stat().st_size > 1000


# -- errors ----------------------------------------------------------------------------------------------------

def test_bad_inputs_give_clear_errors(tmp_path, taichi_f64, capsys):
    cache = write_cache(tmp_path / "shot.h5", [[[0, 0.3, 0]]] * 3)
    taken = tmp_path / "taken.png"
    taken.write_bytes(b"earlier work")

    def error(*argv):
        assert main(["preview", *map(str, argv)]) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err
        return err

    assert str(taken) in (e := error(cache, "-o", taken)) and "--overwrite" in e
    assert taken.read_bytes() == b"earlier work"
    assert "--frame-end 9" in (e := error(cache, "-o", tmp_path / "a.mp4", "--frame-end", 9)) and "1..3" in e
    assert "--frame-start 3 is after --frame-end 2" in error(cache, "-o", tmp_path / "a.mp4", "--frame-start", 3,
                                                              "--frame-end", 2)
    assert "--still" in error(cache, "-o", tmp_path / "a.mp4", "--still", 2)
    assert "-o/--output" in error(cache, "-o", tmp_path / "a.gif")
    assert "--width/--height" in error(cache, "-o", tmp_path / "a.mp4", "--width", 321)
    assert "not found" in error(tmp_path / "missing.h5", "-o", tmp_path / "a.png")
    (tmp_path / "other.h5").write_bytes(b"not hdf5")
    assert str(tmp_path / "other.h5") in error(tmp_path / "other.h5", "-o", tmp_path / "a.png")
    assert "--plot" in error(cache)
    assert "--camera-eye" in error(cache, "-o", tmp_path / "a.png", "--camera-eye", 0, 1, 0, "--camera-target",
                                   0, 1, 0)
    empty = tmp_path / "empty.h5"
    with ShotCacheWriter(empty, characters=[], fps=24.0, frame_start=1, frame_end=3, scene_json={}):
        pass
    assert "holds no frames" in error(empty, "-o", tmp_path / "a.png")


def test_a_missing_optional_package_names_the_extra(tmp_path, taichi_f64, capsys, monkeypatch):
    import sys

    cache = write_cache(tmp_path / "shot.h5", [[[0, 0.3, 0]]] * 2)
    for name in ("imageio", "imageio.v2", "imageio_ffmpeg", "matplotlib"):
        monkeypatch.setitem(sys.modules, name, None)  # importing it now raises ImportError
    for argv in (["-o", str(tmp_path / "a.mp4")], ["--plot", str(tmp_path / "p.png")]):
        assert main(["preview", str(cache), *argv]) == 2
        assert "pip install 'crowdsim[preview]'" in capsys.readouterr().err
    assert not (tmp_path / "a.mp4").exists()


def test_the_cache_scene_json_is_what_the_preview_reads(tmp_path):
    # The preview rebuilds colliders from the resolved scene exactly as crowd run writes it.
    from crowd.render.shot_scene import rebuild_colliders

    cache = write_cache(tmp_path / "shot.h5", [[[0, 0.3, 0]]], colliders=[_plane(), _sphere_collider((1, 2, 3), 0.5)])
    with h5py.File(cache) as f:
        scene = json.loads(f.attrs["scene"])
    colliders = rebuild_colliders(scene)
    assert [type(c).__name__ for c in colliders] == ["ColliderPlane", "ColliderSphere"]
    assert colliders[1].radius == 0.5 and np.allclose(colliders[1].pose(0.0)[1], [1, 2, 3])


def test_a_running_shots_cache_previews_its_written_frames(tmp_path):
    # crowd run keeps shot.h5 open for writing; another process previews the frames written so far.
    import os
    import subprocess
    import sys
    from pathlib import Path

    sphere = {"name": "char0", "faces": SPHERE.faces, "rest_points": SPHERE.vertices, "asset": "ico",
              "cycle": "none", "mode": "crowd"}
    path, folder = tmp_path / "shot.h5", tmp_path / "frames"
    with ShotCacheWriter(path, characters=[sphere], fps=24.0, frame_start=1, frame_end=5, scene_json={}) as cache:
        for k in range(2):
            cache.write_frame(k, [("char0", SPHERE.vertices, np.zeros(3), 0.0)])
        root = Path(__file__).resolve().parents[2]
        env = {**os.environ, "PYTHONPATH": str(root)}
        run = subprocess.run([sys.executable, "-m", "crowd", "preview", str(path), "-o", str(folder), "--width", "64",
                              "--height", "48"], capture_output=True, text=True, env=env, cwd=root, timeout=120)
    assert run.returncode == 0, run.stderr
    assert sorted(p.name for p in folder.iterdir()) == ["frame_0001.png", "frame_0002.png"]
