import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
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
    np.testing.assert_allclose(
        capsule_signed_distance(caps, jnp.asarray(p, jnp.float32)), brute_capsule_sd(p, a, b, 0.03), atol=2e-5
    )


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
    caps = Capsules(
        jnp.array([[0.0, 0, 0], [1.0, 0, 0]]), jnp.array([[0.0, 0, 0.2], [1.0, 0, 0.2]]), jnp.array([0.05, 0.02])
    )
    boxes = Boxes(jnp.eye(4)[None].at[0, 0, 3].set(0.5), jnp.array([[0.1, 0.1, 0.1]]))
    occ = Occluder.from_parts(caps, boxes)
    p = jnp.array([[0.0, 0, 0.1], [0.5, 0, 0], [1.0, 0, 0.5], [3.0, 3, 3]])
    union = np.minimum(capsule_signed_distance(caps, p), box_signed_distance(boxes, p))
    np.testing.assert_allclose(occ.signed_distance(p), union)
    assert float(occ.signed_distance(p)[0]) < 0 and float(occ.signed_distance(p)[1]) < 0
    T = jaxlie.SE3.from_rotation_and_translation(
        jaxlie.SO3.from_rpy_radians(0.3, -0.2, 1.0), jnp.array([0.2, 0.1, -0.3])
    )
    moved = transform_occluder(T, occ)
    np.testing.assert_allclose(moved.signed_distance(T @ p), occ.signed_distance(p), atol=1e-5)


def test_empty_occluder_is_far_and_jits():
    occ = Occluder.from_parts()
    d = jax.jit(lambda o, p: o.signed_distance(p))(occ, jnp.zeros((4, 5, 3)))
    assert d.shape == (4, 5) and np.all(np.asarray(d) > 1e5)


def test_ray_capsules_handle_spheres_and_short_capsules():
    """Zero-length capsules (the URDF's wrist spheres) and very short ones against the analytic reference:
    a degenerate axis must not turn every ray whose closest approach lies ahead into a hit."""
    import raycast_reference as ref

    from nbvjax.geometry import ray_capsules

    rng = np.random.default_rng(11)
    centre = np.array([0.1, -0.2, 0.6])
    caps = [
        (centre, centre.copy(), 0.045),  # a sphere
        (centre + [0.1, 0, 0], centre + [0.1, 0, 2e-6], 0.03),  # 2 um long: a sphere to float precision
        (centre - [0.1, 0, 0], centre - [0.1, 0, 0] + [0, 0.004, 0], 0.02),
    ]  # 4 mm long
    o = rng.normal(size=(600, 3)) * 0.05
    for a, b, r in caps:
        d = (a + b) / 2 + rng.normal(size=(600, 3)) * 1.5 * r - o  # aimed at the capsule: half hit, half pass by
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        expected = np.array([ref.ray_capsule(oi, di, a, b, r) for oi, di in zip(o, d)])
        got = np.asarray(
            ray_capsules(
                Capsules(jnp.asarray([a], jnp.float32), jnp.asarray([b], jnp.float32), jnp.asarray([r], jnp.float32)),
                jnp.asarray(o, jnp.float32),
                jnp.asarray(d, jnp.float32),
            )
        )
        hit = np.isfinite(expected)
        assert 30 < hit.sum() < 400, hit.sum()
        assert np.array_equal(np.isfinite(got), hit)
        np.testing.assert_allclose(got[hit], expected[hit], atol=1e-4)  # float32 near tangency


@pytest.mark.slow
def test_robot_occluder_rays_match_trimesh_ray_casting():
    """The WAM + BarrettHand occluder at a pose (capsules, wrist spheres and the palm box) against ray
    casting on its tessellated mesh with trimesh: the same rays are blocked, at the same distance."""
    from nbvjax.geometry import ray_occluder
    from nbvjax.geometry.manipulator import manipulator_occluder
    from nbvjax.kinematics import Robot
    from nbvjax.robots import wam_bhand_urdf_path, wam_default_configuration
    from nbvjax.sim.bodies import occluder_mesh

    robot = Robot.from_urdf(wam_bhand_urdf_path())
    q = jnp.asarray(wam_default_configuration(robot), jnp.float32)
    occ = manipulator_occluder(robot, q)
    mesh = occluder_mesh(occ, sections=256)
    assert mesh is not None  # the occluder has parts
    rng = np.random.default_rng(3)
    centre = np.asarray(mesh.bounding_box.centroid)
    o = centre + rng.normal(size=(800, 3)) * 0.05 + np.array([0.0, 0.0, 0.8])  # from above, as a camera
    d = centre + rng.normal(size=(800, 3)) * 0.12 - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = np.asarray(ray_occluder(occ, jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32)))
    loc, ray, _ = mesh.ray.intersects_location(o, d, multiple_hits=False)
    expected = np.full(len(o), np.inf)
    expected[ray] = np.linalg.norm(loc - o[ray], axis=1)
    both = np.isfinite(expected) & np.isfinite(got)
    assert 100 < both.sum() < 700, both.sum()
    # The mesh is inscribed in the primitives: rays can disagree only by grazing a silhouette.
    assert np.mean(np.isfinite(got) != np.isfinite(expected)) < 0.01
    assert np.percentile(np.abs(got[both] - expected[both]), 99) < 1e-3
