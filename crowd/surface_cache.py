"""A streaming HDF5 cache of one character's simulated surface, flushed every frame.

Layout (``docs/secondary.md``), format ``crowdsim.surface``, version 1:

- root attributes: ``format``, ``format_version``, ``fps``, ``frame_count`` (planned), ``frames_done``
  (frames written so far: a reader trusts only ``points[:frames_done]``), ``units`` ("m"), ``up_axis``
  ("y"), ``complete`` (True once the run finished), ``settings`` (JSON text), ``character``, ``animation``;
- ``surface/faces`` (face_count, 3) int32, ``surface/rest_points`` (surface_count, 3) float64;
- ``surface/points`` (frame_count, surface_count, 3) float32, one chunk per frame;
- ``report/max_deviation``, ``report/rms_deviation`` [m] and ``report/substeps``, each (frame_count,).

Every frame is flushed with ``frames_done`` updated after its data, so a crash leaves a readable file whose
``frames_done`` says how far it got.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FORMAT = "crowdsim.surface"
FORMAT_VERSION = 1


class StreamingCache:
    """An HDF5 cache being written (``self._file``): closing marks it ``complete`` unless an exception is
    leaving the ``with`` block, so an interrupted run's file says it is partial."""

    _file = None

    def close(self, *, complete: bool) -> None:
        if self._file is not None and self._file.id.valid:
            self._file.attrs["complete"] = bool(complete)
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close(complete=True)
            return False
        try:  # the error in flight (a full disk, Ctrl-C) is the one to report, not a failing close
            self.close(complete=False)
        except Exception:  # noqa: BLE001 - frames flushed before the error stay readable (frames_done)
            pass
        return False


def open_cache(path, format_name: str, label: str):
    """Open a cache for reading (an h5py.File to use with ``with``), checking its ``format`` attribute;
    FileNotFoundError or ValueError naming the file otherwise."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {label} not found")
    try:
        # No HDF5 file lock: a cache is read while its run is still writing it (previews, inspect); the
        # writer flushes whole frames and ``frames_done`` says which are complete.
        f = h5py.File(path, "r", locking=False)
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 file ({exc})") from None
    if f.attrs.get("format") != format_name:
        found = f.attrs.get("format")
        f.close()
        raise ValueError(f"{path}: not a {format_name} cache (format attribute {found!r})")
    return f


class SurfaceCacheWriter(StreamingCache):
    """Write frames of one surface as they are simulated. Use as a context manager."""

    def __init__(self, path, *, faces, rest_points, fps: float, frame_count: int, attributes=None):
        import h5py

        self.path = Path(path)
        rest_points = np.asarray(rest_points, dtype=np.float64)
        self.surface_count = len(rest_points)
        self.frame_count = int(frame_count)
        self._file = h5py.File(self.path, "w")
        f = self._file
        f.attrs.update({"format": FORMAT, "format_version": FORMAT_VERSION, "fps": float(fps),
                        "frame_count": self.frame_count, "frames_done": 0, "units": "m", "up_axis": "y",
                        "complete": False})
        for key, value in (attributes or {}).items():
            f.attrs[key] = value if isinstance(value, (str, int, float)) else json.dumps(value)
        surface = f.create_group("surface")
        surface.create_dataset("faces", data=np.asarray(faces, dtype=np.int32))
        surface.create_dataset("rest_points", data=rest_points)
        surface.create_dataset("points", shape=(self.frame_count, self.surface_count, 3), dtype=np.float32,
                               chunks=(1, self.surface_count, 3))
        report = f.create_group("report")
        for name, dtype in (("max_deviation", np.float64), ("rms_deviation", np.float64),
                            ("substeps", np.int64)):
            report.create_dataset(name, shape=(self.frame_count,), dtype=dtype)
        f.flush()

    def write_frame(self, index: int, points, *, max_deviation: float, rms_deviation: float,
                    substeps: int) -> None:
        """Frame ``index`` (0-based): surface points [m] (surface_count, 3) and its report row; flushed."""
        f = self._file
        f["surface/points"][index] = np.asarray(points, dtype=np.float32)
        f["report/max_deviation"][index] = max_deviation
        f["report/rms_deviation"][index] = rms_deviation
        f["report/substeps"][index] = substeps
        f.attrs["frames_done"] = index + 1
        f.flush()


def read_surface_cache(path) -> dict:
    """The cache's frames written so far: dict with ``points`` (frames_done, surface_count, 3) float32,
    ``faces``, ``rest_points``, ``fps``, ``frames_done``, ``frame_count``, ``complete`` and the report arrays.
    Raises ValueError naming the file when it is not such a cache."""
    with open_cache(path, FORMAT, "surface cache") as f:
        done = int(f.attrs["frames_done"])
        return {"points": f["surface/points"][:done], "faces": f["surface/faces"][()],
                "rest_points": f["surface/rest_points"][()], "fps": float(f.attrs["fps"]), "frames_done": done,
                "frame_count": int(f.attrs["frame_count"]), "complete": bool(f.attrs["complete"]),
                **{name: f[f"report/{name}"][:done] for name in ("max_deviation", "rms_deviation", "substeps")}}
