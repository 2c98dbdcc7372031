"""Content-hashed ``.npz`` entries on disk, shared by the mesh cache and the extended-cycle cache.

A key is the sha256 of the inputs (every array's dtype, shape and bytes, and the settings' reprs); an entry
is written to a temporary file in the same folder, flushed, and renamed over its name, so a reader never sees
half a file and two processes making the same entry at once both end with a whole one.
"""

from __future__ import annotations

import hashlib
import os
import re
import uuid
from pathlib import Path

import numpy as np


def content_key(*parts) -> str:
    """Hex sha256 of ``parts``: numpy arrays by dtype, shape and bytes (C order), anything else by repr."""
    digest = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            array = np.ascontiguousarray(part)
            digest.update(f"array {array.dtype.str} {array.shape}".encode())
            digest.update(array.tobytes())
        else:
            digest.update(f"value {part!r}".encode())
    return digest.hexdigest()


def entry_name(name: str, key: str, suffix: str = ".npz") -> str:
    """``<name>-<first 24 hex digits of key><suffix>``, the name made safe for any file system."""
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "surface"
    return f"{safe}-{key[:24]}{suffix}"


def atomic_savez(path, **arrays) -> None:
    """``np.savez(path, **arrays)`` through a temporary sibling renamed into place (never half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(temporary, "wb") as handle:
            np.savez(handle, **arrays)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()
