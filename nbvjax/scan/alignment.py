"""After a tracked scan: each grasp's surface aligned to the others', and the model fused again.

Tracking places every frame of a grasp through the same estimated pose of the object in the hand. After
a re-grasp that estimate is only as good as what the grasp's first frames see: a can's side fixes nothing
along its axis, and the error of the slip then stays in every frame of the grasp. On the realistic rig the
potted meat can's second grasp (seed 0) sat 4.6 mm from the first, its third 2.8 mm; the model carried
both surfaces, and F@2mm was 0.72 where the same frames at their true poses give 0.92 (session 28,
benchmarks/README.md).

A grasp's frames see the object from many sides, so together they fix the error they share where no single
frame could. :func:`align_grasps` fuses each grasp's frames into its own volume (the fragment, with the
standard band: ``thin_walls=False``), and aligns the observed surface of each grasp but the first to the
fragments of the others (``nbvjax.tracking.fragments.align_to_volume``): in a first round in the order
of the grasps, each to the grasps before it, then once more each to all the others. The first grasp holds
the scan's first frame, which fixes the model's frame, and is not moved. A grasp's motion is applied to
the poses of all its frames only where the alignment converged. The model and the registration volume
are then fused again from every kept frame at the corrected poses, in the order they were first fused.
No ground truth is read: this is the scan's own data, fused again.

Frames: object (the model's), OpenCV camera; metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from nbvjax.scan.kept_frames import KeptMove
from nbvjax.scan.model import integrate_padded
from nbvjax.sensor import DepthSensor
from nbvjax.sim.truth import rotation_angle_deg
from nbvjax.surface import extract_mesh
from nbvjax.tracking.fragments import FragmentAlignment, align_to_volume
from nbvjax.volume import Volume

__all__ = ["ALIGNMENT_POINTS", "ALIGNMENT_ROUNDS", "GraspAlignment", "align_grasps", "empty_like", "merged"]

ALIGNMENT_ROUNDS = 2  # the first in order (each grasp to those before it), then each to all the others
ALIGNMENT_POINTS = 32768  # the fragment's observed vertices aligned (a fixed count: one compiled shape)


@dataclass(frozen=True)
class GraspAlignment:
    """What :func:`align_grasps` did: per grasp, the ``motions`` (G, 4, 4) applied on the left of its frames'
    poses (the identity for the first grasp and where no round converged), and each round's alignments
    (``rounds[r][g]``, None for the first grasp or a grasp without frames); the ``moves`` at the corrected
    poses and the ``volume`` and ``registration_volume`` fused again from them (None where no grasp moved:
    the scan's own volumes stand)."""

    motions: np.ndarray
    rounds: list[list[FragmentAlignment | None]]
    moves: list[KeptMove]
    volume: Volume | None
    registration_volume: Volume | None

    def to_json(self) -> list[dict]:
        """Per grasp: its motion (translation mm at the object frame's origin, angle degrees) and each round's
        alignment (converged, residual mm, inliers, condition, the round's motion in mm and degrees)."""
        out = []
        for g, M in enumerate(self.motions):
            rounds = []
            for r in self.rounds:
                a = r[g]
                if a is not None:
                    rounds.append(
                        dict(
                            converged=bool(a.converged),
                            residual_mm=1e3 * a.residual,
                            inliers=int(a.inliers),
                            condition=float(a.condition),
                            translation_mm=1e3 * float(np.linalg.norm(a.T[:3, 3])),
                            rotation_deg=float(rotation_angle_deg(a.T[:3, :3])),
                        )
                    )
            out.append(
                dict(
                    grasp=g,
                    translation_mm=1e3 * float(np.linalg.norm(M[:3, 3])),
                    rotation_deg=float(rotation_angle_deg(M[:3, :3])),
                    motion=np.asarray(M).tolist(),
                    rounds=rounds,
                )
            )
        return out


def empty_like(volume: Volume) -> Volume:
    """An all-unknown volume on the grid of ``volume`` (same corner, shape, voxel size and truncation)."""
    return Volume(
        lower=volume.lower,
        sdf=jnp.zeros_like(volume.sdf),
        weight=jnp.zeros_like(volume.weight),
        empty=jnp.zeros_like(volume.empty),
        voxel_size=volume.voxel_size,
        truncation=volume.truncation,
    )


def merged(volumes: list[Volume]) -> Volume:
    """The volumes (one grid) as one: the weighted mean of their signed distances and the sum of their
    weights (what fusing all their frames into one volume gives, Curless-Levoy being a weighted mean), a
    voxel empty where one of them carved it and none measured it."""
    first = volumes[0]
    weight = jnp.sum(jnp.stack([v.weight for v in volumes]), axis=0)
    sdf = jnp.sum(jnp.stack([v.weight * v.sdf for v in volumes]), axis=0) / jnp.maximum(weight, 1e-30)
    empty = first.empty
    for v in volumes[1:]:
        empty = empty | v.empty
    return Volume(
        lower=first.lower,
        sdf=jnp.where(weight > 0, sdf, 0.0),
        weight=weight,
        empty=empty & (weight == 0),
        voxel_size=first.voxel_size,
        truncation=first.truncation,
    )


class _Fusion:
    """Fusing kept moves into empty volumes on one grid, with the scan's fusion settings."""

    def __init__(self, grid: Volume, sensor: DepthSensor, robot, links, table_z):
        self.grid, self.sensor, self.robot, self.links, self.table_z = grid, sensor, robot, tuple(links), table_z

    def __call__(self, moves: list[KeptMove], thin_walls: bool) -> Volume:
        volume = empty_like(self.grid)
        for m in moves:
            args = (m.depths, m.T_obj_cams, self.sensor, self.robot, m.joints, m.T_obj_worlds)
            volume = integrate_padded(volume, *args, thin_walls, self.links, self.table_z)
        return volume


def _surface_points(fragment: Volume, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``ALIGNMENT_POINTS`` observed (not hole-filled) vertices of the fragment's surface, padded or
    subsampled, and which are real."""
    mesh = extract_mesh(fragment)
    points = mesh.vertices[~mesh.hole_filled] if len(mesh.vertices) else np.zeros((0, 3))
    if len(points) > ALIGNMENT_POINTS:
        points = points[rng.choice(len(points), ALIGNMENT_POINTS, replace=False)]
    valid = np.zeros(ALIGNMENT_POINTS, bool)
    valid[: len(points)] = True
    padded = np.zeros((ALIGNMENT_POINTS, 3), np.float32)
    padded[: len(points)] = points
    return padded, valid


def align_grasps(
    grid: Volume,
    moves: list[KeptMove],
    sensor: DepthSensor,
    robot,
    links,
    table_z: float | None,
    thin_walls: bool,
    *,
    registration: bool = True,
    rounds: int = ALIGNMENT_ROUNDS,
    seed: int = 0,
) -> GraspAlignment:
    """Align each grasp's fused surface to the others' and fuse the model again (module docstring).

    ``grid``: the scan's final volume (its grid is kept); ``moves``: every move the scan fused, in order;
    ``links``, ``table_z``, ``thin_walls``: the scan's fusion settings (``nbvjax.scan.model.integrate_padded``);
    ``registration``: also fuse the registration volume (the standard band) again (the scan keeps one
    where it fuses with ``thin_walls``); ``seed``: the fragments'
    point subsampling."""
    fuse = _Fusion(grid, sensor, robot, links, table_z)
    n_grasps = 1 + max((m.grasp for m in moves), default=0)
    motions = np.broadcast_to(np.eye(4), (n_grasps, 4, 4)).copy()
    rng = np.random.default_rng(seed)

    def corrected(g: int | None = None) -> list[KeptMove]:
        return [m.moved(motions[m.grasp]) for m in moves if g is None or m.grasp == g]

    held = {m.grasp for m in moves}  # the grasps with frames
    fragments = [fuse(corrected(g), False) for g in range(n_grasps)]
    history: list[list[FragmentAlignment | None]] = []
    for r in range(rounds):
        done: list[FragmentAlignment | None] = [None] * n_grasps
        for g in range(1, n_grasps):
            others = [h for h in range(n_grasps) if (h < g if r == 0 else h != g)]
            if g not in held or not held.intersection(others):
                continue
            points, valid = _surface_points(fragments[g], rng)
            if not valid.any():
                continue
            result = align_to_volume(merged([fragments[h] for h in others]), points, valid=valid)
            done[g] = result
            if result.converged:
                motions[g] = result.T @ motions[g]
                fragments[g] = fuse(corrected(g), False)
        history.append(done)
    final = corrected()
    if np.array_equal(motions, np.broadcast_to(np.eye(4), motions.shape)):
        return GraspAlignment(motions, history, final, None, None)
    volume = fuse(final, thin_walls)
    registration_volume = fuse(final, False) if registration else None
    return GraspAlignment(motions, history, final, volume, registration_volume)
