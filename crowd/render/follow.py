"""``crowd preview CACHE --follow``: render a shot's frames as the running shot writes them.

The shot cache is readable while a run writes it (no file lock; ``frames_done`` is raised only after a
frame's data is flushed). Following polls the file, reopening it each time so new frames and attributes are
seen, and renders every frame that became valid since the last poll:

- a folder gets ``frame_####.png`` per frame as it arrives (plus ``latest.png``, replaced atomically, for an
  image viewer that reloads a file);
- a ``.png`` is replaced atomically by each new frame (the latest one);
- an ``.mp4`` grows in a hidden partial file and is renamed into place when following ends.

It ends when the cache says the shot is complete and every frame is rendered, on Ctrl-C, or when no new
frame arrived for ``timeout`` seconds (a run that died): every frame rendered so far stays on disk. A re-sim
(``crowd run --from-frame``) lowers ``frames_done`` to its checkpoint and writes the later frames again; those
are rendered again when they come. The camera is fixed once, from the frames written when following starts
(its first frame, padded, since the shot moves later), unless ``--camera-eye`` / ``--camera-target`` are given.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from .camera import Camera
from .preview import burn_frame_number, make_camera, output_kind

log = logging.getLogger("crowd.preview")

#: How much the camera's box is grown over the frames written when following starts (fraction of its size).
CAMERA_PADDING = 0.35


def _open(cache: Path):
    """(a :class:`ShotFrames` of the cache or None, the reason it could not be opened or None). A cache can be
    unreadable for a moment while a run creates it, so the caller retries until its timeout."""
    from .shot_scene import ShotFrames

    try:
        return ShotFrames(cache), None
    except (OSError, KeyError, ValueError) as exc:
        return None, exc


def follow_bounds(frames) -> tuple[np.ndarray, np.ndarray]:
    """The box [m] a followed preview frames (its ground square and automatic camera): the shot's first
    frame, grown by :data:`CAMERA_PADDING` of its size, since later frames are not known yet."""
    first = frames.points(frames.frame_start).astype(np.float64)
    lower, upper = first.min(axis=0), first.max(axis=0)
    pad = CAMERA_PADDING * (upper - lower).max()
    return lower - pad, upper + pad


def _write_png_atomic(path: Path, image: np.ndarray) -> None:
    from .png import write_png

    partial = path.with_name(f".{path.stem}.partial.png")
    write_png(partial, image)
    partial.replace(path)


def follow_preview(cache, output, *, width: int = 1280, height: int = 720, camera: Camera | None = None,
                   eye=None, target=None, fov: float = 40.0, poll: float = 0.5, timeout: float = 300.0,
                   overwrite: bool = False, on_frame=None) -> dict:
    """Render frames of ``cache`` into ``output`` (.png, .mp4 or a folder) as they are written.

    poll: seconds between looks at the cache. timeout: seconds without a new frame (or without the cache
    appearing) after which following stops. on_frame(frame, path, complete): called after each frame is
    written (``complete`` is the cache's flag at that moment). Returns a summary: output, kind, frames
    (in the order rendered), complete (whether the shot finished), stopped ("complete", "timeout",
    "interrupted"), width, height, render_seconds.
    """
    from .renderer import Renderer
    from .shot_scene import ShotScene

    cache, output = Path(cache), Path(output)
    kind = output_kind(output)
    if kind == "mp4" and (width % 2 or height % 2):
        raise ValueError(f"--width/--height: an MP4 (yuv420p) needs an even size, got {width} x {height}")
    if not output.parent.is_dir():
        raise FileNotFoundError(f"-o/--output {output}: folder {output.parent} does not exist")
    if kind == "folder" and output.exists() and not output.is_dir():
        raise FileExistsError(f"-o/--output {output}: exists and is not a folder")
    taken = [output] if kind != "folder" else sorted(output.glob("frame_*.png")) if output.is_dir() else []
    if taken and taken[0].exists() and not overwrite:
        raise FileExistsError(f"{taken[0]}: already exists; pass --overwrite to replace it")
    if kind == "folder":
        output.mkdir(exist_ok=True)

    rendered: list[int] = []
    render_seconds, stopped, complete = 0.0, "timeout", False
    movie = None
    scene = renderer = frames = None
    next_frame = None
    last_progress = time.monotonic()
    try:
        while True:
            if frames is not None:
                frames.close()
            frames, error = _open(cache)
            if frames is not None and frames.frames_done > 0:
                if scene is None:
                    bounds = follow_bounds(frames)
                    scene = ShotScene(frames, bounds=bounds)
                    camera = camera or make_camera(bounds, width, height, eye=eye, target=target, fov=fov)
                    renderer = Renderer(width, height)
                    renderer.set_mesh(scene.faces, scene.face_material, scene.materials,
                                      vertex_count=scene.vertex_count)
                    next_frame = frames.frame_start
                    if kind == "mp4":
                        from .movie import Movie

                        movie = Movie(output, fps=frames.fps)
                scene.frames = frames
                if next_frame > frames.frame_end + 1:  # a re-sim went back to its checkpoint
                    next_frame = frames.frame_end + 1
                complete = frames.complete
                while next_frame <= frames.frame_end:
                    started = time.perf_counter()
                    renderer.set_materials(scene.materials_at(next_frame))
                    image = renderer.render(scene.points(next_frame), camera)
                    burn_frame_number(image, next_frame)
                    render_seconds += time.perf_counter() - started
                    if kind == "mp4":
                        movie.append(image)
                        path = movie.partial
                    elif kind == "png":
                        _write_png_atomic(output, image)
                        path = output
                    else:
                        path = output / f"frame_{next_frame:04d}.png"
                        _write_png_atomic(path, image)
                        _write_png_atomic(output / "latest.png", image)
                    rendered.append(next_frame)
                    if on_frame is not None:
                        on_frame(next_frame, path, complete)
                    next_frame += 1
                    last_progress = time.monotonic()
                if complete and next_frame > frames.frame_end:
                    stopped = "complete"
                    break
            if time.monotonic() - last_progress > timeout:
                if scene is None and error is not None:
                    raise ValueError(f"--follow: {error}") from None
                if scene is None:
                    raise ValueError(f"--follow: {cache}: no frame written within {timeout:g} s")
                log.warning("%s: no new frame for %.0f s; stopping (%d frames rendered)", cache, timeout,
                            len(rendered))
                break
            time.sleep(poll)
    except KeyboardInterrupt:
        stopped = "interrupted"
    finally:
        if frames is not None:
            frames.close()
        if movie is not None:
            if rendered:
                movie.finish()
            else:
                movie.abort()
    return {"output": str(output), "kind": kind, "frames": rendered, "complete": complete, "stopped": stopped,
            "width": width, "height": height, "render_seconds": render_seconds}
