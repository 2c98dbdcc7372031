"""A character's cycle library: one folder holding its rest surface, its cycles and an optional manifest.

Layout::

    crowd_guy/
        rest.obj            the rest surface (or rest.ply; exactly one of the two)
        walk.npz            cycles: any file read_cycle reads (npz, h5/hdf5, usd/usda/usdc) ...
        idle.h5
        wave.0001.obj ...   ... and OBJ/PLY sequences, one cycle per frame pattern
        library.toml        optional manifest: names, tags, weights, fps and loop overrides

Opening reads the rest surface and the manifest and checks every entry's keys, types, ranges and files; the
animation data is read only by :meth:`CycleLibrary.cycle` (and :meth:`CycleLibrary.validate`), which also
checks the vertex count against the rest surface. Errors about the manifest name its path and the line of the
offending entry as ``library.toml:12: ...``. tomllib gives no positions, so the lines come from the raw text
(:class:`_ManifestLines`): the k-th ``[[cycle]]`` header line is entry k, and a key's line is the first line of
that entry's block (up to the next table header) that starts with the key followed by ``=``.

See ``docs/cycles.md`` ("Cycle libraries") for the manifest format and the choice algorithm.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .convert import check_conversion, to_y_up
from .cycle import Cycle
from .io import HDF5_SUFFIXES, NPZ_SUFFIXES, SEQUENCE_SUFFIXES, USD_SUFFIXES, cycle_format, read_cycle
from .sequence import _read_surface, find_frame_files, parse_pattern
from .surface import flipped_faces, is_inside_out

MANIFEST_NAME = "library.toml"
REST_NAMES = ("rest.obj", "rest.ply")
ENTRY_KEYS = ("name", "file", "tags", "weight", "fps", "loop")
MANIFEST_KEYS = ("fps", "cycle")

_SINGLE_FILE_SUFFIXES = HDF5_SUFFIXES + NPZ_SUFFIXES + USD_SUFFIXES
# A frame file: anything ending in a run of digits before .obj/.ply; the prefix ends in a non-digit so that
# "walk2.0001.obj" is frame 1 of "walk2.####.obj".
_FRAME_FILE = re.compile(r"(.*\D)?(\d+)(\.(?:obj|ply))", re.IGNORECASE)
_CYCLE_HEADER = re.compile(r"""\s*\[\[\s*(?:cycle|"cycle"|'cycle')\s*\]\]\s*(?:#.*)?""")
_TABLE_HEADER = re.compile(r"\s*\[{1,2}[^\[\]]*\]{1,2}\s*(?:#.*)?")


@dataclass(frozen=True)
class CycleEntry:
    """What the library knows about one cycle without reading it.

    file: the file or frame pattern (``wave.####.obj``), the library folder joined with the manifest's path;
    tags: sorted, unique; weight: relative choice weight (> 0); fps [1/s]: the frame rate the cycle is read
    with in place of the file's, None for the file's own; loop: replaces the file's loop flag, None keeps it;
    line: the manifest line of the entry's ``[[cycle]]`` header, None without a manifest.
    """

    name: str
    file: Path
    tags: tuple[str, ...] = ()
    weight: float = 1.0
    fps: float | None = None
    loop: bool | None = None
    line: int | None = None


class CycleLibrary:
    """One character's rest surface and named cycles, loaded lazily; see :meth:`open`."""

    def __init__(self, folder: Path, *, rest_file: Path, rest_vertices: np.ndarray, rest_faces: np.ndarray,
                 entries: dict[str, CycleEntry], sources: dict[str, str], manifest_path: Path | None,
                 up_axis: str | None, scale: float | None):
        """Use :meth:`open`. sources: per cycle, the prefix of its read errors (manifest path, line, name)."""
        self.folder = folder
        self.manifest_path = manifest_path
        self.rest_file = rest_file
        self._rest_vertices = rest_vertices
        self._rest_faces = rest_faces
        self._entries = dict(sorted(entries.items()))
        self._sources = sources
        self._up_axis = up_axis
        self._scale = scale
        self._cycles: dict[str, Cycle] = {}

    @classmethod
    def open(cls, folder, *, up_axis: str | None = None, scale: float | None = None,
             fps: float | None = None) -> CycleLibrary:
        """Open a library folder: read its rest surface and manifest, find its cycles (no animation is read).

        up_axis ("y" or "z") and scale (metres per file unit, > 0) are passed to :func:`read_cycle` for every
        cycle and applied to the rest surface the same way (None: y-up metres for the rest surface, what the
        file says for each cycle). fps [1/s]: the frame rate of cycles whose files store none (OBJ/PLY
        sequences); it takes the place of the manifest's top-level fps. Raises FileNotFoundError for a
        missing folder and ValueError for a missing or doubled rest surface, an invalid manifest (naming its
        path and line), duplicate names or a folder without cycles.
        """
        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: library folder not found")
        if up_axis is not None or scale is not None:
            checked_scale = check_conversion(up_axis="y" if up_axis is None else up_axis,
                                             scale=1.0 if scale is None else scale)
            scale = None if scale is None else checked_scale
        if fps is not None:
            checked_fps = _positive_number(fps)
            if checked_fps is None:
                raise ValueError(f"fps must be a finite number > 0 [1/s], got {fps!r}")
            fps = checked_fps
        rest_file = _find_rest_file(folder)
        rest_vertices, rest_faces = read_rest_surface(rest_file, up_axis=up_axis, scale=scale)
        manifest_path = folder / MANIFEST_NAME
        if manifest_path.is_file():
            entries, sources = read_manifest(manifest_path, fps=fps)
        else:
            manifest_path = None
            entries = discover_cycles(folder, fps=fps)
            sources = {}
        return cls(folder, rest_file=rest_file, rest_vertices=rest_vertices, rest_faces=rest_faces,
                   entries=entries, sources=sources, manifest_path=manifest_path, up_axis=up_axis, scale=scale)

    @property
    def names(self) -> tuple[str, ...]:
        """The cycle names, sorted."""
        return tuple(self._entries)

    @property
    def tags(self) -> tuple[str, ...]:
        """Every tag used by some cycle, sorted."""
        return tuple(sorted({tag for entry in self._entries.values() for tag in entry.tags}))

    @property
    def rest_vertices(self) -> np.ndarray:
        """The rest surface [m], shape (vertex_count, 3) float64, y-up, read-only."""
        return self._rest_vertices

    @property
    def rest_faces(self) -> np.ndarray:
        """The rest surface's triangles, shape (face_count, 3) int64, counter-clockwise outside, read-only."""
        return self._rest_faces

    @property
    def vertex_count(self) -> int:
        return len(self._rest_vertices)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, name) -> bool:
        return name in self._entries

    def __repr__(self) -> str:
        return f"CycleLibrary({str(self.folder)!r}, cycles={list(self.names)})"

    def entry(self, name: str) -> CycleEntry:
        """The entry of a cycle (no animation is read); KeyError listing the names for an unknown one."""
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(f"{self.folder}: no cycle named {name!r}; cycles: {', '.join(self.names)}") from None

    def cycle(self, name: str) -> Cycle:
        """The cycle, read on first use and cached, named by its library name.

        Raises ValueError (FileNotFoundError for a file removed since opening) naming the file, and with a
        manifest its path and the entry's ``file`` line, when the file cannot be read or its vertex count
        differs from the rest surface's.
        """
        if name in self._cycles:
            return self._cycles[name]
        entry = self.entry(name)
        source = self._sources.get(name)
        try:
            cycle = read_cycle(entry.file, up_axis=self._up_axis, scale=self._scale, fps=entry.fps,
                               name=entry.name, loop=entry.loop)
            if cycle.vertex_count != self.vertex_count:
                raise ValueError(f"{entry.file}: {cycle.vertex_count} vertices, expected {self.vertex_count} "
                                 f"({self.rest_file.name})")
        except (ValueError, FileNotFoundError) as exc:
            if source is None:
                raise
            raise type(exc)(f"{source}: {exc}") from None
        self._cycles[name] = cycle
        return cycle

    def validate(self) -> None:
        """Read every cycle (caching it); raise one ValueError listing every cycle that fails, one a line."""
        problems = []
        for name in self.names:
            try:
                self.cycle(name)
            except (ValueError, FileNotFoundError) as exc:
                problems.append(str(exc))
        if problems:
            raise ValueError(f"{self.folder}: {len(problems)} of {len(self)} cycles are invalid:\n  "
                             + "\n  ".join(problems))

    def choose(self, count: int, *, seed, tags=None, exclude_tags=None) -> list[str]:
        """count cycle names drawn with replacement, each with probability weight / (sum of the candidates'
        weights), among the cycles having every tag in tags and none in exclude_tags (a string is one tag).

        Deterministic for a seed (anything numpy.random.default_rng takes except None). The algorithm, kept
        fixed across versions: candidates in name order, ``cdf = cumsum(weights); cdf /= cdf[-1]``,
        ``u = default_rng(seed).random(count)``, pick ``searchsorted(cdf, u, side="right")``. Raises
        ValueError naming the tags and listing the available ones when no cycle matches.
        """
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
            raise ValueError(f"count must be an integer >= 0, got {count!r}")
        if seed is None:
            raise ValueError("seed must be given (an integer): choices are reproducible by design")
        required, excluded = _tag_set(tags, "tags"), _tag_set(exclude_tags, "exclude_tags")
        candidates = [name for name, entry in self._entries.items()
                      if required <= set(entry.tags) and not excluded & set(entry.tags)]
        if not candidates:
            available = ", ".join(self.tags) or "none (the library has no tags)"
            raise ValueError(f"{self.folder}: no cycle has all of tags {sorted(required)} and none of "
                             f"{sorted(excluded)}; available tags: {available}")
        cdf = np.cumsum([self._entries[name].weight for name in candidates], dtype=np.float64)
        cdf /= cdf[-1]
        picks = np.searchsorted(cdf, np.random.default_rng(seed).random(int(count)), side="right")
        return [candidates[i] for i in picks]


def _tag_set(tags, label: str) -> set[str]:
    if tags is None:
        return set()
    if isinstance(tags, str):
        return {tags}
    tags = list(tags)
    if not all(isinstance(tag, str) for tag in tags):
        raise ValueError(f"{label} must be a string or an iterable of strings, got {tags!r}")
    return set(tags)


def _find_rest_file(folder: Path) -> Path:
    found = [folder / name for name in REST_NAMES if (folder / name).is_file()]
    if not found:
        raise ValueError(f"{folder}: no rest surface, expected one of {', '.join(REST_NAMES)}")
    if len(found) > 1:
        raise ValueError(f"{folder}: both {' and '.join(path.name for path in found)} found, expected exactly "
                         f"one rest surface")
    return found[0]


def read_rest_surface(path, *, up_axis: str | None = None, scale: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """A rest surface (OBJ or PLY) as (vertices [m] (vertex_count, 3) float64, faces (face_count, 3) int64),
    both read-only, converted like :func:`read_cycle` converts a cycle: rotated from up_axis (None: "y") to
    y-up, scaled by scale (metres per file unit, None: 1), and flipped with a warning naming the file when it
    is inside out. Raises ValueError naming the file when it is not a valid triangle surface."""
    path = Path(path)
    vertices, faces = _read_surface(path)
    if not np.isfinite(vertices).all():
        raise ValueError(f"{path}: the rest surface has non-finite vertex positions")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"{path}: a face refers to a vertex outside 0 <= index < {len(vertices)}")
    vertices = to_y_up(vertices, up_axis="y" if up_axis is None else up_axis) * (1.0 if scale is None else scale)
    if is_inside_out(vertices, faces):
        warnings.warn(f"{path}: the rest surface is inside out; flipped the orientation of all {len(faces)} "
                      f"faces", stacklevel=3)
        faces = flipped_faces(faces)
    vertices, faces = np.array(vertices, dtype=np.float64), np.array(faces, dtype=np.int64)
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return vertices, faces


def discover_cycles(folder, *, fps: float | None = None) -> dict[str, CycleEntry]:
    """Every cycle file in folder (not its subfolders), named after its file: ``walk.npz`` -> "walk",
    ``wave.0001.obj`` ... -> "wave" (the pattern's prefix without trailing separators), weight 1, no tags.

    Skipped: dot files (temporaries of interrupted writes), the rest surface, the manifest, OBJ/PLY files
    without a frame number and files of other types. The frame files of one prefix and suffix are one
    sequence whose ``#`` run is the shortest digit run among them. fps [1/s] is the frame rate of sequences
    (required when there is one). Raises ValueError naming the files of a duplicate name.
    """
    folder = Path(folder)
    files: list[tuple[str, Path]] = []
    sequences: dict[tuple[str, str], int] = {}
    for file_name in sorted(os.listdir(folder)):
        path = folder / file_name
        if file_name.startswith(".") or file_name in REST_NAMES + (MANIFEST_NAME,) or not path.is_file():
            continue
        if path.suffix.lower() in _SINGLE_FILE_SUFFIXES:
            files.append((path.stem, path))
        elif path.suffix.lower() in SEQUENCE_SUFFIXES and (match := _FRAME_FILE.fullmatch(file_name)):
            key = (match.group(1) or "", match.group(3))
            sequences[key] = min(sequences.get(key, len(match.group(2))), len(match.group(2)))
    for (prefix, suffix), digit_count in sequences.items():
        pattern = folder / f"{prefix}{'#' * digit_count}{suffix}"
        if fps is None:
            raise ValueError(f"{pattern}: an OBJ/PLY sequence stores no frame rate; pass "
                             f"CycleLibrary.open(fps=...) or list it in a {MANIFEST_NAME} with fps")
        files.append((prefix.rstrip("._- ") or "cycle", pattern))
    entries: dict[str, CycleEntry] = {}
    for name, path in sorted(files):
        if name in entries:
            raise ValueError(f"{folder}: {entries[name].file.name} and {path.name} are both named {name!r} "
                             f"(names come from file names); rename one or list them in a {MANIFEST_NAME}")
        entries[name] = CycleEntry(name, path, fps=fps if cycle_format(path) == "sequence" else None)
    if not entries:
        raise ValueError(f"{folder}: no cycles found (expected npz, h5/hdf5, usd/usda/usdc files or "
                         f"name.####.obj / name.####.ply sequences)")
    return entries


class _ManifestLines:
    """1-based line numbers of the manifest's entries and keys, found in the raw text.

    Entry k is the k-th ``[[cycle]]`` header; when the header count differs from the parsed entry count
    (entries written as an inline array, or a header inside a multi-line string), no entry line is given
    rather than a wrong one. A key's line is the first line of its block (an entry's: from its header to the
    next table header; the top level's: before the first header) that starts with the key, bare or quoted,
    followed by ``=`` or ``.``, else the header of a table of that name (``[settings]`` at the top level,
    ``[cycle.extra]`` within the entry); when there is none, the entry's header line (None at the top level).
    """

    def __init__(self, text: str, entry_count: int):
        self.lines = text.splitlines()
        headers = [i for i, line in enumerate(self.lines) if _CYCLE_HEADER.fullmatch(line)]
        self.headers = headers if len(headers) == entry_count else None
        self.tables = [i for i, line in enumerate(self.lines) if _TABLE_HEADER.fullmatch(line)]

    def entry(self, i_entry: int) -> int | None:
        return None if self.headers is None else self.headers[i_entry] + 1

    def key(self, key: str, i_entry: int | None = None) -> int | None:
        """The line of key in entry i_entry (None: the top level), else the entry's header line."""
        if i_entry is None:
            start, stop = 0, self.tables[0] if self.tables else len(self.lines)
        elif self.headers is None:
            return None
        else:
            start = self.headers[i_entry] + 1
            stop = next((i for i in self.tables if i >= start), len(self.lines))
        quoted = re.escape(key)
        matcher = re.compile(rf"""\s*(?:{quoted}|"{quoted}"|'{quoted}')\s*[=.]""")
        for i_line in range(start, stop):
            if matcher.match(self.lines[i_line]):
                return i_line + 1
        # Else a table header: [settings] at the top level, [cycle.extra] (a sub-table) inside an entry.
        parent = "" if i_entry is None else r"""(?:cycle|"cycle"|'cycle')\s*\.\s*"""
        header = re.compile(rf"""\s*\[{{1,2}}\s*{parent}(?:{quoted}|"{quoted}"|'{quoted}')\s*[\].]""")
        if i_entry is None:
            return next((i + 1 for i in self.tables if header.match(self.lines[i])), None)
        stop = next((i for i in self.headers if i >= start), len(self.lines))
        found = (i + 1 for i in self.tables if start <= i < stop and header.match(self.lines[i]))
        return next(found, self.entry(i_entry))


def _positive_number(value) -> float | None:
    """value as a float when it is a finite number > 0 (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) and value > 0.0 else None


def read_manifest(path, *, fps: float | None = None) -> tuple[dict[str, CycleEntry], dict[str, str]]:
    """Parse and check a library manifest: (entries by name, per name the ``path:line: cycle 'name'`` prefix
    of its read errors, the line being its ``file`` key's).

    fps [1/s], when given, takes the place of the manifest's top-level fps. Every problem (unknown key, wrong
    type, out-of-range value, duplicate name, missing file, sequence without a frame rate) is collected;
    one ValueError lists them all, each as ``path:line: ...`` naming what was expected.
    """
    path = Path(path)
    folder = path.parent
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: not a valid TOML file: {exc}") from None
    tables = data.get("cycle", [])
    lines = _ManifestLines(text, len(tables) if isinstance(tables, list) else 0)
    problems: list[str] = []

    def where(line: int | None) -> str:
        return f"{path}:{line}" if line is not None else f"{path}"

    for key in data:
        if key not in MANIFEST_KEYS:
            problems.append(f"{where(lines.key(key))}: unknown top-level key {key!r}, expected "
                            f"{', '.join(MANIFEST_KEYS)} ([[cycle]] tables)")
    default_fps = fps
    if "fps" in data:
        top_fps = _positive_number(data["fps"])
        if top_fps is None:
            problems.append(f"{where(lines.key('fps'))}: fps must be a finite number > 0 [1/s], "
                            f"got {data['fps']!r}")
        default_fps = top_fps if fps is None else fps
    if not isinstance(tables, list) or not all(isinstance(table, dict) for table in tables):
        problems.append(f"{where(lines.key('cycle'))}: cycle must be an array of tables ([[cycle]] entries)")
        tables = []
    elif not tables and not problems:
        problems.append(f"{path}: no [[cycle]] entries; a manifest lists the library's cycles")

    entries: dict[str, CycleEntry] = {}
    sources: dict[str, str] = {}
    name_lines: dict[str, int | None] = {}
    for i_entry, table in enumerate(tables):
        label = f"[[cycle]] entry {i_entry + 1}"
        if isinstance(table.get("name"), str) and table["name"]:
            label += f" ({table['name']!r})"
        entry_problems = _entry_problems(table)
        name = table.get("name")
        if not entry_problems and name in entries:
            first = name_lines[name]
            entry_problems = [("name", f"duplicate name {name!r}" + (f" (first at line {first})" if first else ""))]
        if not entry_problems:
            file = folder / table["file"]
            entry_fps = float(table["fps"]) if "fps" in table else None
            file_problem = _check_cycle_file(file)
            if file_problem is None and entry_fps is None and cycle_format(file) == "sequence":
                entry_fps = default_fps
                if entry_fps is None:
                    file_problem = ("an OBJ/PLY sequence stores no frame rate; give fps in this entry, a "
                                    "top-level fps, or CycleLibrary.open(fps=...)")
            if file_problem is not None:
                entry_problems = [("file", f"{file}: {file_problem}")]
        for key, message in entry_problems:
            line = lines.entry(i_entry) if key is None else lines.key(key, i_entry)
            problems.append(f"{where(line)}: {label}: {message}")
        if entry_problems:
            continue
        name_lines[name] = lines.key("name", i_entry)
        entries[name] = CycleEntry(name, file, tags=tuple(sorted(set(table.get("tags", ())))),
                                   weight=float(table.get("weight", 1.0)), fps=entry_fps, loop=table.get("loop"),
                                   line=lines.entry(i_entry))
        sources[name] = f"{where(lines.key('file', i_entry))}: cycle {name!r}"
    if len(problems) == 1:
        raise ValueError(problems[0])
    if problems:
        raise ValueError(f"{path}: {len(problems)} problems:\n  " + "\n  ".join(problems))
    return entries, sources


def _entry_problems(table: dict) -> list[tuple[str | None, str]]:
    """(offending key, or None for the entry as a whole; message) for every unknown key, missing required
    key, wrong type and out-of-range value of one [[cycle]] table."""
    problems: list[tuple[str | None, str]] = []
    for key in table:
        if key not in ENTRY_KEYS:
            problems.append((key, f"unknown key {key!r}, expected one of {', '.join(ENTRY_KEYS)}"))
    for key in ("name", "file"):
        if key not in table:
            problems.append((None, f"missing required key {key!r} (a string)"))
        elif not isinstance(table[key], str) or not table[key]:
            problems.append((key, f"{key} must be a non-empty string, got {table[key]!r}"))
    tags = table.get("tags", [])
    if not isinstance(tags, list) or not all(isinstance(tag, str) and tag for tag in tags):
        problems.append(("tags", f"tags must be a list of non-empty strings, got {tags!r}"))
    if _positive_number(table.get("weight", 1.0)) is None:
        problems.append(("weight", f"weight must be a finite number > 0, got {table['weight']!r}"))
    if "fps" in table and _positive_number(table["fps"]) is None:
        problems.append(("fps", f"fps must be a finite number > 0 [1/s], got {table['fps']!r}"))
    if not isinstance(table.get("loop", False), bool):
        problems.append(("loop", f"loop must be true or false, got {table['loop']!r}"))
    return problems


def _check_cycle_file(file: Path) -> str | None:
    """What is wrong with a manifest's cycle file (unknown format, missing file, no frame files), else None."""
    try:
        kind = cycle_format(file)
        if kind == "sequence":
            parse_pattern(file)
            if not find_frame_files(file):
                return "no files match the frame pattern"
        elif not file.is_file():
            return "file not found"
    except (ValueError, FileNotFoundError) as exc:
        return str(exc).removeprefix(f"{file}: ")
    return None
