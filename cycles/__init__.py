"""Animation cycles (pure numpy, no Taichi, no other project package).

- :class:`Cycle`: rest surface + frames, fps, loop flag, optional locomotion channel; ``sample(t)`` and
  ``velocity(t)`` by time (linear or Catmull-Rom), ``sample_many`` / ``velocity_many`` for arrays of times;
- :func:`read_cycle` / :func:`write_cycle`: HDF5, npz, OBJ/PLY sequences and USD point caches, with up-axis,
  unit and face-orientation conversion on load;
- :func:`make_stationary` and :func:`close_loop`: root motion out as a locomotion channel, and seamless loops;
- :class:`CycleLibrary`: one character's folder of cycles with a rest surface and an optional TOML manifest
  (tags, weights), loaded lazily, with seeded weighted choice.

Conventions: +y up, metres, seconds. See ``docs/cycles.md``.
"""

from .convert import Z_UP_TO_Y_UP, convert_cycle
from .cycle import Cycle
from .io import read_cycle, write_cycle
from .library import CycleEntry, CycleLibrary
from .stationary import apply_locomotion, close_loop, extract_yaw, make_stationary, seam_residual
from .surface import signed_volume, vertex_areas

__all__ = [
    "Cycle",
    "CycleEntry",
    "CycleLibrary",
    "Z_UP_TO_Y_UP",
    "apply_locomotion",
    "close_loop",
    "convert_cycle",
    "extract_yaw",
    "make_stationary",
    "read_cycle",
    "seam_residual",
    "signed_volume",
    "vertex_areas",
    "write_cycle",
]
