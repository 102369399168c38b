"""The typed values of a robot spec TOML: readers that raise ``RobotSpecError`` naming the key and the file,
and a writer of the same values back to TOML text (the standard library reads TOML but cannot write it)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

Matrix4 = tuple[tuple[float, float, float, float], ...]
"""A 4x4 rigid transform as a row-major tuple of four rows (metres)."""

RIGID_TOLERANCE = 1e-5
"""How far a 4x4 may be from a rigid transform (|R^T R - I|, |last row - (0, 0, 0, 1)|)."""


class RobotSpecError(ValueError):
    """A robot spec that cannot be used: ``key`` names the offending key (None: the file as a whole),
    ``path`` the TOML file (None for a spec built from a dict)."""

    def __init__(self, path: Path | str | None, key: str | None, message: str):
        self.path = None if path is None else Path(path)
        self.key = key
        where = "robot spec" if path is None else f"robot spec {str(path)!r}"
        super().__init__(f"{where}: key {key!r}: {message}" if key is not None else f"{where}: {message}")


class SpecReader:
    """Reads the keys of one spec's table; every failure is a ``RobotSpecError`` naming the key and file."""

    def __init__(self, data: Mapping[str, Any], path: Path | None):
        self.data = data
        self.path = path

    def error(self, key: str | None, message: str) -> RobotSpecError:
        return RobotSpecError(self.path, key, message)

    def has(self, key: str) -> bool:
        return key in self.data

    def string(self, key: str) -> str:
        v = self.data[key]
        if not isinstance(v, str) or not v:
            raise self.error(key, f"must be a non-empty string, got {v!r}")
        return v

    def names(self, key: str) -> tuple[str, ...]:
        """A non-empty list of distinct non-empty strings."""
        v = self.data[key]
        if not isinstance(v, list) or not v or not all(isinstance(s, str) and s for s in v):
            raise self.error(key, f"must be a non-empty list of names (strings), got {v!r}")
        dup = sorted({s for s in v if v.count(s) > 1})
        if dup:
            raise self.error(key, f"names {dup} more than once")
        return tuple(v)

    def number(self, key: str) -> float:
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(key, f"must be a finite number, got {v!r}")
        return float(v)

    def numbers(self, key: str, n: int | None = None) -> tuple[float, ...]:
        """A list of finite numbers, of length ``n`` when given."""
        v = self.data[key]
        ok = isinstance(v, list) and all(not isinstance(x, bool) and isinstance(x, (int, float)) for x in v)
        if not ok or not all(math.isfinite(x) for x in v):
            raise self.error(key, f"must be a list of finite numbers, got {v!r}")
        if n is not None and len(v) != n:
            raise self.error(key, f"must have {n} values, got {len(v)}")
        return tuple(float(x) for x in v)

    def rigid(self, key: str) -> Matrix4:
        """A 4x4 rigid transform, row-major nested list: rotation orthonormal with det +1, last row 0 0 0 1."""
        v = self.data[key]
        shape_ok = isinstance(v, list) and len(v) == 4 and all(isinstance(r, list) and len(r) == 4 for r in v)
        if not shape_ok:
            raise self.error(key, f"must be a 4x4 row-major nested list (4 lists of 4 numbers), got {v!r}")
        flat = [x for r in v for x in r]
        if not all(not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for x in flat):
            raise self.error(key, f"must hold 16 finite numbers, got {v!r}")
        T = np.asarray(v, np.float64)
        R = T[:3, :3]
        if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > RIGID_TOLERANCE:
            raise self.error(key, f"last row must be [0, 0, 0, 1], got {v[3]}")
        if np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOLERANCE or np.linalg.det(R) < 0:
            raise self.error(key, "the upper-left 3x3 must be a rotation (orthonormal, determinant +1)")
        return tuple(tuple(float(x) for x in r) for r in v)  # type: ignore[return-value]


def _toml_string(s: str) -> str:
    """A TOML basic string: JSON's escapes are TOML's; DEL, which JSON leaves raw, is escaped too."""
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(v: Any) -> str:
    """TOML text of a string, number, list of those, or list of lists (one row a line)."""
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v))
    if isinstance(v, Sequence):
        if v and all(isinstance(r, Sequence) and not isinstance(r, str) for r in v):
            return "[\n" + "".join(f"    {toml_value(r)},\n" for r in v) + "]"
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def toml_text(table: Mapping[str, Any], header: str = "") -> str:
    """A flat TOML table, keys in the mapping's order, under ``header`` comment lines."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    lines += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


__all__ = ["RIGID_TOLERANCE", "Matrix4", "RobotSpecError", "SpecReader", "toml_text", "toml_value"]
