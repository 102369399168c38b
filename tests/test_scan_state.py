"""Saving and resuming a scan's state (nbvjax.scan.persist): both volumes reload bit for bit."""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest

from nbvjax.scan import ScanConfig
from nbvjax.scan.persist import REGISTRATION_VOLUME_FILE, STATE_FILE, load_state, save_state
from nbvjax.scan.state import ScanState
from nbvjax.volume import Volume


def random_volume(seed: int) -> Volume:
    """A small volume with random signed distances, weights and carved flags (every field non-trivial)."""
    rng = np.random.default_rng(seed)
    volume = Volume.create((-0.02, -0.02, 0.0), (0.02, 0.02, 0.04), 0.005)
    shape = volume.shape
    return Volume(
        sdf=jnp.asarray(rng.normal(size=shape), jnp.float32),
        weight=jnp.asarray(rng.random(shape), jnp.float32),
        empty=jnp.asarray(rng.random(shape) < 0.3),
        lower=volume.lower,
        voxel_size=volume.voxel_size,
        truncation=volume.truncation,
    )


def assert_same(a: Volume, b: Volume) -> None:
    for name in ("sdf", "weight", "empty", "lower"):
        assert np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name))), name
    assert a.voxel_size == b.voxel_size and a.truncation == b.truncation


def test_both_volumes_reload_bit_for_bit_and_an_older_state_registers_to_its_volume(tmp_path):
    config = ScanConfig(tracking=True)
    state = ScanState(config=config, object_name="box", volume=random_volume(0), registration_volume=random_volume(1))
    save_state(state, tmp_path)
    volume, registration = random_volume(0), random_volume(1)
    loaded = load_state(tmp_path)
    assert loaded.volume is not None and loaded.registration_volume is not None
    assert_same(loaded.volume, volume)
    assert_same(loaded.registration_volume, registration)
    assert loaded.registration_model() is loaded.registration_volume
    # A state saved before scans kept a registration volume: registration reads the volume itself.
    doc = json.loads((tmp_path / STATE_FILE).read_text())
    del doc["has_registration_volume"]
    (tmp_path / STATE_FILE).write_text(json.dumps(doc))
    (tmp_path / REGISTRATION_VOLUME_FILE).unlink()
    older = load_state(tmp_path)
    assert older.registration_volume is None
    assert older.registration_model() is older.volume


def test_a_state_without_a_volume_has_no_registration_model():
    state = ScanState(config=ScanConfig(), object_name="box")
    with pytest.raises(RuntimeError, match="no volume yet"):
        state.registration_model()
