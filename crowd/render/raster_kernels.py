"""Z-buffer rasterizer kernels (Taichi, any arch): transform, rasterize with a packed depth + face-id
atomic_min, shade.

One 64-bit key per pixel, ``(quantised NDC depth << 32) | face id``, so one ``atomic_min`` keeps the nearest
face and the shading pass knows which face it shows (ties go to the lower face id, deterministically).
Rasterization is one thread per triangle over its clipped pixel bounding box, edge functions at pixel
centres, inclusive on edges (shared edges are covered twice, never left as cracks). Triangles with a vertex
behind the near plane are dropped (the automatic camera keeps the scene in front of it).

Every float here is explicitly f32, so the kernels compile the same whatever precision ``fem.backend`` chose.
"""

import taichi as ti

vec3f = ti.types.vector(3, ti.f32)
vec4f = ti.types.vector(4, ti.f32)
mat4f = ti.types.matrix(4, 4, ti.f32)

#: Depth quantisation: NDC depth [-1, 1] -> [0, DEPTH_LEVELS].
DEPTH_LEVELS = 2147483647
#: The key of a pixel that no triangle covers.
EMPTY = 9223372036854775807
#: The face-id bits of a key.
FACE_MASK = 0xFFFFFFFF
#: Half-width of a grid line, as a fraction of the grid spacing.
GRID_LINE = 0.02


@ti.kernel
def clear(zbuf: ti.template()):
    for i, j in zbuf:
        zbuf[i, j] = ti.i64(EMPTY)


@ti.kernel
def transform(points: ti.types.ndarray(dtype=vec3f, ndim=1), view_projection: mat4f, width: ti.i32,
              height: ti.i32, screen: ti.template()):
    """screen[i] = (pixel x, pixel y, NDC depth, clip w) of world points (V,) [m]."""
    for i in range(points.shape[0]):
        p = points[i]
        c = view_projection @ vec4f(p[0], p[1], p[2], 1.0)
        w = c[3]
        if w > 1e-12:
            screen[i] = vec4f((c[0] / w + 1.0) * 0.5 * width, (1.0 - c[1] / w) * 0.5 * height, c[2] / w, w)
        else:
            screen[i] = vec4f(0.0, 0.0, 2.0, w)  # behind the eye: marked invalid by depth > 1


@ti.kernel
def face_normals(face_count: ti.i32, faces: ti.template(), points: ti.types.ndarray(dtype=vec3f, ndim=1),
                 eye: vec3f, normal: ti.template()):
    """normal[f]: unit normal of face f, turned towards the eye (two-sided lighting)."""
    for f in range(face_count):
        p0, p1, p2 = points[faces[f][0]], points[faces[f][1]], points[faces[f][2]]
        n = (p1 - p0).cross(p2 - p0)
        n = ti.cast(n / ti.max(n.norm(), 1e-20), ti.f32)
        if n.dot(eye - p0) < 0.0:
            n = -n
        normal[f] = n


@ti.func
def _edge(a, b, px: ti.f32, py: ti.f32) -> ti.f32:
    return (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])


@ti.kernel
def rasterize(face_count: ti.i32, faces: ti.template(), screen: ti.template(), zbuf: ti.template(),
              width: ti.i32, height: ti.i32):
    for f in range(face_count):
        a, b, c = screen[faces[f][0]], screen[faces[f][1]], screen[faces[f][2]]
        if -1.0 <= a[2] <= 1.0 and -1.0 <= b[2] <= 1.0 and -1.0 <= c[2] <= 1.0:
            area = _edge(a, b, c[0], c[1])
            x0 = ti.max(ti.cast(ti.floor(ti.min(a[0], b[0], c[0]) - 0.5), ti.i32), 0)
            x1 = ti.min(ti.cast(ti.ceil(ti.max(a[0], b[0], c[0]) - 0.5), ti.i32), width - 1)
            y0 = ti.max(ti.cast(ti.floor(ti.min(a[1], b[1], c[1]) - 0.5), ti.i32), 0)
            y1 = ti.min(ti.cast(ti.ceil(ti.max(a[1], b[1], c[1]) - 0.5), ti.i32), height - 1)
            if ti.abs(area) > 1e-12 and x0 <= x1 and y0 <= y1:
                inv = 1.0 / area
                for y in range(y0, y1 + 1):
                    for x in range(x0, x1 + 1):
                        px, py = x + 0.5, y + 0.5
                        w0 = _edge(b, c, px, py) * inv
                        w1 = _edge(c, a, px, py) * inv
                        w2 = 1.0 - w0 - w1
                        if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                            z = w0 * a[2] + w1 * b[2] + w2 * c[2]
                            q = ti.cast(ti.min(ti.max((z + 1.0) * 0.5, 0.0), 1.0) * DEPTH_LEVELS, ti.i64)
                            ti.atomic_min(zbuf[y, x], (q << 32) | ti.cast(f, ti.i64))


@ti.kernel
def shade(zbuf: ti.template(), faces: ti.template(), face_material: ti.template(), normal: ti.template(),
          points: ti.types.ndarray(dtype=vec3f, ndim=1), albedo: ti.template(), grid_spacing: ti.template(),
          grid_origin: ti.template(), grid_u: ti.template(), grid_v: ti.template(), screen: ti.template(),
          towards_eye: vec3f, pixel_angle: ti.f32, light: vec3f, ambient: ti.f32, key: ti.f32, fill: ti.f32,
          sky_top: vec3f, sky_bottom: vec3f, image: ti.types.ndarray(dtype=ti.u8, ndim=3)):
    """image (H, W, 3) u8: Lambert (a key light ``light`` plus a fill along ``towards_eye``, both unit
    directions, constant over the image so flat faces shade evenly) + ambient on the
    material's albedo, two-sided; grid lines on materials with grid_spacing > 0; a vertical gradient where
    no face is."""
    height, width = zbuf.shape[0], zbuf.shape[1]
    for y, x in zbuf:
        k = zbuf[y, x]
        colour = sky_top + (sky_bottom - sky_top) * (y / ti.cast(height, ti.f32))
        if k != ti.i64(EMPTY):
            f = ti.cast(k & ti.i64(FACE_MASK), ti.i32)
            m = face_material[f]
            n = normal[f]
            shade_factor = ambient + key * ti.max(n.dot(light), 0.0) + fill * ti.max(n.dot(towards_eye), 0.0)
            colour = albedo[m] * shade_factor
            if grid_spacing[m] > 0.0:  # the pixel's world position, perspective-correct from the face
                p0, p1, p2 = points[faces[f][0]], points[faces[f][1]], points[faces[f][2]]
                sa, sb, sc = screen[faces[f][0]], screen[faces[f][1]], screen[faces[f][2]]
                px, py = x + 0.5, y + 0.5
                area = _edge(sa, sb, sc[0], sc[1])
                b0 = _edge(sb, sc, px, py) / area / sa[3]
                b1 = _edge(sc, sa, px, py) / area / sb[3]
                b2 = (1.0 - _edge(sb, sc, px, py) / area - _edge(sc, sa, px, py) / area) / sc[3]
                world = (b0 * p0 + b1 * p1 + b2 * p2) / (b0 + b1 + b2)
                spacing = grid_spacing[m]
                u = (world - grid_origin[m]).dot(grid_u[m]) / spacing
                v = (world - grid_origin[m]).dot(grid_v[m]) / spacing
                d = ti.min(ti.abs(u - ti.round(u)), ti.abs(v - ti.round(v))) * spacing  # to the nearest line [m]
                # The pixel's footprint [m] (depth x angle, stretched at grazing views): lines thinner than a
                # pixel fade instead of aliasing into moire.
                footprint = pixel_angle / (b0 + b1 + b2) / ti.max(n.dot(towards_eye), ti.f32(0.15))
                half = GRID_LINE * spacing
                reach = ti.max(half, 0.5 * footprint)
                coverage = ti.min(ti.max((reach - d) / footprint + 0.5, 0.0), 1.0) * (half / reach)
                colour *= 1.0 - ti.f32(0.3) * coverage
        for ch in ti.static(range(3)):
            image[y, x, ch] = ti.cast(ti.min(ti.max(colour[ch], 0.0), 1.0) * 255.0 + 0.5, ti.u8)
