"""The streaming HDF5 cache of a crowd shot: every character's simulated surface, flushed every frame.

Layout (``docs/scenes.md``), format ``crowdsim.shot``, version 1:

- root attributes: ``format``, ``format_version``, ``fps``, ``frame_start``, ``frame_end``, ``frame_count``,
  ``frames_done`` (a reader trusts only the first ``frames_done`` frames), ``complete``, ``units`` ("m"),
  ``up_axis`` ("y"), ``scene`` (the resolved scene, JSON text), ``character_names`` (JSON list, in order);
- per character ``characters/<name>/``: ``faces`` (face_count, 3) int32, ``rest_points`` (surface_count, 3)
  float64, ``points`` (frame_count, surface_count, 3) float32 (one chunk per frame), ``centroid``
  (frame_count, 3) float64 [m], ``local_deviation`` (frame_count,) float64 [m] (max distance of the surface
  from the placed animation); attributes ``asset``, ``cycle``, ``mode``;
- per frame ``frames/``: ``substeps``, ``contacts`` (vertex contacts between characters) (frame_count,) int32,
  ``kinetic_energy``, ``elastic_energy`` [J] and ``seconds`` (wall time of the frame) (frame_count,) float64,
  ``take`` (frame_count,) int32: which take wrote the frame;
- ``takes`` (root attribute, JSON list): one entry per take (``take``, ``first_frame`` it simulated,
  ``config_hash``, ``started`` (UTC, ISO 8601), ``scene`` (its resolved scene)); take 1 is the first run, each
  ``crowd run --from-frame`` adds one; the root ``scene`` and ``config_hash`` are the latest take's;
- ``checkpoints/<index>`` (index: 0-based frame, 6 digits) every ``checkpoint_every`` frames: the whole
  simulation state after that frame (``x``, ``v`` and the damping solves' warm starts ``share_position``,
  ``share_velocity`` (vertex_count, 3) in the kernel precision and ``stuck_contacts`` (vertex_count,) uint8,
  the contacts predicted to stick in the next substep (1) and those slipping (2) (caches from before the
  warm starts lack the shares, those from before the prediction the contacts; such a checkpoint resumes
  cold; those from before session 22 have no 2), ``body_acceleration``,
  ``placement_rotation`` (characters, 3, 3), NaN where none, ``deviation``, ``start_centroids``; attributes
  ``index``, ``rest_time``, ``step_count``, ``substeps``, ``contacts``, ``max_depth``, ``max_kinetic``,
  ``energy_start`` (JSON)), written after the frame's data, so ``crowd run --resume`` continues from it;
- reproducibility attributes: ``config_hash`` (SHA-256 of the resolved scene JSON with sorted keys),
  ``versions`` (JSON: Python and packages), ``precision``, ``arch``, ``threads``, ``checkpoint_every``.

Characters have different vertex counts, hence one group each.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .surface_cache import StreamingCache, open_cache

FORMAT = "crowdsim.shot"
FORMAT_VERSION = 2
FRAME_FIELDS = (("substeps", np.int32), ("contacts", np.int32), ("kinetic_energy", np.float64),
                ("elastic_energy", np.float64), ("seconds", np.float64), ("take", np.int32))
CHECKPOINT_ARRAYS = ("x", "v", "body_acceleration", "placement_rotation", "deviation", "start_centroids")
#: Arrays a checkpoint has from the damping solves' warm starts on (the shares) and from the sticking contacts'
#: prediction on (``stuck_contacts``), read where present.
CHECKPOINT_OPTIONAL_ARRAYS = ("share_position", "share_velocity", "stuck_contacts")
CHECKPOINT_ATTRS = ("index", "rest_time", "step_count", "substeps", "contacts", "max_depth", "max_kinetic")


def config_hash(scene_json: dict) -> str:
    """SHA-256 of the resolved scene as JSON with sorted keys: equal for scenes that give the same shot."""
    import hashlib

    return hashlib.sha256(json.dumps(scene_json, sort_keys=True).encode()).hexdigest()


class ShotCacheWriter(StreamingCache):
    """Write a shot's frames as they are simulated; ``characters`` is a list of dicts with keys name, faces,
    rest_points, asset, cycle, mode. ``run_info``: the reproducibility attributes (precision, arch, threads,
    versions, checkpoint_every). Use :meth:`reopen` to continue an interrupted cache."""

    def __init__(self, path, *, characters, fps: float, frame_start: int, frame_end: int, scene_json: dict,
                 run_info: dict | None = None):
        import h5py

        self.path = Path(path)
        self.frame_count = frame_end - frame_start + 1
        self._file = f = h5py.File(self.path, "w")
        f.attrs.update({"format": FORMAT, "format_version": FORMAT_VERSION, "fps": float(fps),
                        "frame_start": int(frame_start), "frame_end": int(frame_end),
                        "frame_count": self.frame_count, "frames_done": 0, "complete": False, "units": "m",
                        "up_axis": "y", "scene": json.dumps(scene_json), "config_hash": config_hash(scene_json),
                        "character_names": json.dumps([c["name"] for c in characters])})
        for key, value in (run_info or {}).items():
            f.attrs[key] = value if isinstance(value, (str, int, float)) else json.dumps(value)
        f.attrs["takes"] = json.dumps([_take(1, frame_start, scene_json)])
        self.take = 1
        group = f.create_group("characters")
        for c in characters:
            g = group.create_group(c["name"])
            g.attrs.update({"asset": c["asset"], "cycle": c["cycle"], "mode": c["mode"]})
            count = len(c["rest_points"])
            g.create_dataset("faces", data=np.asarray(c["faces"], np.int32))
            g.create_dataset("rest_points", data=np.asarray(c["rest_points"], np.float64))
            g.create_dataset("points", shape=(self.frame_count, count, 3), dtype=np.float32, chunks=(1, count, 3))
            g.create_dataset("centroid", shape=(self.frame_count, 3), dtype=np.float64)
            g.create_dataset("local_deviation", shape=(self.frame_count,), dtype=np.float64)
        frames = f.create_group("frames")
        for name, dtype in FRAME_FIELDS:
            frames.create_dataset(name, shape=(self.frame_count,), dtype=dtype)
        f.create_group("checkpoints")
        f.flush()

    @classmethod
    def reopen(cls, path) -> "ShotCacheWriter":
        """Open an existing shot cache to continue writing it (marked incomplete until closed normally)."""
        import h5py

        with open_cache(path, FORMAT, "shot cache") as f:
            version = int(f.attrs.get("format_version", 0))
        if version != FORMAT_VERSION:
            raise ValueError(f"{path}: shot cache format_version {version}; this version resumes only "
                             f"{FORMAT_VERSION} (rerun the shot with --overwrite)")
        self = cls.__new__(cls)
        self.path = Path(path)
        self._file = h5py.File(self.path, "r+")
        self.frame_count = int(self._file.attrs["frame_count"])
        self.take = len(json.loads(self._file.attrs["takes"]))
        self._file.attrs["complete"] = False
        self._file.flush()
        return self

    def start_take(self, after_index: int, scene_json: dict) -> int:
        """Begin a new take that re-simulates every frame after ``after_index`` (-1: all of them) with the
        scene ``scene_json``: later frames and checkpoints no longer count (``frames_done`` drops to
        ``after_index + 1``), earlier ones are kept as they are. Returns the take's number."""
        f = self._file
        takes = json.loads(f.attrs["takes"])
        self.take = len(takes) + 1
        takes.append(_take(self.take, int(f.attrs["frame_start"]) + after_index + 1, scene_json))
        group = f["checkpoints"]
        for name in list(group.keys()):
            if name.startswith(".") or int(name) > after_index:
                del group[name]
        f.attrs.update({"takes": json.dumps(takes), "scene": json.dumps(scene_json),
                        "config_hash": config_hash(scene_json), "frames_done": after_index + 1})
        f.flush()
        return self.take

    def write_frame(self, index: int, rows, frame: dict | None = None) -> None:
        """Frame ``index`` (0-based); rows: per character (name, points (S, 3), centroid (3,), deviation);
        frame: the frame's numbers (keys of FRAME_FIELDS). ``frames_done`` never goes down: a resumed run
        rewrites frames after its checkpoint with the same values."""
        group = self._file["characters"]
        for name, points, centroid, deviation in rows:
            g = group[name]
            g["points"][index] = np.asarray(points, np.float32)
            g["centroid"][index] = centroid
            g["local_deviation"][index] = deviation
        frame = {**(frame or {}), "take": self.take}
        for name, _ in FRAME_FIELDS:
            if name in frame:
                self._file["frames"][name][index] = frame[name]
        self._file.attrs["frames_done"] = max(int(self._file.attrs["frames_done"]), index + 1)
        self._file.flush()

    def write_checkpoint(self, index: int, checkpoint: dict) -> None:
        """The simulation state after frame ``index`` (:meth:`crowd.shot.Shot._checkpoint`), flushed; the
        group is complete before it gets its name, so a crash never leaves a half checkpoint."""
        group = self._file["checkpoints"]
        name, tmp = f"{index:06d}", f".{index:06d}.partial"
        for stale in (name, tmp):
            if stale in group:
                del group[stale]
        g = group.create_group(tmp)
        for key in CHECKPOINT_ARRAYS + CHECKPOINT_OPTIONAL_ARRAYS:
            g.create_dataset(key, data=np.asarray(checkpoint[key]))
        for key in CHECKPOINT_ATTRS:
            g.attrs[key] = checkpoint[key]
        g.attrs["energy_start"] = json.dumps(checkpoint["energy_start"])
        self._file.flush()
        group.move(tmp, name)
        self._file.flush()


def _take(number: int, first_frame: int, scene_json: dict) -> dict:
    import datetime

    return {"take": number, "first_frame": int(first_frame), "config_hash": config_hash(scene_json),
            "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "scene": scene_json}


def read_checkpoint(path, *, before: int | None = None) -> dict | None:
    """The latest complete checkpoint of a shot cache whose frame index is below ``before`` (default: below
    ``frames_done``, i.e. with its frame written), as the dict :meth:`crowd.shot.Shot._checkpoint` made; None
    if there is none."""
    with open_cache(path, FORMAT, "shot cache") as f:
        limit = int(f.attrs["frames_done"]) if before is None else before
        group = f.get("checkpoints")
        names = sorted(n for n in (group.keys() if group is not None else ()) if not n.startswith("."))
        names = [n for n in names if int(n) < limit]
        if not names:
            return None
        g = group[names[-1]]
        checkpoint = {key: g[key][()] for key in CHECKPOINT_ARRAYS}
        checkpoint.update({key: g[key][()] for key in CHECKPOINT_OPTIONAL_ARRAYS if key in g})
        checkpoint.update({key: g.attrs[key] for key in CHECKPOINT_ATTRS})
        checkpoint["energy_start"] = json.loads(g.attrs["energy_start"])
        return checkpoint


def read_shot_cache(path) -> dict:
    """Frames written so far: {"fps", "frame_start", "frames_done", "complete", "scene", "config_hash",
    "frames": {name: (frames_done,) per FRAME_FIELDS}, "checkpoints": [frame indices], "characters":
    {name: {"points" (frames_done, S, 3), "faces", "rest_points", "centroid", "local_deviation", "asset",
    "cycle", "mode"}}}. Raises ValueError naming the file when it is not a shot cache."""
    with open_cache(path, FORMAT, "shot cache") as f:
        done = int(f.attrs["frames_done"])
        characters = {}
        for name in json.loads(f.attrs["character_names"]):
            g = f["characters"][name]
            characters[name] = {"points": g["points"][:done], "faces": g["faces"][()],
                                "rest_points": g["rest_points"][()], "centroid": g["centroid"][:done],
                                "local_deviation": g["local_deviation"][:done],
                                **{k: str(g.attrs[k]) for k in ("asset", "cycle", "mode")}}
        frames = {name: f["frames"][name][:done] for name, _ in FRAME_FIELDS} if "frames" in f else {}
        checkpoints = [int(n) for n in f["checkpoints"].keys() if not n.startswith(".")] if "checkpoints" in f else []
        return {"fps": float(f.attrs["fps"]), "frame_start": int(f.attrs["frame_start"]), "frames_done": done,
                "frame_count": int(f.attrs["frame_count"]), "complete": bool(f.attrs["complete"]),
                "scene": json.loads(f.attrs["scene"]), "config_hash": str(f.attrs.get("config_hash", "")),
                "takes": json.loads(f.attrs.get("takes", "[]")),
                "frames": frames, "checkpoints": sorted(checkpoints), "characters": characters}
