"""The lazy best-first ranking of candidate grasps against the exhaustive one (every hull computed)."""

import itertools

import numpy as np
import pytest

from nbvjax.grasps import evaluation
from nbvjax.grasps.evaluation import CandidateBatch, best_first, rank
from nbvjax.grasps.quality import bound_directions, contact_wrenches, epsilon_quality, epsilon_upper_bounds

CENTER = np.zeros(3)
RADIUS = 0.05


def random_batch(n: int, seed: int) -> CandidateBatch:
    """``n`` candidates with four contacts near a 4 cm sphere, normals roughly outward, random touches."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 4, 3))
    p = 0.04 * p / np.linalg.norm(p, axis=-1, keepdims=True)
    normals = p / 0.04 + 0.4 * rng.normal(size=(n, 4, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    touch = rng.random((n, 3)) < 0.8
    return CandidateBatch(
        T_obj_hand=np.broadcast_to(np.eye(4), (n, 4, 4)),
        angles=np.zeros((n, 3)),
        ok=rng.random(n) < 0.95,
        touch=touch,
        palm_touch=rng.random(n) < 0.5,
        contacts=p,
        normals=normals,
        penetration=rng.uniform(-0.002, 0.0015, n),
        z_low=np.full(n, 0.01),
    )


def exhaustive(batch: CandidateBatch, pen_tol: float) -> list[tuple[int, float]]:
    """Every legal candidate's epsilon on its own (the reference), best first, ties by index."""
    legal = batch.ok & (batch.penetration <= pen_tol) & (batch.touch.sum(axis=1) >= 2)
    scores = np.zeros(len(legal))
    for i in np.flatnonzero(legal):
        use = np.concatenate([batch.touch[i], [batch.palm_touch[i]]])
        scores[i] = epsilon_quality(batch.contacts[i][use], batch.normals[i][use], CENTER, RADIUS)
    return [(int(i), float(scores[i])) for i in np.argsort(-scores, kind="stable") if legal[i] and scores[i] > 0]


@pytest.mark.parametrize("seed", [0, 1])
def test_best_first_gives_the_exhaustive_order(seed):
    batch = random_batch(300, seed)
    reference = exhaustive(batch, 0.001)
    assert len(reference) > 30  # the test has force-closure candidates to order
    got = list(best_first(batch, 0.001, CENTER, RADIUS, mu=0.5, torsion=0.005))
    assert got == reference
    order, scores = rank(batch, 0.001, CENTER, RADIUS, mu=0.5, torsion=0.005)
    assert order == [i for i, _ in reference]
    assert [scores[i] for i in order] == [s for _, s in reference]


def test_the_first_few_cost_fewer_hulls(monkeypatch):
    batch = random_batch(300, 2)
    calls = []
    hull = evaluation.epsilon_and_facets
    monkeypatch.setattr(evaluation, "epsilon_and_facets", lambda w, k: calls.append(1) or hull(w, k))
    first = list(itertools.islice(best_first(batch, 0.001, CENTER, RADIUS, mu=0.5, torsion=0.005), 5))
    assert first == exhaustive(batch, 0.001)[:5]
    legal = int((batch.ok & (batch.penetration <= 0.001) & (batch.touch.sum(axis=1) >= 2)).sum())
    assert len(calls) < legal / 2


def test_upper_bounds_bound_every_epsilon():
    batch = random_batch(200, 3)
    use = np.concatenate([batch.touch, batch.palm_touch[:, None]], axis=1)
    wrenches = contact_wrenches(batch.contacts, batch.normals, CENTER, RADIUS)
    bounds = epsilon_upper_bounds(wrenches, np.repeat(use, wrenches.shape[1] // 4, axis=1), bound_directions())
    for i in range(len(use)):
        eps = epsilon_quality(batch.contacts[i][use[i]], batch.normals[i][use[i]], CENTER, RADIUS)
        assert eps <= max(bounds[i], 0.0) + 1e-12
    batched = contact_wrenches(batch.contacts[:3], batch.normals[:3], CENTER, RADIUS)
    for i in range(3):
        np.testing.assert_array_equal(batched[i], contact_wrenches(batch.contacts[i], batch.normals[i], CENTER, RADIUS))
