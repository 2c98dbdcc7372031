"""USD point caches (usd-core, the optional 'usd' extra): a UsdGeomMesh with its topology once and
time-sampled points.

Written stage: upAxis Y, metersPerUnit 1, timeCodesPerSecond = framesPerSecond = fps, time codes 1..frame_count
(frame k at time code k + 1), defaultPrim the mesh ``/<name>`` (the cycle name made a valid identifier).
The mesh holds faceVertexCounts (all 3), faceVertexIndices, orientation rightHanded, subdivisionScheme none
(a point cache of triangles, not a subdivision cage), time-sampled points (float3, the frames) and extent, a
``primvars:rest`` (point3d, vertex interpolation) with the float64 rest surface, and customData
``crowdsim:name`` and ``crowdsim:loop``. A locomotion channel is stored as the custom attributes
``crowdsim:rootTranslation`` (double3[], one per frame) and ``crowdsim:rootYaw`` (double[]).

Reading takes a mesh by prim path, or the stage's only mesh. Frames are the points' time samples in order
(uniformly spaced: fps = timeCodesPerSecond / spacing), mapped to world space by the prim's local-to-world
transform at each sample. Polygons are fan-triangulated; a leftHanded mesh has its faces reversed so they are
counter-clockwise. The rest surface is ``primvars:rest`` when authored, else the points' default value, else
the first frame. The stage's upAxis and metersPerUnit are returned for the caller's conversion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .cycle import Cycle
from .files import USD_EXTRA_MESSAGE, atomic_path, cycle_from_file, require_file

# Stages that say nothing of the loop flag hold cycles, which are loops unless the caller says otherwise.
DEFAULT_LOOP = True
START_TIME_CODE = 1.0


def _import_pxr():
    try:
        from pxr import Sdf, Tf, Usd, UsdGeom, Vt
    except ImportError as exc:
        raise ImportError(USD_EXTRA_MESSAGE) from exc
    return Sdf, Tf, Usd, UsdGeom, Vt


def write_cycle_usd(path, cycle: Cycle) -> None:
    """Write the cycle as a USD point cache (.usd, .usda or .usdc); see the module docstring for the layout."""
    Sdf, Tf, Usd, UsdGeom, Vt = _import_pxr()
    path = Path(path)
    with atomic_path(path) as temporary:
        stage = Usd.Stage.CreateNew(str(temporary))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(cycle.fps)
        stage.SetFramesPerSecond(cycle.fps)
        stage.SetStartTimeCode(START_TIME_CODE)
        stage.SetEndTimeCode(START_TIME_CODE + cycle.frame_count - 1)
        mesh = UsdGeom.Mesh.Define(stage, f"/{Tf.MakeValidIdentifier(cycle.name)}")
        prim = mesh.GetPrim()
        stage.SetDefaultPrim(prim)
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(cycle.face_count, 3, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(cycle.faces.ravel().astype(np.int32)))
        mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        rest = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("rest", Sdf.ValueTypeNames.Point3dArray,
                                                       UsdGeom.Tokens.vertex)
        rest.Set(Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(cycle.rest_vertices)))
        points = mesh.CreatePointsAttr()
        extent = mesh.CreateExtentAttr()
        for i_frame, frame in enumerate(cycle.frames):
            time = START_TIME_CODE + i_frame
            points.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(frame)), time)
            extent.Set(Vt.Vec3fArray.FromNumpy(np.stack([frame.min(axis=0), frame.max(axis=0)])), time)
        prim.SetCustomDataByKey("crowdsim:name", cycle.name)
        prim.SetCustomDataByKey("crowdsim:loop", cycle.loop)
        if cycle.has_locomotion:
            prim.CreateAttribute("crowdsim:rootTranslation", Sdf.ValueTypeNames.Double3Array, custom=True).Set(
                Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(cycle.root_translation)))
            prim.CreateAttribute("crowdsim:rootYaw", Sdf.ValueTypeNames.DoubleArray, custom=True).Set(
                Vt.DoubleArray.FromNumpy(np.ascontiguousarray(cycle.root_yaw)))
        stage.GetRootLayer().Save()
        del stage


def _select_mesh(stage, UsdGeom, path: Path, prim_path: str | None):
    meshes = [prim for prim in stage.Traverse() if prim.IsA(UsdGeom.Mesh)]
    listing = ", ".join(str(prim.GetPath()) for prim in meshes) or "none"
    if prim_path is not None:
        prim = stage.GetPrimAtPath(prim_path)
        if not prim.IsValid() or not prim.IsA(UsdGeom.Mesh):
            raise ValueError(f"{path}: prim_path {prim_path} is not a Mesh prim (meshes: {listing})")
        return prim
    if len(meshes) != 1:
        raise ValueError(f"{path}: found {len(meshes)} meshes, pass prim_path to choose one "
                         f"(meshes: {listing})")
    return meshes[0]


def fan_triangulate(face_vertex_counts, face_vertex_indices) -> np.ndarray:
    """Triangles, shape (triangle_count, 3), of USD polygons split into fans (v0, v[j+1], v[j+2]).

    face_vertex_counts: corners per polygon, shape (polygon_count,), each >= 3. face_vertex_indices: the
    polygons' vertex indices one after the other, shape (sum of the counts,).
    """
    counts = np.asarray(face_vertex_counts, dtype=np.int64)
    indices = np.asarray(face_vertex_indices, dtype=np.int64)
    if np.any(counts < 3):
        raise ValueError(f"faceVertexCounts must all be >= 3, found {counts.min()}")
    if counts.sum() != len(indices):
        raise ValueError(f"faceVertexCounts sum to {counts.sum()}, expected {len(indices)} "
                         f"(the length of faceVertexIndices)")
    fan_sizes = counts - 2
    polygon_of_triangle = np.repeat(np.arange(len(counts)), fan_sizes)
    first_triangle = np.cumsum(fan_sizes) - fan_sizes
    j = np.arange(len(polygon_of_triangle)) - first_triangle[polygon_of_triangle]
    first = (np.cumsum(counts) - counts)[polygon_of_triangle]
    return np.stack([indices[first], indices[first + j + 1], indices[first + j + 2]], axis=1)


def _to_world(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    # Gf matrices act on row vectors: p' = p M, translation in the last row.
    if np.array_equal(matrix, np.eye(4)):
        return points
    return points @ matrix[:3, :3] + matrix[3, :3]


def read_cycle_usd(path, *, fps: float | None = None, name: str | None = None, loop: bool | None = None,
                   prim_path: str | None = None) -> tuple[Cycle, str, float]:
    """Read a UsdGeomMesh point cache: (cycle, stage up axis "y" or "z", stage metersPerUnit). No conversion.

    fps, name, loop replace the stage's values when given.
    """
    _, _, Usd, UsdGeom, _ = _import_pxr()
    path = Path(path)
    require_file(path)
    try:
        stage = Usd.Stage.Open(str(path))
    except RuntimeError as exc:  # pxr reports unreadable layers as Tf.ErrorException, a RuntimeError
        raise ValueError(f"{path}: cannot open as a USD stage ({str(exc).strip().splitlines()[-1]})") from None
    if stage is None:
        raise ValueError(f"{path}: cannot open as a USD stage")
    prim = _select_mesh(stage, UsdGeom, path, prim_path)
    mesh = UsdGeom.Mesh(prim)
    points_attribute = mesh.GetPointsAttr()
    times = np.array(points_attribute.GetTimeSamples(), dtype=np.float64)
    if len(times) < 2:
        raise ValueError(f"{path}: {prim.GetPath()} has {len(times)} time-sampled points, a point cache needs "
                         f"at least 2 frames")
    spacing = np.diff(times)
    if not np.allclose(spacing, spacing[0], rtol=1e-9, atol=0.0):
        raise ValueError(f"{path}: {prim.GetPath()} points are sampled at uneven time codes (spacings from "
                         f"{spacing.min():g} to {spacing.max():g}), expected evenly spaced frames")
    counts = mesh.GetFaceVertexCountsAttr().Get(times[0])
    indices = mesh.GetFaceVertexIndicesAttr().Get(times[0])
    try:
        faces = fan_triangulate([] if counts is None else counts, [] if indices is None else indices)
    except ValueError as exc:
        raise ValueError(f"{path}: {prim.GetPath()}: {exc}") from None
    if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        faces = faces[:, [0, 2, 1]]
    xformable = UsdGeom.Xformable(prim)
    frames = []
    for i_frame, time in enumerate(times):
        points = np.asarray(points_attribute.Get(time), dtype=np.float64)
        if frames and points.shape != frames[0].shape:
            raise ValueError(f"{path}: {prim.GetPath()} points at time code {time:g} have shape {points.shape}, "
                             f"expected {frames[0].shape} (the first sample's)")
        frames.append(_to_world(points, np.array(xformable.ComputeLocalToWorldTransform(time))))
    rest_primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("rest")
    if rest_primvar and rest_primvar.HasAuthoredValue():
        rest_local = rest_primvar.Get()
    else:
        rest_local = points_attribute.Get(Usd.TimeCode.Default())
    if rest_local is None:
        rest = frames[0]
    else:
        rest = _to_world(np.asarray(rest_local, dtype=np.float64),
                         np.array(xformable.ComputeLocalToWorldTransform(times[0])))
    stored_loop = prim.GetCustomDataByKey("crowdsim:loop")
    stored_loop = DEFAULT_LOOP if stored_loop is None else bool(stored_loop)
    stored_name = prim.GetCustomDataByKey("crowdsim:name") or prim.GetName()
    translation = prim.GetAttribute("crowdsim:rootTranslation")
    yaw = prim.GetAttribute("crowdsim:rootYaw")
    locomotion = {}
    if translation.IsValid() or yaw.IsValid():
        locomotion = {"root_translation": np.asarray(translation.Get()) if translation.IsValid() else None,
                      "root_yaw": np.asarray(yaw.Get()) if yaw.IsValid() else None}
    cycle = cycle_from_file(path, rest, faces, np.stack(frames).astype(np.float32),
                            fps=stage.GetTimeCodesPerSecond() / spacing[0] if fps is None else fps,
                            loop=stored_loop if loop is None else loop,
                            name=stored_name if name is None else name, **locomotion)
    meters_per_unit = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (np.isfinite(meters_per_unit) and meters_per_unit > 0.0):
        raise ValueError(f"{path}: stage metersPerUnit is {meters_per_unit}, expected a finite value > 0")
    up_axis = "z" if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else "y"
    return cycle, up_axis, meters_per_unit
