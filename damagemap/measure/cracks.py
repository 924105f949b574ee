"""Crack instances on a voted cloud, measured on their surface: length, width, orientation.

Input: a :class:`~damagemap.fusion.DenseCloud` (N points, scene frame, metres in a metric scene),
its :class:`~damagemap.fusion.VoteResult` (per-point probability) and the
:class:`~damagemap.fusion.ViewSet` it was voted from. Output: a :class:`CrackSet`.

1. **Instances**: points with ``prob >= low_threshold`` linked within ``cluster_radius``
   (cKDTree pairs + connected components); a component is a crack instance when it holds a point
   ``>= seed_threshold`` (hysteresis in 3-D).
2. **Surface grid**: the instance and the cloud around it give one or two facets
   (:mod:`damagemap.measure.surface`; two when the crack runs over an edge, the second unfolded
   into the first's 2-D frame). A regular grid of ``grid_cell`` covers the instance (cells within
   ``margin`` of its points); each cell is snapped along its facet normal onto the cloud (mean
   offset of its 4 nearest cloud points) and dropped when no cloud point lies within 2 spacings,
   unless it lies in a gap narrower than ``2 x fill_gap`` between kept cells
   (:func:`~damagemap.measure.surface.fill_gaps`: a field's rounded edge, a hole in its depth).
   A swept patch (``sweep_rel``, :mod:`damagemap.measure.sweep`) may lie off the cloud on purpose
   (a field's floaters): a cell is also kept when the cloud lies at its place on the patch as
   fitted, before the sweep, or within 2 spacings of its normal line up to
   ``FOOTPRINT_DEPTH_SPACINGS`` spacings in front or behind (the cloud gives the surface's
   footprint, the sweep its depth).
   The probability on the grid is **voted again** from the views (``fusion.vote`` on the grid
   points with the facet normals, or the cloud's where it turns more than ``surface_normal_deg``
   from them: a rounded edge, the strip past a facet's edge), not rasterised from the sparse
   cloud; cells the sweep moved more than 2 spacings off the fitted patch are voted with the
   sweep's loose depth test (the depth maps there are what the sweep found wrong).
3. **2-D measurement** on that grid: :func:`damagemap.measure.trace2d.trace_cracks` (hysteresis,
   skeleton graph, pruning, smoothed length with end correction, integrated and DT widths).
   Every trace that covers at least a fifth of the instance's points is kept (two cracks closer
   than ``cluster_radius`` are one instance, and the grid's vote parts them again; the points go
   to the nearest trace), and only when ``min_path_support`` of its main path's length lies
   within ``cluster_radius`` of the instance's points (``path_support``): the cloud must show the
   crack where the views trace it, and enough views must see its path (:func:`views_floor`). A
   crack whose polyline falls, in the views whose masks mark it, on the image of a longer crack is
   that crack's ghost (seen through a floater) and is dropped (``ghost_share``,
   :mod:`damagemap.measure.ghosts`).
4. **Uncertainty**: the same cross-section integral on each view's own grid image (the per-view
   record of the vote); ``width_uncertainty_m = sqrt(std_views^2 / n + (step * cell)^2 / 12)``
   where ``std_views`` is the spread of the mean widths of the views that each saw >= 30 % of the
   main path (each rescaled over the vertices it saw), weighted by each view's vote weight over
   the path as in the fused grid, and ``n`` their effective number ``(sum w)^2 / sum w^2`` (the
   standard error of the fused, weighted mean), and ``step * cell / sqrt(12)`` the quantisation
   of the cross-section integral (samples ``step = 0.25`` cell apart).
5. **Linking**: cracks that lie end to end across a gap under ``link_gap_m`` are pieces of one
   crack (a gap in its masks) and are merged (:mod:`damagemap.measure.link`: ``pieces``,
   ``bridged_m``); the cracks are then sorted by decreasing length and numbered.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from damagemap.fusion.points import DenseCloud
from damagemap.measure.ghosts import find_ghosts, path_support
from damagemap.measure.grid import UNCOVERED, Grid, surface_grid
from damagemap.measure.link import link_pieces
from damagemap.measure.near import near_candidates, neighbourhood_radius
from damagemap.measure.params import MeasureParams, width_class
from damagemap.measure.spread import width_spread
from damagemap.measure.surface import orientation_deg
from damagemap.measure.trace2d import _STEP, Trace2D, trace_cracks


@dataclass
class Crack:
    """One measured crack; lengths and widths in scene units (metres in a metric scene).

    ``polyline`` (K, 3) the smoothed main path, end to end, in the scene frame;
    ``width_profile_m`` (K,) the integrated width at each of its vertices; ``centroid`` /
    ``normal`` (3,); ``orientation_deg`` in [0, 180) from horizontal in the first facet's plane;
    ``faces`` the number of planar facets the main path runs over (1, or 2 over an edge).
    ``mean_width_m`` / ``max_width_m`` are sub-cell (probability integrated across the crack),
    ``mean_width_dt_m`` / ``max_width_dt_m`` the quantised ``2 x distance transform`` widths.
    ``gsd_m`` is the ground-sampling distance (scene units per pixel) of the views whose votes
    gave its widths, at its path, weighted as those votes: the resolution it was measured at.
    Wiggles of its course finer than that are in no photo (its length is the course at that
    scale), and a width well under it rests on how the masks' probabilities grade across a pixel.
    """

    id: int
    length_m: float
    mean_width_m: float
    max_width_m: float
    width_uncertainty_m: float
    orientation_deg: float
    centroid: np.ndarray
    normal: np.ndarray
    polyline: np.ndarray
    n_points: int
    n_views: int
    width_class: str
    mean_width_dt_m: float
    max_width_dt_m: float
    width_profile_m: np.ndarray
    faces: int
    #: fraction (0..1) of the main path's length within ``cluster_radius`` of the instance's points
    path_support: float = 1.0
    #: measured pieces linked into this crack across gaps in its masks (:mod:`damagemap.measure.link`)
    pieces: int = 1
    #: the part of ``length_m`` that bridges those gaps (no mask marks it; 0 for one piece)
    bridged_m: float = 0.0
    #: polyline vertices after which a bridged gap's straight segment starts
    gap_starts: tuple[int, ...] = ()
    #: GSD of the views that measured it, weighted as their votes (NaN when none saw 30 % of its path)
    gsd_m: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: DESIGN.md's cracks.json keys plus the extras."""
        out: dict[str, Any] = {}
        for key, value in self.__dict__.items():
            if isinstance(value, np.ndarray):
                out[key] = np.asarray(value, dtype=np.float64).round(7).tolist()
            elif isinstance(value, (np.floating, float)):
                out[key] = float(value)
            elif isinstance(value, (np.integer, int)):
                out[key] = int(value)
            elif isinstance(value, tuple):
                out[key] = [int(v) for v in value]
            else:
                out[key] = value
        return out


@dataclass
class CrackSet:
    """``cracks`` sorted by decreasing length (ids 0, 1, ...); ``point_crack_id`` (N,) int32 the
    crack of each cloud point, -1 for none."""

    cracks: list[Crack]
    point_crack_id: np.ndarray = field(repr=False)
    #: instances whose surface grid reached beyond the candidates' neighbourhood and were measured
    #: again on the whole cloud (see :func:`measure_cracks`); 0 in every scene measured so far
    uncovered: int = 0
    #: traces dropped because they ran mostly away from their instance's points (``min_path_support``)
    #: or too few views see them (``min_views``, :func:`views_floor`)
    unsupported: int = 0
    #: cracks dropped as ghosts of a longer crack (``ghost_share``, :func:`~damagemap.measure.ghosts.find_ghosts`)
    ghosts: int = 0
    #: links made between pieces of one crack (``link_gap_m``, :mod:`damagemap.measure.link`)
    linked: int = 0


def find_instances(points: np.ndarray, prob: np.ndarray, *, radius: float, seed: float, low: float) -> list[np.ndarray]:
    """Indices (into ``points``) of each crack instance (see the module docstring, step 1)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    cand = np.flatnonzero(np.asarray(prob) >= low)
    if len(cand) == 0:
        return []
    pairs = cKDTree(points[cand]).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(cand), len(cand)))
    _, labels = connected_components(graph, directed=False)
    seeded = np.zeros(labels.max() + 1, bool)
    seeded[labels[np.asarray(prob)[cand] >= seed]] = True
    order = np.argsort(labels, kind="stable")
    groups = np.split(cand[order], np.cumsum(np.bincount(labels))[:-1])
    return [g for g, s in zip(groups, seeded) if s and len(g) >= 3]


def _view_gsd(views, centre: np.ndarray) -> float:
    from damagemap.fusion.views import seen_from

    gsd = [float(cam.ground_sampling_distance(np.array([z]))[0]) for cam, z in seen_from(views.cameras, centre)]
    return float(np.median(gsd)) if gsd else float("nan")


def _measure_instance(inst, cloud, votes, views, tree, params: MeasureParams, spacing: float, cover=None):
    from damagemap.fusion import vote
    from damagemap.fusion.voting import iter_per_view

    cell = params.grid_cell(spacing)
    refine = None
    # None (auto, undecided) or 0: off; nor for a fragment of fewer points than a crack of
    # min_length one spacing wide: too little evidence to move its plane off the cloud
    if params.sweep_rel and len(inst) >= params.min_length_m / spacing:
        from damagemap.measure.sweep import sweep_patch

        def refine(patch):
            return sweep_patch(patch, cloud.points[inst], views, spacing=spacing, rel_range=params.sweep_rel)[0]
    grid = surface_grid(cloud.points[inst], tree, cloud, cell=cell, margin=params.margin(spacing), spacing=spacing,
                        cover=cover, refine=refine, fill_gap=params.fill_gap(spacing),
                        surface_normal_deg=params.surface_normal_deg)
    if grid is UNCOVERED:
        return UNCOVERED
    if grid is None or len(grid.flat) == 0:
        return None
    cell = grid.cell
    prob = vote(grid.points, grid.normals, views, gsd_power=params.gsd_power).prob
    if grid.off_cloud is not None and grid.off_cloud.any():  # where the sweep put them: its own depth test
        from damagemap.measure.sweep import SWEEP_DEPTH_TOL_REL

        off = grid.off_cloud
        prob[off] = vote(grid.points[off], grid.normals[off], views, depth_tol_rel=SWEEP_DEPTH_TOL_REL,
                         gsd_power=params.gsd_power).prob
    img = grid.image(prob)
    gsd = _view_gsd(views, cloud.points[inst].mean(axis=0))
    gsd = gsd if np.isfinite(gsd) else spacing
    blur = float(np.sqrt(gsd ** 2 / 4.0 + cell ** 2 / 6.0) / cell)
    traces = trace_cracks(img, seed_threshold=params.seed_threshold, low_threshold=params.low_threshold,
                          spur_length_factor=params.spur_length_factor, smooth_sigma=params.smooth_sigma_cells,
                          blur_sigma=blur, min_length=params.min_length_m / cell)
    rc_all = np.round(grid.uv_to_cells(grid.patch.to_2d(cloud.points[inst]))).astype(int)
    inside = (rc_all >= 0).all(axis=1) & (rc_all < np.array(grid.shape)).all(axis=1)
    rc = rc_all[inside]
    # every trace over a fifth of the instance's points is a crack: two cracks closer than the
    # cluster radius are one instance, and the grid's vote parts them again
    hits = [int(tr.covers(rc).sum()) for tr in traces]
    chosen = [tr for h, tr in sorted(zip(hits, traces), key=lambda x: -x[0]) if h > 0 and h >= 0.2 * len(rc)]
    results, unsupported = [], 0
    for tr in chosen:
        support = path_support(tr.paths[0], rc, params.cluster_radius(spacing) / cell)
        if support < params.min_path_support:
            unsupported += 1
            continue
        std_cells, n_used, n_views, seen_gsd = width_spread(
            grid, tr, iter_per_view(grid.points, grid.normals, views, gsd_power=params.gsd_power), views.cameras)
        results.append([grid, tr, std_cells / np.sqrt(max(n_used, 1.0)), n_views, support, seen_gsd])
    members = _nearest_trace(rc_all, [r[1] for r in results])
    return [(*r, members == k) for k, r in enumerate(results)], unsupported


#: see :func:`views_floor`
VIEWS_SHARE = 0.2


def views_floor(min_views: int, n_views: list[int]) -> float:
    """The views a crack needs (its ``n_views``: views that see its path on its own grid):
    ``min_views``, but never more than ``VIEWS_SHARE`` of the best-seen crack's. A field's floater
    in front of a wall is seen by the one or two views that made it (toy wall fields: 0-3 views,
    its real cracks 13-33); in small images, where real cracks too reach one or two views' grid
    cells (10 views at 240x180: 1-2), nothing is dropped."""
    if min_views <= 0 or not n_views:
        return 0.0
    return min(float(min_views), VIEWS_SHARE * max(n_views))


def _nearest_trace(rc: np.ndarray, traces: list[Trace2D]) -> np.ndarray:
    """(P,) index into ``traces`` of the trace whose paths pass nearest each (P, 2) cell."""
    from scipy.spatial import cKDTree

    if len(traces) <= 1:
        return np.zeros(len(rc), np.int64)
    verts = np.concatenate([np.concatenate(tr.paths) for tr in traces])
    owner = np.concatenate([np.full(sum(len(p) for p in tr.paths), k) for k, tr in enumerate(traces)])
    return owner[cKDTree(verts).query(rc)[1]]


def _kept(grid: Grid, tr: Trace2D, std_cells: float, n_views: int, support: float, gsd: float):
    """What :func:`_to_crack` reads of a measured instance, held while the other instances are
    measured: the grid's frame and the trace's paths, without the cells and the mask (~40 B a cell
    of the crack's grid)."""
    grid = replace(grid, flat=np.zeros(0, np.int64), points=np.zeros((0, 3)), normals=np.zeros((0, 3)), off_cloud=None)
    return grid, replace(tr, mask=np.zeros((0, 0), bool)), std_cells, n_views, support, gsd


def _to_crack(k: int, inst, cloud, grid: Grid, tr: Trace2D, std_cells: float, n_views: int, support: float,
              gsd: float, params: MeasureParams) -> Crack:
    c = grid.cell
    uv = grid.cells_to_uv(tr.paths[0])
    poly, _ = grid.patch.to_3d(uv)
    facets = grid.patch.facet_of(uv)
    seg = np.linalg.norm(np.diff(uv, axis=0), axis=1)
    on = [float(seg[(facets[1:] == f) & (facets[:-1] == f)].sum()) for f in range(grid.patch.n_facets)]
    faces = max(1, sum(x >= max(0.005, 5 * c) for x in on))
    direction = poly[-1] - poly[0]
    if np.linalg.norm(direction) < 1e-12 or len(poly) < 3:
        direction = np.array([1.0, 0.0, 0.0])
    else:
        centred = poly - poly.mean(axis=0)
        direction = np.linalg.svd(centred, full_matrices=False)[2][0]
    f0 = facets == 0
    normal = grid.patch.normals[0]
    orient = orientation_deg(direction if f0.sum() < 3 else
                             np.linalg.svd(poly[f0] - poly[f0].mean(axis=0), full_matrices=False)[2][0], normal)
    max_w = tr.max_width(window=params.max_width_window_m / c) * c
    return Crack(id=k, length_m=tr.length * c, mean_width_m=tr.mean_width * c, max_width_m=max_w,
                 width_uncertainty_m=float(np.hypot(std_cells * c, _STEP * c / np.sqrt(12.0))),
                 orientation_deg=orient, centroid=cloud.points[inst].mean(axis=0), normal=normal,
                 polyline=poly, n_points=int(len(inst)), n_views=int(n_views),
                 width_class=width_class(max_w, params.width_thresholds_mm),
                 mean_width_dt_m=tr.mean_width_dt * c, max_width_dt_m=tr.max_width_dt() * c,
                 width_profile_m=tr.widths[0] * c, faces=int(faces), path_support=support, gsd_m=float(gsd))


def measure_cracks(cloud, votes, views, *, params: MeasureParams = MeasureParams(),
                   progress: Callable[[int, int], None] | None = None) -> CrackSet:
    """Find and measure every crack of a voted cloud (see the module docstring).

    ``progress(done, total)`` is called after each instance. An empty cloud or one without any
    point above ``seed_threshold`` gives zero cracks (no error).
    """
    from scipy.spatial import cKDTree

    n = len(cloud.points)
    point_id = np.full(n, -1, np.int32)
    prob = np.asarray(votes.prob, dtype=np.float64)
    if prob.shape != (n,):
        raise ValueError(f"votes.prob must be ({n},) like cloud.points, got {prob.shape}")
    if n == 0 or not np.any(prob >= params.seed_threshold):
        return CrackSet([], point_id)
    spacing = float(cloud.spacing_m)
    instances = find_instances(cloud.points, prob, radius=params.cluster_radius(spacing),
                               seed=params.seed_threshold, low=params.low_threshold)
    # only the candidates' neighbourhood is read (memory O(crack points), not O(cloud)); a grid
    # that would reach beyond it is measured again on the whole cloud (exact either way)
    cand = cloud.points[prob >= params.low_threshold]
    radius = neighbourhood_radius(params, spacing)
    near = near_candidates(cloud.points, cand, radius)
    sub = cloud if len(near) == n else DenseCloud(points=cloud.points[near], normals=cloud.normals[near],
                                                  colors=cloud.colors[near], spacing_m=spacing,
                                                  support=cloud.support[near])
    tree = cKDTree(sub.points)
    cover = (cKDTree(cand), radius - 3.0 * spacing)
    full_tree, uncovered, unsupported = None, 0, 0
    found = []
    for i, inst in enumerate(instances):
        out = _measure_instance(np.searchsorted(near, inst), sub, votes, views, tree, params, spacing, cover=cover)
        if out is UNCOVERED:
            uncovered += 1
            full_tree = cKDTree(cloud.points) if full_tree is None else full_tree
            out = _measure_instance(inst, cloud, votes, views, full_tree, params, spacing)
        if out is not None:
            measured, dropped = out
            unsupported += dropped
            found += [(inst[member], *_kept(*r)) for *r, member in measured]
        if progress is not None:
            progress(i + 1, len(instances))
    floor = views_floor(params.min_views, [f[4] for f in found])
    unsupported += sum(f[4] < floor for f in found)
    found = [f for f in found if f[4] >= floor]
    found.sort(key=lambda f: -f[2].length * f[1].cell)
    cracks: list[Crack] = []
    members: list[list[np.ndarray]] = []  # each crack's instances (a twin adds to its crack's)
    for inst, grid, tr, std_cells, n_views, support, gsd in found:
        crack = _to_crack(len(cracks), inst, cloud, grid, tr, std_cells, n_views, support, gsd, params)
        twin = _duplicate_of(crack, cracks, tol=max(2.0 * spacing, 2.0 * grid.cell))
        if twin is not None:  # two 3-D instances traced to the same crack on the surface grid
            members[twin].append(inst)
            continue
        cracks.append(crack)
        members.append([inst])
    ghosts = {} if params.ghost_share is None or len(cracks) < 2 else find_ghosts(
        [c.polyline for c in cracks], [c.max_width_m for c in cracks], views, share=params.ghost_share)
    real = [k for k, crack in enumerate(cracks) if crack.id not in ghosts]  # a ghost's points stay -1
    cracks, members, linked = link_pieces([cracks[k] for k in real], [members[k] for k in real],
                                          gap_m=params.link_gap_m, angle_deg=params.link_angle_deg,
                                          cell=params.grid_cell(spacing), thresholds_mm=params.width_thresholds_mm)
    kept: list[Crack] = []
    for k in sorted(range(len(cracks)), key=lambda k: -cracks[k].length_m):
        for inst in members[k]:
            point_id[inst] = len(kept)
        kept.append(replace(cracks[k], id=len(kept)))
    return CrackSet(kept, point_id, uncovered=uncovered, unsupported=unsupported, ghosts=len(ghosts), linked=linked)


def _duplicate_of(crack: Crack, kept: list[Crack], *, tol: float) -> int | None:
    """Id of a longer kept crack whose polyline this one's lies along (median distance < tol)."""
    from scipy.spatial import cKDTree

    for other in kept:
        d, _ = cKDTree(other.polyline).query(crack.polyline)
        if float(np.median(d)) < tol:
            return other.id
    return None
