"""Cloud sampling measures and normals for meshing: the first stage of :func:`damagemap.export.mesh.make_mesh`.

Contract: ``points`` (N, 3) float, scene frame and scene units; spacings are in the same units
(one value per point, or the cloud's median); :func:`poisson_depth` returns the screened Poisson
octree depth whose finest cell is about one spacing (clamped to [MIN_DEPTH, MAX_DEFAULT_DEPTH]);
:func:`estimate_normals` returns (N, 3) float32 unit normals oriented outwards (open3d, imported
inside). Re-exported by :mod:`damagemap.export.mesh`.
"""

from __future__ import annotations

import math

import numpy as np

MIN_DEPTH = 5
MAX_DEFAULT_DEPTH = 9  # a pier on 8 m of ground: ~100 s of Poisson on 2 busy cores (docs/benchmarks/mesh.md)


def local_spacing(points: np.ndarray, *, k: int = 6) -> np.ndarray:
    """(N,) sampling spacing around each point: ``r_k sqrt(pi / k)``, ``r_k`` its k-th neighbour distance.

    The local density is ``k / (pi r_k^2)`` points per unit area and the spacing is
    ``1 / sqrt(density)``. On a square grid of pitch h this is ~h (the nearest-neighbour distance
    is also h there), while on randomly placed points the nearest-neighbour distance is only about
    half the pitch and would under-state it.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    if len(points) <= k:
        return np.full(len(points), np.inf)
    dist, _ = cKDTree(points).query(points, k=k + 1)
    return dist[:, k] * math.sqrt(math.pi / k)


def cloud_spacing(points: np.ndarray, *, k: int = 6) -> float:
    """Sampling spacing of a surface cloud (scene units): the median of :func:`local_spacing`."""
    s = local_spacing(points, k=k)
    s = s[np.isfinite(s) & (s > 0)]
    return float(np.median(s)) if len(s) else float("inf")


def poisson_depth(points: np.ndarray, spacing: float, *, cell_in_spacings: float = 1.0) -> int:
    """Octree depth whose finest cell (Poisson's box is 1.1 x the largest extent) ~ the spacing.

    Clamped to [MIN_DEPTH, MAX_DEFAULT_DEPTH]: a pier on 8 m of ground at 2 mm spacing would ask
    for depth 12, and Poisson's time grows 2-4x per level (measured: depth 9 -> 10, 2.2x). Cracks
    keep their outline anyway: faces around crack points are refined to the cloud spacing.
    """
    extent = float(np.ptp(points, axis=0).max()) * 1.1
    depth = math.ceil(math.log2(extent / (cell_in_spacings * spacing)))
    return int(np.clip(depth, MIN_DEPTH, MAX_DEFAULT_DEPTH))


def estimate_normals(points: np.ndarray, *, spacing: float, k: int = 20) -> np.ndarray:
    """Unit normals from local planes (open3d), oriented consistently and outwards-ish.

    Orientation: consistent tangent-plane propagation, then the whole set is flipped if most normals
    point towards the centroid (right for a closed structure seen from outside).
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4.0 * spacing, max_nn=k))
    pcd.orient_normals_consistent_tangent_plane(k)
    normals = np.asarray(pcd.normals)
    outward = np.einsum("ij,ij->i", normals, points - points.mean(axis=0))
    if np.mean(outward > 0) < 0.5:
        normals = -normals
    return normals.astype(np.float32)
