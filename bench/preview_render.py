"""Preview rendering cost per frame at 1280 x 720 for about 10k, 100k and 1M triangles, and MP4 encoding.

The scene is a grid of animated icospheres (subdivision 4, 5,120 triangles each; every frame they are
squashed and moved, so the vertices change like a crowd's) on the ground grid, rendered by
:class:`crowd.render.renderer.Renderer` with the automatic camera, the frame number burnt in. Per frame
(median over the timed frames, after one warm-up frame that includes the kernels' JIT):

- render: upload the frame's vertices, transform, rasterize, shade, read the image back, burn the label;
- encode: ``append_data`` of the frame to an imageio-ffmpeg libx264 / yuv420p writer (needs the preview extra).

    python bench/preview_render.py [--triangles 10000,100000,1000000] [--frames 12] [--threads N]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

WIDTH, HEIGHT = 1280, 720


def _scene(triangles: int):
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    count = max(1, round(triangles / len(sphere.faces)))
    side = int(np.ceil(np.sqrt(count)))
    centres = np.array([[1.0 * (k % side), 0.4, 1.0 * (k // side)] for k in range(count)])
    faces = np.concatenate([sphere.faces + k * len(sphere.vertices) for k in range(count)])
    return np.asarray(sphere.vertices), centres, faces


def _frame_points(sphere, centres, frame: int) -> np.ndarray:
    squash = 1.0 + 0.15 * np.sin(0.5 * frame + np.arange(len(centres)))[:, None, None]
    local = sphere[None] * np.concatenate([squash, 1.0 / squash, squash], axis=2)
    return (local + centres[:, None] + [0.0, 0.0, 0.02 * frame]).reshape(-1, 3).astype(np.float32)


def _run(triangles: int, frames: int, encode: bool) -> dict:
    from crowd.render.camera import auto_camera
    from crowd.render.palette import GROUND, character_colour
    from crowd.render.preview import burn_frame_number
    from crowd.render.renderer import Material, Renderer
    from crowd.render.shot_scene import _quad, grid_spacing

    sphere, centres, faces = _scene(triangles)
    vertex_count = len(sphere) * len(centres)
    lower, upper = centres.min(axis=0) - 0.5, centres.max(axis=0) + 0.5
    lower[1] = 0.0
    half = 0.75 * float(np.ptp(centres[:, [0, 2]], axis=0).max()) + 2.0
    ground, ground_faces = _quad(0.5 * (lower + upper) * [1, 0, 1], np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                                 half, 16)
    all_faces = np.concatenate([faces, ground_faces + vertex_count])
    material = np.concatenate([np.repeat(np.arange(len(centres)) % 12, len(faces) // len(centres)),
                               np.full(len(ground_faces), 12)])
    materials = [Material(tuple(character_colour(i))) for i in range(12)]
    materials.append(Material(GROUND, grid_spacing(2 * half)))
    renderer = Renderer(WIDTH, HEIGHT)
    renderer.set_mesh(all_faces, material, materials, vertex_count=vertex_count + len(ground))
    camera = auto_camera(lower, upper, WIDTH, HEIGHT)
    writer = None
    if encode:
        import imageio.v2 as imageio

        path = os.path.join(tempfile.mkdtemp(), "bench.mp4")
        writer = imageio.get_writer(path, format="FFMPEG", mode="I", fps=24, codec="libx264",
                                    pixelformat="yuv420p", quality=8, macro_block_size=2, ffmpeg_log_level="error")
    render_times, encode_times = [], []
    for frame in range(frames + 1):
        points = np.concatenate([_frame_points(sphere, centres, frame), ground.astype(np.float32)])
        started = time.perf_counter()
        image = renderer.render(points, camera)
        burn_frame_number(image, frame)
        render_times.append(time.perf_counter() - started)
        if writer is not None:
            started = time.perf_counter()
            writer.append_data(image)
            encode_times.append(time.perf_counter() - started)
    if writer is not None:
        started = time.perf_counter()
        writer.close()
        close = time.perf_counter() - started
        encode_times[-1] += close  # the encoder's tail is flushed at close
        size = os.path.getsize(path)
    return {"triangles": len(all_faces), "first": render_times[0], "render": float(np.median(render_times[1:])),
            "encode": float(np.mean(encode_times[1:])) if encode_times else None,
            "mb": size / 1e6 if writer is not None else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--triangles", default="10000,100000,1000000")
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--no-encode", action="store_true", help="skip the MP4 encoding column")
    args = parser.parse_args()
    from fem import backend

    backend.init(arch="cpu", precision="f32", threads=args.threads)
    encode = not args.no_encode
    if encode:
        try:
            import imageio.v2  # noqa: F401
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            print("(imageio / imageio-ffmpeg not installed: pip install 'crowdsim[preview]'; no encode column)")
            encode = False
    print(f"preview render at {WIDTH}x{HEIGHT}, {os.cpu_count()} CPU cores, {args.frames} timed frames")
    print(f"{'triangles':>10} {'first [s]':>10} {'render [s/frame]':>17} {'encode [s/frame]':>17} {'mp4 [MB]':>9}")
    for n in (int(x) for x in args.triangles.split(",")):
        r = _run(n, args.frames, encode)
        enc = f"{r['encode']:17.3f}" if r["encode"] is not None else f"{'-':>17}"
        mb = f"{r['mb']:9.2f}" if r["mb"] is not None else f"{'-':>9}"
        print(f"{r['triangles']:>10,} {r['first']:10.3f} {r['render']:17.3f} {enc} {mb}")


if __name__ == "__main__":
    main()
