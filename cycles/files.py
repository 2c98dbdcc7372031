"""Helpers shared by the cycle readers and writers: atomic writes and cycles built from file contents."""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path

from .cycle import Cycle

USD_EXTRA_MESSAGE = "USD support needs the 'usd' extra: pip install 'crowdsim[usd]'"


class MissingExtraError(ImportError):
    """An optional package a file format needs is not installed; the message names the extra to install."""


@contextlib.contextmanager
def atomic_path(path: Path):
    """Yield a temporary path in path's folder; on success it replaces path, on failure it is removed.

    The temporary name starts with a dot and ends with path's suffix (USD picks its format from the suffix),
    so a crash never leaves a file that looks complete or matches a frame pattern.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: cannot write, folder {path.parent} does not exist")
    temporary = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:12]}.tmp{path.suffix}")
    try:
        yield temporary
        os.replace(temporary, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(temporary)


def require_file(path: Path) -> None:
    """Raise FileNotFoundError naming path when it is not an existing file."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: file not found")


def cycle_from_file(source, rest_vertices, faces, frames, *, fps, loop, name, root_translation=None,
                    root_yaw=None) -> Cycle:
    """A Cycle from arrays read from source (a path or pattern); validation errors name source."""
    try:
        return Cycle(rest_vertices, faces, frames, fps=fps, loop=loop, name=name,
                     root_translation=root_translation, root_yaw=root_yaw)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None
