"""The Taichi rasterizer as an object: fields sized for one image and one mesh, reused frame after frame.

A frame is ``render(points, camera)``: the world vertices (V, 3) [m] change every frame; the triangles,
their materials and the materials themselves are set once with ``set_mesh`` (and again only when they
change). Kernels: :mod:`crowd.render.raster_kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import palette


def ensure_taichi() -> None:
    """Initialise Taichi on the CPU in float32 through ``fem.backend`` unless it already is (with any arch
    or precision: the rasterizer's kernels are explicitly float32, so they run under either)."""
    from fem import backend

    if backend._config is None:
        backend.init(arch="cpu", precision="f32")


@dataclass(frozen=True)
class Material:
    """albedo: RGB in [0, 1] (3,). grid_spacing: [m], 0 = no grid; grid lines lie at integer multiples of
    the spacing along grid_u and grid_v (unit vectors (3,)) from grid_origin [m] (3,)."""

    albedo: tuple
    grid_spacing: float = 0.0
    grid_origin: tuple = (0.0, 0.0, 0.0)
    grid_u: tuple = (1.0, 0.0, 0.0)
    grid_v: tuple = (0.0, 0.0, 1.0)


class Renderer:
    """A width x height z-buffer renderer. ``set_mesh(faces, face_material, materials)`` then
    ``render(points, camera) -> (height, width, 3) uint8``."""

    #: Lighting: ambient, key (world light) and fill (from the eye) weights; they sum to 1 so no colour clips.
    AMBIENT, KEY, FILL = 0.3, 0.5, 0.2
    LIGHT = (0.35, 0.85, 0.4)

    def __init__(self, width: int, height: int):
        if not (int(width) == width and int(height) == height and 8 <= width <= 16384 and 8 <= height <= 16384):
            raise ValueError(f"renderer: image size must be whole pixels in [8, 16384], got {width} x {height}")
        ensure_taichi()
        import taichi as ti

        self._ti = ti
        self.width, self.height = int(width), int(height)
        self.zbuf = ti.field(ti.i64, shape=(self.height, self.width))
        self.image = np.zeros((self.height, self.width, 3), np.uint8)  # written in place by the shade kernel
        self.face_count = 0
        self._vertex_capacity = self._face_capacity = self._material_capacity = 0

    def _grow(self, vertex_count: int, face_count: int, material_count: int) -> None:
        ti = self._ti
        if vertex_count > self._vertex_capacity:
            self._vertex_capacity = vertex_count
            self.screen = ti.Vector.field(4, ti.f32, shape=vertex_count)
        if face_count > self._face_capacity:
            self._face_capacity = face_count
            self.faces = ti.Vector.field(3, ti.i32, shape=face_count)
            self.normal = ti.Vector.field(3, ti.f32, shape=face_count)
            self.face_material = ti.field(ti.i32, shape=face_count)
        if material_count > self._material_capacity:
            self._material_capacity = m = material_count
            self.albedo = ti.Vector.field(3, ti.f32, shape=m)
            self.grid_spacing = ti.field(ti.f32, shape=m)
            self.grid_origin, self.grid_u, self.grid_v = (ti.Vector.field(3, ti.f32, shape=m) for _ in range(3))

    def set_mesh(self, faces, face_material, materials, *, vertex_count: int) -> None:
        """faces: (F, 3) indices into the ``vertex_count`` points of each frame; face_material: (F,) indices
        into ``materials`` (a list of :class:`Material`)."""
        faces = np.ascontiguousarray(faces, np.int32).reshape(-1, 3)
        face_material = np.ascontiguousarray(face_material, np.int32).reshape(-1)
        if len(face_material) != len(faces):
            raise ValueError(f"renderer: {len(faces)} faces but {len(face_material)} face materials")
        if len(faces) and (faces.min() < 0 or faces.max() >= vertex_count):
            raise ValueError(f"renderer: face indices must be in [0, {vertex_count})")
        if len(faces) and (face_material.min() < 0 or face_material.max() >= len(materials)):
            raise ValueError(f"renderer: face materials must be in [0, {len(materials)})")
        self._grow(max(vertex_count, 1), max(len(faces), 1), max(len(materials), 1))
        self.vertex_count, self.face_count = int(vertex_count), len(faces)
        pad = self._face_capacity - len(faces)
        self.faces.from_numpy(np.concatenate([faces, np.zeros((pad, 3), np.int32)]))
        self.face_material.from_numpy(np.concatenate([face_material, np.zeros(pad, np.int32)]))
        self.set_materials(materials)

    def set_materials(self, materials) -> None:
        """Replace the material table (a list of :class:`Material`, as many as :meth:`set_mesh` had at most)."""
        if len(materials) > self._material_capacity:
            raise ValueError(f"renderer: {len(materials)} materials, more than set_mesh made room for")
        m = self._material_capacity - len(materials)

        def table(values, width):
            values = np.asarray(values, np.float32).reshape(-1, width) if len(values) else np.zeros((0, width))
            return np.ascontiguousarray(np.concatenate([values, np.zeros((m, width))]), np.float32)

        self.albedo.from_numpy(table([x.albedo for x in materials], 3))
        self.grid_spacing.from_numpy(table([x.grid_spacing for x in materials], 1).reshape(-1))
        self.grid_origin.from_numpy(table([x.grid_origin for x in materials], 3))
        self.grid_u.from_numpy(table([x.grid_u for x in materials], 3))
        self.grid_v.from_numpy(table([x.grid_v for x in materials], 3))

    def render(self, points, camera, *, sky_top=palette.SKY_TOP, sky_bottom=palette.SKY_BOTTOM) -> np.ndarray:
        """The image (height, width, 3) uint8 of the mesh at world vertices ``points`` (V, 3) [m] seen by
        ``camera`` (:class:`crowd.render.camera.Camera`)."""
        from . import raster_kernels as rk

        points = np.ascontiguousarray(points, np.float32)
        if points.shape != (self.vertex_count, 3):
            raise ValueError(f"renderer: expected points of shape ({self.vertex_count}, 3), got {points.shape}")
        vp = camera.view_projection(self.width, self.height).astype(np.float32)
        light = np.asarray(self.LIGHT, np.float32) / np.linalg.norm(self.LIGHT)
        towards_eye = np.subtract(camera.eye, camera.target)
        towards_eye = (towards_eye / np.linalg.norm(towards_eye)).astype(np.float32)
        eye = rk.vec3f(np.asarray(camera.eye, np.float32))
        pixel_angle = 2.0 * np.tan(np.radians(camera.fov) / 2.0) / self.height  # [rad] per pixel, vertically
        if not len(points):
            points = np.zeros((1, 3), np.float32)  # taichi needs a non-empty array even when nothing is drawn
        rk.clear(self.zbuf)
        if self.face_count:
            rk.transform(points, rk.mat4f(vp), self.width, self.height, self.screen)
            rk.rasterize(self.face_count, self.faces, self.screen, self.zbuf, self.width, self.height)
            rk.face_normals(self.face_count, self.faces, points, eye, self.normal)
        rk.shade(self.zbuf, self.faces, self.face_material, self.normal, points, self.albedo, self.grid_spacing,
                 self.grid_origin, self.grid_u, self.grid_v, self.screen, rk.vec3f(towards_eye), pixel_angle,
                 rk.vec3f(light), self.AMBIENT, self.KEY, self.FILL, rk.vec3f(sky_top), rk.vec3f(sky_bottom),
                 self.image)
        return self.image.copy()
