"""Per-frame mesh sequences of a shot cache: ``<character>.####.ply|obj|vtu``, one file per character per frame.

The fallback interchange every DCC reads (Houdini ``$F4``, Blender's mesh sequence importers), written with
meshio. No time, unit or grouping metadata travels with the files: frames are numbered by the shot's frame
numbers, positions are metres, Y up (``docs/outputs.md``). Every file is written under a temporary dot-name in
its folder and renamed into place, so an interrupted export never leaves a half-written frame that looks whole.

Also the helpers both exports share: the cache's exportable frame range and collision-free names.
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import numpy as np

#: Sequence formats: name -> (file suffix, meshio format name).
SEQUENCE_FORMATS = {"ply": (".ply", "ply"), "obj": (".obj", "obj"), "vtu": (".vtu", "vtu")}


def cache_file(path) -> Path:
    """The shot cache at ``path``: the file itself, or ``shot.h5`` inside a ``crowd run`` output folder."""
    path = Path(path)
    if path.is_dir() and (path / "shot.h5").is_file():
        return path / "shot.h5"
    return path


def open_shot_cache(path):
    """The shot cache opened read-only (an h5py.File for ``with``); FileNotFoundError / ValueError naming it."""
    from .shot_cache import FORMAT
    from .surface_cache import open_cache

    return open_cache(cache_file(path), FORMAT, "shot cache")


def frame_range(f, path, *, frame_start: int | None = None, frame_end: int | None = None) -> tuple[int, int]:
    """(first, last) frame numbers, inclusive, to export from the open cache ``f``: the requested range, by
    default every frame written so far. Only the first ``frames_done`` frames of a cache are trustworthy;
    a requested frame outside them is a ValueError naming the field and the frames the cache holds."""
    first = int(f.attrs["frame_start"])
    done = int(f.attrs["frames_done"])
    planned_last = first + int(f.attrs["frame_count"]) - 1
    if done < 1:
        raise ValueError(f"{path}: the cache holds no frames yet (frames_done 0 of {f.attrs['frame_count']})")
    last_done = first + done - 1
    holds = (f"the cache holds frames {first}..{last_done}" +
             ("" if last_done == planned_last else f" of {first}..{planned_last} (an incomplete run)"))
    start = first if frame_start is None else int(frame_start)
    end = last_done if frame_end is None else int(frame_end)
    if not first <= start <= last_done:
        raise ValueError(f"{path}: frame_start (--frame-start) {start}: {holds}")
    if not first <= end <= last_done:
        raise ValueError(f"{path}: frame_end (--frame-end) {end}: {holds}")
    if end < start:
        raise ValueError(f"{path}: frame_end (--frame-end) {end} is before frame_start {start}")
    return start, end


def character_names(f) -> list[str]:
    """The cache's characters in order (its ``character_names`` attribute)."""
    return list(json.loads(f.attrs["character_names"]))


def unique_names(names, clean) -> list[str]:
    """``clean(name)`` for every name, made distinct by ``_2``, ``_3``... suffixes in order of appearance
    (case-insensitively, so the names also stay distinct on case-insensitive file systems)."""
    out, taken = [], set()
    for name in names:
        base = clean(name)
        candidate, k = base, 2
        while candidate.lower() in taken:
            candidate, k = f"{base}_{k}", k + 1
        taken.add(candidate.lower())
        out.append(candidate)
    return out


def file_stem(name: str) -> str:
    """A portable file stem for a character name: letters, digits, ``-`` and ``_`` only (no dots, which would
    confuse the ``.####.`` frame pattern)."""
    stem = re.sub(r"[^A-Za-z0-9_-]", "_", name)
    return stem or "character"


def sequence_path(folder: Path, stem: str, frame: int, suffix: str) -> Path:
    """``folder/stem.####.suffix``, the frame zero-padded to 4 digits."""
    return Path(folder) / f"{stem}.{frame:04d}{suffix}"


def write_mesh(path: Path, points: np.ndarray, faces: np.ndarray, file_format: str) -> None:
    """One triangle mesh file via meshio (points [m] (V, 3), faces (F, 3)), atomically: a temporary dot-name
    in the same folder, then renamed over ``path``."""
    import meshio

    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    mesh = meshio.Mesh(np.ascontiguousarray(points), [("triangle", np.ascontiguousarray(faces))])
    try:
        meshio.write(temporary, mesh, file_format=file_format)
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()


def write_sequence(cache_path, folder, *, format: str = "ply", frame_start: int | None = None,
                   frame_end: int | None = None, overwrite: bool = False) -> dict:
    """Write ``folder/<character>.####.<format>`` for every character and frame of the range.

    format: "ply" (binary), "obj" or "vtu". frame_start / frame_end: inclusive shot frame numbers (default:
    every frame the cache holds). Existing frame files are a FileExistsError naming the first one unless
    ``overwrite``. Returns {"path", "format", "frames", "frame_start", "frame_end", "characters", "files",
    "complete" (the cache's flag), "seconds", "warnings"}.
    """
    if format not in SEQUENCE_FORMATS:
        raise ValueError(f"format {format!r}: expected one of {', '.join(SEQUENCE_FORMATS)}")
    suffix, file_format = SEQUENCE_FORMATS[format]
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{folder}: exists and is not a folder (a mesh sequence needs an output folder)")
    started = time.perf_counter()
    path = cache_file(cache_path)
    with open_shot_cache(path) as f:
        start, end = frame_range(f, path, frame_start=frame_start, frame_end=frame_end)
        names = character_names(f)
        stems = unique_names(names, file_stem)
        first = int(f.attrs["frame_start"])
        complete = bool(f.attrs["complete"])
        frames = range(start, end + 1)
        if not overwrite:
            for stem in stems:
                for frame in frames:
                    target = sequence_path(folder, stem, frame, suffix)
                    if target.exists():
                        raise FileExistsError(f"{target}: already exists; pass --overwrite (overwrite=True) to "
                                              f"replace the sequence or choose another output folder")
        folder.mkdir(parents=True, exist_ok=True)
        for name, stem in zip(names, stems):
            g = f["characters"][name]
            faces = g["faces"][()]
            for frame in frames:
                points = g["points"][frame - first]
                write_mesh(sequence_path(folder, stem, frame, suffix), points, faces, file_format)
        warnings = [] if complete else [f"{path}: the cache is incomplete (frames_done {f.attrs['frames_done']} "
                                        f"of {f.attrs['frame_count']}); exported the frames it holds"]
    return {"path": str(folder), "format": format, "frames": len(frames), "frame_start": start,
            "frame_end": end, "characters": len(names), "files": len(names) * len(frames),
            "names": dict(zip(names, stems)), "complete": complete,
            "seconds": time.perf_counter() - started, "warnings": warnings}
