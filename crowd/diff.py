"""How two shot caches differ: per character and per common frame, the distance between corresponding surface
vertices (max, RMS, which vertex and where), plus the plot of it (``docs/diff.md``).

Two takes of a shot share their characters' surfaces, so vertex i of a character in cache A is vertex i in
cache B: the distance at a frame is |x_B[i] - x_A[i]| [m], with no closest-point search. Characters are
matched by name. Frames are read one (character, frame) chunk at a time through the lock-free reader
(:func:`crowd.surface_cache.open_cache`), so a 100 x 240 frame cache is never held in memory and a cache
still being written can be compared (only its first ``frames_done`` frames count).

Pure numpy + h5py; matplotlib is imported only when a plot is made.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Up to this many characters get a line each in the plot; bigger crowds get the max and mean over characters.
LINES_PER_CHARACTER = 12


def vertex_distance(points_a, points_b) -> tuple[float, float, int]:
    """(max [m], RMS [m], index of the max vertex) of |points_b - points_a| over corresponding vertices
    (vertex_count, 3), computed in float64. Non-finite positions give nan, and the index of the first one."""
    d = np.linalg.norm(np.asarray(points_b, np.float64) - np.asarray(points_a, np.float64), axis=1)
    if not len(d):
        return 0.0, 0.0, -1
    i_max = int(np.argmax(d))  # argmax stops at the first nan: "where" is then the first non-finite vertex
    return float(d[i_max]), float(np.sqrt(np.mean(d * d))), i_max


@dataclass(frozen=True)
class CacheDiff:
    """The per-frame difference of cache B from cache A.

    frames: (frame_count,) shot frame numbers compared; names: the characters compared (in A's order);
    vertex_counts: (character_count,); max_distance, rms_distance: (character_count, frame_count) [m];
    max_vertex: (character_count, frame_count) index of the max vertex; max_position: its position in A and
    max_offset: B - A there, both (character_count, frame_count, 3) [m]; frames_a, frames_b: each cache's
    written frames (first, last), or None when it holds none."""

    path_a: str
    path_b: str
    fps: float
    frames: np.ndarray
    names: tuple
    vertex_counts: tuple
    max_distance: np.ndarray
    rms_distance: np.ndarray
    max_vertex: np.ndarray
    max_position: np.ndarray
    max_offset: np.ndarray
    frames_a: tuple | None
    frames_b: tuple | None

    @property
    def largest(self) -> float:
        """The largest distance over every character and frame [m] (nan if any is nan; 0 with none)."""
        if not self.max_distance.size:
            return 0.0
        return float(np.max(self.max_distance))

    def identical(self, tolerance: float = 0.0) -> bool:
        """True when no vertex of any character moved by more than ``tolerance`` [m] in any frame."""
        return bool(self.largest <= tolerance)  # nan compares false: non-finite surfaces differ

    def character_rows(self) -> list[dict]:
        """Per character: name, vertex_count, worst_frame (None when it never differs), max_distance [m],
        max_vertex and max_position [m] (3,) in A and max_offset (B - A) at that frame (None when it never
        differs), rms_distance: the RMS over every vertex and frame [m]."""
        rows = []
        for c, name in enumerate(self.names):
            k = int(np.argmax(self.max_distance[c]))
            worst = float(self.max_distance[c, k])
            differs = not worst == 0.0
            rows.append({"name": name, "vertex_count": int(self.vertex_counts[c]),
                         "worst_frame": int(self.frames[k]) if differs else None, "max_distance": worst,
                         "max_vertex": int(self.max_vertex[c, k]) if differs else None,
                         "max_position": self.max_position[c, k].tolist() if differs else None,
                         "max_offset": self.max_offset[c, k].tolist() if differs else None,
                         # Every frame has the same vertex count, so the RMS over (vertex, frame) pairs is
                         # the quadratic mean of the per-frame RMS.
                         "rms_distance": float(np.sqrt(np.mean(self.rms_distance[c] ** 2)))})
        return rows

    def worst(self) -> dict | None:
        """The character row whose max distance is the largest (nan first), or None when nothing differs."""
        rows = self.character_rows()
        rows = [r for r in rows if r["worst_frame"] is not None]
        if not rows:
            return None
        return max(rows, key=lambda r: math.inf if math.isnan(r["max_distance"]) else r["max_distance"])

    def frame_rows(self) -> list[dict]:
        """One row per frame and character: frame, name, max_distance, max_vertex, max_position, rms_distance."""
        return [{"frame": int(frame), "name": name, "max_distance": float(self.max_distance[c, k]),
                 "max_vertex": int(self.max_vertex[c, k]), "max_position": self.max_position[c, k].tolist(),
                 "rms_distance": float(self.rms_distance[c, k])}
                for k, frame in enumerate(self.frames) for c, name in enumerate(self.names)]

    def frame_largest(self) -> np.ndarray:
        """(frame_count,) the largest distance over characters at each frame [m]."""
        if not self.max_distance.size:
            return np.zeros(len(self.frames))
        return self.max_distance.max(axis=0)

    def report(self, *, tolerance: float = 0.0, per_frame: bool = False) -> dict:
        """The diff as JSON data (non-finite numbers become null)."""
        out = {"a": self.path_a, "b": self.path_b, "fps": self.fps,
               "frames": [int(self.frames[0]), int(self.frames[-1])] if len(self.frames) else None,
               "frame_count": int(len(self.frames)), "frames_a": self.frames_a, "frames_b": self.frames_b,
               "tolerance": tolerance, "identical": self.identical(tolerance), "largest": self.largest,
               "characters": self.character_rows(), "worst": self.worst()}
        if per_frame:
            out["per_frame"] = self.frame_rows()
        return _finite_json(out)


def _finite_json(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    return value


def _written(f) -> tuple | None:
    first, done = int(f.attrs["frame_start"]), int(f.attrs["frames_done"])
    return (first, first + done - 1) if done else None


def _range_text(frames) -> str:
    return "none" if frames is None else f"{frames[0]}..{frames[1]}"


def diff_caches(a, b, *, frame_start: int | None = None, frame_end: int | None = None,
                characters=None) -> CacheDiff:
    """Compare shot cache ``b`` against ``a`` (paths to ``shot.h5`` or the ``crowd run`` folders holding it)
    over their common written frames, limited to [frame_start, frame_end] (inclusive shot frame numbers).
    ``characters``: names to compare (default: every character; both caches must then have the same ones).
    ValueError naming the file and the field for caches that cannot be compared."""
    from .mesh_sequence import cache_file
    from .render.shot_scene import open_shot_cache

    path_a, path_b = cache_file(a), cache_file(b)
    with open_shot_cache(path_a) as fa, open_shot_cache(path_b) as fb:
        fps_a, fps_b = float(fa.attrs["fps"]), float(fb.attrs["fps"])
        if fps_a != fps_b:
            raise ValueError(f"{path_b}: fps {fps_b:g} differs from {path_a}'s fps {fps_a:g}; frames of the two "
                             f"caches are different times and cannot be compared")
        names = _matched_names(fa, fb, path_a, path_b, characters)
        groups_a = [fa["characters"][n] for n in names]
        groups_b = [fb["characters"][n] for n in names]
        counts = []
        for name, ga, gb in zip(names, groups_a, groups_b):
            count_a, count_b = ga["points"].shape[1], gb["points"].shape[1]
            if count_a != count_b:
                raise ValueError(f"{path_b}: characters/{name}/points has {count_b} vertices, {path_a} has "
                                 f"{count_a}; the character's surface differs and its vertices do not "
                                 f"correspond (leave it out with --characters)")
            counts.append(count_a)
        frames = _common_frames(fa, fb, path_a, path_b, frame_start, frame_end)
        shape = (len(names), len(frames))
        max_distance, rms_distance = np.zeros(shape), np.zeros(shape)
        max_vertex = np.zeros(shape, np.int64)
        max_position, max_offset = np.zeros(shape + (3,)), np.zeros(shape + (3,))
        start_a, start_b = int(fa.attrs["frame_start"]), int(fb.attrs["frame_start"])
        points = list(zip((g["points"] for g in groups_a), (g["points"] for g in groups_b)))  # look up once
        for k, frame in enumerate(frames):
            for c, (points_a, points_b) in enumerate(points):
                pa = points_a[frame - start_a].astype(np.float64)  # one chunk: this character at this frame
                pb = points_b[frame - start_b].astype(np.float64)
                largest, rms, i_max = vertex_distance(pa, pb)
                max_distance[c, k], rms_distance[c, k], max_vertex[c, k] = largest, rms, i_max
                if i_max >= 0:
                    max_position[c, k], max_offset[c, k] = pa[i_max], pb[i_max] - pa[i_max]
        return CacheDiff(path_a=str(path_a), path_b=str(path_b), fps=fps_a, frames=np.asarray(frames, np.int64),
                         names=tuple(names), vertex_counts=tuple(counts), max_distance=max_distance,
                         rms_distance=rms_distance, max_vertex=max_vertex, max_position=max_position,
                         max_offset=max_offset, frames_a=_written(fa), frames_b=_written(fb))


def _matched_names(fa, fb, path_a, path_b, characters) -> list[str]:
    names_a = json.loads(fa.attrs["character_names"])
    names_b = json.loads(fb.attrs["character_names"])
    if characters is not None:
        wanted = list(dict.fromkeys(characters))
        for path, names in ((path_a, names_a), (path_b, names_b)):
            missing = [n for n in wanted if n not in names]
            if missing:
                raise ValueError(f"{path}: character_names has no {', '.join(missing)} (--characters); it holds "
                                 f"{_listing(names)}")
        return wanted
    only_a = [n for n in names_a if n not in names_b]
    only_b = [n for n in names_b if n not in names_a]
    if only_a or only_b:
        parts = ([f"only {path_a} has {_listing(only_a)}"] if only_a else []) + \
                ([f"only {path_b} has {_listing(only_b)}"] if only_b else [])
        raise ValueError(f"character_names differ: {'; '.join(parts)}; compare the characters both have with "
                         f"--characters NAME ...")
    return names_a


def _listing(names, limit: int = 8) -> str:
    if not names:
        return "no characters"
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _common_frames(fa, fb, path_a, path_b, frame_start, frame_end) -> list[int]:
    written_a, written_b = _written(fa), _written(fb)
    for path, written in ((path_a, written_a), (path_b, written_b)):
        if written is None:
            raise ValueError(f"{path}: the shot cache holds no frames yet (frames_done = 0)")
    first, last = max(written_a[0], written_b[0]), min(written_a[1], written_b[1])
    if first > last:
        raise ValueError(f"{path_b}: no frames in common with {path_a}: {path_a} holds frames "
                         f"{_range_text(written_a)}, {path_b} holds {_range_text(written_b)}")
    start = first if frame_start is None else int(frame_start)
    end = last if frame_end is None else int(frame_end)
    common = f"the frames both caches hold are {first}..{last}"
    for option, value in (("--frame-start", start), ("--frame-end", end)):
        if not first <= value <= last:
            raise ValueError(f"{option} {value}: {common} ({path_a}, {path_b})")
    if start > end:
        raise ValueError(f"--frame-start {start} is after --frame-end {end}")
    return list(range(start, end + 1))


def _metres(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "nan"
    return f"{value:.4g}"


def _where(position) -> str:
    return "-" if position is None else "(" + ", ".join(f"{x:8.3f}" for x in position) + ")"


def format_diff(diff: CacheDiff, *, tolerance: float = 0.0, per_frame: bool = False) -> str:
    """The printed report: a header, one row per character (its worst frame, the max distance, the vertex and
    its position in A, the RMS over every vertex and frame), the per-frame table if asked, the verdict."""
    lines = [f"crowd diff: A {diff.path_a} (frames {_range_text(diff.frames_a)}), B {diff.path_b} (frames "
             f"{_range_text(diff.frames_b)}): {len(diff.names)} characters, {len(diff.frames)} common frames "
             f"{diff.frames[0]}..{diff.frames[-1]} at {diff.fps:g} fps",
             f"  {'character':<20} {'vertices':>8} {'worst frame':>11} {'max [m]':>10} {'vertex':>7}   "
             f"{'where in A (x, y, z) [m]':<30} {'RMS [m]':>10}"]
    for r in diff.character_rows():
        frame = "-" if r["worst_frame"] is None else str(r["worst_frame"])
        vertex = "-" if r["max_vertex"] is None else str(r["max_vertex"])
        lines.append(f"  {r['name']:<20} {r['vertex_count']:8,} {frame:>11} {_metres(r['max_distance']):>10} "
                     f"{vertex:>7}   {_where(r['max_position']):<30} {_metres(r['rms_distance']):>10}")
    if per_frame:
        lines.append(f"  {'frame':>6} {'character':<20} {'max [m]':>10} {'vertex':>7}   "
                     f"{'where in A (x, y, z) [m]':<30} {'RMS [m]':>10}")
        for r in diff.frame_rows():
            differs = not r["max_distance"] == 0.0
            lines.append(f"  {r['frame']:>6} {r['name']:<20} {_metres(r['max_distance']):>10} "
                         f"{r['max_vertex'] if differs else '-':>7}   "
                         f"{_where(r['max_position'] if differs else None):<30} {_metres(r['rms_distance']):>10}")
    worst = diff.worst()
    if worst is None:
        lines.append("  overall: identical (every vertex of every character at every common frame)")
    else:
        offset = ", ".join(f"{x:.4g}" for x in worst["max_offset"])
        lines.append(f"  overall: largest difference {_metres(worst['max_distance'])} m: {worst['name']}, frame "
                     f"{worst['worst_frame']}, vertex {worst['max_vertex']} at {_where(worst['max_position'])}"
                     f" in A, moved by ({offset}) in B")
        verdict = ("identical within" if diff.identical(tolerance) else "DIFFERENT: above") + \
                  f" the tolerance {tolerance:g} m"
        lines.append(f"  {verdict}")
    return "\n".join(lines)


def plot_diff(diff: CacheDiff, png_path, *, width: int = 1200, height: int = 800, tolerance: float = 0.0) -> dict:
    """Write the max and RMS distance against frame, per character (in their preview colours), to
    ``png_path`` (width x height pixels). Returns {"path", "frames", "characters"}."""
    from crowd.render.palette import character_colour
    from crowd.render.preview import require

    require("matplotlib", "the diff plot")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    frames = diff.frames
    for ax, values, label in ((axes[0], diff.max_distance, "max distance [m]"),
                              (axes[1], diff.rms_distance, "RMS distance [m]")):
        if len(diff.names) <= LINES_PER_CHARACTER:
            for c, name in enumerate(diff.names):
                ax.plot(frames, values[c], color=character_colour(c), label=name, lw=1.4, marker=".", ms=3)
        else:
            ax.fill_between(frames, values.min(axis=0), values.max(axis=0), color="0.85", label="min..max")
            ax.plot(frames, values.max(axis=0), color="C3", label="max over characters")
            ax.plot(frames, values.mean(axis=0), color="C0", label="mean over characters")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    if tolerance > 0.0:
        axes[0].axhline(tolerance, color="0.4", ls="--", lw=1.0, label=f"tolerance {tolerance:g} m")
    if diff.names:
        axes[0].legend(fontsize=7, ncol=4, loc="upper left")
    axes[0].set_title(f"B {Path(diff.path_b).parent.name}/{Path(diff.path_b).name} against A "
                      f"{Path(diff.path_a).parent.name}/{Path(diff.path_a).name}: {len(diff.names)} characters, "
                      f"frames {frames[0]}..{frames[-1]}", fontsize=9)
    axes[-1].set_xlabel("frame")
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    fig.savefig(png_path, dpi=dpi)
    return {"path": str(png_path), "frames": int(len(frames)), "characters": len(diff.names)}
