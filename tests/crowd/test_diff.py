"""`crowd diff`: two shot caches compared vertex by vertex against analytic expectations (a self-diff is exactly
zero, a moved vertex is found with its exact distance, a rigid translation is |t| everywhere), the errors for
caches that cannot be compared, the plot, and the side-by-side render (A and B under one camera).

The caches are written directly with ShotCacheWriter (no simulation). Every coordinate lies on a 2^-10 m
grid and every perturbation is dyadic, so float32 storage is exact and the expected distances are exact too.
"""

import json
import math
import shutil
import struct

import h5py
import numpy as np
import pytest
import trimesh

from crowd.cli import main
from crowd.diff import diff_caches, vertex_distance
from crowd.render.camera import Camera, project
from crowd.render.font import GLYPH_HEIGHT, GLYPH_WIDTH, GLYPHS
from crowd.shot_cache import ShotCacheWriter

GRID = 1.0 / 1024.0
RADIUS = 0.3
SPHERE = trimesh.creation.icosphere(subdivisions=2, radius=RADIUS)
REST = np.round(SPHERE.vertices / GRID) * GRID  # on the grid: exact in float32
VERTEX_COUNT = len(REST)


def centres_at(frame, chars):
    """Character i at frame n: on the grid, moving along x."""
    return np.array([[1.0 * i - 1.0 + frame / 64.0, 0.3125, 0.25 * i] for i in range(chars)])


def write_cache(path, *, chars=3, frame_start=1, frame_count=5, fps=24.0, names=None, rest=None, done=None):
    """A shot cache of grid-rounded icospheres; ``rest``: {name: (rest points, faces)} replacing a character's
    surface; ``done``: frames to write (default all)."""
    names = names or [f"char{i}" for i in range(chars)]
    rest = rest or {}
    surfaces = {n: rest[n][0] if n in rest else REST for n in names}
    faces = {n: rest[n][1] if n in rest else SPHERE.faces for n in names}
    characters = [{"name": n, "faces": faces[n], "rest_points": surfaces[n], "asset": "ico", "cycle": "none",
                   "mode": "crowd"} for n in names]
    scene = {"path": str(path), "shot": {"frame_start": frame_start, "fps": fps}, "colliders": []}
    with ShotCacheWriter(path, characters=characters, fps=fps, frame_start=frame_start,
                         frame_end=frame_start + frame_count - 1, scene_json=scene) as cache:
        for k in range(frame_count if done is None else done):
            centres = centres_at(frame_start + k, len(names))
            cache.write_frame(k, [(n, surfaces[n] + centres[i], centres[i], 0.0) for i, n in enumerate(names)])
    return path


def perturbed_copy(source, target, edit):
    shutil.copy(source, target)
    with h5py.File(target, "r+") as f:
        edit(f)
    return target


def run(capsys, *argv):
    status = main(["diff", *map(str, argv)])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return status, out, err


# -- the computation, against analytic values -------------------------------------------------------------------

def test_vertex_distance_is_the_euclidean_distance_of_corresponding_vertices():
    a = np.zeros((4, 3))
    b = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    assert vertex_distance(a, b) == (5.0, math.sqrt((25.0 + 1.0) / 4.0), 1)
    b[2, 0] = np.nan
    largest, rms, i_max = vertex_distance(a, b)
    assert math.isnan(largest) and math.isnan(rms) and i_max == 2  # a blown-up surface is found, not hidden


def test_a_cache_against_itself_is_zero_everywhere(tmp_path, capsys):
    a = write_cache(tmp_path / "a.h5")
    copy = tmp_path / "copy.h5"
    shutil.copy(a, copy)
    for other in (a, copy):
        d = diff_caches(a, other)
        assert d.frames.tolist() == [1, 2, 3, 4, 5] and d.names == ("char0", "char1", "char2")
        assert d.vertex_counts == (VERTEX_COUNT,) * 3
        assert not d.max_distance.any() and not d.rms_distance.any() and not d.max_offset.any()
        assert d.identical() and d.largest == 0.0 and d.worst() is None
        assert all(r["worst_frame"] is None and r["max_distance"] == 0.0 and r["rms_distance"] == 0.0
                   for r in d.character_rows())
    status, out, _ = run(capsys, a, copy)
    assert status == 0 and "overall: identical" in out and "5 common frames 1..5" in out
    status, out, _ = run(capsys, a, copy, "--json", "--per-frame")
    report = json.loads(out)
    assert status == 0 and report["identical"] and report["largest"] == 0.0 and report["worst"] is None
    assert len(report["per_frame"]) == 15 and all(r["max_distance"] == 0.0 for r in report["per_frame"])


def test_one_moved_vertex_is_found_with_its_exact_distance(tmp_path, capsys):
    a = write_cache(tmp_path / "a.h5")
    k, frame, offset = 37, 3, np.array([3.0, 0.0, -4.0]) / 64.0  # |offset| = 5/64 m exactly

    def move(f):
        f["characters/char1/points"][frame - 1, k] += offset.astype(np.float32)

    b = perturbed_copy(a, tmp_path / "b.h5", move)
    d = diff_caches(a, b)
    distance = 5.0 / 64.0
    c, i = 1, frame - 1
    assert d.max_distance[c, i] == distance and d.max_vertex[c, i] == k
    assert np.array_equal(d.max_position[c, i], REST[k] + centres_at(frame, 3)[1])  # where it is, in A
    assert np.array_equal(d.max_offset[c, i], offset)
    assert d.rms_distance[c, i] == pytest.approx(distance / math.sqrt(VERTEX_COUNT), rel=1e-14)
    others = np.ones_like(d.max_distance, bool)
    others[c, i] = False
    assert not d.max_distance[others].any() and not d.rms_distance[others].any()  # zero elsewhere
    rows = {r["name"]: r for r in d.character_rows()}
    assert rows["char1"]["worst_frame"] == frame and rows["char1"]["max_vertex"] == k
    # RMS over every (vertex, frame) pair: one non-zero distance among VERTEX_COUNT * 5
    assert rows["char1"]["rms_distance"] == pytest.approx(distance / math.sqrt(5 * VERTEX_COUNT), rel=1e-14)
    assert rows["char0"]["worst_frame"] is None and d.worst()["name"] == "char1"

    status, out, _ = run(capsys, a, b)
    assert status == 1 and "DIFFERENT" in out
    row = next(line.split() for line in out.splitlines() if line.strip().startswith("char1 "))
    assert row[2:5] == [str(frame), "0.07812", str(k)]
    assert f"char1, frame {frame}, vertex {k}" in out
    assert run(capsys, a, b, "--tolerance", 0.079)[0] == 0  # below the tolerance: identical
    assert run(capsys, a, b, "--tolerance", 0.078)[0] == 1
    status, out, _ = run(capsys, a, b, "--json")
    report = json.loads(out)
    assert report["worst"]["max_distance"] == distance and report["worst"]["max_vertex"] == k
    assert report["worst"]["max_offset"] == offset.tolist() and report["identical"] is False
    # B against A: the same distance, the position now B's
    back = diff_caches(b, a)
    assert back.max_distance[c, i] == distance and np.array_equal(back.max_offset[c, i], -offset)


def test_a_rigid_translation_is_its_length_in_every_frame(tmp_path):
    a = write_cache(tmp_path / "a.h5")
    t = np.array([3.0, 4.0, 12.0]) / 16.0  # |t| = 13/16 m

    def translate(f):
        f["characters/char2/points"][...] += t.astype(np.float32)

    d = diff_caches(a, perturbed_copy(a, tmp_path / "b.h5", translate))
    assert np.array_equal(d.max_distance[2], np.full(5, 13.0 / 16.0))
    assert d.rms_distance[2] == pytest.approx(np.full(5, 13.0 / 16.0), rel=1e-14)
    assert not d.max_distance[:2].any()
    assert np.allclose(d.max_offset[2], t, rtol=0, atol=0)


def test_only_the_common_and_requested_frames_are_compared(tmp_path, capsys):
    a = write_cache(tmp_path / "a.h5", frame_start=1, frame_count=6)
    b = write_cache(tmp_path / "b.h5", frame_start=3, frame_count=6)  # the same motion over frames 3..8
    d = diff_caches(a, b)
    assert d.frames.tolist() == [3, 4, 5, 6] and d.frames_a == (1, 6) and d.frames_b == (3, 8)
    assert d.identical()
    partial = write_cache(tmp_path / "partial.h5", frame_count=6, done=4)  # a run still being written
    assert diff_caches(a, partial).frames.tolist() == [1, 2, 3, 4]
    assert diff_caches(a, b, frame_start=4, frame_end=5).frames.tolist() == [4, 5]
    status, _, err = run(capsys, a, b, "--frame-end", 7)
    assert status == 2 and "--frame-end 7" in err and "3..6" in err


def test_a_cache_still_being_written_is_compared_over_its_written_frames(tmp_path):
    # crowd run keeps shot.h5 open for writing; another process diffs the frames written so far.
    import os
    import subprocess
    import sys
    from pathlib import Path

    a = write_cache(tmp_path / "a.h5", chars=1)
    sphere = {"name": "char0", "faces": SPHERE.faces, "rest_points": REST, "asset": "ico", "cycle": "none",
              "mode": "crowd"}
    with ShotCacheWriter(tmp_path / "b.h5", characters=[sphere], fps=24.0, frame_start=1, frame_end=5,
                         scene_json={}) as cache:
        for k in range(3):
            centre = centres_at(k + 1, 1)[0] + (0.5 if k == 2 else 0.0)  # frame 3 is 0.5 m off along x, y, z
            cache.write_frame(k, [("char0", REST + centre, centre, 0.0)])
        root = Path(__file__).resolve().parents[2]
        env = {**os.environ, "PYTHONPATH": str(root)}
        done = subprocess.run([sys.executable, "-m", "crowd", "diff", str(a), str(tmp_path / "b.h5"), "--json"],
                              capture_output=True, text=True, env=env, cwd=root, timeout=120)
    assert done.returncode == 1, done.stderr
    report = json.loads(done.stdout)
    assert report["frames"] == [1, 3] and report["frames_b"] == [1, 3]
    assert report["worst"]["worst_frame"] == 3 and report["largest"] == pytest.approx(0.5 * math.sqrt(3.0))


# -- caches that cannot be compared -----------------------------------------------------------------------------

def test_caches_that_cannot_be_compared_give_an_error_naming_the_file(tmp_path, capsys):
    a = write_cache(tmp_path / "a.h5")

    def error(*argv):
        status, _, err = run(capsys, *argv)
        assert status == 2 and err.startswith("crowd diff: error: ")
        return err

    fewer = write_cache(tmp_path / "fewer.h5", names=["char0", "char1"])
    err = error(a, fewer)
    assert f"only {a} has char2" in err and "--characters" in err
    assert run(capsys, a, fewer, "--characters", "char0", "char1")[0] == 0  # restricted: they match
    err = error(a, fewer, "--characters", "char2")
    assert str(fewer) in err and "char2" in err

    coarse = trimesh.creation.icosphere(subdivisions=1, radius=RADIUS)
    other = write_cache(tmp_path / "other.h5", rest={"char1": (np.round(coarse.vertices / GRID) * GRID, coarse.faces)})
    err = error(a, other)
    assert str(other) in err and "characters/char1/points" in err and f"{VERTEX_COUNT}" in err
    assert run(capsys, a, other, "--characters", "char0", "char2")[0] == 0

    late = write_cache(tmp_path / "late.h5", frame_start=10, frame_count=3)
    err = error(a, late)
    assert "no frames in common" in err and str(late) in err and "1..5" in err and "10..12" in err

    slow = write_cache(tmp_path / "slow.h5", fps=30.0)
    assert str(slow) in (err := error(a, slow)) and "fps 30" in err

    text = tmp_path / "notes.h5"
    text.write_text("not a cache")
    assert str(text) in error(a, text)
    surface = tmp_path / "surface.h5"
    with h5py.File(surface, "w") as f:
        f.attrs["format"] = "crowdsim.surface"
    assert str(surface) in (err := error(surface, a)) and "crowdsim.shot" in err
    assert "not found" in error(a, tmp_path / "missing.h5")
    assert "--tolerance" in error(a, a, "--tolerance", -1)


def test_a_failure_exits_2_not_1_which_means_different(tmp_path, capsys, monkeypatch):
    import crowd.diff

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(crowd.diff, "diff_caches", broken)
    a = write_cache(tmp_path / "a.h5", chars=1, frame_count=2)
    status, _, err = run(capsys, a, a)
    assert status == 2 and "failed: RuntimeError: disk on fire" in err


# -- the plot ---------------------------------------------------------------------------------------------------

def test_the_plot_is_a_png_of_the_requested_size(tmp_path, capsys, monkeypatch):
    imageio = pytest.importorskip("imageio.v3")
    pytest.importorskip("matplotlib")
    a = write_cache(tmp_path / "a.h5")
    b = perturbed_copy(a, tmp_path / "b.h5", lambda f: f["characters/char0/points"].__setitem__(
        (slice(None), 5), f["characters/char0/points"][:, 5] + np.float32(0.125)))
    plot = tmp_path / "diff.png"
    status, out, _ = run(capsys, a, b, "--plot", plot, "--plot-size", 640, 480)
    assert status == 1 and f"wrote {plot}" in out
    data = plot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", data[16:24]) == (640, 480)
    image = imageio.imread(plot)
    assert image.shape[:2] == (480, 640) and image[..., :3].std() > 5.0  # something is drawn
    status, _, err = run(capsys, a, b, "--plot", plot)
    assert status == 2 and str(plot) in err and "--overwrite" in err
    assert run(capsys, a, b, "--plot", plot, "--overwrite")[0] == 1

    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # importing it now raises ImportError
    status, _, err = run(capsys, a, b, "--plot", tmp_path / "other.png")
    assert status == 2 and "pip install 'crowdsim[preview]'" in err and "matplotlib" in err


# -- side by side -----------------------------------------------------------------------------------------------

WIDTH, HEIGHT = 320, 180
EYE, TARGET = (1.0, 1.6, 3.2), (0.0, 0.3, 0.25)
#: The labels (two lines at scale 1: 2 + 9 + 1 + 9 pixels) sit above this row.
LABEL_ROWS = 22


def _first_glyph(image):
    """OCR of the first glyph of the top label line (scale 1: its box at (2, 2), one pixel of padding)."""
    rows, cols = 3 + np.arange(GLYPH_HEIGHT), 3 + np.arange(GLYPH_WIDTH)
    cell = image[np.ix_(rows, cols)].min(axis=2) > 200
    return next((c for c, g in GLYPHS.items() if np.array_equal(g, cell)), None)


def _bounds(path):
    with h5py.File(path) as f:
        points = np.concatenate([g["points"][()].reshape(-1, 3) for g in f["characters"].values()])
    return points.min(axis=0), points.max(axis=0)


def _still(capsys, a, b, out, frame):
    status, _, err = run(capsys, a, b, "--side-by-side", out, "--still", frame, "--width", WIDTH, "--height", HEIGHT,
                         "--camera-eye", *EYE, "--camera-target", *TARGET, "--overwrite")
    assert status in (0, 1), err
    import imageio.v3 as imageio

    return status, imageio.imread(out)


def test_side_by_side_of_a_cache_against_itself_shows_the_same_picture_twice(tmp_path, capsys, taichi_f64):
    pytest.importorskip("imageio")
    a = write_cache(tmp_path / "a.h5")
    status, image = _still(capsys, a, a, tmp_path / "self.png", 2)
    assert status == 0 and image.shape == (HEIGHT, 2 * WIDTH, 3)
    left, right = image[:, :WIDTH], image[:, WIDTH:]
    assert np.array_equal(left[LABEL_ROWS:], right[LABEL_ROWS:])  # one camera, the same shot
    assert (left[LABEL_ROWS:].std(axis=(0, 1)) > 5.0).any()  # and not a blank picture
    assert _first_glyph(left) == "A" and _first_glyph(right) == "B"


def test_side_by_side_shows_a_perturbation_in_b_where_it_projects(tmp_path, capsys, taichi_f64):
    pytest.importorskip("imageio")
    a = write_cache(tmp_path / "a.h5")
    frame, c = 3, 1
    centre = centres_at(frame, 3)[c]
    towards_eye = (np.asarray(EYE) - centre) / np.linalg.norm(np.asarray(EYE) - centre)
    k = int(np.argmax(REST @ towards_eye))  # the vertex facing the camera
    dent = -np.round(0.4 * REST[k] / GRID) * GRID  # pushed 40 % of the way to the centre

    def move(f):
        f["characters/char1/points"][frame - 1, k] += dent.astype(np.float32)

    b = perturbed_copy(a, tmp_path / "b.h5", move)
    assert np.array_equal(_bounds(a), _bounds(b))  # an inward dent leaves the bounds, hence the ground, alone
    _, same = _still(capsys, a, a, tmp_path / "self.png", frame)
    status, image = _still(capsys, a, b, tmp_path / "dent.png", frame)
    assert status == 1
    changed = np.any(image != same, axis=2)
    changed[:LABEL_ROWS] = False  # B's label says how large the difference is
    rows, cols = np.nonzero(changed)
    assert len(rows) > 0 and cols.min() >= WIDTH  # only the right half (B) changed
    x, y = cols + 0.5 - WIDTH, rows + 0.5  # pixel centres in B's view
    camera = Camera(eye=EYE, target=TARGET, fov=40.0)
    # B marks the moved vertex with a white circle of 7 pixels (scale 1) in a black one of 8.5 round where it
    # projects in B
    (xm, ym), = project(camera, [REST[k] + dent + centre], WIDTH, HEIGHT)[0]
    to_mark = np.hypot(x - xm, y - ym)
    marked = np.zeros(len(x), bool)
    for radius, colour in ((7.0, 255), (8.5, 0)):
        on_circle = np.abs(to_mark - radius) <= 0.75
        painted = np.all(image[rows, cols] == colour, axis=1)
        assert np.array_equal(on_circle, painted) and painted.sum() > 2 * math.pi * radius * 0.8
        assert abs(x[painted].mean() - xm) < 0.5 and abs(y[painted].mean() - ym) < 0.5
        marked |= painted
    # ... and every other change lies inside the projection of the moved vertex's ring of triangles
    ring = np.unique(SPHERE.faces[np.any(SPHERE.faces == k, axis=1)])
    pixels, _ = project(camera, np.r_[REST[ring] + centre, [REST[k] + dent + centre]], WIDTH, HEIGHT)
    (x0, y0), = project(camera, [REST[k] + centre], WIDTH, HEIGHT)[0]
    reach = np.max(np.hypot(*(pixels - [x0, y0]).T)) + 1.5
    distance = np.hypot(x - x0, y - y0)[~marked]
    assert len(distance) > 0 and distance.max() <= reach, (distance.max(), reach)


def test_side_by_side_movie_and_folder(tmp_path, capsys, taichi_f64):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    a = write_cache(tmp_path / "a.h5", chars=2, frame_count=4)
    movie = tmp_path / "ab.mp4"
    size = ("--width", 160, "--height", 96)
    status, out, _ = run(capsys, a, a, "--side-by-side", movie, "--frame-start", 2, *size)
    assert status == 0 and f"wrote {movie}" in out and "3 frames 2..4" in out
    reader = imageio.get_reader(movie)
    decoded = [frame for frame in reader]  # list(reader) would size itself by the unknown (inf) frame count
    assert reader.get_meta_data()["fps"] == pytest.approx(24.0)
    reader.close()
    assert len(decoded) == 3 and all(f.shape == (96, 320, 3) for f in decoded)
    folder = tmp_path / "frames"
    assert run(capsys, a, a, "--side-by-side", folder, "--frame-end", 2, *size)[0] == 0
    assert sorted(p.name for p in folder.iterdir()) == ["frame_0001.png", "frame_0002.png"]
    status, _, err = run(capsys, a, a, "--side-by-side", folder, "--frame-end", 2, *size)
    assert status == 2 and "frame_0001.png" in err and "--overwrite" in err
    status, _, err = run(capsys, a, a, "--side-by-side", movie, "--still", 2, *size, "--overwrite")
    assert status == 2 and "--still" in err
