"""MP4 movies of rendered frames: H.264 in yuv420p through imageio-ffmpeg, written to a hidden partial file
next to the target and renamed into place only when finished, so a half-written movie never looks complete.
One set of encoder settings for every movie the project writes (previews, followed shots, side by sides)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .preview import require


class Movie:
    """An MP4 being written: ``append(image)`` per frame ((H, W, 3) uint8, even sizes), then ``finish()``
    (renames it into place) or ``abort()`` (deletes the partial file). As a context manager it finishes on a
    normal exit and aborts on an exception."""

    def __init__(self, path, *, fps: float, purpose: str = "an MP4 preview"):
        imageio = require("imageio.v2", purpose)
        require("imageio_ffmpeg", purpose)
        self.path = Path(path)
        self.partial = self.path.with_name(f".{self.path.stem}.partial.mp4")
        self.frames = 0
        self._writer = imageio.get_writer(self.partial, format="FFMPEG", mode="I", fps=float(fps),
                                          codec="libx264", pixelformat="yuv420p", quality=8,
                                          macro_block_size=2, ffmpeg_log_level="error")

    def append(self, image: np.ndarray) -> None:
        self._writer.append_data(image)
        self.frames += 1

    def finish(self) -> None:
        self._writer.close()
        self.partial.replace(self.path)

    def abort(self) -> None:
        self._writer.close()
        self.partial.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, kind, value, traceback):
        if kind is None:
            self.finish()
        else:
            self.abort()
        return False
