"""`crowd paint-preview`: the colours of the surface and cut panels against the parameter computed
independently (fem.paint with the scene's brushes on the placed character's rest tets), at pixels whose
visible point is found by an independent ray cast (surface) or ray-plane intersection and point location in
the tets (cut); the colour bar's ends and burnt-in numbers; a brush confined to one half of the body; the
characters resolved exactly as a shot resolves them; and the command's errors."""

import json
import struct
import zlib

import numpy as np
import pytest

from crowd.cli import main
from fem.paint import Brush, paint_vertex_values, vertex_to_tet

from .shot_assets import write_blob_library

SCALE = 1.2
#: youngs_modulus: 3e5 on the x >= 0 half (a hard box), 1e5 elsewhere. target_stiffness: a soft sphere brush.
HALF_BOX = dict(shape="box", center=[0.5, 0.4, 0.0], half_extents=[0.5, 1.0, 1.0], value=3e5)
SPHERE = dict(shape="sphere", center=[0.05, 0.5, 0.1], radius=0.12, falloff=0.15, value=5.0, mode="multiply")

SCENE = """
[shot]
frame_end = 4

[solver]
cache = "{cache}"

[defaults]
asset = "{asset}"
edge_length = 0.08

[[character]]
name = "a"
cycle = "sway"
scale = {scale}
position = [3.0, 0.0, 1.0]
heading = 40.0
paint.youngs_modulus.brushes = [{box}]
paint.target_stiffness.brushes = [{sphere}]

[[layout]]
kind = "grid"
count = 2
name = "crowd"
scale_range = [1.3, 1.3]
mirror_chance = 1.0
paint.target_stiffness.brushes = [{sphere}]

[[override]]
characters = ["crowd_00"]
paint.youngs_modulus.brushes = [{box}]
"""

WIDTH, HEIGHT = 320, 240


def _toml(d):
    """An inline TOML table of a brush (JSON numbers, strings and arrays are TOML)."""
    return "{" + ", ".join(f"{key} = {json.dumps(value)}" for key, value in d.items()) + "}"


@pytest.fixture(scope="module")
def setup(tmp_path_factory, taichi_f64):
    """The scene (its mesh cache shared by every test here, so the blob is meshed once) and the previews of
    both painted parameters of character "a"."""
    from crowd.paint_preview import paint_field, render_paint_preview
    from crowd.scene import read_scene

    folder = tmp_path_factory.mktemp("paint")
    blob_vertices, _ = write_blob_library(folder / "blob")
    path = folder / "scene.toml"
    path.write_text(SCENE.format(cache=folder / "cache", asset=folder / "blob", scale=SCALE, box=_toml(HALF_BOX),
                                 sphere=_toml(SPHERE)))
    scene = read_scene(path)
    previews = {}
    for parameter in ("youngs_modulus", "target_stiffness"):
        field = paint_field(scene, "a", parameter)
        previews[parameter] = (field, render_paint_preview(field, width=WIDTH, height=HEIGHT))
    return {"folder": folder, "path": path, "scene": scene, "blob": blob_vertices, "previews": previews}


# -- independent expectations --------------------------------------------------------------------------------

def _expected_paint(character, parameter, *, scale=SCALE):
    """(values as the solver has them, value at each surface point), from fem.paint directly, with the
    brushes in the asset's rest frame: on the placed character's vertices / ``scale``."""
    mesh = character.mesh
    rest = mesh.vertices / scale
    if parameter == "youngs_modulus":
        vertex = paint_vertex_values(rest, base=1e5, brushes=[Brush(**HALF_BOX)])
        tet = vertex_to_tet(mesh.tets, vertex)
        return tet, tet[character.surface_tets]
    vertex = paint_vertex_values(rest, base=900.0, brushes=[Brush(**SPHERE)])
    corners = vertex[mesh.tets[character.surface_tets]]
    return vertex, (character.surface_weights * corners).sum(axis=1)


def _colour(value, lo, hi):
    """The expected uint8 colour: viridis knots (checked against matplotlib below) interpolated per channel."""
    from crowd.paint_preview import VIRIDIS

    t = np.clip((np.asarray(value, float) - lo) / (hi - lo), 0.0, 1.0)
    knots = np.linspace(0.0, 1.0, len(VIRIDIS))
    rgb = np.stack([np.interp(t, knots, VIRIDIS[:, c]) for c in range(3)], axis=-1)
    return np.floor(rgb * 255.0 + 0.5)


def _rays(camera, pixels, width, height):
    """Eye (3,) and unit directions (N, 3) through pixel centres (N, 2) (integer pixel indices x, y)."""
    inverse = np.linalg.inv(camera.view_projection(width, height))
    ndc = np.c_[(pixels[:, 0] + 0.5) / width * 2.0 - 1.0, 1.0 - (pixels[:, 1] + 0.5) / height * 2.0]
    far = np.c_[ndc, np.ones(len(ndc)), np.ones(len(ndc))] @ inverse.T
    far = far[:, :3] / far[:, 3:]
    eye = np.asarray(camera.eye, float)
    direction = far - eye
    return eye, direction / np.linalg.norm(direction, axis=1, keepdims=True)


def _ray_cast(eye, directions, points, faces):
    """Nearest hit per ray (Moller-Trumbore over all faces): face (N,) (-1: none) and barycentrics (N, 3)."""
    p0, p1, p2 = (points[faces[:, k]] for k in range(3))
    e1, e2 = p1 - p0, p2 - p0
    hit_face = np.full(len(directions), -1)
    bary = np.zeros((len(directions), 3))
    for i, d in enumerate(directions):
        h = np.cross(d, e2)
        a = (e1 * h).sum(axis=1)
        ok = np.abs(a) > 1e-14
        f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
        s = eye - p0
        u = f * (s * h).sum(axis=1)
        q = np.cross(s, e1)
        v = f * (q @ d)
        t = f * (e2 * q).sum(axis=1)
        valid = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        if valid.any():
            j = np.flatnonzero(valid)[np.argmin(t[valid])]
            hit_face[i], bary[i] = j, (1.0 - u[j] - v[j], u[j], v[j])
    return hit_face, bary


def _panel(preview, name):
    return next(p for p in preview.panels if p.name.startswith(name))


def _pixel(preview, panel, xy):
    x0, y0 = panel.box[:2]
    return preview.image[y0 + xy[:, 1], x0 + xy[:, 0]].astype(int)


# -- tests ---------------------------------------------------------------------------------------------------

def test_the_field_is_fem_paint_on_the_asset_shown_on_the_scaled_character(setup):
    """The field is fem.paint's on the asset's own character (brushes are in its rest frame), shown on the
    placed character, which is the asset scaled (the same tets and vertices)."""
    for parameter, (field, _) in setup["previews"].items():
        character = field.character
        assert np.allclose(character.rest_surface, setup["blob"] * SCALE, atol=1e-12)
        expected, _ = _expected_paint(character, parameter)
        assert field.per == ("tet" if parameter == "youngs_modulus" else "vertex")
        assert np.allclose(field.values, expected, rtol=1e-12, atol=0.0)
        assert field.values.max() > field.values.min()


def test_layout_characters_are_resolved_and_painted_as_in_the_shot(setup):
    """Layout-generated, scaled and mirrored characters, one repainted by an [[override]]: their rest
    surfaces and paint equal the Shot's."""
    from crowd.paint_preview import paint_field
    from crowd.scene import read_scene
    from crowd.shot import Shot

    field = paint_field(setup["scene"], "crowd_01", "target_stiffness")
    assert np.allclose(field.character.rest_surface, setup["blob"] * [-1.3, 1.3, 1.3], atol=1e-12)
    head, rest = setup["path"].read_text().split("[[character]]")
    path = setup["folder"] / "layout_only.toml"  # the same layout without "a": a smaller Shot to build
    path.write_text(head + "[[layout]]" + rest.split("[[layout]]")[1])
    shot = Shot(read_scene(path))
    instance = next(i for i in shot.instances if i.config.name == "crowd_01")
    assert np.array_equal(instance.character.mesh.vertices, field.character.mesh.vertices)
    assert np.array_equal(instance.paint["target_stiffness"], field.values)
    overridden = paint_field(setup["scene"], "crowd_00", "youngs_modulus")
    assert overridden.painted == ("target_stiffness", "youngs_modulus"), "the override adds to the layout's paint"
    instance = next(i for i in shot.instances if i.config.name == "crowd_00")
    assert np.array_equal(instance.paint["youngs_modulus"], overridden.values)
    assert overridden.values.min() == 1e5 and overridden.values.max() == 3e5


@pytest.mark.parametrize("parameter", ["youngs_modulus", "target_stiffness"])
def test_surface_pixels_show_the_value_at_sampled_vertices(setup, parameter):
    field, preview = setup["previews"][parameter]
    character = field.character
    _, at_surface = _expected_paint(character, parameter)
    lo, hi = field.values.min(), field.values.max()
    points, faces = character.rest_surface, character.surface_faces
    normals = np.zeros_like(points)
    fn = np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
    for k in range(3):
        np.add.at(normals, faces[:, k], fn)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    from crowd.render.camera import project

    checked_values = []
    for view in ("front", "back"):
        panel = _panel(preview, view)
        w, h = panel.box[2] - panel.box[0], panel.box[3] - panel.box[1]
        camera = panel.camera
        towards = np.asarray(camera.eye) - points
        facing = (normals * towards).sum(axis=1) / np.linalg.norm(towards, axis=1) > 0.3
        rng = np.random.default_rng(1)
        sample = rng.permutation(np.flatnonzero(facing))[:150]
        xy, _ = project(camera, points[sample], w, h)
        xy = np.floor(xy).astype(int)
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
        sample, xy = sample[inside], xy[inside]
        eye, directions = _rays(camera, xy, w, h)
        face, bary = _ray_cast(eye, directions, points, faces)
        # The pixel shows that vertex's neighbourhood: the visible face is one of the vertex's own faces.
        shows = np.array([f >= 0 and v in faces[f] for f, v in zip(face, sample)])
        assert shows.sum() >= 40, f"{view}: only {shows.sum()} sampled vertices are visible"
        expected_value = (bary[shows] * at_surface[faces[face[shows]]]).sum(axis=1)
        got = _pixel(preview, panel, xy[shows])
        diff = np.abs(got - _colour(expected_value, lo, hi))
        worst = int(diff.max(axis=1).argmax())
        assert diff.max() <= 1, (f"{view}: vertex {sample[shows][worst]} at pixel {xy[shows][worst]}: colour "
                                 f"{got[worst]}, expected {_colour(expected_value, lo, hi)[worst]} for "
                                 f"{expected_value[worst]:.6g}")
        checked_values.append(expected_value)
    values = np.concatenate(checked_values)
    assert values.max() - values.min() > 0.5 * (hi - lo), "the samples must cover the painted range"


@pytest.mark.parametrize("fraction", [0.5, 0.185, 0.0, 1.0])
def test_the_cut_covers_the_section_once(fraction):
    """Slicing a 0.3 x 0.4 x 0.2 m box of tets by a plane z = const gives triangles that tile its 0.12 m^2
    section exactly once, also through a layer of vertices (z = 0.1) and at its bottom and top faces; a
    linear field is exact at the corners."""
    from crowd.paint_preview import cut_plane, cut_tets
    from fem.generators import box_tet_mesh

    mesh = box_tet_mesh((3, 4, 2), (0.3, 0.4, 0.2))
    origin, normal, z = cut_plane(mesh, "z", fraction=fraction)
    assert z == pytest.approx(0.2 * fraction, abs=1e-9)
    section = cut_tets(mesh.vertices, mesh.tets, origin=origin, normal=normal)
    p = section.triangles
    assert np.allclose(p[:, :, 2], z, atol=1e-15)
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    assert area.sum() == pytest.approx(0.12, rel=1e-12)
    field = mesh.vertices @ [1.0, -2.0, 0.5]
    assert np.allclose(section.corner_values(field), p @ [1.0, -2.0, 0.5], atol=1e-14)
    x = mesh.vertices[mesh.tets[section.tets]]  # each triangle lies in its tet's bounding box
    assert (p.min(axis=1) >= x.min(axis=1) - 1e-15).all() and (p.max(axis=1) <= x.max(axis=1) + 1e-15).all()


def _tet_location(mesh, points):
    """Containing tet (N,) (-1: none) and barycentrics (N, 4) of points (N, 3), by brute force."""
    x = mesh.vertices[mesh.tets]
    m = np.linalg.inv(np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]], axis=2))
    tet, bary = np.full(len(points), -1), np.zeros((len(points), 4))
    for i, p in enumerate(points):
        b = np.einsum("tij,tj->ti", m, p - x[:, 0])
        full = np.c_[1.0 - b.sum(axis=1), b]
        j = int(full.min(axis=1).argmax())
        if full[j].min() >= -1e-12:
            tet[i], bary[i] = j, full[j]
    return tet, bary


@pytest.mark.parametrize("parameter", ["youngs_modulus", "target_stiffness"])
def test_cut_pixels_show_the_value_where_their_ray_meets_the_plane(setup, parameter):
    field, preview = setup["previews"][parameter]
    mesh = field.character.mesh
    values, _ = _expected_paint(field.character, parameter)
    lo, hi = values.min(), values.max()
    centre_z = 0.5 * (mesh.vertices[:, 2].min() + mesh.vertices[:, 2].max())
    assert np.allclose(preview.cut_normal, [0.0, 0.0, 1.0]) and preview.cut_origin[2] == pytest.approx(centre_z)
    panel = _panel(preview, "cut")
    w, h = panel.box[2] - panel.box[0], panel.box[3] - panel.box[1]
    rng = np.random.default_rng(2)
    xy = np.c_[rng.integers(0, w, 600), rng.integers(0, h, 600)]
    eye, directions = _rays(panel.camera, xy, w, h)
    hit = eye + directions * ((centre_z - eye[2]) / directions[:, 2])[:, None]
    tet, bary = _tet_location(mesh, hit)
    inside = (tet >= 0) & (bary.min(axis=1) > 0.03)  # well inside one tet: no ambiguity at tet faces
    assert inside.sum() >= 100
    if field.per == "tet":
        expected_value = values[tet[inside]]
    else:
        expected_value = (bary[inside] * values[mesh.tets[tet[inside]]]).sum(axis=1)
    got = _pixel(preview, panel, xy[inside])
    diff = np.abs(got - _colour(expected_value, lo, hi))
    assert diff.max() <= 1, f"cut: worst colour difference {diff.max()} at pixel {xy[inside][diff.max(1).argmax()]}"
    assert expected_value.max() - expected_value.min() > 0.5 * (hi - lo)
    # Where the plane misses the tets (by more than the widest embedding gap) no viridis colour is drawn:
    # only the background or the grey surface behind the cut (R = G = B).
    outside = np.abs(hit[:, 0]) > mesh.vertices[:, 0].max() + 0.05
    outside |= hit[:, 1] > mesh.vertices[:, 1].max() + 0.05
    assert outside.sum() >= 20
    rgb = _pixel(preview, panel, xy[outside])
    assert (rgb[:, 0] == rgb[:, 1]).all() and (rgb[:, 1] == rgb[:, 2]).all()


def _read_text(image, box):
    """OCR of a burnt-in label box (crowd.render.font: one font pixel of padding, 6 font pixels per glyph)."""
    from crowd.render.font import GLYPH_HEIGHT, GLYPH_WIDTH, GLYPHS
    from crowd.render.preview import label_scale

    s = label_scale(image.shape[0])
    inverse = {tuple(g.reshape(-1)): c for c, g in GLYPHS.items()}
    x, y, text = box[0] + s, box[1] + s, ""
    while x + GLYPH_WIDTH * s <= box[2]:
        rows, cols = y + s * np.arange(GLYPH_HEIGHT), x + s * np.arange(GLYPH_WIDTH)
        text += inverse.get(tuple((image[np.ix_(rows, cols)].min(axis=2) > 200).reshape(-1)), "?")
        x += (GLYPH_WIDTH + 1) * s
    return text


def test_colour_bar_ends_and_labels(setup):
    field, preview = setup["previews"]["youngs_modulus"]
    x0, y0, x1, y1 = preview.bar
    image = preview.image
    assert (image[y0, x0:x1] == _colour(1.0, 0.0, 1.0)).all(), "the bar's top row is the colormap's top"
    assert (image[y1 - 1, x0:x1] == _colour(0.0, 0.0, 1.0)).all(), "the bar's bottom row is its bottom"
    assert tuple(_colour(1.0, 0, 1)) == (253, 231, 37) and tuple(_colour(0.0, 0, 1)) == (68, 1, 84)
    middle = image[(y0 + y1 - 1) // 2, x0]
    assert np.abs(middle.astype(int) - _colour(0.5, 0, 1)).max() <= 2
    assert _read_text(image, preview.labels["max"]) == "3E+05"
    assert _read_text(image, preview.labels["min"]) == "1E+05"
    assert _read_text(image, preview.labels["title"]) == "A  YOUNGS_MODULUS (PA) PER TET"


def test_matplotlib_viridis_is_the_colormap():
    matplotlib = pytest.importorskip("matplotlib")
    t = np.linspace(0.0, 1.0, 256)
    reference = np.floor(matplotlib.colormaps["viridis"](t)[:, :3] * 255.0 + 0.5)
    assert np.abs(_colour(t, 0.0, 1.0) - reference).max() <= 3


def _visible_points(panel, preview, mesh, points, faces, *, stride):
    """Pixels (N, 2) of a panel at ``stride`` and the point each shows, found independently: the nearest
    surface hit of its ray (away from face edges, so a silhouette's float32 rasterisation cannot differ), or
    for the cut the ray's hit on the plane inside a tet (N, 3) (the others dropped)."""
    w, h = panel.box[2] - panel.box[0], panel.box[3] - panel.box[1]
    xy = np.stack(np.meshgrid(np.arange(0, w, stride), np.arange(0, h, stride)), axis=-1).reshape(-1, 2)
    eye, directions = _rays(panel.camera, xy, w, h)
    if panel.name.startswith("cut"):
        normal, origin = preview.cut_normal, preview.cut_origin
        hit = eye + directions * (((origin - eye) @ normal) / (directions @ normal))[:, None]
        tet, bary = _tet_location(mesh, hit)
        keep = (tet >= 0) & (bary.min(axis=1) > 0.01)
    else:
        face, bary = _ray_cast(eye, directions, points, faces)
        hit = (bary[:, :, None] * points[faces[np.maximum(face, 0)]]).sum(axis=1)
        keep = (face >= 0) & (bary.min(axis=1) > 0.02)
    return xy[keep], hit[keep]


@pytest.mark.parametrize("value_range", [None, (0.0, 6e5)])
def test_a_brush_on_one_half_colours_that_half(setup, value_range):
    """youngs_modulus is 3e5 on x >= 0 and 1e5 elsewhere: away from x = 0 (by more than a tet and the
    embedding gap) the surface and the cut show 3e5's colour on the +x side and 1e5's on -x; with --range
    the colours follow the given range and the bar's labels are its ends."""
    from crowd.paint_preview import render_paint_preview

    field, preview = setup["previews"]["youngs_modulus"]
    lo, hi = (1e5, 3e5) if value_range is None else value_range
    if value_range is not None:
        preview = render_paint_preview(field, width=WIDTH, height=HEIGHT, value_range=value_range)
    assert (preview.lo, preview.hi) == (lo, hi)
    assert _read_text(preview.image, preview.labels["max"]) == f"{hi:.4g}".upper()
    assert _read_text(preview.image, preview.labels["min"]) == f"{lo:.4g}".upper()
    character = field.character
    plus_colour, minus_colour = _colour(3e5, lo, hi), _colour(1e5, lo, hi)
    assert np.abs(plus_colour - minus_colour).max() > 50
    for view in ("front", "back", "cut"):
        panel = _panel(preview, view)
        xy, hit = _visible_points(panel, preview, character.mesh, character.rest_surface, character.surface_faces,
                                  stride=3)
        rgb = _pixel(preview, panel, xy)
        plus, minus = hit[:, 0] > 0.18, hit[:, 0] < -0.18
        assert plus.sum() >= 20 and minus.sum() >= 20, view
        assert (rgb[plus] == plus_colour).all(), f"{view}: the +x half is not 3e5's colour"
        assert (rgb[minus] == minus_colour).all(), f"{view}: the -x half is not 1e5's colour"


def test_an_affine_field_is_drawn_exactly_everywhere(setup):
    """P1 interpolation reproduces affine fields (the embedding reproduces the surface to 1e-15 m), so at
    every visible pixel the colour is that of a.p + b at the point the pixel shows: on an embedded and on a
    conforming character's surface and on cuts along x and y."""
    from crowd.character import conforming_character
    from crowd.paint_preview import PaintField, render_paint_preview
    from fem.generators import box_tet_mesh

    a, b = np.array([2.0, 5.0, -3.0]), 7.0
    embedded = setup["previews"]["target_stiffness"][0].character
    box = conforming_character(box_tet_mesh((3, 4, 2), (0.3, 0.4, 0.2)), name="box")
    for character, axis in ((embedded, "x"), (box, "y")):
        values = character.mesh.vertices @ a + b
        field = PaintField(scene="test", character=character, parameter="target_stiffness", per="vertex",
                           values=values, painted=("target_stiffness",))
        preview = render_paint_preview(field, width=WIDTH, height=HEIGHT, cut_axis=axis, cut_fraction=0.4)
        for panel in preview.panels:
            xy, hit = _visible_points(panel, preview, character.mesh, character.rest_surface,
                                      character.surface_faces, stride=4)
            assert len(xy) >= 100, (character.name, panel.name)
            expected = _colour(hit @ a + b, values.min(), values.max())
            diff = np.abs(_pixel(preview, panel, xy) - expected)
            assert diff.max() <= 1, f"{character.name} {panel.name}: colour off by {diff.max()} at {xy[diff.max(1).argmax()]}"


def _read_png(path):
    """(H, W, 3) uint8 of a PNG written with filter 0 (crowd.render.png), decoded with zlib."""
    data = path.read_bytes()
    width, height = struct.unpack(">II", data[16:24])
    chunks, i = b"", 8
    while i < len(data):
        length = struct.unpack(">I", data[i:i + 4])[0]
        if data[i + 4:i + 8] == b"IDAT":
            chunks += data[i + 8:i + 8 + length]
        i += 12 + length
    rows = np.frombuffer(zlib.decompress(chunks), np.uint8).reshape(height, 1 + 3 * width)
    assert (rows[:, 0] == 0).all()
    return rows[:, 1:].reshape(height, width, 3)


def test_command_writes_the_png_and_prints_the_range(setup, capsys):
    folder, path = setup["folder"], setup["path"]
    out = folder / "a_stiffness.png"
    argv = ["paint-preview", str(path), "--character", "a", "--param", "target_stiffness", "-o", str(out),
            "--width", str(WIDTH), "--height", str(HEIGHT)]
    assert main(argv + ["--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    field, preview = setup["previews"]["target_stiffness"]
    expected, _ = _expected_paint(field.character, "target_stiffness")
    assert summary["min"] == pytest.approx(expected.min()) and summary["max"] == pytest.approx(expected.max())
    assert summary["mean"] == pytest.approx(expected.mean()) and summary["per"] == "vertex"
    assert summary["files"] == [str(out)] and summary["unit"] == "1/s2"
    assert np.array_equal(_read_png(out), preview.image)
    assert main(argv) == 2, "an existing output needs --overwrite"
    assert "already exists" in capsys.readouterr().err
    assert main(argv + ["--overwrite", "--cut-axis", "y", "--cut-at", "0.3m"]) == 0
    printed = capsys.readouterr().out
    assert f"min {expected.min():.6g}, max {expected.max():.6g}" in printed and "cut: y = 0.3 m" in printed


@pytest.mark.parametrize("options, message", [
    (["--character", "nobody", "--param", "youngs_modulus"],
     "--character 'nobody': not a character of the scene (expected one of a, crowd_00, crowd_01)"),
    (["--character", "a", "--param", "stiffness"], "--param 'stiffness': not a paintable parameter"),
    (["--character", "a", "--param", "density"],
     "--param 'density': not painted for character 'a' (it is the constant 1000 kg/m3 everywhere); painted for "
     "it: target_stiffness, youngs_modulus"),
    (["--character", "crowd_01", "--param", "target_stiffness", "--cut-at", "1.5"],
     "--cut-at '1.5': expected a fraction in [0, 1]"),
    (["--character", "crowd_01", "--param", "target_stiffness", "--cut-at", "5m"], "misses the character"),
])
def test_errors_name_the_scene_and_what_was_expected(setup, capsys, options, message):
    out = setup["folder"] / "error.png"
    assert main(["paint-preview", str(setup["path"]), *options, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and (str(setup["path"]) in err or "'1.5'" in message)
    assert not out.exists()
