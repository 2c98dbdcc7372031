"""Previews of a shot cache: frames rendered with the z-buffer rasterizer, frame number burnt in, written as
an MP4 (imageio-ffmpeg, libx264, yuv420p), one PNG still, or a folder of PNGs (``docs/preview.md``)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .camera import Camera, auto_camera
from .font import burn_text

#: How to install what the MP4 output needs.
EXTRA_HINT = "pip install 'crowdsim[preview]'"


from ..outputs import MissingExtraError  # noqa: E402 - re-exported: the preview extra's missing packages


def require(module: str, purpose: str):
    """Import ``module`` or raise MissingExtraError naming the extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(f"{purpose} needs the Python package {module!r}: {EXTRA_HINT}") from None


def label_scale(height: int) -> int:
    """Font pixels -> image pixels of the burnt-in label (1 up to 359 lines, 2 at 360, 3 at 720)."""
    return max(1, (height + 120) // 240)


def frame_label(frame: int) -> str:
    return f"FRAME {frame}"


def burn_frame_number(image: np.ndarray, frame: int) -> tuple[int, int, int, int]:
    """Burn "FRAME n" into the top-left corner of ``image`` (H, W, 3) uint8 in place; returns its box."""
    scale = label_scale(image.shape[0])
    return burn_text(image, frame_label(frame), x=2 * scale, y=2 * scale, scale=scale)


def output_kind(output) -> str:
    """"mp4", "png" (one still) or "folder" (frame_####.png), from the path's suffix."""
    suffix = Path(output).suffix.lower()
    if suffix in (".mp4", ".png"):
        return suffix[1:]
    if suffix:
        raise ValueError(f"-o/--output {output}: expected a .mp4 or .png file or a folder, got a {suffix} file")
    return "folder"


def choose_frames(frames, *, frame_start=None, frame_end=None, still=None) -> list[int]:
    """The inclusive frame numbers to render, checked against the cache's written frames."""
    first, last = frames.frame_start, frames.frame_end
    if frames.frames_done == 0:
        raise ValueError(f"{frames.path}: the shot cache holds no frames yet (frames_done = 0)")
    written = f"the cache's written frames are {first}..{last}"
    if still is not None:
        if not first <= still <= last:
            raise ValueError(f"--still {still}: {written} ({frames.path})")
        return [still]
    start = first if frame_start is None else frame_start
    end = last if frame_end is None else frame_end
    for option, value in (("--frame-start", start), ("--frame-end", end)):
        if not first <= value <= last:
            raise ValueError(f"{option} {value}: {written} ({frames.path})")
    if start > end:
        raise ValueError(f"--frame-start {start} is after --frame-end {end}")
    return list(range(start, end + 1))


def make_camera(bounds, width: int, height: int, *, eye=None, target=None, fov: float = 40.0) -> Camera:
    """The automatic camera for the box ``bounds`` = (lower, upper) [m], with ``eye`` / ``target`` [m] (3,)
    replacing its own where given; ValueError naming the options when they make no camera."""
    try:
        auto = auto_camera(*bounds, width, height, fov=fov)
        if eye is None and target is None:
            return auto
        eye = tuple(map(float, eye)) if eye is not None else auto.eye
        target = tuple(map(float, target)) if target is not None else auto.target
        distance = float(np.linalg.norm(np.subtract(eye, target)))
        reach = distance + 3.0 * float(np.linalg.norm(np.subtract(bounds[1], bounds[0])))
        return Camera(eye=eye, target=target, fov=fov, near=max(0.01, 0.01 * distance), far=max(auto.far, reach))
    except ValueError as exc:
        raise ValueError(f"--camera-eye/--camera-target/--fov: {exc}") from None


def render_frames(frames, frame_numbers, *, width: int = 1280, height: int = 720, camera: Camera | None = None,
                  eye=None, target=None, fov: float = 40.0, label: bool = True, bounds=None):
    """Yield (frame, image (height, width, 3) uint8, seconds to render it) for a :class:`ShotFrames`.
    ``camera`` None: :func:`make_camera` over ``bounds`` (``eye``, ``target``, ``fov``). bounds: the box
    (lower, upper) [m] that sizes the ground and the camera (None: every written frame of the shot)."""
    from .renderer import Renderer
    from .shot_scene import ShotScene

    bounds = frames.bounds() if bounds is None else bounds
    scene = ShotScene(frames, bounds=bounds)
    camera = camera or make_camera(bounds, width, height, eye=eye, target=target, fov=fov)
    renderer = Renderer(width, height)
    renderer.set_mesh(scene.faces, scene.face_material, scene.materials, vertex_count=scene.vertex_count)
    for frame in frame_numbers:
        started = time.perf_counter()
        renderer.set_materials(scene.materials_at(frame))
        image = renderer.render(scene.points(frame), camera)
        if label:
            burn_frame_number(image, frame)
        yield frame, image, time.perf_counter() - started


def _refuse_existing(paths, overwrite: bool) -> None:
    taken = [p for p in paths if p.exists()]
    if taken and not overwrite:
        more = f" (and {len(taken) - 1} more)" if len(taken) > 1 else ""
        raise FileExistsError(f"{taken[0]}: already exists{more}; pass --overwrite to replace it")


def write_preview(cache, output, *, frame_start=None, frame_end=None, still=None, width: int = 1280,
                  height: int = 720, camera: Camera | None = None, eye=None, target=None, fov: float = 40.0,
                  overwrite: bool = False) -> dict:
    """Render a shot cache to ``output`` (.mp4, .png or a folder). Returns a summary: output, kind, frames,
    width, height, render_seconds, encode_seconds (both totals [s])."""
    from .png import write_png
    from .shot_scene import ShotFrames

    output, kind = Path(output), output_kind(output)
    if kind == "mp4" and still is not None:
        raise ValueError(f"--still {still}: writes one PNG; give -o FRAME.png or a folder instead of {output}")
    if kind == "mp4" and (width % 2 or height % 2):
        raise ValueError(f"--width/--height: an MP4 (yuv420p) needs an even size, got {width} x {height}")
    with ShotFrames(cache) as frames:
        if kind == "png" and still is None:
            still = frames.frame_start if frame_start is None else frame_start
        numbers = choose_frames(frames, frame_start=frame_start, frame_end=frame_end, still=still)
        if kind == "folder":
            if output.exists() and not output.is_dir():
                raise FileExistsError(f"-o/--output {output}: exists and is not a folder")
            targets = [output / f"frame_{n:04d}.png" for n in numbers]
        else:
            targets = [output]
        _refuse_existing(targets, overwrite)
        if not output.parent.is_dir():
            raise FileNotFoundError(f"-o/--output {output}: folder {output.parent} does not exist")
        if kind == "folder":
            output.mkdir(exist_ok=True)
        render_seconds = encode_seconds = 0.0
        images = render_frames(frames, numbers, width=width, height=height, camera=camera, eye=eye,
                               target=target, fov=fov)
        if kind == "mp4":
            from .movie import Movie

            with Movie(output, fps=frames.fps) as movie:
                for _, image, seconds in images:
                    render_seconds += seconds
                    started = time.perf_counter()
                    movie.append(image)
                    encode_seconds += time.perf_counter() - started
                started = time.perf_counter()
            encode_seconds += time.perf_counter() - started  # the encoder's flush at the end
        else:
            for (_, image, seconds), target in zip(images, targets):
                render_seconds += seconds
                started = time.perf_counter()
                write_png(target, image)
                encode_seconds += time.perf_counter() - started
    return {"output": str(output), "kind": kind, "frames": numbers, "width": width, "height": height,
            "render_seconds": render_seconds, "encode_seconds": encode_seconds}
