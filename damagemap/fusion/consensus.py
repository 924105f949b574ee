"""Consensus depth: the views' depth maps made to agree before they are fused and voted.

Why: when each view's depth is off in its own way, points back-projected from one view land at
the wrong pixels of the others and voting scatters a crack. Depth maps ray-cast from one fused
surface agree between views by construction, and averaging V surfaces shrinks each view's own
error. Measured (docs/benchmarks/consensus.md): with 1.5 % per-view errors on the true depth of an
unseen pier, extract goes from 12 false cracks / 20.5 % length error to 0 / 1.1 %; on a trained
field's depth, whose error is mostly shared by the views, it helps less (length error 75.5 -> 48.7 %
and 42.0 -> 15.7 % on two fields); ``ExtractParams.consensus="auto"`` uses it for a field's depth only.

- :func:`consensus_depths`: TSDF of all views, meshed and ray-cast into every view;
- :func:`filter_consistent`: multi-view consistency filter (keeps a pixel that other views confirm);
- :func:`apply_consensus`: what ``extract`` calls, ``method`` none | filter | tsdf | filter+tsdf.

Contract of :func:`consensus_depths`:

- inputs: ``depths`` V arrays (H_i, W_i) z-depth (along the optical axis) in scene units, NaN, 0 or
  non-finite = no surface; ``cameras`` V :class:`~damagemap.cameras.Camera` (OpenGL camera-to-world,
  pixel-corner origin), pinhole only (the TSDF integration projects without distortion);
- ``voxel_m``: TSDF voxel edge (scene units); None = 2 x the median ground sampling distance;
  ``trunc_m``: truncation distance (scene units); None = ``trunc_rel`` x the median depth, at least
  3 voxels: it must exceed the per-view depth error, or the views' surfaces do not overlap;
- ``min_views``: voxels seen (as surface or free space) by fewer views are not meshed, so one
  view's floater does not become surface unless other views cannot see through it;
- ``max_front_m`` (None = ``trunc_m``): a view's ray skips fused surface lying more than this in
  front of the view's own depth -- the view saw through it. Without it, a shell that several
  views agree on (a field's "background" where the truth is sky) occludes the pier in a camera
  standing next to it (measured: docs/benchmarks/consensus.md); ``inf`` turns it off;
- output: :class:`Consensus` with ``depths`` V float32 arrays of the same shapes, z-depth in scene
  units, NaN where the pixel's ray misses the fused surface and, unless ``fill=True``, where the
  input had no depth; and ``mesh_vertices``/``mesh_triangles`` of the fused surface (scene frame,
  float64 / int32).

Frames and precision: everything is recentred on the mean camera centre before it reaches Open3D
(float32), so geo-referenced coordinates keep millimetres. Open3D puts pixel centres at integer
coordinates, :mod:`damagemap.cameras` at +0.5: integration passes ``cx - 0.5, cy - 0.5``; the ray
cast uses :meth:`Camera.rays` itself, so the output is in this package's pixel convention.

Method: Open3D's tensor ``VoxelBlockGrid`` (tsdf + weight). The blocks of all views are allocated
first, then each view is integrated over the allocated blocks in its frustum, so a view carves free
space through blocks that later views allocated (with the legacy one-pass volume, views integrated
early could not remove a floater allocated later). The surface is marching cubes of the TSDF
(voxels with weight >= ``min_views``), ray-cast with ``o3d.t.geometry.RaycastingScene``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from damagemap.cameras import Camera
from damagemap.errors import InputError

BLOCK = 8  # voxels per block edge


@dataclass
class Consensus:
    """Ray-cast z-depth per view (list of (H, W) float32, NaN = no surface) and the fused mesh
    (vertices (K, 3) float64 scene frame, triangles (T, 3) int32)."""

    depths: list[np.ndarray]
    mesh_vertices: np.ndarray
    mesh_triangles: np.ndarray
    voxel_m: float
    trunc_m: float


def _valid(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=np.float32)
    return np.where(np.isfinite(z) & (z > 0), z, 0.0).astype(np.float32)


def _median_depth_and_gsd(depths, cameras) -> tuple[float, float]:
    meds, gsds = [], []
    for z, cam in zip(depths, cameras):
        finite = z[z > 0]
        if finite.size:
            m = float(np.median(finite))
            meds.append(m)
            gsds.append(float(cam.ground_sampling_distance(m)))
    if not meds:
        return float("nan"), float("nan")
    return float(np.median(meds)), float(np.median(gsds))


def _intrinsic(cam: Camera):
    import open3d.core as o3c

    k = np.array([[cam.fx, 0.0, cam.cx - 0.5], [0.0, cam.fy, cam.cy - 0.5], [0.0, 0.0, 1.0]])
    return o3c.Tensor(k, o3c.float64)


def _extrinsic(cam: Camera, offset: np.ndarray):
    """World(recentred)-to-camera, OpenCV axes, as Open3D wants."""
    import open3d.core as o3c

    m = cam.cv_camera_from_world.copy()
    m[:3, 3] += m[:3, :3] @ offset  # x_cam = R (x_local + offset) + t
    return o3c.Tensor(m, o3c.float64)


def _frustum_blocks(keys: np.ndarray, cam: Camera, offset: np.ndarray, block_m: float, depth_max: float) -> np.ndarray:
    """Indices of the block keys (M, 3) whose centre, widened by the block's half diagonal,
    projects into ``cam`` in front of it and nearer than ``depth_max``."""
    centres = (keys.astype(np.float64) + 0.5) * block_m + offset
    uv, z = cam.project(centres)
    r = 0.87 * block_m  # half the block diagonal
    margin = cam.fx * r / np.maximum(z, 1e-9)
    ok = (z > -r) & (z < depth_max + r)
    ok &= (uv[:, 0] > -margin) & (uv[:, 0] < cam.width + margin)
    ok &= (uv[:, 1] > -margin) & (uv[:, 1] < cam.height + margin)
    ok |= (z > -r) & (z < r)  # the camera sits in or next to the block: keep it
    return np.nonzero(ok)[0]


def fuse_tsdf(depths: Sequence[np.ndarray], cameras: Sequence[Camera], *, voxel_m: float, trunc_m: float,
              offset: np.ndarray, min_views: int = 2, progress: Callable[[float], None] | None = None):
    """TSDF of all views -> (vertices (K, 3) float64 in the recentred frame, triangles (T, 3) int32)."""
    import open3d as o3d
    import open3d.core as o3c

    depth_max = max(float(z.max()) for z in depths) * 1.05 + trunc_m
    mult = trunc_m / voxel_m
    block_m = voxel_m * BLOCK
    grid = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight"), attr_dtypes=(o3c.float32, o3c.float32),
                                         attr_channels=((1,), (1,)), voxel_size=voxel_m, block_resolution=BLOCK,
                                         block_count=1000)
    images = [o3d.t.geometry.Image(o3c.Tensor(z)) for z in depths]
    keys = []
    for cam, img, z in zip(cameras, images, depths):  # pass 1: every block any view's truncation band touches
        if not (z > 0).any():  # Open3D aborts on a view that touches no block
            continue
        coords = grid.compute_unique_block_coordinates(img, _intrinsic(cam), _extrinsic(cam, offset), 1.0, depth_max, mult)
        keys.append(coords.numpy().reshape(-1, 3))
    allkeys = np.unique(np.concatenate(keys), axis=0) if keys else np.zeros((0, 3), np.int32)
    if len(allkeys) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    # a hash map sized for all blocks (growing it mid-way re-hashes)
    grid = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight"), attr_dtypes=(o3c.float32, o3c.float32),
                                         attr_channels=((1,), (1,)), voxel_size=voxel_m, block_resolution=BLOCK,
                                         block_count=int(len(allkeys) * 1.2) + 16)
    for i, (cam, img, z) in enumerate(zip(cameras, images, depths)):  # pass 2: integrate over the blocks it sees
        sel = _frustum_blocks(allkeys, cam, offset, block_m, depth_max)
        if len(sel) and (z > 0).any():
            coords = o3c.Tensor(np.ascontiguousarray(allkeys[sel]).astype(np.int32))
            grid.integrate(coords, img, _intrinsic(cam), _extrinsic(cam, offset), 1.0, depth_max, mult)
        if progress is not None:
            progress(0.8 * (i + 1) / len(cameras))
    mesh = grid.extract_triangle_mesh(weight_threshold=float(min_views) - 0.5)
    if "positions" not in mesh.vertex or mesh.vertex.positions.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    return (mesh.vertex.positions.numpy().astype(np.float64),
            mesh.triangle.indices.numpy().astype(np.int32))


def raycast_depths(vertices: np.ndarray, triangles: np.ndarray, cameras: Sequence[Camera], *,
                   offset: np.ndarray | None = None, near: Sequence[np.ndarray] | None = None) -> list[np.ndarray]:
    """z-depth (H, W) float32 per camera of a triangle mesh (vertices in the scene frame minus
    ``offset``); NaN where a pixel-centre ray misses it.

    ``near``, when given, is one (H, W) z-depth map per camera (NaN = none): a pixel's depth is
    then the nearest hit at or beyond that z-depth (hits in front of it are skipped), so a camera
    looks through surfaces it says are not there."""
    import open3d as o3d
    import open3d.core as o3c

    offset = np.zeros(3) if offset is None else np.asarray(offset, np.float64)
    out = []
    if len(triangles) == 0:
        return [np.full((c.height, c.width), np.nan, np.float32) for c in cameras]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(np.ascontiguousarray(vertices, np.float32)),
                        o3c.Tensor(np.ascontiguousarray(triangles, np.uint32)))
    for k, cam in enumerate(cameras):
        origins, dirs = cam.rays(cam.pixel_centers().reshape(-1, 2), unit=True)
        cos = dirs @ cam.optical_axis
        rays = o3c.Tensor(np.concatenate([origins - offset, dirs], axis=1).astype(np.float32))
        if near is None:
            t = scene.cast_rays(rays)["t_hit"].numpy().astype(np.float64)
        else:
            lo = np.nan_to_num(np.asarray(near[k], np.float64).reshape(-1), nan=0.0) / cos
            hits = scene.list_intersections(rays)
            ids, th = hits["ray_ids"].numpy().astype(np.int64), hits["t_hit"].numpy().astype(np.float64)
            keep = th >= lo[ids]
            t = np.full(len(cos), np.inf)
            np.minimum.at(t, ids[keep], th[keep])
        z = t * cos
        out.append(np.where(np.isfinite(z) & (z > 0), z, np.nan).reshape(cam.height, cam.width).astype(np.float32))
    return out


def consensus_depths(depths: Sequence[np.ndarray], cameras: Sequence[Camera], *, voxel_m: float | None = None,
                     trunc_m: float | None = None, trunc_rel: float = 0.04, min_views: int = 2, fill: bool = False,
                     max_front_m: float | None = None,
                     progress: Callable[[float], None] | None = None) -> Consensus:
    """Fuse the views' z-depth maps into one surface and ray-cast it into every view (module docstring)."""
    if len(depths) != len(cameras):
        raise ValueError(f"{len(depths)} depth maps for {len(cameras)} cameras")
    for i, (z, cam) in enumerate(zip(depths, cameras)):
        if np.shape(z) != (cam.height, cam.width):
            raise ValueError(f"depth map {i} is {np.shape(z)}, camera is {(cam.height, cam.width)}")
        if cam.has_distortion:
            raise InputError(f"consensus depth needs pinhole cameras; view {i} has lens distortion "
                             "(undistort the images first)")
    if min_views < 1:
        raise ValueError(f"min_views must be >= 1, got {min_views}")
    valid = [_valid(z) for z in depths]
    med, gsd = _median_depth_and_gsd(valid, cameras)
    empty = [np.full((c.height, c.width), np.nan, np.float32) for c in cameras]
    if not np.isfinite(med):  # no view holds any surface
        return Consensus(empty, np.zeros((0, 3)), np.zeros((0, 3), np.int32), float("nan"), float("nan"))
    voxel_m = float(voxel_m) if voxel_m is not None else 2.0 * gsd
    trunc_m = float(trunc_m) if trunc_m is not None else max(trunc_rel * med, 3.0 * voxel_m)
    if not (voxel_m > 0 and np.isfinite(voxel_m) and trunc_m > 0 and np.isfinite(trunc_m)):
        raise ValueError(f"voxel_m and trunc_m must be positive, got {voxel_m}, {trunc_m}")
    offset = np.mean([c.center for c in cameras], axis=0)
    verts, tris = fuse_tsdf(valid, cameras, voxel_m=voxel_m, trunc_m=trunc_m, offset=offset, min_views=min_views,
                            progress=progress)
    # a view skips fused surface more than max_front_m in front of its own depth: it saw through it
    max_front_m = trunc_m if max_front_m is None else float(max_front_m)
    near = None if not np.isfinite(max_front_m) else [np.where(v > 0, v - max_front_m, np.nan) for v in valid]
    out = raycast_depths(verts, tris, cameras, offset=offset, near=near)
    if not fill:
        out = [np.where(v > 0, z, np.nan).astype(np.float32) for z, v in zip(out, valid)]
    if progress is not None:
        progress(1.0)
    return Consensus(out, verts + offset, tris, voxel_m, trunc_m)


def nearest_views(cameras: Sequence[Camera], k: int) -> list[np.ndarray]:
    """For each camera the ``k`` others whose optical axes are closest in angle (ties by distance)."""
    axes = np.array([c.optical_axis for c in cameras])
    centres = np.array([c.center for c in cameras])
    out = []
    for i in range(len(cameras)):
        score = -(axes @ axes[i]) + 1e-3 * np.linalg.norm(centres - centres[i], axis=1)
        score[i] = np.inf
        out.append(np.argsort(score)[: min(k, len(cameras) - 1)])
    return out


def surface_at(points: np.ndarray, cam: Camera, depth: np.ndarray, *, pixels: bool = False):
    """``(z, z_cam)`` of (N, 3) world ``points`` in one view: their z-depth in it, and its depth map at
    the pixel each lands on (float32; 0 where a point is behind it, off its image, or lands on no
    depth); with ``pixels``, also ``(rows, cols)`` of those pixels (clipped into the image)."""
    uv, z = cam.project(points)
    c, r = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
    inside = (z > 0) & (c >= 0) & (r >= 0) & (c < cam.width) & (r < cam.height)
    zj = np.zeros(len(points), np.float32)
    zj[inside] = depth[r[inside], c[inside]]
    zj = np.where(np.isfinite(zj) & (zj > 0), zj, np.float32(0.0))
    if not pixels:
        return z, zj
    return z, zj, (np.clip(r, 0, cam.height - 1), np.clip(c, 0, cam.width - 1))


def filter_consistent(depths: Sequence[np.ndarray], cameras: Sequence[Camera], *, tol_rel: float = 0.01,
                      min_agree: int = 2, neighbours: int = 12) -> list[np.ndarray]:
    """Multi-view depth-consistency filter: each view's pixel keeps its z-depth only when at least
    ``min_agree`` of its ``neighbours`` views put a surface within ``tol_rel`` x z of its
    back-projected point, and more views agree than see through it (their surface lies more than
    the tolerance *behind* the point: free space there). Views that see the point behind their own
    surface (occluded) or outside their image do not count. Same shapes; NaN = dropped / no surface.
    """
    if len(depths) != len(cameras):
        raise ValueError(f"{len(depths)} depth maps for {len(cameras)} cameras")
    valid = [_valid(z) for z in depths]
    near = nearest_views(cameras, neighbours)
    out = []
    for i, cam in enumerate(cameras):
        pts, pix = cam.depth_to_points(valid[i])
        agree = np.zeros(len(pts), np.int32)
        seen_through = np.zeros(len(pts), np.int32)
        for j in near[i]:
            z, zj = surface_at(pts, cameras[j], valid[j])
            has = zj > 0
            tol = tol_rel * z
            agree += has & (np.abs(zj - z) <= tol)
            seen_through += has & (zj - z > tol)
        keep = (agree >= min_agree) & (agree > seen_through)
        zi = np.full((cam.height, cam.width), np.nan, np.float32)
        zi[pix[keep, 0], pix[keep, 1]] = valid[i][pix[keep, 0], pix[keep, 1]]
        out.append(zi)
    return out


METHODS = ("none", "filter", "tsdf", "filter+tsdf")


def resolve_method(method: str, *, from_field: bool) -> str:
    """``"auto"`` -> ``"none"``; any other name is checked. The TSDF (``"tsdf"``) was better for a
    field's depth until measurement swept its planes to where the views' masks agree
    (measure/sweep.py); with the sweep, the field's own maps measure lengths better than their TSDF
    (pier 20: 5.3 % against 49 %, docs/benchmarks/consensus.md, section 6). ``from_field`` is kept
    so that the rule can depend on the depth source again."""
    if method == "auto":
        return "none"
    if method not in METHODS:
        raise InputError(f"consensus method must be one of auto, {', '.join(METHODS)}, got {method!r}")
    return method


def apply_consensus(depths: Sequence[np.ndarray], cameras: Sequence[Camera], *, method: str,
                    voxel_m: float | None = None, trunc_rel: float = 0.04, tol_rel: float = 0.01,
                    progress: Callable[[float], None] | None = None) -> list[np.ndarray]:
    """What ``extract`` calls: ``method`` "none" (the maps unchanged), "filter"
    (:func:`filter_consistent`), "tsdf" (:func:`consensus_depths`) or "filter+tsdf" (the filtered
    maps fused). Same shapes and units as the input."""
    method = resolve_method(method, from_field=False)
    out = [np.asarray(z, np.float32) for z in depths]
    if "filter" in method:
        out = filter_consistent(out, cameras, tol_rel=tol_rel)
    if "tsdf" in method:
        out = consensus_depths(out, cameras, voxel_m=voxel_m, trunc_rel=trunc_rel, progress=progress).depths
    if progress is not None:
        progress(1.0)
    return out
