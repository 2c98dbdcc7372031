"""Typed reading of parsed TOML tables with errors that name the file and the key path.

``Table(path, data, key_path)`` wraps one table; its getters check type and range and remember which keys
were read, and :meth:`Table.finish` rejects the keys nobody asked for (typos), listing the valid ones.
"""

from __future__ import annotations

import math
from pathlib import Path


class ConfigError(ValueError):
    """A scene-file mistake; the message names the file, the key path and what was expected."""


def _type_name(value) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(value), type(value).__name__)


class Table:
    """One table of a scene file. ``where`` is ``file: key.path`` in messages."""

    def __init__(self, path, data: dict, key_path: str = ""):
        self.path = Path(path) if path is not None else None
        self.data = data
        self.key_path = key_path
        self._seen: set[str] = set()

    def where(self, key: str | None = None) -> str:
        full = ".".join(part for part in (self.key_path, key) if part)
        return f"{self.path}: {full}" if self.path is not None else full or "scene"

    def error(self, key: str | None, message: str) -> ConfigError:
        return ConfigError(f"{self.where(key)}: {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    def _raw(self, key: str, default, required: bool):
        self._seen.add(key)
        if key not in self.data:
            if required:
                raise self.error(key, "is required")
            return default
        return self.data[key]

    def number(self, key: str, default=None, *, required: bool = False, minimum=None, maximum=None,
               exclusive_minimum=None, exclusive_maximum=None, integer: bool = False):
        value = self._raw(key, default, required)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
            raise self.error(key, f"expected {'an integer' if integer else 'a number'}, got {_type_name(value)} "
                                  f"{value!r}")
        if not math.isfinite(value):
            raise self.error(key, f"expected a finite number, got {value!r}")
        for bound, ok, text in ((minimum, lambda b: value >= b, ">="), (maximum, lambda b: value <= b, "<="),
                                (exclusive_minimum, lambda b: value > b, ">"),
                                (exclusive_maximum, lambda b: value < b, "<")):
            if bound is not None and not ok(bound):
                raise self.error(key, f"expected a value {text} {bound}, got {value!r}")
        return int(value) if integer else float(value)

    def boolean(self, key: str, default=None, *, required: bool = False):
        value = self._raw(key, default, required)
        if value is not None and not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {_type_name(value)} {value!r}")
        return value

    def string(self, key: str, default=None, *, required: bool = False, choices=None):
        value = self._raw(key, default, required)
        if value is None:
            return None
        if not isinstance(value, str) or not value:
            raise self.error(key, f"expected a non-empty string, got {_type_name(value)} {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"expected one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def strings(self, key: str, default=None):
        value = self._raw(key, default, False)
        if value is None:
            return None
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) and v for v in value):
            raise self.error(key, f"expected a string or an array of strings, got {value!r}")
        return tuple(value)

    def vector(self, key: str, default=None, *, length: int = 3, required: bool = False):
        value = self._raw(key, default, required)
        if value is None:
            return None
        if (not isinstance(value, (list, tuple)) or len(value) != length
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                           for v in value)):
            raise self.error(key, f"expected an array of {length} finite numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def vectors(self, key: str, *, length: int, required: bool = False):
        value = self._raw(key, None, required)
        if value is None:
            return None
        if not isinstance(value, list) or not value:
            raise self.error(key, f"expected a non-empty array of {length}-number arrays, got {value!r}")
        sub = Table(self.path, {str(i): v for i, v in enumerate(value)}, ".".join(filter(None, (self.key_path,
                                                                                                  key))))
        return tuple(sub.vector(str(i), length=length) for i in range(len(value)))

    def table(self, key: str, *, required: bool = False) -> "Table | None":
        value = self._raw(key, None, required)
        if value is None:
            return None
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {_type_name(value)}")
        return Table(self.path, value, ".".join(filter(None, (self.key_path, key))))

    def tables(self, key: str) -> list["Table"]:
        """An array of tables (``[[key]]``); missing is empty."""
        value = self._raw(key, [], False)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(key, f"expected an array of tables [[{key}]], got {_type_name(value)}")
        base = ".".join(filter(None, (self.key_path, key)))
        return [Table(self.path, v, f"{base}[{i}]") for i, v in enumerate(value)]

    def raw(self, key: str, default=None):
        """The value as parsed, unchecked (for nested structures checked elsewhere)."""
        return self._raw(key, default, False)

    def finish(self) -> None:
        """Reject keys that were never read (unknown or misspelt)."""
        unknown = sorted(set(self.data) - self._seen)
        if unknown:
            known = ", ".join(sorted(self._seen))
            raise self.error(unknown[0], f"unknown key (expected one of: {known})")


def check_folder_path(path, where: str) -> None:
    """Raise ConfigError (``where``: the file and key, or the option) when ``path`` or the nearest of its
    existing parents is not a folder, so a folder cannot be made there."""
    path = Path(path)
    for candidate in (path, *path.parents):
        if candidate.exists():
            if not candidate.is_dir():
                raise ConfigError(f"{where}: {path} cannot be a folder: {candidate} is a file; expected a folder "
                                  f"path")
            return
