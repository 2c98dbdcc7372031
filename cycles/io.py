"""Reading and writing cycles: one entry point for every format, and the HDF5 and npz layouts.

Formats, chosen by the file name (see ``docs/cycles.md`` for the layouts):

- ``.h5`` / ``.hdf5``: this project's HDF5 layout (h5py), everything kept exactly;
- ``.npz``: the same arrays and fields as numpy's npz, everything kept exactly;
- ``name.####.obj`` / ``name_####.ply`` (any run of ``#``): one surface per frame (:mod:`cycles.sequence`);
- ``.usd`` / ``.usda`` / ``.usdc``: a UsdGeomMesh point cache (:mod:`cycles.usd`, needs usd-core).

Writers write a temporary file in the target folder and rename it into place.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from .convert import check_conversion, convert_cycle, orient_outward
from .cycle import Cycle
from .files import USD_EXTRA_MESSAGE, MissingExtraError, atomic_path, cycle_from_file, require_file
from .sequence import read_cycle_sequence, write_cycle_sequence
from .usd import read_cycle_usd, write_cycle_usd

FORMAT_NAME = "crowdsim.cycle"
FORMAT_VERSION = 1

HDF5_SUFFIXES = (".h5", ".hdf5")
NPZ_SUFFIXES = (".npz",)
SEQUENCE_SUFFIXES = (".obj", ".ply")
USD_SUFFIXES = (".usd", ".usda", ".usdc")

_REQUIRED_ARRAYS = ("rest_vertices", "faces", "frames")
_LOCOMOTION_ARRAYS = ("root_translation", "root_yaw")


def cycle_format(path) -> str:
    """"hdf5", "npz", "sequence" or "usd" from the file name; raises ValueError for anything else."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in HDF5_SUFFIXES:
        return "hdf5"
    if suffix in NPZ_SUFFIXES:
        return "npz"
    if suffix in USD_SUFFIXES:
        return "usd"
    if suffix in SEQUENCE_SUFFIXES:
        if "#" not in path.name:
            raise ValueError(f"{path}: an {suffix} file holds one surface; give a frame pattern such as "
                             f"{path.stem}.####{suffix} (one file per frame, # for the frame number's digits)")
        return "sequence"
    known = ", ".join(HDF5_SUFFIXES + NPZ_SUFFIXES + USD_SUFFIXES) + ", name.####.obj, name.####.ply"
    raise ValueError(f"{path}: unknown cycle format {suffix or '(no suffix)'!r}, expected one of {known}")


def read_cycle(path, *, up_axis: str | None = None, scale: float | None = None, fps: float | None = None,
               name: str | None = None, loop: bool | None = None, prim_path: str | None = None) -> Cycle:
    """Read a cycle from any supported format, converted to y-up metres with an outward rest surface.

    up_axis: the file's up axis, "y" or "z"; scale: metres per file unit (> 0). None takes them from the file:
    a USD stage's upAxis and metersPerUnit; "y" and 1.0 for every other format. fps, name, loop: replace the
    file's values when given; OBJ/PLY sequences store no frame rate, so fps is required for them; name
    defaults to the stored name or the file stem, loop to the stored flag or True. prim_path: the mesh to read
    from a USD stage (only for USD; default: the stage's only mesh).

    An inside-out rest surface is flipped with a warning naming the file (see
    :func:`cycles.surface.is_inside_out`). Raises FileNotFoundError for a missing file and ValueError, naming
    the file, for anything invalid in it.
    """
    path = Path(path)
    kind = cycle_format(path)
    if prim_path is not None and kind != "usd":
        raise ValueError(f"{path}: prim_path is only used for USD files")
    if up_axis is not None or scale is not None:
        check_conversion(up_axis="y" if up_axis is None else up_axis, scale=1.0 if scale is None else scale)
    if kind == "usd":
        try:
            cycle, file_up_axis, file_scale = read_cycle_usd(path, fps=fps, name=name, loop=loop,
                                                             prim_path=prim_path)
        except ImportError as exc:
            raise MissingExtraError(f"{path}: {USD_EXTRA_MESSAGE}") from exc
    else:
        reader = {"hdf5": read_cycle_hdf5, "npz": read_cycle_npz, "sequence": read_cycle_sequence}[kind]
        cycle = reader(path, fps=fps, name=name, loop=loop)
        file_up_axis, file_scale = "y", 1.0
    cycle = convert_cycle(cycle, up_axis=file_up_axis if up_axis is None else up_axis,
                          scale=file_scale if scale is None else scale)
    return orient_outward(cycle, source=str(path))


def write_cycle(path, cycle: Cycle) -> None:
    """Write a cycle in the format given by path's name (see :func:`cycle_format`).

    HDF5, npz and USD keep everything; an OBJ/PLY sequence keeps faces and frames only (no rest surface, fps,
    loop flag, name or locomotion channel; reading it back takes the first frame as the rest surface).
    """
    path = Path(path)
    kind = cycle_format(path)
    writer = {"hdf5": write_cycle_hdf5, "npz": write_cycle_npz, "sequence": write_cycle_sequence,
              "usd": write_cycle_usd}[kind]
    try:
        writer(path, cycle)
    except ImportError as exc:
        if kind != "usd":
            raise
        raise MissingExtraError(f"{path}: {USD_EXTRA_MESSAGE}") from exc


def _cycle_arrays(cycle: Cycle) -> dict[str, np.ndarray]:
    arrays = {"rest_vertices": cycle.rest_vertices, "faces": cycle.faces, "frames": cycle.frames}
    if cycle.has_locomotion:
        arrays.update(root_translation=cycle.root_translation, root_yaw=cycle.root_yaw)
    return arrays


def _check_version(path: Path, version) -> None:
    if version is None:
        raise ValueError(f"{path}: missing format_version, expected {FORMAT_VERSION} (not a {FORMAT_NAME} file?)")
    try:
        number = int(np.asarray(version).item())
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{path}: format_version must be a single integer ({FORMAT_VERSION}), got "
                         f"{version!r}") from None
    if number != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version is {number}, this reader supports {FORMAT_VERSION}")


def write_cycle_hdf5(path, cycle: Cycle) -> None:
    """Write the HDF5 layout of ``docs/cycles.md``: frames chunked one frame per chunk."""
    import h5py

    path = Path(path)
    with atomic_path(path) as temporary:
        with h5py.File(temporary, "w") as file:
            file.attrs.update(format=FORMAT_NAME, format_version=np.int64(FORMAT_VERSION), name=cycle.name,
                              fps=np.float64(cycle.fps), loop=np.int8(cycle.loop), up_axis="y",
                              length_unit="m", time_unit="s")
            units = {"rest_vertices": "m", "faces": "", "frames": "m", "root_translation": "m", "root_yaw": "rad"}
            for key, array in _cycle_arrays(cycle).items():
                chunks = (1,) + array.shape[1:] if key == "frames" else None
                dataset = file.create_dataset(key, data=array, chunks=chunks)
                dataset.attrs["unit"] = units[key]


def read_cycle_hdf5(path, *, fps: float | None = None, name: str | None = None,
                    loop: bool | None = None) -> Cycle:
    """Read the HDF5 layout; fps, name and loop replace the stored values when given. No conversion."""
    import h5py

    path = Path(path)
    require_file(path)
    try:
        file = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 file ({exc})") from None
    with file:
        if file.attrs.get("format") != FORMAT_NAME:
            raise ValueError(f"{path}: attribute format is {file.attrs.get('format')!r}, expected {FORMAT_NAME!r}")
        _check_version(path, file.attrs.get("format_version"))
        for key in ("fps", "loop", "name"):
            if key not in file.attrs:
                raise ValueError(f"{path}: missing root attribute {key!r}")
        arrays = {}
        for key in _REQUIRED_ARRAYS + _LOCOMOTION_ARRAYS:
            if key in file:
                if not isinstance(file[key], h5py.Dataset):
                    raise ValueError(f"{path}: {key} must be a dataset, found a group")
                arrays[key] = file[key][()]
            elif key in _REQUIRED_ARRAYS:
                raise ValueError(f"{path}: missing dataset {key!r} (expected {', '.join(_REQUIRED_ARRAYS)})")
        stored = {key: file.attrs[key] for key in ("fps", "loop", "name")}
    return cycle_from_file(path, arrays["rest_vertices"], arrays["faces"], arrays["frames"],
                           fps=stored["fps"] if fps is None else fps,
                           loop=bool(stored["loop"]) if loop is None else loop,
                           name=str(stored["name"]) if name is None else name,
                           root_translation=arrays.get("root_translation"), root_yaw=arrays.get("root_yaw"))


def write_cycle_npz(path, cycle: Cycle) -> None:
    """Write the npz layout of ``docs/cycles.md`` (uncompressed)."""
    path = Path(path)
    fields = {"format_version": np.int64(FORMAT_VERSION), "fps": np.float64(cycle.fps),
              "loop": np.bool_(cycle.loop), "name": np.str_(cycle.name)}
    with atomic_path(path) as temporary:
        # A file object, so numpy does not append ".npz" to the temporary name.
        with open(temporary, "wb") as file:
            np.savez(file, **_cycle_arrays(cycle), **fields)


def open_npz(path: Path):
    """np.load of an npz archive (use with ``with``); ValueError naming the file when it is unreadable,
    truncated or a single .npy array."""
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # EOFError: an empty file
        raise ValueError(f"{path}: not a readable npz file ({exc})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an npz archive (a single .npy array)")
    return archive


def read_cycle_npz(path, *, fps: float | None = None, name: str | None = None,
                   loop: bool | None = None) -> Cycle:
    """Read the npz layout; fps, name and loop replace the stored values when given. No conversion."""
    path = Path(path)
    require_file(path)
    with open_npz(path) as archive:
        keys = set(archive.files)
        _check_version(path, archive["format_version"] if "format_version" in keys else None)
        expected = _REQUIRED_ARRAYS + ("fps", "loop", "name")
        missing = [key for key in expected if key not in keys]
        if missing:
            raise ValueError(f"{path}: missing key {missing[0]!r} (expected {', '.join(expected)})")
        try:
            contents = {key: archive[key] for key in keys & set(expected + _LOCOMOTION_ARRAYS)}
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{path}: cannot read an array ({exc})") from None
    for key in ("fps", "loop", "name"):
        if contents[key].shape != ():
            raise ValueError(f"{path}: {key} must be a single value, got shape {contents[key].shape}")
    return cycle_from_file(path, contents["rest_vertices"], contents["faces"], contents["frames"],
                           fps=contents["fps"].item() if fps is None else fps,
                           loop=contents["loop"].item() if loop is None else loop,
                           name=str(contents["name"]) if name is None else name,
                           root_translation=contents.get("root_translation"), root_yaw=contents.get("root_yaw"))
