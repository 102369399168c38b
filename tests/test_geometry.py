import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import trimesh

from nbvjax.geometry import Boxes, Capsules, Occluder, box_signed_distance, capsule_signed_distance, transform_occluder


def brute_capsule_sd(p, a, b, r):
    """Distance to a densely sampled segment, minus the radius (independent of the closed form)."""
    t = np.linspace(0, 1, 20001)[:, None]
    seg = a + t * (b - a)
    return np.min(np.linalg.norm(seg[None] - p[:, None], axis=-1), axis=1) - r


def test_capsule_matches_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.1
    caps = Capsules(jnp.asarray([a], jnp.float32), jnp.asarray([b], jnp.float32), jnp.array([0.03]))
    p = rng.normal(size=(200, 3)) * 0.15
    np.testing.assert_allclose(capsule_signed_distance(caps, jnp.asarray(p, jnp.float32)), brute_capsule_sd(p, a, b, 0.03), atol=2e-5)


def test_box_matches_trimesh_signed_distance():
    rng = np.random.default_rng(1)
    T = trimesh.transformations.random_rotation_matrix(rng.random(3))
    T[:3, 3] = [0.1, -0.05, 0.02]
    half = np.array([0.05, 0.1, 0.03])
    boxes = Boxes(jnp.asarray(T[None], jnp.float32), jnp.asarray(half[None], jnp.float32))
    mesh = trimesh.creation.box(extents=2 * half, transform=T)
    p = rng.normal(size=(300, 3)) * 0.12 + T[:3, 3]
    ours = np.asarray(box_signed_distance(boxes, jnp.asarray(p, jnp.float32)))
    ref = -trimesh.proximity.signed_distance(mesh, p)  # trimesh: positive inside
    np.testing.assert_allclose(ours, ref, atol=1e-5)


def test_occluder_is_the_union_and_transforms_rigidly():
    caps = Capsules(jnp.array([[0.0, 0, 0], [1.0, 0, 0]]), jnp.array([[0.0, 0, 0.2], [1.0, 0, 0.2]]), jnp.array([0.05, 0.02]))
    boxes = Boxes(jnp.eye(4)[None].at[0, 0, 3].set(0.5), jnp.array([[0.1, 0.1, 0.1]]))
    occ = Occluder.from_parts(caps, boxes)
    p = jnp.array([[0.0, 0, 0.1], [0.5, 0, 0], [1.0, 0, 0.5], [3.0, 3, 3]])
    union = np.minimum(capsule_signed_distance(caps, p), box_signed_distance(boxes, p))
    np.testing.assert_allclose(occ.signed_distance(p), union)
    assert float(occ.signed_distance(p)[0]) < 0 and float(occ.signed_distance(p)[1]) < 0
    T = jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_rpy_radians(0.3, -0.2, 1.0), jnp.array([0.2, 0.1, -0.3]))
    moved = transform_occluder(T, occ)
    np.testing.assert_allclose(moved.signed_distance(T @ p), occ.signed_distance(p), atol=1e-5)


def test_empty_occluder_is_far_and_jits():
    occ = Occluder.from_parts()
    d = jax.jit(lambda o, p: o.signed_distance(p))(occ, jnp.zeros((4, 5, 3)))
    assert d.shape == (4, 5) and np.all(np.asarray(d) > 1e5)
