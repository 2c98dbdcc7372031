"""The built-in character's cycle library on disk: written on demand, cached, never committed.

A library folder holds ``rest.obj`` (17 significant digits, so it reads back bit for bit), one ``<name>.npz``
per built-in cycle (the npz layout of ``docs/cycles.md``), ``library.toml`` (names, files, tags, weights), and
last of all ``GENERATOR``, a stamp naming the generator version and variant. The cache reuses a folder only
when its stamp matches and :meth:`CycleLibrary.validate` reads every cycle; anything else (an older
generator, a missing stamp from an interrupted write, a corrupt file) is regenerated. A new library is
written into a temporary sibling folder and renamed into place, so concurrent processes never see half of
one.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings
from pathlib import Path

from .builtin import BUILTIN_CYCLES, builtin_character, builtin_cycle
from .builtin_shape import proportions
from .builtin_motions import MOTIONS
from .io import write_cycle
from .library import CycleLibrary

# Bump whenever the generated geometry or motion changes: cached libraries of other versions are remade.
GENERATOR_VERSION = "builtin-1"
STAMP_NAME = "GENERATOR"


def _stamp(variant: str) -> str:
    return f"crowdsim built-in character, generator {GENERATOR_VERSION}, variant {variant}\n"


def write_rest_obj(path, vertices, faces, *, comment: str) -> None:
    """An OBJ of one triangle surface with round-trip (17 digit) precision; faces 1-based."""
    with open(path, "w") as file:
        file.write(f"# {comment}\n")
        file.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in vertices)
        file.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)


def manifest_text(variant: str) -> str:
    """library.toml of the built-in library: one [[cycle]] per built-in cycle with its tags and weight."""
    lines = [f"# The built-in character ({variant}), {GENERATOR_VERSION}: made by cycles.write_builtin_library.",
             "# Regenerated, not edited: see docs/builtin-character.md.", ""]
    for name in BUILTIN_CYCLES:
        motion = MOTIONS[name]
        tags = ", ".join(f'"{tag}"' for tag in motion.tags)
        lines += ["[[cycle]]", f'name = "{name}"', f'file = "{name}.npz"', f"tags = [{tags}]",
                  f"weight = {motion.weight:g}", ""]
    return "\n".join(lines)


def write_builtin_library(folder, *, variant: str = "round", overwrite: bool = False) -> CycleLibrary:
    """Write the built-in library of a variant into folder and return it opened.

    folder must not exist, or be empty, unless overwrite is True (then the files of the library are replaced
    and other files are left alone). Raises FileExistsError for a non-empty folder without overwrite.
    """
    folder = Path(folder)
    if folder.exists() and any(folder.iterdir()) and not overwrite:
        raise FileExistsError(f"{folder}: not empty; pass overwrite=True to replace the built-in library there")
    folder.mkdir(parents=True, exist_ok=True)
    stamp = folder / STAMP_NAME
    if stamp.exists():
        stamp.unlink()
    character = builtin_character(variant)
    write_rest_obj(folder / "rest.obj", character.rest_vertices, character.faces,
                   comment=f"{character.name}, {GENERATOR_VERSION}, y up, metres")
    for name in BUILTIN_CYCLES:
        write_cycle(folder / f"{name}.npz", builtin_cycle(name, character=character))
    (folder / "library.toml").write_text(manifest_text(variant))
    stamp.write_text(_stamp(variant))
    return CycleLibrary.open(folder)


def builtin_library(cache_dir, *, variant: str = "round") -> CycleLibrary:
    """The built-in library of a variant, from ``cache_dir/builtin-<variant>-<GENERATOR_VERSION>``: made on first
    use, reused while it is current and readable, made again when stale or corrupt (with a warning)."""
    cache_dir = Path(cache_dir)
    proportions(variant)  # an unknown variant fails here, before anything is built or written
    folder = cache_dir / f"builtin-{variant}-{GENERATOR_VERSION}"
    if folder.is_dir():
        library = _current_library(folder, variant)
        if library is not None:
            return library
    cache_dir.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=cache_dir))
    try:
        write_builtin_library(temporary, variant=variant, overwrite=True)
        if folder.exists():
            shutil.rmtree(folder, ignore_errors=True)
        try:
            os.replace(temporary, folder)
        except OSError:
            # Another process put a library there first (a non-empty folder cannot be replaced); use it.
            library = _current_library(folder, variant)
            if library is None:
                raise
            return library
    finally:
        if temporary.exists():
            shutil.rmtree(temporary, ignore_errors=True)
    return CycleLibrary.open(folder)


def _current_library(folder: Path, variant: str) -> CycleLibrary | None:
    """The library in folder when its stamp is this generator's and every cycle reads, else None (warned)."""
    stamp = folder / STAMP_NAME
    try:
        current = stamp.read_text() == _stamp(variant)
    except OSError:
        current = False
    if current:
        try:
            library = CycleLibrary.open(folder)
            library.validate()
            if set(library.names) == set(BUILTIN_CYCLES):
                return library
        except Exception as exc:  # noqa: BLE001 - a corrupt file raises anything (BadZipFile from np.load);
            # whatever it is, the cache is remade from scratch, which is always safe.
            warnings.warn(f"{folder}: cached built-in library is unreadable ({exc}); making it again",
                          stacklevel=3)
            return None
    warnings.warn(f"{folder}: cached built-in library is stale or incomplete; making it again", stacklevel=3)
    return None
