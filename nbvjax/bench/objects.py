"""Where a sweep's objects come from: YCB names (``003_cracker_box``) resolved in the YCB data directory,
built-in procedural names and mesh paths."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["YCB_MESH_FILE", "object_spec", "ycb_dir", "ycb_mesh", "ycb_names"]

YCB_MESH_FILE = "nontextured.stl"
"""The mesh of YCB object ``name``: ``<ycb dir>/<name>/nontextured.stl``."""


def ycb_dir() -> Path:
    """Where the YCB meshes are: ``NBVJAX_YCB_DIR`` or ``../shared/data/ycb`` beside the repository."""
    env = os.environ.get("NBVJAX_YCB_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "ycb"


def ycb_mesh(name: str) -> Path | None:
    """The mesh of the YCB object ``name`` (``<ycb dir>/<name>/nontextured.stl``), None if absent."""
    if not name or "/" in name or name in (".", ".."):
        return None
    path = ycb_dir() / name / YCB_MESH_FILE
    return path if path.is_file() else None


def ycb_names() -> list[str]:
    """The YCB objects present, sorted (empty when the data is absent)."""
    root = ycb_dir()
    return sorted(p.name for p in root.iterdir() if (p / YCB_MESH_FILE).is_file()) if root.is_dir() else []


def object_spec(name: str) -> str:
    """The spec the rigs load for an object name: a mesh path as given, a YCB name resolved to its mesh path,
    anything else (a procedural name, or an unknown one the rig then reports) as given."""
    if Path(name).is_file():
        return name
    mesh = ycb_mesh(name)
    return str(mesh) if mesh is not None else name
