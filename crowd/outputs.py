"""Writing simulation outputs: per-frame surface sequences that DCCs read.

Every file is written to a temporary name in its folder and renamed into place, so a crash never leaves a
half-written frame that looks complete; frames already written stay readable.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


class OutputExistsError(FileExistsError):
    """The output folder already holds files and overwriting was not asked for."""


class DiskFullError(OSError):
    """No space was left while writing outputs (a user error: the message names the folder, what was being
    written and what the cache still holds)."""


class MissingExtraError(ImportError):
    """An optional package is not installed; the message names the extra to install (a user error)."""


def prepare_output_folder(folder: str | os.PathLike, *, overwrite: bool) -> Path:
    """Create ``folder``; refuse a non-empty one unless ``overwrite`` (then only its frame files go)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputExistsError(f"{folder}: exists and is not a folder")
    if folder.is_dir() and any(folder.iterdir()):
        if not overwrite:
            raise OutputExistsError(f"{folder}: output folder already holds files; pass --overwrite to replace "
                                    f"them or choose another --output")
        for old in folder.glob("surface_*.obj"):
            old.unlink()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (NotADirectoryError, FileExistsError) as exc:
        raise OutputExistsError(f"{folder}: cannot create the output folder: part of its path is a file "
                                f"({exc.strerror}); choose another --output") from None
    except PermissionError as exc:
        raise PermissionError(f"{folder}: cannot create the output folder ({exc.strerror}); choose a writable "
                              f"--output") from None
    if not os.access(folder, os.W_OK):
        raise PermissionError(f"{folder}: output folder is not writable")
    return folder


def frame_path(folder: Path, stem: str, frame: int, suffix: str) -> Path:
    """``folder/stem_####.suffix`` with the frame number zero-padded to 4 digits (Houdini/Blender style)."""
    return folder / f"{stem}_{frame:04d}{suffix}"


def write_obj(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Triangle surface as Wavefront OBJ: vertices [m] (V, 3), faces (F, 3) 0-based, counter-clockwise
    seen from outside."""
    path = Path(path)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if not np.isfinite(vertices).all():
        raise ValueError(f"{path}: refusing to write non-finite vertex positions")
    lines = ["# crowdsim surface\n"]
    lines.extend(f"v {x:.7g} {y:.7g} {z:.7g}\n" for x, y, z in vertices)
    lines.extend(f"f {a} {b} {c}\n" for a, b, c in faces + 1)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text("".join(lines))
        os.replace(tmp, path)
    finally:  # a full disk leaves neither a half-written frame nor its temporary
        tmp.unlink(missing_ok=True)


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangle faces (F, 3, 0-based) of an OBJ written by :func:`write_obj`."""
    vertices, faces = [], []
    for number, line in enumerate(Path(path).read_text().splitlines(), start=1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            if parts[0] == "v":
                vertices.append([float(p) for p in parts[1:4]])
            elif parts[0] == "f":
                faces.append([int(p.split("/")[0]) - 1 for p in parts[1:4]])
        except ValueError as exc:
            raise ValueError(f"{path}: line {number}: cannot parse {line!r}: {exc}") from None
    return np.array(vertices, dtype=np.float64).reshape(-1, 3), np.array(faces, dtype=np.int64).reshape(-1, 3)
