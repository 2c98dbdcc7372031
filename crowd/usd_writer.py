"""USD export of a shot cache: every character as an animated UsdGeomMesh, the colliders as posed meshes.

The authoring recipe measured with usd-core and Blender (``docs/outputs.md``):

- stage metadata always explicit: upAxis Y, metersPerUnit 1, timeCodesPerSecond = framesPerSecond = the shot's
  fps, start/end time codes = the exported frame range (time code = shot frame number), defaultPrim ``/Shot``;
- ``/Shot`` (Xform, kind assembly) -> ``characters`` (kind group) -> ``<name>`` (Xform, kind component) ->
  ``<name>_geo`` (Mesh): Blender names an Xform with one mesh child after the mesh prim, so mesh names are
  unique too. Names are the character names made valid USD identifiers, collision-free; the original name is
  the prim's customData ``crowdsim:name`` (with ``crowdsim:asset``, ``crowdsim:cycle``, ``crowdsim:mode``);
- topology (faceVertexCounts, faceVertexIndices) once, orientation rightHanded, subdivisionScheme none (a
  simulated triangle surface, not a subdivision cage); ``points`` (float3, world metres) and ``extent`` time
  sampled at every frame; the custom attributes ``crowdsim:centroid`` (double3) and
  ``crowdsim:localDeviation`` (double, metres) time sampled too;
- ``/Shot/colliders/collider_<i>_<kind>`` (Xform, its ``xformOp:transform`` sampled per frame when the collider
  is keyed to move) -> ``..._geo`` (Mesh in the collider's local frame): boxes, UV spheres and capsules,
  triangle meshes as read, planes as one quad covering the crowd's extent over the exported frames.

Frames are authored in batches of about ``batch_bytes`` and the ``.usdc`` layer is saved after each batch:
crate saves are incremental, so memory stays flat however long the shot. A ``.usda`` layer is text and is
saved once at the end (for small debugging exports only). The file is written under a temporary dot-name and
renamed into place when complete.
"""

from __future__ import annotations

import time
import types
from pathlib import Path

import numpy as np

from .mesh_sequence import cache_file, character_names, frame_range, open_shot_cache, unique_names

USD_SUFFIXES = (".usd", ".usdc", ".usda")
#: Bytes of points read and authored between two saves of the layer.
BATCH_BYTES = 64 * 2**20
#: Plane quads extend this fraction of the crowd's span, plus PLANE_MARGIN [m], beyond the crowd.
PLANE_PAD_FRACTION = 0.25
PLANE_MARGIN = 1.0
SPHERE_RINGS, SPHERE_SEGMENTS = 12, 24


def _import_pxr():
    from cycles.files import USD_EXTRA_MESSAGE

    from .outputs import MissingExtraError

    try:
        from pxr import Gf, Kind, Sdf, Tf, Usd, UsdGeom, Vt
    except ImportError as exc:
        raise MissingExtraError(USD_EXTRA_MESSAGE) from exc
    return types.SimpleNamespace(Gf=Gf, Kind=Kind, Sdf=Sdf, Tf=Tf, Usd=Usd, UsdGeom=UsdGeom, Vt=Vt)


# -- collider geometry in the local frame (pure numpy) --------------------------------------------------------

def plane_basis(normal) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (u, v), each (3,), of a plane with unit ``normal``, with u x v = normal."""
    n = np.asarray(normal, np.float64)
    axis = np.eye(3)[int(np.argmin(np.abs(n)))]
    u = np.cross(n, axis)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def plane_quad(point, normal, a_range, b_range):
    """(points (4, 3), counts (1,), indices (4,)): the quad point + a u + b v over the ranges [m], wound
    counter-clockwise seen from the normal's side."""
    u, v = plane_basis(normal)
    (a0, a1), (b0, b1) = a_range, b_range
    corners = [(a0, b0), (a1, b0), (a1, b1), (a0, b1)]
    points = np.array([np.asarray(point, np.float64) + a * u + b * v for a, b in corners])
    return points, np.array([4]), np.arange(4)


def box_mesh(half_extents):
    """(points (8, 3), counts (6,), indices (24,)): the box [-h, h], quads wound outward."""
    h = np.asarray(half_extents, np.float64)
    bits = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)])
    points = (2.0 * bits - 1.0) * h
    quads = []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        for side in (0, 1):
            corner = []
            for bu, bv in ((0, 0), (1, 0), (1, 1), (0, 1)):  # normal e_u x e_v = e_axis
                b = np.zeros(3, int)
                b[axis], b[u], b[v] = side, bu, bv
                corner.append(int(b[0] + 2 * b[1] + 4 * b[2]))
            quads.append(corner if side else corner[::-1])
    return points, np.full(6, 4), np.array(quads).ravel()


def lathe_mesh(radii, heights, segments: int):
    """(points, counts, indices): a profile revolved about the y axis, outward wound. radii / heights [m]:
    the profile from the bottom pole to the top pole, shape (K,), radii[0] = radii[-1] = 0."""
    r = np.asarray(radii, np.float64)[1:-1]
    y = np.asarray(heights, np.float64)
    theta = 2.0 * np.pi * np.arange(segments) / segments
    rings = np.stack([np.outer(r, np.cos(theta)), np.repeat(y[1:-1, None], segments, 1),
                      np.outer(r, np.sin(theta))], axis=-1).reshape(-1, 3)
    points = np.vstack([[0.0, y[0], 0.0], rings, [0.0, y[-1], 0.0]])
    top = len(points) - 1
    k = np.arange(segments)
    k1 = (k + 1) % segments
    ring = lambda j, kk: 1 + j * segments + kk  # noqa: E731 - a two-index lookup, clearer inline
    faces = [np.stack([np.zeros(segments, int), ring(0, k), ring(0, k1)], 1)]
    quads = [np.stack([ring(j, k), ring(j + 1, k), ring(j + 1, k1), ring(j, k1)], 1) for j in range(len(r) - 1)]
    faces.append(np.stack([np.full(segments, top), ring(len(r) - 1, k1), ring(len(r) - 1, k)], 1))
    counts = np.concatenate([np.full(segments, 3), np.full(segments * len(quads), 4), np.full(segments, 3)])
    indices = np.concatenate([faces[0].ravel(), *(q.ravel() for q in quads), faces[1].ravel()])
    return points, counts, indices


def capsule_mesh(radius: float, half_length: float, *, rings: int = SPHERE_RINGS,
                 segments: int = SPHERE_SEGMENTS):
    """A capsule of ``radius`` around the y segment [-half_length, half_length] [m] (a sphere when 0)."""
    half = rings // 2
    phi = np.linspace(-0.5 * np.pi, 0.0, half + 1)
    bottom_r, bottom_y = radius * np.cos(phi), radius * np.sin(phi) - half_length
    radii = np.concatenate([bottom_r, bottom_r[::-1][1:] if half_length == 0.0 else bottom_r[::-1]])
    heights = np.concatenate([bottom_y, (-bottom_y[::-1])[1:] if half_length == 0.0 else -bottom_y[::-1]])
    radii[0] = radii[-1] = 0.0
    return lathe_mesh(radii, heights, segments)


def collider_geometry(collider, plane_bounds=None):
    """(points (V, 3) local [m], counts, indices) of a collision collider; planes need ``plane_bounds``
    (a_range, b_range) in the plane's (u, v) coordinates about its point."""
    kind = type(collider).__name__
    if kind == "ColliderPlane":
        return plane_quad(collider.point, collider.normal, *plane_bounds)
    if kind == "ColliderBox":
        return box_mesh(collider.half_extents)
    if kind == "ColliderSphere":
        return capsule_mesh(collider.radius, 0.0)
    if kind == "ColliderCapsule":
        return capsule_mesh(collider.radius, collider.half_length)
    faces = np.asarray(collider.faces)
    return collider.vertices, np.full(len(faces), 3), faces.ravel()


def plane_bounds(collider, poses, lo, hi):
    """(a_range, b_range) [m]: the crowd's box [lo, hi] (world, (3,) each) seen in the plane's (u, v)
    coordinates at each pose (R, c), padded by PLANE_PAD_FRACTION of the span plus PLANE_MARGIN."""
    corners = np.array([[(hi if (i >> k) & 1 else lo)[k] for k in range(3)] for i in range(8)])
    u, v = plane_basis(collider.normal)
    ab = []
    for R, c in poses:
        local = (corners - c) @ R - collider.point
        ab.append(np.stack([local @ u, local @ v], 1))
    ab = np.concatenate(ab)
    low, high = ab.min(axis=0), ab.max(axis=0)
    pad = PLANE_PAD_FRACTION * float((high - low).max()) + PLANE_MARGIN
    return (low[0] - pad, high[0] + pad), (low[1] - pad, high[1] + pad)


# -- colliders from the resolved scene ------------------------------------------------------------------------

def _collider_config(data: dict, index: int):
    from .scene import ColliderConfig

    tuples = lambda rows: tuple(tuple(r) for r in rows)  # noqa: E731
    try:
        return ColliderConfig(
            kind=data["kind"], friction=data.get("friction", 0.5), thickness=data.get("thickness", 0.0),
            parameters=tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in data["parameters"]),
            times=tuple(data["times"]), translations=tuples(data["translations"]),
            rotations=tuples(data["rotations"]))
    except KeyError as exc:
        raise ValueError(f"scene.colliders[{index}]: the resolved scene lacks the field {exc.args[0]!r}") from None


def scene_colliders(scene: dict) -> tuple[list, list[str]]:
    """(colliders, warnings): the resolved scene's colliders rebuilt as collision objects, as the shot built
    them (mesh files relative to the scene file). A collider that cannot be rebuilt is left out with a
    warning naming it."""
    from .resolve import build_colliders

    out, warnings = [], []
    for index, data in enumerate(scene.get("colliders", [])):
        try:
            config = _collider_config(data, index)
            (collider,) = build_colliders(types.SimpleNamespace(colliders=[config], path=scene.get("path", ".")))
        except (ValueError, FileNotFoundError, OSError) as exc:
            why = (" (the resolved scene holds a mesh collider's file path only, not its vertices)"
                   if data.get("kind") == "mesh" else "")
            warnings.append(f"collider {index} ({data.get('kind')}) left out: {exc}{why}")
            continue
        out.append((index, data["kind"], collider))
    return out, warnings


# -- the stage ------------------------------------------------------------------------------------------------

def _check_output(path: Path, overwrite: bool) -> None:
    if path.suffix.lower() not in USD_SUFFIXES:
        raise ValueError(f"{path}: output: expected a USD file name ending in {', '.join(USD_SUFFIXES)}")
    if path.exists() and not path.is_file():
        raise FileExistsError(f"{path}: exists and is not a file")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists; pass --overwrite (overwrite=True) to replace it")
    if path.parent.exists() and not path.parent.is_dir():
        raise FileExistsError(f"{path}: cannot write, {path.parent} is not a folder")


def _define_mesh(pxr, stage, path: str, points, counts, indices):
    mesh = pxr.UsdGeom.Mesh.Define(stage, path)
    mesh.CreateFaceVertexCountsAttr(pxr.Vt.IntArray.FromNumpy(np.asarray(counts, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(pxr.Vt.IntArray.FromNumpy(np.asarray(indices, np.int32).ravel()))
    mesh.CreateOrientationAttr(pxr.UsdGeom.Tokens.rightHanded)
    mesh.CreateSubdivisionSchemeAttr(pxr.UsdGeom.Tokens.none)
    if points is not None:
        p = np.asarray(points, np.float32)
        mesh.CreatePointsAttr(pxr.Vt.Vec3fArray.FromNumpy(p))
        mesh.CreateExtentAttr(pxr.Vt.Vec3fArray.FromNumpy(np.stack([p.min(axis=0), p.max(axis=0)])))
    return mesh


def _xform(pxr, stage, path: str, kind):
    xform = pxr.UsdGeom.Xform.Define(stage, path)
    pxr.Usd.ModelAPI(xform.GetPrim()).SetKind(kind)
    return xform


def _matrix(pxr, R, c):
    # Gf matrices act on row vectors, p' = p M: the rotation transposed, the translation in the last row.
    m = np.eye(4)
    m[:3, :3], m[3, :3] = np.asarray(R).T, c
    return pxr.Gf.Matrix4d(m.tolist())


def _author_colliders(pxr, stage, colliders, frames, times, lo, hi) -> None:
    _xform(pxr, stage, "/Shot/colliders", pxr.Kind.Tokens.group)
    for index, kind, collider in colliders:
        name = f"collider_{index:02d}_{kind}"
        xform = _xform(pxr, stage, f"/Shot/colliders/{name}", pxr.Kind.Tokens.component)
        poses = [collider.pose(t) for t in times]
        bounds = plane_bounds(collider, poses, lo, hi) if kind == "plane" else None
        points, counts, indices = collider_geometry(collider, bounds)
        mesh = _define_mesh(pxr, stage, f"/Shot/colliders/{name}/{name}_geo", points, counts, indices)
        prim = mesh.GetPrim()
        prim.SetCustomDataByKey("crowdsim:collider", kind)
        prim.SetCustomDataByKey("crowdsim:friction", float(collider.friction))
        op = xform.AddTransformOp()
        transform = collider.transform
        if transform is None or len(transform.times) < 2:
            op.Set(_matrix(pxr, *poses[0]))
        else:
            for frame, (R, c) in zip(frames, poses):
                op.Set(_matrix(pxr, R, c), float(frame))


def _define_stage(pxr, path: Path, *, fps: float, first: int, last: int, shot_name: str, layer_data: dict):
    stage = pxr.Usd.Stage.CreateNew(str(path))
    pxr.UsdGeom.SetStageUpAxis(stage, pxr.UsdGeom.Tokens.y)
    pxr.UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(float(first))
    stage.SetEndTimeCode(float(last))
    root = _xform(pxr, stage, "/Shot", pxr.Kind.Tokens.assembly)
    stage.SetDefaultPrim(root.GetPrim())
    root.GetPrim().SetCustomDataByKey("crowdsim:shot", shot_name)
    stage.GetRootLayer().customLayerData = layer_data
    return stage


def _define_characters(pxr, stage, names, prims, groups) -> list:
    """One Xform + Mesh per character with its topology; returns per character its (points, extent,
    centroid, deviation) attributes, to be time sampled."""
    _xform(pxr, stage, "/Shot/characters", pxr.Kind.Tokens.group)
    attributes = []
    for name, prim_name, g in zip(names, prims, groups):
        _xform(pxr, stage, f"/Shot/characters/{prim_name}", pxr.Kind.Tokens.component)
        faces = g["faces"][()]
        mesh = _define_mesh(pxr, stage, f"/Shot/characters/{prim_name}/{prim_name}_geo", None,
                            np.full(len(faces), 3), faces)
        prim = mesh.GetPrim()
        for key, value in (("name", name), *((k, str(g.attrs[k])) for k in ("asset", "cycle", "mode"))):
            prim.SetCustomDataByKey(f"crowdsim:{key}", value)
        double3, double = pxr.Sdf.ValueTypeNames.Double3, pxr.Sdf.ValueTypeNames.Double
        attributes.append((mesh.CreatePointsAttr(), mesh.CreateExtentAttr(),
                           prim.CreateAttribute("crowdsim:centroid", double3, custom=True),
                           prim.CreateAttribute("crowdsim:localDeviation", double, custom=True)))
    return attributes


def _author_frames(pxr, layer, groups, attributes, *, rows: range, frame_of_row: int, batch_bytes: int,
                   save: bool) -> tuple[np.ndarray, np.ndarray]:
    """Time sample the cache rows (0-based frame indices) in batches of about ``batch_bytes``, saving the
    layer after each batch when ``save``; returns the box (lo, hi) [m] of every point authored."""
    frame_bytes = max(1, sum(12 * g["points"].shape[1] for g in groups))
    batch = max(1, int(batch_bytes) // frame_bytes)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for i0 in range(rows.start, rows.stop, batch):
        i1 = min(i0 + batch, rows.stop)
        for g, (points_attr, extent_attr, centroid_attr, deviation_attr) in zip(groups, attributes):
            points, centroids = g["points"][i0:i1], g["centroid"][i0:i1]
            deviations = g["local_deviation"][i0:i1]
            for k in range(i1 - i0):
                tc = float(frame_of_row + i0 + k)
                p_lo, p_hi = points[k].min(axis=0), points[k].max(axis=0)
                lo, hi = np.minimum(lo, p_lo), np.maximum(hi, p_hi)
                points_attr.Set(pxr.Vt.Vec3fArray.FromNumpy(points[k]), tc)
                extent_attr.Set(pxr.Vt.Vec3fArray.FromNumpy(np.stack([p_lo, p_hi])), tc)
                centroid_attr.Set(pxr.Gf.Vec3d(*centroids[k].tolist()), tc)
                deviation_attr.Set(float(deviations[k]), tc)
        if save:
            layer.Save()
    return lo, hi


def write_usd(cache_path, usd_path, *, frame_start: int | None = None, frame_end: int | None = None,
              colliders: bool = True, overwrite: bool = False, batch_bytes: int = BATCH_BYTES) -> dict:
    """Export a shot cache's frames [frame_start, frame_end] (inclusive shot frame numbers; default every
    frame written so far) to ``usd_path`` (.usdc, .usd or .usda); see the module docstring for the layout.

    colliders: also export the resolved scene's colliders. overwrite: replace an existing file (otherwise
    FileExistsError). batch_bytes: points authored between two saves of a crate layer. Returns {"path",
    "frames", "frame_start", "frame_end", "characters", "colliders", "complete" (the cache's flag), "names"
    ({character: mesh prim path}), "seconds", "seconds_per_frame", "warnings"} -- an incomplete cache exports
    what it holds and says so in ``warnings``.
    """
    import json

    from cycles.files import atomic_path

    usd_path = Path(usd_path)
    _check_output(usd_path, overwrite)
    pxr = _import_pxr()
    started = time.perf_counter()
    path = cache_file(cache_path)
    with open_shot_cache(path) as f:
        first, last = frame_range(f, path, frame_start=frame_start, frame_end=frame_end)
        fps, cache_first = float(f.attrs["fps"]), int(f.attrs["frame_start"])
        complete = bool(f.attrs["complete"])
        scene = json.loads(f.attrs["scene"])
        names = character_names(f)
        prims = unique_names(names, pxr.Tf.MakeValidIdentifier)
        groups = [f["characters"][name] for name in names]
        warnings = [] if complete else [f"{path}: the cache is incomplete (frames_done {f.attrs['frames_done']} "
                                        f"of {f.attrs['frame_count']}); exported the frames it holds"]
        found, collider_warnings = scene_colliders(scene) if colliders else ([], [])
        warnings += collider_warnings
        layer_data = {"crowdsim:cache": str(path), "crowdsim:complete": complete,
                      "crowdsim:framesDone": int(f.attrs["frames_done"]),
                      "crowdsim:frameCount": int(f.attrs["frame_count"])}
        frames = list(range(first, last + 1))
        usd_path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(usd_path) as temporary:
            stage = _define_stage(pxr, temporary, fps=fps, first=first, last=last, layer_data=layer_data,
                                  shot_name=str(scene.get("shot", {}).get("name", "shot")))
            layer = stage.GetRootLayer()
            attributes = _define_characters(pxr, stage, names, prims, groups)
            lo, hi = _author_frames(pxr, layer, groups, attributes, rows=range(first - cache_first,
                                                                              last - cache_first + 1),
                                    frame_of_row=cache_first, batch_bytes=batch_bytes,
                                    save=usd_path.suffix.lower() != ".usda")  # text layers rewrite whole
            if found:
                t0 = scene.get("shot", {}).get("frame_start", cache_first)  # shot time 0 [s]
                _author_colliders(pxr, stage, found, frames, [(frame - t0) / fps for frame in frames], lo, hi)
            layer.Save()
            del stage, layer
    seconds = time.perf_counter() - started
    return {"path": str(usd_path), "frames": len(frames), "frame_start": first, "frame_end": last,
            "characters": len(names), "colliders": len(found), "complete": complete,
            "names": {name: f"/Shot/characters/{p}/{p}_geo" for name, p in zip(names, prims)},
            "seconds": seconds, "seconds_per_frame": seconds / len(frames), "warnings": warnings}
