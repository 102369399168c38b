"""Saving and resuming a scan: :func:`save_state` writes a ``ScanState`` to a directory (``volume.npz`` bit for
bit, ``registration_volume.npz`` where the scan keeps one, the kept frames of a tracked scan
(``nbvjax.scan.kept_frames``, each move written once), and ``scan_state.json``: the settings, the history
records, the joints, the sensor-noise generator's state), :func:`load_state` reads it back, so that a resumed
scan continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import json
from pathlib import Path

from nbvjax._checks import require
from nbvjax.io import read_json
from nbvjax.scan.config import ScanConfig
from nbvjax.scan.kept_frames import load_moves, save_moves
from nbvjax.scan.records import GraspRecord, ViewRecord
from nbvjax.scan.state import ScanState
from nbvjax.volume import Volume

__all__ = ["REGISTRATION_VOLUME_FILE", "STATE_FILE", "STATE_VERSION", "VOLUME_FILE", "load_state", "save_state"]

STATE_VERSION = 1
STATE_FILE = "scan_state.json"
VOLUME_FILE = "volume.npz"
REGISTRATION_VOLUME_FILE = "registration_volume.npz"


def save_state(state: ScanState, state_dir: str | Path, *, compress: bool = True) -> None:
    """Write ``state`` to ``state_dir`` (``volume.npz`` bit for bit, compressed unless ``compress`` is False,
    and ``scan_state.json``)."""
    state_dir = Path(state_dir)
    state_dir.mkdir(parents=True, exist_ok=True)
    if state.volume is not None:
        state.volume.save(state_dir / VOLUME_FILE, compress=compress)
    if state.registration_volume is not None:
        state.registration_volume.save(state_dir / REGISTRATION_VOLUME_FILE, compress=compress)
    save_moves(state.kept_moves, state_dir)
    skip = ("volume", "registration_volume", "config", "kept_moves")
    doc = {k: v for k, v in vars(state).items() if k not in skip}
    doc["kept_moves"] = len(state.kept_moves)
    doc["views"] = [v.to_json() for v in state.views]
    doc["grasps"] = [g.to_json() for g in state.grasps]
    doc["config"] = state.config.to_json()
    doc["version"] = STATE_VERSION
    doc["has_volume"] = state.volume is not None
    doc["has_registration_volume"] = state.registration_volume is not None
    tmp = state_dir / (STATE_FILE + ".tmp")
    tmp.write_text(json.dumps(doc))
    tmp.replace(state_dir / STATE_FILE)


def load_state(state_dir: str | Path) -> ScanState:
    """Read a state written by :func:`save_state` (ValueError if missing or malformed). A state saved before
    scans kept a registration volume resumes with registration reading the volume itself."""
    state_dir = Path(state_dir)
    path = state_dir / STATE_FILE
    require(path.is_file(), f"no saved scan state at {str(path)!r}")
    doc = read_json(path)
    require(
        doc.get("version") == STATE_VERSION,
        f"{str(path)!r} has state version {doc.get('version')!r}, expected {STATE_VERSION}",
    )
    volume = Volume.load(state_dir / VOLUME_FILE) if doc.pop("has_volume") else None
    has_registration = doc.pop("has_registration_volume", False)
    registration = Volume.load(state_dir / REGISTRATION_VOLUME_FILE) if has_registration else None
    doc.pop("version")
    config = ScanConfig.from_json(doc.pop("config"))
    doc["views"] = [ViewRecord.from_json(v) for v in doc["views"]]
    doc["grasps"] = [GraspRecord.from_json(g) for g in doc["grasps"]]
    doc["kept_moves"] = load_moves(state_dir, int(doc.get("kept_moves", 0)))
    return ScanState(config=config, volume=volume, registration_volume=registration, **doc)
