"""The surface grid of one crack instance: cells over its patch, snapped onto the cloud.

Input: the instance's points (N, 3), the cloud around them (a :class:`~damagemap.fusion.DenseCloud`
and its cKDTree; scene frame, metres in a metric scene), a cell size and margin (scene units).
Output: a :class:`Grid` of (H, W) cells over the (u, v) frame of the instance's
:class:`~damagemap.measure.surface.Patch` (rows along v, columns along u), holding the valid cells'
flat indices, their 3-D points and the normals they are voted with.

A cell is valid when the cloud shows the surface there: a cloud point within 2 spacings of it, or
(for a patch the plane sweep moved, :mod:`damagemap.measure.sweep`) at its place on the patch as
fitted, or within 2 spacings of its normal line up to ``FOOTPRINT_DEPTH_SPACINGS`` spacings in
front or behind; cells in gaps narrower than ``2 x fill_gap`` between valid cells are kept too
(:func:`~damagemap.measure.surface.fill_gaps`). Each valid cell is snapped along its normal onto
the cloud (mean offset of its 4 nearest cloud points, at most 2 spacings), and voted with its
facet's normal, or with the cloud's where that turns far from it (:func:`surface_normals`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from damagemap.measure.near import near_indices
from damagemap.measure.surface import MIN_CRACK_EXTENT_SPACINGS, Patch, cells_near, fill_gaps, fit_patch


#: largest surface grid (cells of the bounding box) built for one crack
MAX_CELLS = 4_000_000


@dataclass
class Grid:
    """Surface grid of one instance: (H, W) cells, ``uv0`` the (u, v) of cell [0, 0] (metres)."""

    patch: Patch
    cell: float
    uv0: np.ndarray
    shape: tuple[int, int]
    flat: np.ndarray  # (M,) flat indices of the valid cells
    points: np.ndarray  # (M, 3) their surface points
    normals: np.ndarray  # (M, 3) unit: the normals the cells are voted with (surface_normals)
    off_cloud: np.ndarray | None = None  # (M,) bool: cells the sweep moved > 2 spacings off the fitted patch

    def cells_to_uv(self, rc: np.ndarray) -> np.ndarray:
        """(K, 2) continuous (row, col) -> (K, 2) (u, v); rows run along v, columns along u."""
        return self.uv0 + np.asarray(rc, dtype=np.float64)[:, ::-1] * self.cell

    def uv_to_cells(self, uv: np.ndarray) -> np.ndarray:
        return ((np.asarray(uv) - self.uv0) / self.cell)[:, ::-1]

    def image(self, values: np.ndarray) -> np.ndarray:
        img = np.zeros(self.shape[0] * self.shape[1])
        img[self.flat] = values
        return img.reshape(self.shape)


UNCOVERED = object()  # a surface grid that reaches beyond the candidates' neighbourhood


def surface_grid(inst_pts, cloud_tree, cloud, *, cell, margin, spacing, cover=None, refine=None,
                 fill_gap=None, surface_normal_deg: float = 180.0) -> Grid | None:
    """The :class:`Grid` of the instance ``inst_pts`` (see the module docstring): cells within
    ``margin`` of it, ``cell`` apart (coarsened, with a warning, past ``MAX_CELLS``), on its patch
    fitted to the cloud within ``margin`` and moved by ``refine(patch)`` (the sweep) if given.
    ``cover`` = (tree, radius): :data:`UNCOVERED` when a cell lies farther than ``radius`` from
    that tree's points (it would read cloud outside the loaded neighbourhood).
    ``surface_normal_deg``: see :func:`surface_normals` (180: every cell takes its facet's normal)."""
    idx = near_indices(cloud_tree, cloud.points, inst_pts, margin)
    patch = fitted = fit_patch(cloud.points[idx], cloud.normals[idx], crack_points=inst_pts,
                               min_crack_extent=MIN_CRACK_EXTENT_SPACINGS * spacing)
    if refine is not None:  # e.g. the plane sweep: the patch moved to where the views agree
        patch = refine(patch)
    asked = cell
    lo, cell, shape, flat, uv = cells_near(patch.to_2d(inst_pts), cell=cell, reach=margin, max_cells=MAX_CELLS)
    if cell > asked:
        warnings.warn(f"crack grid coarsened to {cell * 1e3:.2f} mm cells (crack grid {shape[1]} x {shape[0]})", stacklevel=3)
    pts, nrm = patch.to_3d(uv)
    on_fit = fitted.to_3d(uv)[0] if fitted is not patch else pts[:0]
    if cover is not None and len(pts):  # every cell must read only points of the neighbourhood
        reach, _ = cover[0].query(np.concatenate([pts, on_fit]), distance_upper_bound=cover[1])
        if not np.all(np.isfinite(reach)):
            return UNCOVERED
    dist, nn = cloud_tree.query(pts, k=4, distance_upper_bound=3.0 * spacing)
    ok = np.isfinite(dist[:, 0]) & (dist[:, 0] <= 2.0 * spacing)
    off_cloud = None
    if len(on_fit):  # the cloud says where the surface is (its footprint), the sweep at which depth
        ok |= np.isfinite(cloud_tree.query(on_fit, distance_upper_bound=2.0 * spacing)[0])
        ok |= cloud_along_normal(cloud_tree, pts, nrm, ~ok, spacing=spacing)
        off_cloud = np.abs(np.einsum("mj,mj->m", pts - on_fit, nrm)) > 2.0 * spacing
    if fill_gap is not None:  # cells between kept cells stay: a rounded edge or a depth hole cuts no crack
        ok = fill_gaps(flat, ok, shape, radius_cells=fill_gap / cell)
    flat, pts, nrm, nn, dist = flat[ok], pts[ok], nrm[ok], nn[ok], dist[ok]
    pts = pts + np.clip(cloud_offset(cloud.points, pts, nrm, nn, np.isfinite(dist)), -2 * spacing, 2 * spacing)[:, None] * nrm
    if surface_normal_deg < 180.0:
        nrm = surface_normals(cloud_tree, cloud.normals, pts, nrm, spacing=spacing, turn_deg=surface_normal_deg)
    return Grid(patch, cell, lo, shape, flat, pts, nrm, None if off_cloud is None else off_cloud[ok])


def surface_normals(cloud_tree, cloud_normals, pts, nrm, *, spacing: float, turn_deg: float) -> np.ndarray:
    """(M, 3) the normals the snapped cells ``pts`` (M, 3) are voted with: their facet's ``nrm``,
    or the mean normal of their 4 nearest cloud points within 3 spacings where that turns more
    than ``turn_deg`` from it (a rounded edge, or past a single facet's edge onto the next face).

    Voted with the facet's normal, such a cell is seen head-on by a view that sees its surface
    edge-on, where the masks mark the sliver of the next face as a crack, and it shuts out the
    views that see that surface head-on: on a field's pier corner a trace ran 55 mm on along the
    edge (docs/benchmarks/measure.md, session 23). A cell with no cloud point that near keeps
    its facet's normal."""
    dist, nn = cloud_tree.query(pts, k=4, distance_upper_bound=3.0 * spacing)
    valid = np.isfinite(dist)
    n = np.asarray(cloud_normals, np.float64)[np.where(valid, nn, 0)]  # (M, 4, 3)
    mean = np.sum(np.where(valid[..., None], n, 0.0), axis=1)
    length = np.linalg.norm(mean, axis=1)
    unit = mean / np.maximum(length, 1e-12)[:, None]
    turned = (length > 1e-6) & (np.einsum("mj,mj->m", unit, nrm) < np.cos(np.radians(turn_deg)))
    return np.where(turned[:, None], unit, nrm)


#: a swept cell is over the cloud's footprint when a cloud point lies within 2 spacings of its
#: normal line at most this many spacings in front of or behind it (cloud_along_normal)
FOOTPRINT_DEPTH_SPACINGS = 4


def cloud_along_normal(cloud_tree, pts, nrm, todo, *, spacing: float) -> np.ndarray:
    """(M,) bool: cells ``pts`` (M, 3) among ``todo`` with a cloud point within 2 spacings of
    ``pts + t nrm`` for some t in +-``FOOTPRINT_DEPTH_SPACINGS`` spacings (steps of 2 spacings).

    A swept facet can lie several millimetres off a cloud that sits off the surface (floaters in
    front of a face, a rounded edge); the cells of the fitted patch, at the same (u, v), are
    elsewhere on the surface when the sweep turned the facet about the edge line, so they do not
    show the footprint there (docs/benchmarks/measure.md, session 13)."""
    found = np.zeros(len(pts), bool)
    idx = np.flatnonzero(todo)
    for t in range(-FOOTPRINT_DEPTH_SPACINGS, FOOTPRINT_DEPTH_SPACINGS + 1, 2):
        if t == 0 or len(idx) == 0:
            continue
        q = pts[idx] + (t * spacing) * nrm[idx]
        hit = np.isfinite(cloud_tree.query(q, distance_upper_bound=2.0 * spacing)[0])
        found[idx[hit]] = True
        idx = idx[~hit]
    return found


#: grid cells whose offset to the cloud one step of cloud_offset computes (~300 B each: 20 MB)
_OFFSET_CHUNK = 65_536


def cloud_offset(cloud_points, pts, nrm, nn, valid) -> np.ndarray:
    """(M,) mean signed distance along ``nrm`` from each cell ``pts`` (M, 3) to its ``valid``
    neighbours ``nn`` (M, 4) among ``cloud_points`` (0 with none), a chunk of cells at a time."""
    offset = np.empty(len(pts))
    for s in range(0, len(pts), _OFFSET_CHUNK):
        c = slice(s, s + _OFFSET_CHUNK)
        offs = np.einsum("mkj,mj->mk", cloud_points[np.where(valid[c], nn[c], 0)] - pts[c, None, :], nrm[c])
        offset[c] = np.sum(np.where(valid[c], offs, 0.0), axis=1) / np.maximum(valid[c].sum(axis=1), 1)
    return offset


def cell_index(flat: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index into the grid's valid cells ``flat`` (sorted, as :func:`cells_near` returns them) of
    each flat cell index in ``query``; -1 for a cell that is not valid. O(len(query)) memory, not
    a lookup table of the grid's whole box."""
    if len(flat) == 0:
        return np.full(len(query), -1, np.int64)
    assert np.all(flat[1:] > flat[:-1]), "grid cells must be sorted"
    pos = np.minimum(np.searchsorted(flat, query), len(flat) - 1)
    return np.where(flat[pos] == query, pos, -1)
