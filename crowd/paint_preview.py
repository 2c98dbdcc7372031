"""``crowd paint-preview``: a painted parameter of one scene character as colours, before anything is simulated.

The character is resolved exactly as a shot resolves it (the same names, layout-generated ones included, the
same asset, edge length, scale and mirror) but only it is built: no arena, no simulation, no other asset
meshed. Its paint comes from :func:`crowd.shot.character_paint`, the function the shot uses, so the picture
is what the solver gets (surface-to-interior diffusion and every brush, in order).

How values become colours (``docs/paint-preview.md``):

- a per-tet parameter (material, damping, rest_weight) is constant in each tet; a per-vertex one
  (target_stiffness, target_damping) is linear in each tet (P1, from its four corner values);
- surface panels: each render-surface point takes the value at that point (per vertex: the embedding weights
  times its tet's corner values; per tet: the value of the tet it is embedded in; conforming meshes: the
  boundary vertex's own value, or the mean of its tets), and a pixel interpolates its face's three values
  with perspective-correct barycentric weights;
- the cut panel: the rest tets sliced by a plane (marching tets: a triangle or a quad per cut tet); per-tet
  values fill each tet's section flat, per-vertex values are interpolated exactly (P1 restricted to the plane);
- value -> colour: t = (value - min) / (max - min) (0.5 when the paint is uniform) through :data:`VIRIDIS`,
  linearly interpolated, unlit, so a pixel's colour reads against the colour bar exactly. The surface behind
  the cut is drawn for context in greys (R = G = B, never a viridis colour) shaded by how it faces the eye.

Visibility comes from the z-buffer rasterizer (:class:`crowd.render.renderer.Renderer`: depth and face id per
pixel); the colours are computed here on the host from the face ids, so no new kernel is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Units burnt into the image (the font has no superscripts: "1/S2" is 1/s^2, "KG/M3" kg/m^3).
UNITS = {"youngs_modulus": "Pa", "poisson_ratio": "1", "density": "kg/m3", "hardening_strain": "1",
         "hardening_factor": "1", "damping": "s", "rest_weight": "1", "target_stiffness": "1/s2",
         "target_damping": "1/s"}

#: matplotlib's viridis sampled at 33 evenly spaced points (linear RGB in [0, 1]); interpolated linearly it
#: stays within 2.5/255 of the 256-entry original.
VIRIDIS = np.array([
    (0.2670, 0.0049, 0.3294), (0.2770, 0.0503, 0.3757), (0.2823, 0.0950, 0.4173), (0.2829, 0.1359, 0.4534),
    (0.2788, 0.1755, 0.4834), (0.2706, 0.2141, 0.5071), (0.2590, 0.2515, 0.5247), (0.2450, 0.2877, 0.5373),
    (0.2297, 0.3224, 0.5457), (0.2143, 0.3556, 0.5512), (0.1994, 0.3876, 0.5546), (0.1856, 0.4186, 0.5568),
    (0.1727, 0.4488, 0.5579), (0.1607, 0.4785, 0.5581), (0.1490, 0.5081, 0.5572), (0.1378, 0.5375, 0.5549),
    (0.1276, 0.5669, 0.5506), (0.1206, 0.5964, 0.5436), (0.1206, 0.6258, 0.5335), (0.1323, 0.6550, 0.5197),
    (0.1579, 0.6838, 0.5017), (0.1966, 0.7118, 0.4792), (0.2461, 0.7389, 0.4520), (0.3041, 0.7647, 0.4199),
    (0.3692, 0.7889, 0.3829), (0.4401, 0.8111, 0.3410), (0.5160, 0.8312, 0.2943), (0.5958, 0.8487, 0.2433),
    (0.6785, 0.8637, 0.1895), (0.7624, 0.8764, 0.1371), (0.8456, 0.8873, 0.0997), (0.9261, 0.8973, 0.1041),
    (0.9932, 0.9062, 0.1439)])
#: Where no surface is (R = G = B: never a viridis colour).
BACKGROUND = (0.19, 0.19, 0.19)
CUT_AXES = ("x", "y", "z")
#: Elevation [deg] of the front and back views.
VIEW_ELEVATION = 10.0


def colormap(t) -> np.ndarray:
    """RGB in [0, 1], shape (N, 3), of normalised values t (N,) (clipped to [0, 1]) through :data:`VIRIDIS`."""
    t = np.clip(np.asarray(t, np.float64).reshape(-1), 0.0, 1.0)
    knots = np.linspace(0.0, 1.0, len(VIRIDIS))
    return np.stack([np.interp(t, knots, VIRIDIS[:, c]) for c in range(3)], axis=1)


def to_u8(rgb) -> np.ndarray:
    """RGB in [0, 1] -> uint8, rounded to nearest."""
    return np.floor(np.clip(np.asarray(rgb, np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class PaintField:
    """One painted parameter of one character. values: per tet (tet_count,) or per tet vertex
    (vertex_count,), as ``per`` says; character: the placed (scaled, mirrored) rest character."""

    scene: str
    character: object
    parameter: str
    per: str
    values: np.ndarray
    painted: tuple

    @property
    def unit(self) -> str:
        return UNITS[self.parameter]


def _names(names, limit: int = 12) -> str:
    shown = ", ".join(names[:limit])
    return shown if len(names) <= limit else f"{shown}, ... ({len(names)} in all)"


def scene_character(scene, name: str):
    """The resolved config of character ``name`` of ``scene``: layouts expanded with the shot seed exactly as
    :class:`crowd.shot.Shot` does (names, settings, scale, mirror), without meshing any asset. Raises
    ValueError naming the scene file and listing the characters."""
    from .resolve import check_scene

    configs = {c.name: c for c in check_scene(scene)}
    if name not in configs:
        raise ValueError(f"{scene.path}: --character {name!r}: not a character of the scene (expected one of "
                         f"{_names(list(configs))})")
    return configs[name]


def placed_character(scene, config, *, cache_dir=None):
    """(the asset's character, the character of ``config`` as the shot places it): the asset loaded as the
    shot loads it (:func:`crowd.shot.scene_asset`, meshed once, cached), then scaled and mirrored
    (:func:`crowd.assets.transformed_character`). Paint is computed on the first (brushes are in the asset's
    rest frame) and shown on the second (the same tets and vertices)."""
    from .assets import transformed_character
    from .shot import scene_asset

    asset = scene_asset(scene, config.settings.asset, config.settings.edge_length, cache_dir=cache_dir)
    placed = transformed_character(asset.character, scale=config.scale, mirror=config.mirror, name=config.name)
    return asset.character, placed


def paint_field(scene, name: str, parameter: str, *, cache_dir=None) -> PaintField:
    """The painted ``parameter`` of character ``name``, computed by :func:`crowd.shot.character_paint`.

    An unpainted parameter is an error (its value is the setting's constant everywhere; a uniform picture
    would hide a misspelt or misplaced paint table): the message gives the constant and what is painted.
    Only this character's asset is loaded."""
    from .scene import PAINTABLE
    from .secondary import VERTEX_PAINT
    from .shot import character_paint

    if parameter not in PAINTABLE:
        raise ValueError(f"{scene.path}: --param {parameter!r}: not a paintable parameter (expected one of "
                         f"{', '.join(PAINTABLE)})")
    config = scene_character(scene, name)
    painted = tuple(p for p, _ in config.settings.paint)
    if parameter not in painted:
        base = getattr(config.settings, parameter, 1.0)  # rest_weight has no setting: 1 (follow the pose)
        raise ValueError(f"{scene.path}: --param {parameter!r}: not painted for character {name!r} (it is the "
                         f"constant {base:g} {UNITS[parameter]} everywhere); painted for it: "
                         f"{', '.join(painted) or 'nothing (add a paint table to its settings)'}")
    own, character = placed_character(scene, config, cache_dir=cache_dir)
    try:
        values = character_paint(own, config.settings)[parameter]
    except ValueError as exc:  # a painted value out of range: say where
        raise ValueError(f"{scene.path}: character {name!r}: {exc}") from None
    return PaintField(scene=str(scene.path), character=character, parameter=parameter,
                      per="vertex" if parameter in VERTEX_PAINT else "tet", values=np.asarray(values, np.float64),
                      painted=painted)


def surface_point_values(character, values: np.ndarray, per: str) -> np.ndarray:
    """The parameter at each render-surface point (surface_count,), see the module docstring."""
    mesh = character.mesh
    if per == "vertex":
        if character.conforming:
            return values[character.surface_vertices]
        return np.einsum("sc,sc->s", character.surface_weights, values[mesh.tets[character.surface_tets]])
    if not character.conforming:
        return values[character.surface_tets]
    total, count = np.zeros(mesh.vertex_count), np.zeros(mesh.vertex_count)
    np.add.at(total, mesh.tets.reshape(-1), np.repeat(values, 4))
    np.add.at(count, mesh.tets.reshape(-1), 1.0)
    return (total / np.maximum(count, 1.0))[character.surface_vertices]


@dataclass(frozen=True)
class CutSection:
    """A plane through a tet mesh: triangles (T, 3, 3) [m]; the tet each lies in (T,); each corner on the tet
    edge edge_a -> edge_b (T, 3) at parameter edge_t (T, 3) (point = (1 - t) x_a + t x_b)."""

    triangles: np.ndarray
    tets: np.ndarray
    edge_a: np.ndarray
    edge_b: np.ndarray
    edge_t: np.ndarray

    def corner_values(self, vertex_values: np.ndarray) -> np.ndarray:
        """A P1 field (vertex_count,) at the triangles' corners (T, 3)."""
        v = np.asarray(vertex_values, np.float64)
        return (1.0 - self.edge_t) * v[self.edge_a] + self.edge_t * v[self.edge_b]


def cut_tets(vertices, tets, *, origin, normal) -> CutSection:
    """Slice the tets by the plane through ``origin`` [m] (3,) with ``normal`` (3,) (marching tets).

    A vertex on the plane counts as in front of it (d >= 0), so a tet face lying in the plane is cut once, by
    the tet behind it (and a boundary face with no tet behind it not at all). A tet with one vertex on one side
    gives a triangle, two and two a quad (two triangles).
    """
    x = np.asarray(vertices, np.float64)
    tets = np.asarray(tets, np.int64)
    d = (x - np.asarray(origin, np.float64)) @ np.asarray(normal, np.float64)
    behind = d[tets] < 0.0
    count = behind.sum(axis=1)
    parts = []  # (tet index, edges (n, 3, 2) as pairs of corner slots)
    for k in (1, 3):
        i_tet = np.flatnonzero(count == k)
        lone = behind[i_tet] if k == 1 else ~behind[i_tet]
        order = np.argsort(~lone, axis=1, kind="stable")  # the lone corner first, then the other three
        edges = np.stack([np.stack([order[:, 0], order[:, j]], axis=1) for j in (1, 2, 3)], axis=1)
        parts.append((i_tet, edges))
    i_tet = np.flatnonzero(count == 2)
    order = np.argsort(~behind[i_tet], axis=1, kind="stable")  # two behind (a, b), then two in front (c, e)
    a, b, c, e = (order[:, j] for j in range(4))

    def triangle(*edges):
        return np.stack([np.stack(edge, axis=1) for edge in edges], axis=1)

    # The quad's corners in cyclic order lie on edges ac, ae, be, bc.
    parts.append((i_tet, triangle((a, c), (a, e), (b, e))))
    parts.append((i_tet, triangle((a, c), (b, e), (b, c))))
    tet_index = np.concatenate([p[0] for p in parts])
    slots = np.concatenate([p[1] for p in parts]).reshape(-1, 3, 2)
    corners = tets[tet_index]
    va = np.take_along_axis(corners, slots[:, :, 0], axis=1)
    vb = np.take_along_axis(corners, slots[:, :, 1], axis=1)
    t = d[va] / (d[va] - d[vb])  # the endpoints are on opposite sides, so the denominator is not 0
    points = (1.0 - t)[..., None] * x[va] + t[..., None] * x[vb]
    return CutSection(triangles=points, tets=tet_index, edge_a=va, edge_b=vb, edge_t=t)


def cut_plane(mesh, axis: str = "z", *, fraction: float | None = 0.5, coordinate: float | None = None):
    """(origin (3,), normal (3,), coordinate [m]) of the cut plane normal to ``axis`` through the rest tets:
    at ``fraction`` of their extent along it, or at ``coordinate`` [m] in the character's frame."""
    if axis not in CUT_AXES:
        raise ValueError(f"--cut-axis: expected one of {', '.join(CUT_AXES)}, got {axis!r}")
    i = CUT_AXES.index(axis)
    lower, upper = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    if coordinate is None:
        if not (fraction is not None and 0.0 <= fraction <= 1.0):
            raise ValueError(f"--cut-at: expected a fraction in [0, 1] of the extent (or metres, e.g. 0.1m), "
                             f"got {fraction!r}")
        coordinate = float(lower[i] + fraction * (upper[i] - lower[i]))
    elif not lower[i] <= coordinate <= upper[i]:
        raise ValueError(f"--cut-at {coordinate:g}m: the plane {axis} = {coordinate:g} m misses the character "
                         f"(its tets span {axis} = {lower[i]:.4g} .. {upper[i]:.4g} m)")
    # On the lowest face no tet lies behind the plane (see cut_tets): nudge it just inside.
    coordinate = max(coordinate, float(lower[i] + 1e-9 * (upper[i] - lower[i])))
    normal = np.zeros(3)
    normal[i] = 1.0
    origin = 0.5 * (lower + upper)
    origin[i] = coordinate
    return origin, normal, float(coordinate)


def pixel_values(face_ids, camera, points, faces, corner_values) -> np.ndarray:
    """The value at every pixel centre (H, W) (nan where face_ids is -1): the face's corner values
    interpolated with perspective-correct barycentric weights. points [m] (V, 3); faces (F, 3);
    corner_values (V,)."""
    height, width = face_ids.shape
    out = np.full((height, width), np.nan)
    ys, xs = np.nonzero(face_ids >= 0)
    if not len(ys):
        return out
    f = faces[face_ids[ys, xs]]
    clip = np.c_[points, np.ones(len(points))] @ camera.view_projection(width, height).T
    w = clip[:, 3]
    sx, sy = (clip[:, 0] / w + 1.0) * 0.5 * width, (1.0 - clip[:, 1] / w) * 0.5 * height
    px, py = xs + 0.5, ys + 0.5

    def edge(i, j, x, y):
        return (sx[j] - sx[i]) * (y - sy[i]) - (sy[j] - sy[i]) * (x - sx[i])

    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    area = edge(a, b, sx[c], sy[c])
    safe = np.where(np.abs(area) > 1e-12, area, 1.0)
    l0, l1 = edge(b, c, px, py) / safe, edge(c, a, px, py) / safe
    lam = np.stack([l0, l1, 1.0 - l0 - l1], axis=1)
    lam[np.abs(area) <= 1e-12] = 1.0 / 3.0
    weights = lam / w[f]
    weights /= weights.sum(axis=1, keepdims=True)
    out[ys, xs] = (weights * np.asarray(corner_values, np.float64)[f]).sum(axis=1)
    return out


@dataclass(frozen=True)
class Panel:
    """One view in the image: name, box (x0, y0, x1, y1) in image pixels (exclusive ends), its camera (for
    a panel-sized image) and the value at each of its pixels (nan where no painted face is)."""

    name: str
    box: tuple
    camera: object
    values: np.ndarray


@dataclass(frozen=True)
class PaintPreview:
    """The rendered image (H, W, 3) uint8, its panels, the colour bar's box (top row: max, bottom row: min),
    the colour range (lo, hi), the label boxes {"title", "max", "min"} and the cut plane (origin, normal)."""

    image: np.ndarray
    panels: tuple
    bar: tuple
    lo: float
    hi: float
    labels: dict
    cut_origin: np.ndarray
    cut_normal: np.ndarray


def _normalise(values, lo: float, hi: float) -> np.ndarray:
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        return np.full(np.shape(values), 0.5)
    return (np.asarray(values) - lo) / (hi - lo)


def _label(text: str) -> str:
    from .render.font import GLYPHS

    return "".join(c if c in GLYPHS else "-" for c in text.upper())


def _number(value: float) -> str:
    return f"{value:.4g}"


def _draw(renderer, camera, points, faces, corner_values, painted, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """(panel image (h, w, 3) uint8, values (h, w)): painted faces coloured by value, the others grey."""
    from .render import raster_kernels as rk
    from .render.renderer import Material

    points = np.asarray(points, np.float64)
    faces = np.asarray(faces, np.int64)
    renderer.set_mesh(faces, np.zeros(len(faces)), [Material(albedo=(1.0, 1.0, 1.0))], vertex_count=len(points))
    renderer.render(points, camera)
    keys = renderer.zbuf.to_numpy()
    face_ids = np.where(keys == rk.EMPTY, -1, keys & rk.FACE_MASK).astype(np.int64)
    shows = face_ids >= 0
    coloured = shows & painted[np.maximum(face_ids, 0)]
    values = pixel_values(np.where(coloured, face_ids, -1), camera, points, faces, corner_values)
    image = np.empty(face_ids.shape + (3,), np.uint8)
    image[...] = to_u8(BACKGROUND)
    image[coloured] = to_u8(colormap(_normalise(values[coloured], lo, hi)))
    grey = shows & ~coloured
    if grey.any():  # context: grey by how squarely the face looks at the eye
        p = points[faces]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
        towards = np.asarray(camera.eye) - np.asarray(camera.target)
        level = 0.35 + 0.4 * np.abs(n @ (towards / np.linalg.norm(towards)))
        image[grey] = to_u8(level[face_ids[grey]])[:, None]
    return image, values


def render_paint_preview(field: PaintField, *, width: int = 1200, height: int = 480, cut_axis: str = "z",
                         cut_fraction: float | None = 0.5, cut_coordinate: float | None = None,
                         value_range: tuple | None = None) -> PaintPreview:
    """Front and back views of the painted surface, the cut through the interior (seen along the cut
    normal, the half behind the plane in grey), a colour bar from min (bottom) to max (top), a title with
    the character, parameter and unit, and panel labels, in one width x height image. value_range: the
    values (lo, hi) at the colour bar's ends (default: the field's min and max; values beyond clip)."""
    from .render.camera import auto_camera
    from .render.font import burn_text, text_mask
    from .render.preview import label_scale
    from .render.renderer import Material, Renderer

    if not (int(width) == width and int(height) == height and 160 <= width <= 16384 and 96 <= height <= 16384):
        raise ValueError(f"--width/--height: expected whole pixels, width in [160, 16384] and height in "
                         f"[96, 16384], got {width} x {height}")
    character, values = field.character, field.values
    lo, hi = (values.min(), values.max()) if value_range is None else value_range
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"--range: expected finite MIN <= MAX, got {lo!r} {hi!r}")
    origin, normal, coordinate = cut_plane(character.mesh, cut_axis, fraction=cut_fraction,
                                           coordinate=cut_coordinate)
    section = cut_tets(character.mesh.vertices, character.mesh.tets, origin=origin, normal=normal)
    if not len(section.tets):
        raise ValueError(f"--cut-at: the plane {cut_axis} = {coordinate:.4g} m cuts no tet of {character.name!r}")
    s = label_scale(height)
    margin, box_height = 2 * s, 9 * s
    lo_text, hi_text = _label(_number(lo)), _label(_number(hi))
    label_width = max(text_mask(t, scale=s).shape[1] for t in (lo_text, hi_text)) + 2 * s
    bar_width = 6 * s
    bar = (width - margin - label_width - margin - bar_width, margin + box_height + margin)
    bar = (bar[0], bar[1], bar[0] + bar_width, height - margin - box_height - margin)
    top, bottom = bar[1], bar[3]
    panel_width = (bar[0] - 4 * margin) // 3
    panel_height = bottom - top
    if panel_width < 16 or panel_height < 16:
        raise ValueError(f"--width/--height: {width} x {height} leaves no room for the panels")
    image = np.empty((height, width, 3), np.uint8)
    image[...] = to_u8(BACKGROUND)
    renderer = Renderer(panel_width, panel_height)
    surface, faces = character.rest_surface, np.asarray(character.surface_faces, np.int64)
    lower, upper = surface.min(axis=0), surface.max(axis=0)
    point_values = surface_point_values(character, values, field.per)
    # Cut panel: each cut triangle owns its three corners; then the surface faces wholly behind the plane.
    corner_values = (np.repeat(values[section.tets], 3) if field.per == "tet"
                     else section.corner_values(values).reshape(-1))
    behind = ((surface - origin) @ normal <= 0.0)[faces].all(axis=1)
    cut_points = np.concatenate([section.triangles.reshape(-1, 3), surface])
    cut_faces = np.concatenate([np.arange(3 * len(section.tets)).reshape(-1, 3),
                                faces[behind] + 3 * len(section.tets)])
    cut_values = np.concatenate([corner_values, np.full(len(surface), np.nan)])
    cut_painted = np.arange(len(cut_faces)) < len(section.tets)
    # Sized once for the larger mesh, so the kernels compile for one set of fields.
    face_count = max(len(faces), len(cut_faces))
    renderer.set_mesh(np.zeros((face_count, 3)), np.zeros(face_count), [Material(albedo=(1.0, 1.0, 1.0))],
                      vertex_count=max(len(surface), len(cut_points)))
    along = {"x": (90.0, 0.0), "y": (0.0, 89.9), "z": (0.0, 0.0)}[cut_axis]
    views = [("front", surface, faces, point_values, np.ones(len(faces), bool), (0.0, VIEW_ELEVATION)),
             ("back", surface, faces, point_values, np.ones(len(faces), bool), (180.0, VIEW_ELEVATION)),
             (f"cut {cut_axis} = {coordinate:.3g} m", cut_points, cut_faces, cut_values, cut_painted, along)]
    # The cut is framed as the body's box flattened onto the plane: the section fills its panel.
    flat_lower, flat_upper = lower.copy(), upper.copy()
    flat_lower[CUT_AXES.index(cut_axis)] = flat_upper[CUT_AXES.index(cut_axis)] = coordinate
    frames = [(lower, upper), (lower, upper), (flat_lower, flat_upper)]
    panels = []
    for k, (name, points, tris, corner, painted, (azimuth, elevation)) in enumerate(views):
        camera = auto_camera(*frames[k], panel_width, panel_height, azimuth=azimuth, elevation=elevation)
        panel_image, panel_values = _draw(renderer, camera, points, tris, corner, painted, lo, hi)
        x0 = margin + k * (panel_width + margin)
        image[top:bottom, x0:x0 + panel_width] = panel_image
        panels.append(Panel(name=name, box=(x0, top, x0 + panel_width, bottom), camera=camera,
                            values=panel_values))
        burn_text(image, _label(name), x=x0, y=bottom + margin, scale=s)
    rows = bottom - top
    ramp = to_u8(colormap(1.0 - np.arange(rows) / max(rows - 1, 1)))
    image[top:bottom, bar[0]:bar[2]] = ramp[:, None, :]
    labels = {"max": burn_text(image, hi_text, x=bar[2] + margin, y=top, scale=s),
              "min": burn_text(image, lo_text, x=bar[2] + margin, y=bottom - box_height, scale=s)}
    title = f"{character.name}  {field.parameter} ({field.unit}) per {field.per}"
    labels["title"] = burn_text(image, _label(title), x=margin, y=margin, scale=s)
    return PaintPreview(image=image, panels=tuple(panels), bar=bar, lo=lo, hi=hi, labels=labels,
                        cut_origin=origin, cut_normal=normal)


def parse_cut_at(text: str) -> tuple[float | None, float | None]:
    """(fraction, coordinate [m]) of a ``--cut-at`` value: "0.5" (of the extent) or "0.12m" (metres)."""
    raw = str(text).strip()
    metres = raw.lower().endswith("m")
    try:
        number = float(raw[:-1] if metres else raw)
    except ValueError:
        raise ValueError(f"--cut-at {text!r}: expected a fraction of the extent (0.5) or metres (0.12m)") from None
    if not math.isfinite(number):
        raise ValueError(f"--cut-at {text!r}: expected a finite number")
    if not metres and not 0.0 <= number <= 1.0:
        raise ValueError(f"--cut-at {text!r}: expected a fraction in [0, 1] of the extent (or metres, e.g. "
                         f"0.12m)")
    return (None, number) if metres else (number, None)


def write_paint_preview(scene_path, output, *, character: str, parameter: str, width: int = 1200,
                        height: int = 480, cut_axis: str = "z", cut_at: str = "0.5", value_range=None,
                        overwrite: bool = False, cache_dir=None) -> dict:
    """The ``crowd paint-preview`` command: render and write the PNG; returns the summary (the range, mean
    and count of the values, the cut, the file written)."""
    from .render.png import write_png
    from .scene import read_scene

    output = Path(output)
    if output.suffix.lower() != ".png":
        raise ValueError(f"-o {output}: expected a .png file")
    if output.exists() and not overwrite:
        raise FileExistsError(f"{output}: already exists; pass --overwrite to replace it")
    fraction, coordinate = parse_cut_at(cut_at)
    if cut_axis not in CUT_AXES:
        raise ValueError(f"--cut-axis: expected one of {', '.join(CUT_AXES)}, got {cut_axis!r}")
    scene = read_scene(scene_path)
    field = paint_field(scene, character, parameter, cache_dir=cache_dir)
    try:
        cut_plane(field.character.mesh, cut_axis, fraction=fraction, coordinate=coordinate)
    except ValueError as exc:
        raise ValueError(f"{scene.path}: character {character!r}: {exc}") from None
    preview = render_paint_preview(field, width=width, height=height, cut_axis=cut_axis, cut_fraction=fraction,
                                   cut_coordinate=coordinate, value_range=value_range)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_png(output, preview.image)
    values = field.values
    axis = CUT_AXES.index(cut_axis)
    return {"scene": str(scene_path), "character": character, "parameter": parameter, "unit": field.unit,
            "per": field.per, "count": int(len(values)), "min": float(values.min()), "max": float(values.max()),
            "mean": float(values.mean()), "painted": list(field.painted),
            "cut": {"axis": cut_axis, "at": float(preview.cut_origin[axis])},
            "colour_range": [preview.lo, preview.hi], "width": int(width), "height": int(height),
            "files": [str(output)]}


def format_summary(s: dict) -> str:
    """The lines the CLI prints."""
    return "\n".join([
        f"crowd paint-preview: {s['character']}: {s['parameter']} [{s['unit']}] per {s['per']} ({s['count']:,} "
        f"{'vertices' if s['per'] == 'vertex' else 'tets'}): min {s['min']:.6g}, max {s['max']:.6g}, "
        f"mean {s['mean']:.6g}",
        f"  cut: {s['cut']['axis']} = {s['cut']['at']:.4g} m; painted for {s['character']}: "
        f"{', '.join(s['painted'])}",
        f"  wrote {', '.join(s['files'])} ({s['width']}x{s['height']})"])
