"""Headless previews of crowd shots: a Taichi z-buffer rasterizer (CPU or CUDA, no system packages), an
automatic camera, a built-in bitmap font, and MP4 / PNG writers (``docs/preview.md``).

Modules: :mod:`.camera` (projection, auto framing; numpy), :mod:`.raster_kernels` and :mod:`.renderer` (the
rasterizer), :mod:`.shot_scene` (what a shot cache draws), :mod:`.font`, :mod:`.palette`, :mod:`.png`,
:mod:`.preview` (frames -> files). Importing the package imports no taichi.
"""

from .camera import Camera, auto_camera, project
from .preview import MissingExtraError, render_frames, write_preview

__all__ = ["Camera", "MissingExtraError", "auto_camera", "project", "render_frames", "write_preview"]
