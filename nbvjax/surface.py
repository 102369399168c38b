"""Confidence meshes: the zero level set of the combined field with per-vertex variance (Sec. III-B).

The surface is extracted from ``Volume.combined_field`` (D/mu where observed, +1 empty, -1 unknown), so
the boundary between empty and unknown space closes holes. Each voxel carries a variance: 1/W where
observed (capped at the hole-fill variance) and the hole-fill variance sigma_hole^2 (5 cm by default,
as in the paper) elsewhere. A vertex gets the inverse of the trilinearly interpolated precision 1/sigma^2
(``interpolated_variance``): Curless and Levoy interpolate the weights, and it keeps the hole-fill variance
from leaking into observed surface next to a hole (interpolating sigma^2 itself, 1 % of a hole corner adds
0.01 x 25 cm^2, some 13 times a head-on measurement's sigma^2 at 0.7 m). Vertices in the object
frame, metres; variance in m^2; entropy of the Gaussian, 0.5 ln(2 pi e sigma^2), in nats.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import trimesh
import trimesh.exchange.ply
from jaxtyping import Array, Float

from nbvjax._checks import require
from nbvjax.volume import Volume

__all__ = [
    "CONFIDENT_SIGMA",
    "EMPTY_MESH_MESSAGE",
    "HOLE_SIGMA",
    "ConfidenceMesh",
    "empty_mesh",
    "extract_mesh",
    "interpolated_variance",
    "is_hole_filled",
    "voxel_variance",
]

HOLE_SIGMA = 0.05  # metres: the paper's standard deviation of hole-filled surface
CONFIDENT_SIGMA = 0.0005  # metres: shown fully grey
GREY = np.array([170, 170, 170], np.uint8)
RED = np.array([220, 30, 30], np.uint8)


def is_hole_filled(variance, hole_variance: float = HOLE_SIGMA**2):
    """Where a variance (m^2; NumPy or JAX array) is the hole-fill value, i.e. surface never observed
    (within float32 rounding of ``hole_variance``)."""
    return variance >= (1.0 - 1e-4) * hole_variance


@dataclass(frozen=True)
class ConfidenceMesh:
    """A triangle mesh whose vertices carry the variance of the surface estimate.

    vertices (V, 3) and normals (V, 3, outward: towards empty space) in the object frame (m); faces
    (F, 3) int indices, counter-clockwise seen from outside; variance (V,) in m^2.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    variance: np.ndarray
    hole_sigma: float = HOLE_SIGMA

    @property
    def entropy(self) -> np.ndarray:
        """Per-vertex entropy 0.5 ln(2 pi e sigma^2) (nats)."""
        return 0.5 * np.log(2.0 * np.pi * np.e * np.maximum(self.variance, 1e-30))

    @property
    def hole_filled(self) -> np.ndarray:
        """Vertices on the empty/unknown boundary, never observed: variance = hole_sigma^2."""
        return is_hole_filled(self.variance, self.hole_sigma**2)

    @property
    def area(self) -> float:
        """Surface area (m^2), hole-filled parts included."""
        if len(self.faces) == 0:
            return 0.0
        a, b, c = (np.asarray(self.vertices, np.float64)[self.faces[:, i]] for i in range(3))
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())

    @property
    def is_empty(self) -> bool:
        """True when the mesh has no vertices (see ``EMPTY_MESH_MESSAGE``)."""
        return len(self.vertices) == 0

    def transformed(self, T_new_old) -> ConfidenceMesh:
        """The mesh moved by the rigid transform ``T_new_old`` (4, 4): vertices and normals expressed in the
        new frame (same dtypes), faces and variances unchanged."""
        T = np.asarray(T_new_old, np.float64)
        require(T.shape == (4, 4) and np.all(np.isfinite(T)), f"T_new_old must be a finite 4x4, got {T.shape}")
        v = np.asarray(self.vertices, np.float64) @ T[:3, :3].T + T[:3, 3]
        n = np.asarray(self.normals, np.float64) @ T[:3, :3].T
        return dataclasses.replace(self, vertices=v.astype(self.vertices.dtype), normals=n.astype(self.normals.dtype))

    def confidence(self, confident_sigma: float = CONFIDENT_SIGMA) -> np.ndarray:
        """0 for hole-filled, 1 for sigma <= confident_sigma, log-linear in sigma between."""
        s = np.log(np.sqrt(np.maximum(self.variance, 1e-30)) / confident_sigma) / np.log(
            self.hole_sigma / confident_sigma
        )
        return 1.0 - np.clip(s, 0.0, 1.0)

    def colors(self, confident_sigma: float = CONFIDENT_SIGMA) -> np.ndarray:
        """(V, 3) uint8 RGB in the paper's scheme: grey confident, red hole-filled, shades between."""
        c = self.confidence(confident_sigma)[:, None]
        return np.round(c * GREY + (1.0 - c) * RED).astype(np.uint8)

    def to_trimesh(self, confident_sigma: float = CONFIDENT_SIGMA) -> trimesh.Trimesh:
        """A trimesh coloured by confidence, with ``variance`` as a vertex attribute."""
        rgba = np.concatenate([self.colors(confident_sigma), np.full((len(self.vertices), 1), 255, np.uint8)], axis=1)
        mesh = trimesh.Trimesh(
            vertices=self.vertices,
            faces=self.faces,
            vertex_normals=self.normals,
            vertex_colors=rgba,
            process=False,
        )
        mesh.vertex_attributes["variance"] = self.variance.astype(np.float32)
        return mesh

    def save_ply(self, path: str | Path) -> None:
        """Binary PLY with per-vertex position, normal, colour and ``variance`` (float, m^2).

        An empty mesh (no vertices: nothing was observed) is saved as a valid PLY with zero vertices and
        zero faces and the same properties, and :meth:`load_ply` reads it back as an empty mesh.
        """
        if self.is_empty:
            Path(path).write_bytes(_EMPTY_PLY_HEADER.encode("ascii"))
            return
        data = trimesh.exchange.ply.export_ply(self.to_trimesh(), encoding="binary", include_attributes=True)
        Path(path).write_bytes(data)

    @classmethod
    def load_ply(cls, path: str | Path, hole_sigma: float = HOLE_SIGMA) -> ConfidenceMesh:
        """Read a mesh written by :meth:`save_ply` (or any PLY with a per-vertex ``variance`` property)."""
        path = Path(path)
        require(path.is_file(), f"path {str(path)!r} is not a file")
        mesh = trimesh.load(path, process=False, force="mesh")
        if not isinstance(mesh, trimesh.Trimesh):
            raise ValueError(f"{str(path)!r} does not hold a triangle mesh")
        if len(mesh.vertices) == 0:
            require(
                b"property float variance" in _ply_header(path),
                f"{str(path)!r} has no per-vertex 'variance' property",
            )
            return empty_mesh(hole_sigma)
        raw = mesh.metadata.get("_ply_raw", {}).get("vertex", {}).get("data")
        names = raw.dtype.names if raw is not None and raw.dtype.names else ()
        require(raw is not None and "variance" in names, f"{str(path)!r} has no per-vertex 'variance' property")
        assert raw is not None
        return cls(
            vertices=np.asarray(mesh.vertices, np.float32),
            faces=np.asarray(mesh.faces, np.int64),
            normals=np.asarray(mesh.vertex_normals, np.float32),
            variance=np.asarray(raw["variance"], np.float32).reshape(-1),
            hole_sigma=hole_sigma,
        )


EMPTY_MESH_MESSAGE = (
    "the confidence mesh is empty: the volume holds no surface (no valid depth measurement has reached it "
    "yet, or every voxel is empty or unknown alike)"
)
"""What every consumer (metrics, viewer, report) says about a mesh with no vertices."""

# trimesh cannot export a mesh with no vertices; this is the header it writes for ours, with zero elements.
_EMPTY_PLY_HEADER = (
    "ply\nformat binary_little_endian 1.0\nelement vertex 0\n"
    + "".join(f"property float {n}\n" for n in ("x", "y", "z", "nx", "ny", "nz"))
    + "".join(f"property uchar {n}\n" for n in ("red", "green", "blue", "alpha"))
    + "property float variance\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
)


def _ply_header(path: Path) -> bytes:
    """The header of a PLY file (up to and including ``end_header``)."""
    with path.open("rb") as f:
        head = f.read(1 << 16)
    return head[: head.find(b"end_header") + len(b"end_header")]


def voxel_variance(volume: Volume, hole_sigma: float = HOLE_SIGMA) -> Float[Array, "nx ny nz"]:
    """Per-voxel variance (m^2): 1/W where observed, capped at hole_sigma^2, and hole_sigma^2 elsewhere.

    A voxel behind the surface (D < 0) takes the largest weight among itself and its observed face
    neighbours in front of it (D >= 0). The band behind a measurement is narrow (with ``thin_walls``
    1.5 sigma, as little as one voxel: ``nbvjax._fusion``), so part of a surface's measurements never
    reach the voxel just behind it, while every one reaches the voxel in front; without this the variance
    interpolated at the zero crossing overstated sigma^2 / N by up to 2x wherever the noise approaches a
    voxel. With the default band (at least 2 voxels) it changes little."""
    cap = hole_sigma**2
    observed = volume.observed
    weight = jnp.where(observed, volume.weight, 0.0)
    front = jnp.where(volume.sdf >= 0, weight, 0.0)
    best = weight
    for axis in range(3):
        n = front.shape[axis]
        padded = jnp.pad(front, [(1, 1) if a == axis else (0, 0) for a in range(3)])
        for start in (0, 2):
            best = jnp.maximum(best, jax.lax.slice_in_dim(padded, start, start + n, axis=axis))
    weight = jnp.where(volume.sdf < 0, best, weight)
    return jnp.where(observed, jnp.minimum(1.0 / jnp.where(observed, weight, 1.0), cap), cap)


def interpolated_variance(variance_grid: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Variance (m^2) at ``points`` (3, N) in voxel-index coordinates of ``variance_grid``: the inverse of
    the trilinearly interpolated precision. Observed surface next to hole-fill voxels keeps (about) the
    variance of its observed corners, scaled by the fraction of the cell they weigh; a point whose corners
    are all hole-fill gets the hole-fill variance. ``nbvjax.raycast`` interpolates its hits' variance so."""
    from scipy.ndimage import map_coordinates

    return 1.0 / map_coordinates(1.0 / variance_grid, points, order=1, mode="nearest")


def extract_mesh(volume: Volume, fill_holes: bool = True, hole_sigma: float = HOLE_SIGMA) -> ConfidenceMesh:
    """Extract the confidence mesh of ``volume`` (object frame, metres).

    With ``fill_holes`` (the paper's surface) the level set includes the empty/unknown boundary, and
    space outside the volume counts as empty (the volume is chosen to contain the object), so unknown
    regions that reach the volume's faces are capped there too and the mesh is closed — the same
    surface ``nbvjax.raycast`` marches. Without ``fill_holes`` only cells whose eight corners are all
    observed are meshed (a plain TSDF mesh, as Open3D makes). A volume with nothing observed or carved
    (no information at all), or with everything empty, gives an empty mesh.
    """
    from skimage.measure import marching_cubes

    require(isinstance(volume, Volume), f"volume must be a Volume, got {type(volume).__name__}")
    require(np.isfinite(hole_sigma) and hole_sigma > 0, f"hole_sigma must be positive, got {hole_sigma}")
    observed = np.array(volume.observed)
    if min(volume.shape) < 2 or not (observed.any() or np.asarray(volume.empty).any()):
        return empty_mesh(hole_sigma)
    field_ = np.array(volume.combined_field(), np.float32)  # writable copy: skimage needs one
    variance_grid = np.asarray(voxel_variance(volume, hole_sigma))
    mask = None
    if fill_holes:
        field_ = np.pad(field_, 1, constant_values=1.0)
        variance_grid = np.pad(variance_grid, 1, constant_values=hole_sigma**2)
        offset = 1.0
    else:
        offset = 0.0
        # skimage tests a cube's lowest corner only: require all eight corners observed.
        mask = observed.copy()
        for axis in range(3):
            mask[tuple(slice(0, -1) if a == axis else slice(None) for a in range(3))] &= mask[
                tuple(slice(1, None) if a == axis else slice(None) for a in range(3))
            ]
        if not mask.any():
            return empty_mesh(hole_sigma)
    if field_.min() > 0 or field_.max() < 0:
        return empty_mesh(hole_sigma)
    verts, faces, normals, _ = marching_cubes(field_, level=0.0, mask=mask, allow_degenerate=False)
    if len(faces) == 0:
        return empty_mesh(hole_sigma)
    variance = interpolated_variance(variance_grid, verts.T)
    # skimage returns normals along -gradient; our field grows outwards (its faces already wind outwards).
    normals = -normals
    vertices = np.asarray(volume.lower, np.float64) + (verts - offset + 0.5) * volume.voxel_size
    return ConfidenceMesh(
        vertices=vertices.astype(np.float32),
        faces=faces.astype(np.int64),
        normals=normals.astype(np.float32),
        variance=variance.astype(np.float32),
        hole_sigma=hole_sigma,
    )


def empty_mesh(hole_sigma: float = HOLE_SIGMA) -> ConfidenceMesh:
    """A mesh with no vertices and no faces (see ``EMPTY_MESH_MESSAGE``)."""
    return ConfidenceMesh(
        vertices=np.zeros((0, 3), np.float32),
        faces=np.zeros((0, 3), np.int64),
        normals=np.zeros((0, 3), np.float32),
        variance=np.zeros((0,), np.float32),
        hole_sigma=hole_sigma,
    )
