"""A perspective pinhole camera (OpenGL conventions) and automatic framing of a crowd, pure numpy.

Right-handed world, y up, metres. The view matrix looks from ``eye`` at ``target``; the projection maps the
view frustum to normalised device coordinates (NDC) in [-1, 1]^3 (``gluPerspective``). Pixels: x to the
right, y down, pixel (i, j) covers [i, i + 1) x [j, j + 1), so NDC (-1, 1) is the top-left image corner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The automatic camera's view: azimuth from +z towards +x and elevation above the horizon [deg].
AUTO_AZIMUTH = 35.0
AUTO_ELEVATION = 28.0


@dataclass(frozen=True)
class Camera:
    """eye, target [m] (3,); up (3,); fov: vertical field of view [deg]; near, far: clip distances [m]."""

    eye: tuple
    target: tuple
    up: tuple = (0.0, 1.0, 0.0)
    fov: float = 40.0
    near: float = 0.05
    far: float = 1000.0

    def __post_init__(self):
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        if eye.shape != (3,) or target.shape != (3,) or not (np.isfinite(eye).all() and np.isfinite(target).all()):
            raise ValueError(f"camera: eye and target must be 3 finite numbers each, got {self.eye}, {self.target}")
        if np.linalg.norm(eye - target) <= 0.0:
            raise ValueError(f"camera: eye and target are the same point {tuple(eye)}")
        if not 1.0 <= self.fov <= 170.0:
            raise ValueError(f"camera: fov must be in [1, 170] degrees, got {self.fov}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"camera: expected 0 < near < far, got near={self.near}, far={self.far}")

    def view_matrix(self) -> np.ndarray:
        """World -> camera (4, 4); the camera looks down its -z axis."""
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        forward = (target - eye) / np.linalg.norm(target - eye)
        up = np.asarray(self.up, float)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-9:  # looking straight along up: any perpendicular will do
            right = np.cross(forward, [1.0, 0.0, 0.0] if abs(forward[0]) < 0.9 else [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        true_up = np.cross(right, forward)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = right, true_up, -forward
        m[:3, 3] = -m[:3, :3] @ eye
        return m

    def projection_matrix(self, aspect: float) -> np.ndarray:
        """Camera -> clip (4, 4) for an image of width / height = aspect."""
        f = 1.0 / math.tan(math.radians(self.fov) / 2.0)
        n, fa = self.near, self.far
        return np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                         [0, 0, (fa + n) / (n - fa), 2 * fa * n / (n - fa)], [0, 0, -1, 0]])

    def view_projection(self, width: int, height: int) -> np.ndarray:
        """World -> clip (4, 4) for a width x height image."""
        return self.projection_matrix(width / height) @ self.view_matrix()


def project(camera: Camera, points, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) (x right, y down, continuous) and NDC depth (N,) in [-1, 1] of world points
    (N, 3) [m]; points behind the camera get depth > 1 or nan."""
    p = np.asarray(points, float).reshape(-1, 3)
    clip = np.c_[p, np.ones(len(p))] @ camera.view_projection(width, height).T
    with np.errstate(divide="ignore", invalid="ignore"):
        ndc = clip[:, :3] / clip[:, 3:4]
    pixels = np.c_[(ndc[:, 0] + 1.0) * 0.5 * width, (1.0 - ndc[:, 1]) * 0.5 * height]
    return pixels, np.where(clip[:, 3] > 0, ndc[:, 2], np.nan)


def auto_camera(lower, upper, width: int, height: int, *, fov: float = 40.0, azimuth: float = AUTO_AZIMUTH,
                elevation: float = AUTO_ELEVATION, margin: float = 1.08) -> Camera:
    """A 3/4 elevated perspective view of the box [lower, upper] [m] (3,): it looks at the box centre from
    ``azimuth`` / ``elevation`` [deg], from the nearest distance at which all eight corners lie inside the
    image shrunk by ``margin`` (closed form per corner: a corner at offset o from the centre, seen from
    distance d along the unit vector b towards the eye, is at depth d - o.b and must satisfy
    |o.right| <= (d - o.b) tan(half_h) / margin, likewise vertically)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    centre = 0.5 * (lower + upper)
    half = np.maximum(0.5 * (upper - lower), 0.05)
    az, el = math.radians(azimuth), math.radians(elevation)
    back = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    right = np.cross([0.0, 1.0, 0.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    tan_v = math.tan(math.radians(fov) / 2.0) / margin
    tan_h = tan_v * width / height
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    along = corners @ back
    distance = float(np.max(np.maximum(np.abs(corners @ right) / tan_h, np.abs(corners @ up) / tan_v) + along))
    radius = float(np.linalg.norm(half))
    distance = max(distance, 1.05 * radius)
    return Camera(eye=tuple(centre + distance * back), target=tuple(centre), fov=fov,
                  near=max(distance - 4.0 * radius, 0.02 * distance), far=distance + 6.0 * radius)
