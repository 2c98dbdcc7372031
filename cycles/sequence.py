"""OBJ and PLY sequences: one surface file per frame, named by a pattern such as ``walk.####.obj``.

The run of ``#`` stands for the frame number, zero-padded to at least that many digits (``walk.0001.obj``,
``walk.10000.obj``). Reading takes every file in the pattern's folder that matches it, in frame-number order;
the numbers must be consecutive (a missing frame is an error, not a silent jump in time) and every file must
hold the first file's face list. Files are read through trimesh with processing off, so vertex order and
count are kept. The first frame, as stored (float32), is the rest surface. Writing numbers frames from 1 and
writes float32 values exactly: OBJ with 9 significant digits (enough to round-trip float32), PLY as binary
little-endian float32.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .cycle import Cycle
from .files import atomic_path, cycle_from_file

# Sequences carry no loop flag; cycles are loops unless the caller says otherwise.
DEFAULT_LOOP = True


def parse_pattern(pattern) -> tuple[Path, str, int, str]:
    """(folder, prefix, digit_count, suffix) of a frame pattern: ``out/walk.####.obj`` ->
    (out, "walk.", 4, ".obj"). Raises ValueError unless the file name holds exactly one run of ``#``."""
    pattern = Path(pattern)
    runs = list(re.finditer(r"#+", pattern.name))
    if len(runs) != 1:
        raise ValueError(f"{pattern}: a frame pattern needs exactly one run of '#' in the file name "
                         f"(such as walk.####.obj), found {len(runs)}")
    run = runs[0]
    return pattern.parent, pattern.name[:run.start()], run.end() - run.start(), pattern.name[run.end():]


def frame_file_name(pattern, frame_number: int) -> Path:
    """The file of one frame number: ``walk.####.obj``, 7 -> ``walk.0007.obj``."""
    folder, prefix, digit_count, suffix = parse_pattern(pattern)
    return folder / f"{prefix}{frame_number:0{digit_count}d}{suffix}"


def find_frame_files(pattern) -> list[tuple[int, Path]]:
    """(frame number, path) of every existing file matching the pattern, sorted by frame number."""
    folder, prefix, digit_count, suffix = parse_pattern(pattern)
    if not folder.is_dir():
        raise FileNotFoundError(f"{pattern}: folder {folder} does not exist")
    matcher = re.compile(rf"{re.escape(prefix)}(\d{{{digit_count},}}){re.escape(suffix)}")
    found: dict[int, Path] = {}
    for entry in sorted(os.listdir(folder)):
        match = matcher.fullmatch(entry)
        if match is None:
            continue
        number = int(match.group(1))
        if number in found:
            raise ValueError(f"{pattern}: frame {number} appears twice, as {found[number].name} and {entry}")
        found[number] = folder / entry
    return sorted(found.items())


def _read_surface(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        mesh = trimesh.load_mesh(str(path), file_type=path.suffix.lower().lstrip("."), process=False,
                                 maintain_order=True)
    except Exception as exc:  # trimesh's loaders raise anything from KeyError to UnicodeDecodeError
        raise ValueError(f"{path}: cannot read surface: {exc}") from exc
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))))
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"{path}: no triangle faces found, expected a triangle surface")
    return np.asarray(mesh.vertices, dtype=np.float64), faces.astype(np.int64)


def read_cycle_sequence(pattern, *, fps: float | None = None, name: str | None = None,
                        loop: bool | None = None) -> Cycle:
    """Read an OBJ/PLY sequence. fps [1/s] is required (the files store none); name defaults to the pattern's
    prefix without trailing separators ("walk.####.obj" -> "walk"), loop to True. No conversion."""
    pattern = Path(pattern)
    if fps is None:
        raise ValueError(f"{pattern}: an OBJ/PLY sequence stores no frame rate, pass fps")
    frame_files = find_frame_files(pattern)
    if not frame_files:
        folder, prefix, digit_count, suffix = parse_pattern(pattern)
        raise FileNotFoundError(f"{pattern}: no files match the pattern (looked for "
                                f"{prefix}{'0' * (digit_count - 1)}1{suffix} and so on in {folder})")
    numbers = np.array([number for number, _ in frame_files])
    gaps = np.flatnonzero(np.diff(numbers) != 1)
    if gaps.size:
        missing = int(numbers[gaps[0]]) + 1
        raise ValueError(f"{pattern}: frame {missing} is missing (found frames {numbers[0]} to {numbers[-1]} "
                         f"with gaps; frames must be consecutive)")
    first_path = frame_files[0][1]
    first_vertices, faces = _read_surface(first_path)
    frames = np.empty((len(frame_files), len(first_vertices), 3), dtype=np.float32)
    frames[0] = first_vertices
    # The rest surface is the first frame as stored, so frame 0's displacement from rest is exactly zero.
    rest = frames[0].astype(np.float64)
    for i_frame, (_, path) in enumerate(frame_files[1:], start=1):
        vertices, frame_faces = _read_surface(path)
        if len(vertices) != len(rest):
            raise ValueError(f"{path}: has {len(vertices)} vertices, expected {len(rest)} "
                             f"(the vertex count of {first_path.name}, the first frame)")
        if not np.array_equal(frame_faces, faces):
            raise ValueError(f"{path}: its face list differs from {first_path.name}'s (every frame of a "
                             f"sequence must share the first frame's faces)")
        frames[i_frame] = vertices
    if name is None:
        name = parse_pattern(pattern)[1].rstrip("._- ") or "cycle"
    return cycle_from_file(pattern, rest, faces, frames, fps=fps, loop=DEFAULT_LOOP if loop is None else loop,
                           name=name)


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, comment: str) -> None:
    with open(path, "w") as file:
        file.write(f"# {comment}\n")
        np.savetxt(file, vertices, fmt="v %.9g %.9g %.9g")
        np.savetxt(file, faces + 1, fmt="f %d %d %d")


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, comment: str) -> None:
    face_records = np.empty(len(faces), dtype=[("count", "u1"), ("indices", "<i4", (3,))])
    face_records["count"] = 3
    face_records["indices"] = faces
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"comment {comment}\n"
              f"element vertex {len(vertices)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              f"element face {len(faces)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as file:
        file.write(header.encode("ascii"))
        file.write(np.ascontiguousarray(vertices, dtype="<f4").tobytes())
        file.write(face_records.tobytes())


def write_cycle_sequence(pattern, cycle: Cycle) -> None:
    """Write frames 1..frame_count as one OBJ or PLY file each (faces and positions only), then remove the
    files of the same pattern with other frame numbers, left by an earlier, longer write: they would be read
    as part of this sequence."""
    pattern = Path(pattern)
    suffix = pattern.suffix.lower()
    writer = {".obj": _write_obj, ".ply": _write_ply}.get(suffix)
    if writer is None:
        raise ValueError(f"{pattern}: a sequence must be .obj or .ply, got {pattern.suffix!r}")
    for i_frame, vertices in enumerate(cycle.frames):
        path = frame_file_name(pattern, i_frame + 1)
        # One line: a name with a line break would end the comment (and break a PLY header).
        label = " ".join(cycle.name.split())
        comment = f"crowdsim cycle {label} frame {i_frame + 1} of {cycle.frame_count}, y-up, metres"
        with atomic_path(path) as temporary:
            writer(temporary, vertices, cycle.faces, comment)
    for number, path in find_frame_files(pattern):
        if not 1 <= number <= cycle.frame_count:
            os.remove(path)
