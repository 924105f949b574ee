"""Spatial bins: fuse and vote a scene whose dense cloud does not fit in memory, one bin at a time.

Frames and units: everything is in the local frame of :func:`~damagemap.fusion.points.local_offset`
(scene frame minus the mean camera centre, scene units) except ``DenseCloud.points`` (scene frame).
A voxel is keyed by ``floor(p_local / voxel_m)`` (3 ints), as in the in-memory merge.

1. **Plan** (:func:`plan_bins`): a cheap pass back-projects every ``probe_stride``-th pixel of each
   depth map onto cells of ``voxel_m * f`` (``f = probe_stride // stride``); an occupied cell
   stands for ~``f^2`` voxels of the surface (the estimate of the cloud's size; 2 % over on the
   tiny pier). The cells are split recursively at the median of the longest axis (a k-d tree)
   until each bin holds at most ``max_points`` estimated voxels. Bins are half-open boxes of voxel
   keys whose outer faces are at +-inf: they partition space, so every voxel lies in exactly one
   bin (no margin is needed: a merge never crosses a bin face).
2. **Scatter, then merge and vote per bin** (:func:`fuse_binned`): each view is back-projected
   once (as in :func:`~damagemap.fusion.points_from_depth`) and its samples are appended to their
   bin's files on disk (39 bytes a sample); then per bin the samples are read back in order,
   merged, and the bin's points voted. Voxel sums are sequential in view order whatever the
   batching, and a point's vote depends only on that point, so the union of the bins is
   **bitwise** the in-memory cloud and vote (a test holds them equal). Each bin's points and
   votes go to ``.npy`` files (disk-backed; ~71 bytes a point).
3. **Neighbourhood** (:meth:`BinnedCloud.neighbourhood`): the points within ``radius`` of any point
   with ``prob >= low`` (the crack candidates), gathered from the bins and sorted by voxel key --
   the in-memory cloud's order restricted to them -- so the measure stage sees exactly the points
   it would read from the whole cloud, and its result is the in-memory one.

Memory: one bin (``max_points`` x :data:`damagemap.fusion.budget.BYTES_PER_POINT`) + one band of a view's
back-projection (``band_rows`` rows, :func:`~damagemap.fusion.points.iter_view_samples`) + the
views the caller caches; then the neighbourhood (gathered one bin and one field at a time);
cloud.ply is read back ``rows`` at a time (:meth:`BinnedCloud.iter_rows`). Not the scene.
:mod:`damagemap.fusion.budget` sizes all of these from a memory cap. Disk: 39 bytes a depth
sample while scattering, ~71 bytes a point after.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from damagemap.fusion.points import DenseCloud, local_offset
from damagemap.fusion.views import ViewSet
FIELDS = {"points": np.float64, "normals": np.float32, "colors": np.uint8, "support": np.int32,
          "keys": np.int32, "prob": np.float32, "views": np.int32, "weight": np.float32,
          "confidence": np.float32, "spread": np.float32}
SAMPLE_FILES = (("pts", np.float64, 3), ("nrm", np.float32, 3), ("col", np.uint8, 3))


@dataclass
class BinPlan:
    """``boxes`` list of (lo, hi) (3,) float voxel-key bounds, half-open, +-inf outside; ``tree``
    the k-d splits that made them (``("leaf", k)`` or ``(axis, cut, left, right)``: keys with
    ``key[axis] < cut`` go left); ``est_points`` estimated voxels of the whole cloud."""

    boxes: list[tuple[np.ndarray, np.ndarray]]
    tree: tuple
    est_points: int
    voxel_m: float

    def assign(self, keys: np.ndarray) -> np.ndarray:
        """(n,) int32 bin of each of (n, 3) voxel keys (the box that holds it)."""
        out = np.zeros(len(keys), np.int32)
        stack = [(self.tree, np.arange(len(keys)))]
        while stack:
            node, idx = stack.pop()
            if node[0] == "leaf":
                out[idx] = node[1]
                continue
            axis, cut, left, right = node
            go_left = keys[idx, axis] < cut
            stack.append((left, idx[go_left]))
            stack.append((right, idx[~go_left]))
        return out


def _split(keys: np.ndarray, lo: np.ndarray, hi: np.ndarray, f: int, per_cell: float, max_points: float,
           boxes: list) -> tuple:
    """k-d split of occupied cells ``keys`` inside the cell box [lo, hi); returns the subtree with
    its cuts in voxel keys (cell x ``f``) and appends the leaves' voxel-key boxes to ``boxes``."""
    span = keys.max(axis=0) - keys.min(axis=0) if len(keys) else np.zeros(3)
    axis = int(np.argmax(span))
    if len(keys) * per_cell <= max_points or len(keys) < 2 or span[axis] == 0:
        boxes.append((lo * f, hi * f))  # cell bounds -> voxel-key bounds (inf stays inf)
        return ("leaf", len(boxes) - 1)
    col = keys[:, axis]
    cut = int(np.median(col))
    cut = min(max(cut, int(col.min()) + 1), int(col.max()))
    left = col < cut
    hi_left, lo_right = hi.copy(), lo.copy()
    hi_left[axis] = lo_right[axis] = cut
    sub_left = _split(keys[left], lo, hi_left, f, per_cell, max_points, boxes)
    sub_right = _split(keys[~left], lo_right, hi, f, per_cell, max_points, boxes)
    return (axis, cut * f, sub_left, sub_right)


def plan_bins(views: ViewSet, *, voxel_m: float, stride: int = 1, max_points: float, probe_stride: int = 8,
              progress: Callable[[float], None] | None = None) -> BinPlan:
    """Bins of at most ``max_points`` estimated voxels each (see the module docstring, step 1)."""
    from damagemap.fusion.voting import single_blas_thread

    f = max(1, probe_stride // max(stride, 1))
    cell = voxel_m * f
    offset = local_offset(views)
    occupied: list[np.ndarray] = []
    with single_blas_thread():
        for i, cam in enumerate(views.cameras):
            pose = cam.world_from_camera.copy()
            pose[:3, 3] -= offset
            pts, _ = cam.with_pose(pose).depth_to_points(views.depths[i], stride=stride * f)
            occupied.append(np.unique(np.floor(pts / cell).astype(np.int64), axis=0))
            if len(occupied) > 16:
                occupied = [np.unique(np.concatenate(occupied), axis=0)]
            if progress is not None:
                progress((i + 1) / len(views))
    keys = np.unique(np.concatenate(occupied), axis=0) if occupied else np.zeros((0, 3), np.int64)
    per_cell = float(f * f)
    boxes: list = []
    tree = _split(keys, np.full(3, -np.inf), np.full(3, np.inf), f, per_cell, float(max_points), boxes)
    return BinPlan(boxes=boxes, tree=tree, est_points=int(len(keys) * per_cell), voxel_m=float(voxel_m))


@dataclass
class BinnedCloud:
    """A cloud and its vote held on disk, bin by bin (see the module docstring). ``sizes[k]``
    points in bin ``k``; ``spacing_m`` the voxel edge; ``large`` whether any |coordinate| > 1e5."""

    folder: Path
    sizes: list[int]
    spacing_m: float
    offset: np.ndarray
    large: bool = False
    timings_s: dict = field(default_factory=dict)

    @property
    def n_points(self) -> int:
        return int(sum(self.sizes))

    def load(self, k: int, name: str) -> np.ndarray:
        """One field of bin ``k``, read into memory (a memmap's pages would count in the RSS)."""
        return np.load(self.folder / f"bin{k:05d}_{name}.npy")

    def load_rows(self, k: int, name: str, start: int, stop: int) -> np.ndarray:
        """Rows ``start:stop`` of one field of bin ``k``, read from its file (not the whole field)."""
        fmt = np.lib.format
        with open(self.folder / f"bin{k:05d}_{name}.npy", "rb") as fh:
            major, _ = fmt.read_magic(fh)
            shape, _, dtype = (fmt.read_array_header_1_0 if major == 1 else fmt.read_array_header_2_0)(fh)
            width = int(np.prod(shape[1:], dtype=np.int64))
            start, stop = max(0, int(start)), min(int(shape[0]), int(stop))
            fh.seek(start * width * dtype.itemsize, 1)
            count = max(stop - start, 0) * width
            return np.fromfile(fh, dtype=dtype, count=count).reshape((max(stop - start, 0),) + tuple(shape[1:]))

    def iter_bins(self) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        for k in range(len(self.sizes)):
            yield k, {name: self.load(k, name) for name in FIELDS}

    def iter_rows(self, names, rows: int) -> Iterator[tuple[int, int, dict[str, np.ndarray]]]:
        """``(bin, first row, {name: rows})`` over every bin, ``rows`` rows of the fields ``names`` at a time."""
        rows = max(1, int(rows))
        for k, size in enumerate(self.sizes):
            for start in range(0, size, rows):
                yield k, start, {name: self.load_rows(k, name, start, start + rows) for name in names}

    def neighbourhood(self, *, low: float, radius: float, chunk: int = 1 << 18):
        """``(cloud, votes, bin_of, index_in_bin)`` of the points within ``radius`` of a point with
        ``prob >= low``, in voxel-key order (the in-memory cloud's order restricted to them);
        ``bin_of`` / ``index_in_bin`` (int32) say where each point is stored. Read one bin and one
        field at a time (memory: the result, one bin's field, the candidates' KD-tree)."""
        from scipy.spatial import cKDTree

        from damagemap.fusion.voting import VoteResult

        cand = [self.load(k, "points")[self.load(k, "prob") >= low] for k in range(len(self.sizes))]
        cand = np.concatenate(cand) if cand else np.zeros((0, 3))
        sels = [np.zeros(0, np.int32) for _ in self.sizes]
        if len(cand):
            tree = cKDTree(cand)
            for k in range(len(self.sizes)):
                pts = self.load(k, "points")
                sel = []
                for start in range(0, len(pts), chunk):
                    d, _ = tree.query(pts[start:start + chunk], distance_upper_bound=radius * (1.0 + 1e-9))
                    sel.append(start + np.flatnonzero(d <= radius))
                sels[k] = np.concatenate(sel).astype(np.int32) if sel else sels[k]
            del tree, pts
        del cand

        def gathered(name: str) -> np.ndarray:
            parts = [self.load(k, name)[sel] for k, sel in enumerate(sels)]
            if parts:
                return np.concatenate(parts)
            return np.zeros((0,) + ((3,) if name in ("points", "normals", "colors", "keys") else ()), FIELDS[name])

        keys = gathered("keys")
        order = np.lexsort((keys[:, 0], keys[:, 1], keys[:, 2])) if len(keys) else np.zeros(0, np.int64)
        del keys
        cols = {name: gathered(name)[order] for name in FIELDS if name not in ("keys",)}
        bin_of = np.concatenate([np.full(len(sel), k, np.int32) for k, sel in enumerate(sels)] or
                                [np.zeros(0, np.int32)])[order]
        index_in_bin = np.concatenate(sels or [np.zeros(0, np.int32)])[order]
        cloud = DenseCloud(points=cols["points"], normals=cols["normals"], colors=cols["colors"],
                           spacing_m=self.spacing_m, support=cols["support"])
        votes = VoteResult(prob=cols["prob"], views=cols["views"], weight=cols["weight"],
                           confidence=cols["confidence"], spread=cols["spread"])
        return cloud, votes, bin_of, index_in_bin

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)



def _scatter(views: ViewSet, plan: BinPlan, folder: Path, *, stride: int, min_cos: float, band_rows: int | None = None,
             progress=None) -> None:
    """Back-project each view once, ``band_rows`` rows at a time, and append its samples to their
    bins' files, in view order (and row-major pixel order inside a view, whatever the bands)."""
    from damagemap.fusion.points import iter_view_samples
    from damagemap.fusion.voting import single_blas_thread

    offset = local_offset(views)
    with single_blas_thread():
        for i in range(len(views)):
            for pts, nrm, col in iter_view_samples(views, i, offset, stride, min_cos, band_rows=band_rows):
                bins = plan.assign(np.floor(pts / plan.voxel_m))
                order = np.argsort(bins, kind="stable")  # pixel order kept inside each bin
                bounds = np.searchsorted(bins[order], np.arange(len(plan.boxes) + 1))
                for k in np.flatnonzero(np.diff(bounds)):
                    sel = order[bounds[k]:bounds[k + 1]]
                    for (name, dtype, _), values in zip(SAMPLE_FILES, (pts, nrm, col)):
                        with open(folder / f"samples{k:05d}.{name}", "ab") as fh:
                            fh.write(np.ascontiguousarray(values[sel], dtype=dtype).tobytes())
            if progress is not None:
                progress((i + 1) / len(views))


def _merge_bin(folder: Path, k: int, voxel_m: float, offset: np.ndarray, batch: int):
    """The bin's cloud and voxel keys from its sample files (read ``batch`` samples at a time)."""
    from damagemap.fusion.points import _VoxelGrid, cloud_of

    grid = _VoxelGrid(voxel_m, batch=batch)
    files = [folder / f"samples{k:05d}.{name}" for name, _, _ in SAMPLE_FILES]
    if files[0].exists():  # plain reads, not memmaps: mapped pages would count in the process's RSS
        n = files[0].stat().st_size // (8 * 3)
        with open(files[0], "rb") as f0, open(files[1], "rb") as f1, open(files[2], "rb") as f2:
            for start in range(0, n, batch):
                k = min(batch, n - start)
                grid.add(*(np.fromfile(fh, dtype=dtype, count=k * width).reshape(k, width)
                           for fh, (_, dtype, width) in zip((f0, f1, f2), SAMPLE_FILES)))
        for f in files:
            f.unlink()
    return cloud_of(grid, offset), grid.keys


def fuse_binned(views: ViewSet, plan: BinPlan, *, stride: int = 1, min_cos: float = 0.1, vote_options: dict | None = None,
                work_dir: str | Path | None = None, batch: int = 500_000, band_rows: int | None = None,
                progress: Callable[[str, float], None] | None = None) -> BinnedCloud:
    """Dense points and votes of every bin of ``plan`` (step 2 of the module docstring), written
    to a new folder under ``work_dir`` (a temporary folder when None; :meth:`BinnedCloud.remove`
    deletes it). ``vote_options`` are :func:`~damagemap.fusion.vote`'s keywords; ``batch`` the
    merge's batch (rows; the result does not depend on it); ``band_rows`` the depth-map rows
    back-projected at once (None: whole views; nor does it); ``progress(stage, fraction)`` with
    stages "dense points" and "voting"."""
    import time

    from damagemap.fusion.voting import vote

    folder = Path(tempfile.mkdtemp(prefix="damagemap-bins-", dir=work_dir))
    offset = local_offset(views)
    out = BinnedCloud(folder=folder, sizes=[], spacing_m=plan.voxel_m, offset=offset)
    timings = {"dense points": 0.0, "voting": 0.0}
    n_bins = len(plan.boxes)
    try:
        t0 = time.perf_counter()
        _scatter(views, plan, folder, stride=stride, min_cos=min_cos, band_rows=band_rows,
                 progress=None if progress is None else (lambda f: progress("dense points", 0.5 * f)))
        timings["dense points"] += time.perf_counter() - t0
        for k in range(n_bins):
            t0 = time.perf_counter()
            cloud, keys = _merge_bin(folder, k, plan.voxel_m, offset, int(batch))
            t1 = time.perf_counter()
            votes = vote(cloud.points, cloud.normals, views, **(vote_options or {}))
            timings["dense points"] += t1 - t0
            timings["voting"] += time.perf_counter() - t1
            arrays = {"points": cloud.points, "normals": cloud.normals, "colors": cloud.colors,
                      "support": cloud.support, "keys": keys, "prob": votes.prob, "views": votes.views,
                      "weight": votes.weight, "confidence": votes.confidence, "spread": votes.spread}
            for name, dtype in FIELDS.items():
                np.save(folder / f"bin{k:05d}_{name}.npy", np.asarray(arrays[name], dtype=dtype))
            out.sizes.append(len(cloud.points))
            if len(cloud.points) and float(np.abs(cloud.points).max()) > 1e5:
                out.large = True
            del cloud, keys, votes, arrays
            if progress is not None:
                progress("dense points", 0.5 + 0.5 * (k + 1) / n_bins)
                progress("voting", (k + 1) / n_bins)
    except BaseException:
        out.remove()
        raise
    out.timings_s = {k: round(v, 3) for k, v in timings.items()}
    return out
