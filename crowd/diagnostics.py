"""The diagnostics plot of a shot cache: per frame, the characters' local deviation, the kinetic and elastic
energy, the contacts between characters, the substeps and the wall time, on stacked axes sharing the frame
axis (``docs/preview.md``).

Reads ``characters/<name>/local_deviation`` and the root group ``frames/`` (``substeps``, ``contacts``,
``kinetic_energy``, ``elastic_energy``, ``seconds``); series a cache lacks are named on their axes and in the
returned summary. matplotlib (Agg) is imported only here, when a plot is made.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

#: Up to this many characters get a line each; bigger crowds get the max and mean over characters.
LINES_PER_CHARACTER = 12

#: Datasets of frames/ the plot reads.
FRAME_SERIES = ("kinetic_energy", "elastic_energy", "contacts", "substeps", "seconds")
#: The axes after the local deviation: (axis label, [(dataset, legend)]).
AXES = (("energy [J]", [("kinetic_energy", "kinetic"), ("elastic_energy", "elastic")]),
        ("vertex contacts", [("contacts", None)]), ("substeps", [("substeps", None)]),
        ("wall time per frame [s]", [("seconds", None)]))


def read_diagnostics(cache_path) -> dict:
    """The written frames' series: {"frames" (N,) frame numbers, "names", "local_deviation" (C, N) [m],
    "series": {name: (N,) array, for the frames/ datasets present}, "missing": [names absent]}."""
    from .render.shot_scene import open_shot_cache

    with open_shot_cache(cache_path) as f:
        done = int(f.attrs["frames_done"])
        names = json.loads(f.attrs["character_names"])
        deviation = np.array([f["characters"][n]["local_deviation"][:done] for n in names]).reshape(len(names), done)
        group = f.get("frames")
        series, missing = {}, []
        for key in FRAME_SERIES:
            if group is not None and key in group:
                series[key] = np.asarray(group[key][:done], np.float64)
            else:
                missing.append(key)
        return {"frames": int(f.attrs["frame_start"]) + np.arange(done), "names": names,
                "local_deviation": deviation, "series": series, "missing": missing}


def plot_diagnostics(cache_path, png_path, *, width: int = 1200, height: int = 1000) -> dict:
    """Write the diagnostics plot of a shot cache to ``png_path`` (width x height pixels). Returns
    {"path", "frames", "plotted": [series], "missing": [series the cache lacks]}."""
    from crowd.render.palette import character_colour
    from crowd.render.preview import require

    require("matplotlib", "the diagnostics plot")
    # A Figure on an Agg canvas, not pyplot: no global backend switch, nothing left open.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    data = read_diagnostics(cache_path)
    frames, deviation = data["frames"], data["local_deviation"]
    if len(frames) == 0:
        raise ValueError(f"{cache_path}: the shot cache holds no frames yet (frames_done = 0)")
    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1 + len(AXES), 1, sharex=True)
    ax = axes[0]
    if len(data["names"]) <= LINES_PER_CHARACTER:
        for i, name in enumerate(data["names"]):
            ax.plot(frames, deviation[i], color=character_colour(i), label=name, lw=1.4)
        if data["names"]:
            ax.legend(fontsize=7, ncol=4, loc="upper left")
    else:
        ax.fill_between(frames, deviation.min(axis=0), deviation.max(axis=0), color="0.85", label="min..max")
        ax.plot(frames, deviation.max(axis=0), color="C3", label="max over characters")
        ax.plot(frames, deviation.mean(axis=0), color="C0", label="mean over characters")
        ax.legend(fontsize=8, loc="upper left")
    ax.set_ylabel("local deviation [m]")
    ax.set_title(f"{Path(cache_path).name}: {len(data['names'])} characters, frames {frames[0]}..{frames[-1]}")
    for ax, (label, keys) in zip(axes[1:], AXES):
        ax.set_ylabel(label)
        present = [(k, legend) for k, legend in keys if k in data["series"]]
        for j, (key, legend) in enumerate(present):
            style = {"where": "mid"} if key in ("contacts", "substeps") else {}
            (ax.step if style else ax.plot)(frames, data["series"][key], color=("0.15", "C1")[j % 2], lw=1.2,
                                            label=legend, **style)
        if len(present) > 1:
            ax.legend(fontsize=8, loc="upper left")
        if keys[0][0] in ("contacts", "substeps"):
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        absent = [k for k, _ in keys if k not in data["series"]]
        if absent:
            ax.text(0.5, 0.5, "not in this cache: " + ", ".join(f"frames/{k}" for k in absent),
                    transform=ax.transAxes, ha="center", va="center", color="0.45")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("frame")
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    fig.savefig(png_path, dpi=dpi)
    plotted = ["local_deviation"] + [k for k in FRAME_SERIES if k in data["series"]]
    return {"path": str(png_path), "frames": int(len(frames)), "plotted": plotted, "missing": data["missing"]}
