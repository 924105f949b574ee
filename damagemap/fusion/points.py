"""Dense point cloud from per-view depth maps.

:func:`points_from_depth` back-projects every view's z-depth map with
:meth:`Camera.depth_to_points`, estimates a normal per pixel from the depth map's local geometry
(cross product of the steps to the neighbouring back-projected pixels, using on each axis the
shorter of the forward and backward steps so a depth edge does not bend the normal), orients it
towards its camera, then merges all views on a voxel grid of edge ``voxel_m``: one point per
occupied voxel, position/normal/colour averaged (normals renormalised), ``support`` = number of
depth samples merged into it.

All arithmetic is done relative to the mean camera centre (geo-referenced ~6e6 m frames keep
sub-millimetre precision) and the offset is added back: ``DenseCloud.points`` is float64 in the
scene frame.

The voxel merge is numpy (``np.unique`` on integer voxel keys + ``np.bincount``, in batches of
views so memory stays O(voxels + one batch)), not Open3D's
``t.geometry.PointCloud.voxel_down_sample``: Open3D only offers a mean reduction, so it cannot
report how many samples each voxel merged (``support``). Both use the same grid
(``floor(p / voxel_m)``); a test holds the merged positions equal to Open3D's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from damagemap.errors import InputError
from damagemap.fusion.views import ViewSet
from damagemap.fusion.voting import single_blas_thread

NO_COLOR = 128  # grey for clouds made without images


@dataclass
class DenseCloud:
    """``points`` (N, 3) float64 scene frame; ``normals`` (N, 3) float32 unit, facing the cameras;
    ``colors`` (N, 3) uint8 RGB; ``spacing_m`` voxel edge in scene units (metres in a metric
    scene); ``support`` (N,) int32 depth samples merged into each point."""

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    spacing_m: float
    support: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.points)
        for key, shape in (("points", (n, 3)), ("normals", (n, 3)), ("colors", (n, 3)), ("support", (n,))):
            if np.shape(getattr(self, key)) != shape:
                raise ValueError(f"DenseCloud.{key} must be {shape}, got {np.shape(getattr(self, key))}")

    def __len__(self) -> int:
        return len(self.points)


def _pick_step(forward: np.ndarray, backward: np.ndarray) -> np.ndarray:
    """Per pixel the shorter finite one of two (h, w, 3) steps (NaN where neither is finite)."""
    lf = np.linalg.norm(forward, axis=-1)
    lb = np.linalg.norm(backward, axis=-1)
    lf = np.where(np.isfinite(lf), lf, np.inf)
    lb = np.where(np.isfinite(lb), lb, np.inf)
    step = np.where((lf <= lb)[..., None], forward, backward)
    step[~np.isfinite(np.minimum(lf, lb))] = np.nan
    return step


def grid_normals(grid: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Unit normals (h, w, 3) of an (h, w, 3) grid of back-projected points (NaN = no depth),
    oriented towards the camera centre ``center`` (3,); NaN where no normal can be formed."""
    nan = np.full_like(grid[:, :1], np.nan)
    right = np.concatenate([grid[:, 1:] - grid[:, :-1], nan], axis=1)
    left = np.concatenate([nan, grid[:, 1:] - grid[:, :-1]], axis=1)
    nan_row = np.full_like(grid[:1], np.nan)
    down = np.concatenate([grid[1:] - grid[:-1], nan_row], axis=0)
    up = np.concatenate([nan_row, grid[1:] - grid[:-1]], axis=0)
    normal = np.cross(_pick_step(right, left), _pick_step(down, up))
    length = np.linalg.norm(normal, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = normal / length
    normal[~(length[..., 0] > 0)] = np.nan
    facing = np.einsum("hwc,hwc->hw", normal, center - grid)
    return np.where((facing < 0)[..., None], -normal, normal)


def _banded_normals(grid: np.ndarray, rows: np.ndarray, cols: np.ndarray, center: np.ndarray,
                    band: int = 64) -> np.ndarray:
    """``grid_normals(grid, center)[rows, cols]`` computed ``band`` rows at a time (plus one halo row
    each side: a normal reads only its row's and the adjacent rows' points), so the temporaries are
    O(band x width) instead of ~10 full-image (h, w, 3) float64 arrays; bitwise the same values.
    ``rows`` must be ascending (row-major pixel order)."""
    h = grid.shape[0]
    out = np.empty((len(rows), 3))
    bounds = np.searchsorted(rows, np.arange(0, h + band, band))
    for k, r0 in enumerate(range(0, h, band)):
        a, b = bounds[k], bounds[k + 1]
        if a == b:
            continue
        top = max(r0 - 1, 0)
        sub = grid_normals(grid[top:min(r0 + band + 1, h)], center)
        out[a:b] = sub[rows[a:b] - top, cols[a:b]]
    return out


#: peak bytes of temporaries per back-projected pixel of a band (depth_to_points, the band's grid,
#: its normals, the samples): a band of ``band_rows`` rows and its 2 halo rows costs at most
#: ``(band_rows + 2) x width x`` this (960-px-wide bands measured at 370 B up to 64 rows, less
#: above: the normals are taken 64 rows at a time; tracemalloc, tests/test_scale_memory.py)
BAND_BYTES_PER_PIXEL = 400


def iter_view_samples(views: ViewSet, i: int, offset: np.ndarray, stride: int, min_cos: float, *,
                      band_rows: int | None = None):
    """Yield ``(points, normals, colours)`` of view ``i`` -- back-projected points (m, 3) float64 in
    the local frame, unit normals (m, 3) float32 and colours (m, 3) uint8, without the samples seen
    at a grazing angle -- one band of
    ``band_rows`` strided rows at a time (None: the whole image in one band). Each band is
    back-projected with one halo row on each side for its normals, so the bands' concatenation is
    bitwise the whole image's samples, in the same (row-major) order, in memory O(band x width)."""
    cam = views.cameras[i]
    pose = cam.world_from_camera.copy()
    pose[:3, 3] -= offset
    cam = cam.with_pose(pose)
    depth = views.depths[i]
    image = views.colors[i] if views.colors is not None else None
    h, w = -(-cam.height // stride), -(-cam.width // stride)
    band = h if band_rows is None else max(1, int(band_rows))
    for a in range(0, h, band):
        b = min(a + band, h)
        top, bottom = max(a - 1, 0), min(b + 1, h)  # strided rows, with the halo rows
        pts, pix = cam.depth_to_points(depth, stride=stride, rows=(top * stride, min(bottom * stride, cam.height)))
        rows, cols = pix[:, 0] // stride - top, pix[:, 1] // stride
        grid = np.full((bottom - top, w, 3), np.nan)
        grid[rows, cols] = pts
        if top < a or bottom > b:  # drop the halo rows' samples (their normals belong to the next band)
            keep = (rows >= a - top) & (rows < b - top)
            pts, pix, rows, cols = pts[keep], pix[keep], rows[keep], cols[keep]
        normals = _banded_normals(grid, rows, cols, cam.center)
        del grid
        to_cam = cam.center - pts
        cos = np.einsum("ij,ij->i", normals, to_cam) / np.linalg.norm(to_cam, axis=1)
        del to_cam
        ok = np.all(np.isfinite(normals), axis=1) & (cos >= min_cos)  # NaN cos fails
        if image is not None:
            colors = image[pix[ok, 0], pix[ok, 1]]
        else:
            colors = np.full((int(ok.sum()), 3), NO_COLOR, np.uint8)
        yield pts[ok], normals[ok].astype(np.float32), colors


def _reduce(keys: np.ndarray, pos: np.ndarray, attrs: np.ndarray, counts: np.ndarray):
    """Sum the rows that share a voxel key: ``keys`` (M, 3) int32, ``pos`` (M, 6) float64 position
    + normal sums, ``attrs`` (M, 3) float32 colour sums, ``counts`` (M,) int32. Returns the same
    four arrays with one row per voxel, keys ascending (lexicographic z, y, x).

    ``np.bincount`` adds each voxel's rows in input order, and the running set's row comes first,
    so a voxel's sums are the sequential sums of its samples in view order whatever the batching:
    positions and normals are summed in float64 and colours (integers < 2^24) are exact in float32.
    A cloud fused in spatial bins (:mod:`damagemap.fusion.bins`) is thus bitwise the in-memory one."""
    if len(keys) == 0:
        return keys, pos, attrs, counts
    lo = keys.min(axis=0).astype(np.int64)
    dims = keys.max(axis=0).astype(np.int64) - lo + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) < 2.0**62:
        k = keys - lo  # int64
        linear = k[:, 0] + dims[0] * (k[:, 1] + dims[1] * k[:, 2])
        del k
        _, first, inverse = np.unique(linear, return_index=True, return_inverse=True)
        del linear
    else:  # extents beyond 2^62 voxels: slower row-wise unique
        _, first, inverse = np.unique(keys[:, ::-1], axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    k = len(first)

    def summed(values: np.ndarray, dtype) -> np.ndarray:
        out = np.empty((k, values.shape[1]), dtype)
        for c in range(values.shape[1]):
            out[:, c] = np.bincount(inverse, weights=values[:, c], minlength=k)
        return out

    return (keys[first], summed(pos, np.float64), summed(attrs, np.float32),
            np.bincount(inverse, weights=counts, minlength=k).astype(np.int32))


class _VoxelGrid:
    """Running per-voxel sums of position and normal (float64) and colour (float32), 76 bytes per
    row. Samples are merged into the running set when they reach ``batch`` rows or half the
    running set (amortised O(M log M) work), so memory stays O(occupied voxels + one batch)."""

    def __init__(self, voxel_m: float, batch: int = 500_000):
        if not voxel_m > 0:
            raise ValueError(f"voxel_m must be > 0, got {voxel_m}")
        self.voxel_m, self.batch = voxel_m, batch
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.pending = 0
        self.merged: tuple[np.ndarray, ...] = (np.zeros((0, 3), np.int32), np.zeros((0, 6)),
                                               np.zeros((0, 3), np.float32), np.zeros(0, np.int32))
        self.keys = np.zeros((0, 3), np.int32)  # voxel keys of the rows means() returned

    def add(self, points: np.ndarray, normals: np.ndarray, colors: np.ndarray) -> None:
        keys = np.floor(points / self.voxel_m)
        if keys.size and np.abs(keys).max() >= 2**31:
            raise ValueError(f"points span more than 2^31 voxels of {self.voxel_m} (choose a larger voxel_m)")
        pos = np.concatenate([points, normals], axis=1, dtype=np.float64)
        self.parts.append((keys.astype(np.int32), pos, np.asarray(colors, np.float32),
                           np.ones(len(points), np.int32)))
        self.pending += len(points)
        if self.pending >= max(self.batch, len(self.merged[0]) // 2):
            self._flush()

    def _flush(self) -> None:
        parts = [self.merged] + self.parts
        self.parts, self.merged = [], ()
        columns = [np.concatenate([p[k] for p in parts]) for k in range(4)]
        del parts  # keep only the concatenated copy alive while reducing
        self.merged = _reduce(*columns)
        self.pending = 0

    def means(self):
        """Mean positions (K, 3), unit mean normals (K, 3), mean colours (K, 3), counts (K,);
        voxels whose normals cancel (|mean| <= 1e-3) are dropped."""
        self._flush()
        keys, pos, attrs, counts = self.merged
        self.merged = ()
        n = np.maximum(counts, 1)[:, None]
        normals = pos[:, 3:] / n
        length = np.linalg.norm(normals, axis=1)
        ok = length > 1e-3
        self.keys = keys[ok]
        return pos[ok, :3] / n[ok], normals[ok] / length[ok, None], attrs[ok] / n[ok], counts[ok]


def voxel_merge(points: np.ndarray, normals: np.ndarray, colors: np.ndarray, voxel_m: float):
    """Merge (M, 3) points on the grid ``floor(p / voxel_m)``: returns mean positions (K, 3),
    renormalised mean normals (K, 3; voxels whose normals cancel are dropped), mean colours
    (K, 3) and counts (K,). Output order: voxel keys ascending (z, then y, then x)."""
    grid = _VoxelGrid(voxel_m)
    grid.add(np.asarray(points, np.float64), np.asarray(normals), np.asarray(colors))
    return grid.means()


def points_from_depth(views: ViewSet, *, voxel_m: float | None = None, stride: int = 1, min_cos: float = 0.1,
                      progress: Callable[[float], None] | None = None, band_rows: int | None = None) -> DenseCloud:
    """Fuse every view's depth map into one :class:`DenseCloud` (see the module docstring).

    ``voxel_m`` defaults to the views' median ground sampling distance times ``stride`` (points
    at least as dense as the sampled pixels on the surface, so thin cracks do not alias);
    ``stride`` back-projects every ``stride``-th pixel in each direction. Depth samples whose
    normal makes ``cos < min_cos`` with the direction to their camera are dropped: grazing depth
    is unreliable, and "flying pixels" between a foreground and a background surface (rendered
    depth blends them) get such normals. ``progress(fraction_done)`` is called after each view.
    ``band_rows`` back-projects that many (strided) rows of a view at a time (memory O(band x
    width) instead of O(image); the same cloud, bitwise; None = whole images).
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if voxel_m is None:
        voxel_m = default_voxel(views, stride)
    if not (voxel_m > 0 and np.isfinite(voxel_m)):
        raise ValueError(f"voxel_m must be a positive number, got {voxel_m}")
    offset = local_offset(views)
    grid = _VoxelGrid(float(voxel_m))
    with single_blas_thread():
        for i in range(len(views)):
            for samples in iter_view_samples(views, i, offset, stride, min_cos, band_rows=band_rows):
                grid.add(*samples)
            if progress is not None:
                progress((i + 1) / len(views))
    return cloud_of(grid, offset)


def cloud_of(grid: _VoxelGrid, offset: np.ndarray) -> DenseCloud:
    """The merged :class:`DenseCloud` of a voxel grid whose samples are relative to ``offset``
    (its voxel keys stay in ``grid.keys``)."""
    pos, nrm, col, counts = grid.means()
    return DenseCloud(points=pos + offset, normals=nrm.astype(np.float32),
                      colors=np.clip(np.round(col), 0, 255).astype(np.uint8), spacing_m=float(grid.voxel_m),
                      support=counts.astype(np.int32))


def default_voxel(views: ViewSet, stride: int) -> float:
    """The default voxel edge: median ground sampling distance x ``stride`` (InputError without depth)."""
    voxel_m = views.median_gsd() * stride
    if not np.isfinite(voxel_m):
        raise InputError(f"no depth map of the {len(views)} view(s) holds any surface (all 0 or non-finite)")
    return float(voxel_m)


def local_offset(views: ViewSet) -> np.ndarray:
    """(3,) the mean camera centre: all fusion arithmetic is relative to it."""
    return np.mean([c.center for c in views.cameras], axis=0) if len(views) else np.zeros(3)
