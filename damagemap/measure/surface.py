"""A crack's surface patch: one or two planar facets and an isometric 2-D frame over them.

Frames: points and normals are in the scene frame (metres in a metric scene). A :class:`Patch`
maps 3-D points to 2-D surface coordinates ``(u, v)`` (metres) and back:

- one facet: ``(u, v)`` are coordinates in the facet's plane, ``u`` horizontal
  (``normalize(z x n)``), ``v`` up the plane;
- two facets (a crack running over an edge of the structure): ``u`` runs along the planes'
  intersection line, ``v >= 0`` is facet 0 (``v`` = distance from the line inside facet 0) and
  ``v < 0`` is facet 1 *unfolded* about the line (``-v`` = distance inside facet 1). Unfolding is
  an isometry of each facet, so lengths and widths measured in ``(u, v)`` are lengths and widths
  on the surface, and every ``(u, v)`` maps back to a 3-D point on its own facet.

Facets come from the normals of the crack points and the cloud points around them: if they split
into two clusters more than ``min_angle_deg`` apart, each with at least ``min_share`` of the
points and ``min_count`` points (a crack may reach only a few millimetres over an edge), two planes are fitted (PCA of each cluster's well-aligned points), else one. Two planes fitted
less than ``min_angle_deg`` apart are one face: noisy normals (a radiance field's) can split a
flat face's normals into two clusters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UP = np.array([0.0, 0.0, 1.0])
#: a facet's least-squares normal this far (deg) from its points' mean normal is a strip's, not the
#: surface's (see :func:`_plane`); a flat face's noisy normals split in two put it ~15-20 deg off
_STRIP_DEG = 45.0


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class Patch:
    """Planar facets of a crack and their 2-D frame (see the module docstring).

    ``origin`` (3,); ``axes`` (2, 3): the ``u`` and ``v`` unit vectors of facet 0; ``normals``
    (F, 3) unit facet normals (F = 1 or 2); ``v_axis1`` (3,) unit vector pointing into facet 1
    away from the edge (only meaningful when F = 2).
    """

    origin: np.ndarray
    axes: np.ndarray
    normals: np.ndarray
    v_axis1: np.ndarray

    @property
    def n_facets(self) -> int:
        return len(self.normals)

    def to_2d(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N, 2) ``(u, v)`` metres (each point on its nearer facet)."""
        d = np.asarray(points, dtype=np.float64) - self.origin
        u = d @ self.axes[0]
        v0 = d @ self.axes[1]
        if self.n_facets == 1:
            return np.stack([u, v0], axis=-1)
        v1 = d @ self.v_axis1
        return np.stack([u, np.where(v0 >= v1, v0, -v1)], axis=-1)

    def facet_of(self, uv: np.ndarray) -> np.ndarray:
        """(N,) int facet index of 2-D points."""
        uv = np.asarray(uv, dtype=np.float64)
        return (uv[:, 1] < 0).astype(np.int64) if self.n_facets == 2 else np.zeros(len(uv), np.int64)

    def to_3d(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) ``(u, v)`` -> (N, 3) points on their facet and (N, 3) facet normals."""
        uv = np.asarray(uv, dtype=np.float64)
        face = self.facet_of(uv)
        v_dir = np.where(face[:, None] == 1, self.v_axis1[None, :], self.axes[1][None, :])
        pts = self.origin + uv[:, :1] * self.axes[0] + np.abs(uv[:, 1:2]) * v_dir
        if self.n_facets == 1:
            pts = self.origin + uv[:, :1] * self.axes[0] + uv[:, 1:2] * self.axes[1]
        return pts, self.normals[face]


def _plane(points: np.ndarray, normal_hint: np.ndarray, *, max_angle_deg: float = 90.0) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane (centroid, unit normal oriented like ``normal_hint``).

    When the least-squares normal is more than ``max_angle_deg`` from ``normal_hint`` (the points'
    mean normal) the points are a strip narrower than their scatter off the plane (a crack's leg
    on a field's noisy face: the smallest spread is then *across the strip*, not through the
    surface): the plane takes the hint's direction through the centroid."""
    c = points.mean(axis=0)
    hint = _unit(normal_hint)
    if len(points) < 3:
        return c, hint
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1] if vt[-1] @ hint >= 0 else -vt[-1]
    if n @ hint < math.cos(math.radians(max_angle_deg)):
        return c, hint
    return c, n


def _two_means(normals: np.ndarray, iters: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Spherical 2-means of unit normals: labels (N,) and the two mean directions (2, 3)."""
    mean = _unit(normals.mean(axis=0))
    a = normals[np.argmin(normals @ mean)]
    b = normals[np.argmin(normals @ a)]
    centres = np.stack([a, b])
    labels = np.zeros(len(normals), np.int64)
    for _ in range(iters):
        labels = np.argmax(normals @ centres.T, axis=1)
        new = []
        for k in range(2):
            sel = normals[labels == k]
            new.append(_unit(sel.sum(axis=0)) if len(sel) else centres[k])
        centres = np.stack(new)
    return labels, centres


def _single(points: np.ndarray, normal_hint: np.ndarray) -> Patch:
    c, n = _plane(points, normal_hint)
    horiz = np.cross(UP, n)
    if np.linalg.norm(horiz) < 1e-6:  # a horizontal facet: u along world x
        horiz = np.array([1.0, 0.0, 0.0]) - n[0] * n
    horiz = _unit(horiz)
    return Patch(origin=c, axes=np.stack([horiz, np.cross(n, horiz)]), normals=n[None, :],
                 v_axis1=np.cross(n, horiz))


#: a crack's second facet must hold this share of its points (see :func:`fit_patch`)
MIN_CRACK_SHARE = 0.01
#: ... and its crack points must reach this many cloud spacings past the edge line (90th
#: percentile; :func:`damagemap.measure.grid.surface_grid` passes it as ``min_crack_extent``).
#: The stubs it rejects (mask bleed over a rounded edge) reached 1.5-2.1 spacings; a true crack
#: 23 mm over an edge at 10 mm/px reaches 4.2 (docs/benchmarks/measure.md, sessions 16 and 19)
MIN_CRACK_EXTENT_SPACINGS = 4.0


def fit_patch(points: np.ndarray, normals: np.ndarray, *, crack_points: np.ndarray | None = None,
              min_angle_deg: float = 25.0, min_share: float = 0.02, min_count: int = 20,
              align_deg: float = 15.0, min_crack_points: int = 3, min_crack_share: float | None = None,
              min_crack_extent: float = 0.0) -> Patch:
    """Fit one or two facets to (N, 3) points with (N, 3) normals (see the module docstring).

    Two facets need two normal clusters ``min_angle_deg`` apart, each with ``min_count`` points
    within ``align_deg`` of its mean normal (and ``min_share`` of all points); with
    ``crack_points`` (M, 3) each facet must also hold ``min_crack_points`` of them and
    ``min_crack_share`` (None: ``MIN_CRACK_SHARE``) of all (a ground or side plane next to a
    one-face crack is not a facet of it: a crack of a field ending 5 mm below the pier's top edge
    had 6 of its 1,499 points on the top face, and its trace went onto it), and facet 0 is the one
    holding more. Each facet's crack points must also reach ``min_crack_extent`` (scene units; 90th
    percentile of their distance from the edge line) into it: a crack ending 7 mm from a field's
    rounded edge had 25 points (1.6 %) within 4.2 mm of the edge line on the other side, and its
    trace went onto that facet, 12 mm off the surface; the facets of the toy piers' cracks that do
    cross an edge reach 88-169 mm into it.
    """
    points = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    length = np.linalg.norm(nrm, axis=1)
    ok = np.isfinite(length) & (length > 0)
    points, nrm = points[ok], nrm[ok] / length[ok, None]
    hint = _unit(nrm.mean(axis=0)) if len(nrm) else UP
    if len(points) < 6:
        return _single(points, hint)
    labels, centres = _two_means(nrm)
    share = np.bincount(labels, minlength=2) / len(labels)
    angle = math.degrees(math.acos(float(np.clip(centres[0] @ centres[1], -1.0, 1.0))))
    cos_tol = math.cos(math.radians(align_deg))
    aligned = [(labels == k) & (nrm @ centres[k] >= cos_tol) for k in range(2)]
    if angle < min_angle_deg or share.min() < min_share or min(int(a.sum()) for a in aligned) < min_count:
        return _single(points, hint)
    planes = [_plane(points[aligned[k]], centres[k], max_angle_deg=_STRIP_DEG) for k in range(2)]
    fitted = math.degrees(math.acos(float(np.clip(planes[0][1] @ planes[1][1], -1.0, 1.0))))
    if fitted < min_angle_deg:  # noisy normals split into two clusters, but the planes are one face
        return _single(points, hint)
    patch = _two_facets(planes, points, labels)
    if patch is None:
        return _single(points, hint)
    if crack_points is not None:
        uv = patch.to_2d(np.asarray(crack_points, dtype=np.float64))
        facet = patch.facet_of(uv)
        counts = np.bincount(facet, minlength=2)
        share = MIN_CRACK_SHARE if min_crack_share is None else min_crack_share
        reach = [float(np.percentile(np.abs(uv[facet == k, 1]), 90)) if counts[k] else 0.0 for k in range(2)]
        if counts.min() < max(min_crack_points, share * counts.sum()) or min(reach) < min_crack_extent:
            keep = int(np.argmax(counts))
            return _single(points[aligned[keep]], planes[keep][1])
        if counts[1] > counts[0]:
            patch = _two_facets(planes[::-1], points, 1 - labels)
    return patch


def _two_facets(planes, points, labels) -> Patch | None:
    (c0, n0), (c1, n1) = planes
    d = np.cross(n0, n1)
    if np.linalg.norm(d) < 1e-6:
        return None
    d = _unit(d)
    a = np.stack([n0, n1, d])
    origin = np.linalg.solve(a, np.array([n0 @ c0, n1 @ c1, d @ (0.5 * (c0 + c1))]))
    v0, v1 = np.cross(n0, d), np.cross(n1, d)
    if np.sum((points[labels == 0] - origin) @ v0) < 0:
        v0 = -v0
    if np.sum((points[labels == 1] - origin) @ v1) < 0:
        v1 = -v1
    return Patch(origin=origin, axes=np.stack([d, v0]), normals=np.stack([n0, n1]), v_axis1=v1)


#: grid cells whose centres one k-d query of cells_near holds (~48 B each: 12 MB)
CELLS_PER_QUERY = 250_000


def densify_polyline(poly: np.ndarray, step: float) -> np.ndarray:
    """(K, D) polyline resampled every ``step`` or finer along each segment, its vertices kept."""
    poly = np.asarray(poly, dtype=np.float64)
    if len(poly) < 2:
        return poly
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    n = np.maximum(1, np.ceil(seg / step).astype(int))
    t = np.concatenate([np.arange(k) / k for k in n])
    start = np.repeat(np.arange(len(seg)), n)
    return np.concatenate([poly[start] + t[:, None] * (poly[start + 1] - poly[start]), poly[-1:]])


def cells_near(uv_points: np.ndarray, *, cell: float, reach: float, max_cells: int):
    """The cells of a ``cell``-spaced (u, v) grid over the bounding box of (N, 2) ``uv_points``
    (grown by ``reach``) whose centre lies within ``reach`` of a point.

    Returns ``(lo, cell, (nv, nu), flat, uv)``: the (u, v) of cell [0, 0], the cell size (larger
    than asked when the box holds more than ``max_cells`` cells: a very long crack is coarsened,
    not dropped), the grid shape (rows along v), the (M,) flat indices of the kept cells and their
    (M, 2) centres."""
    from scipy.spatial import cKDTree

    uv_points = np.asarray(uv_points, dtype=np.float64)
    lo = uv_points.min(axis=0) - reach
    hi = uv_points.max(axis=0) + reach
    nu, nv = np.ceil((hi - lo) / cell).astype(int) + 1
    if nu * nv > max_cells:
        cell *= float(np.sqrt(nu * nv / max_cells))
        nu, nv = np.ceil((hi - lo) / cell).astype(int) + 1
    tree, u = cKDTree(uv_points), lo[0] + np.arange(nu) * cell
    rows = max(1, CELLS_PER_QUERY // int(nu))  # grid rows per query: bounded memory on long cracks
    flat, centres = [], []
    for r0 in range(0, int(nv), rows):
        uu, vv = np.meshgrid(u, lo[1] + np.arange(r0, min(int(nv), r0 + rows)) * cell)
        uv = np.stack([uu.ravel(), vv.ravel()], axis=-1)
        d, _ = tree.query(uv, distance_upper_bound=reach)
        hit = np.flatnonzero(np.isfinite(d))
        flat.append(hit + r0 * int(nu))
        centres.append(uv[hit])
    return lo, cell, (int(nv), int(nu)), np.concatenate(flat), np.concatenate(centres)


def fill_gaps(flat: np.ndarray, keep: np.ndarray, shape: tuple[int, int], *, radius_cells: float) -> np.ndarray:
    """(M,) bool: ``keep`` of the grid cells ``flat`` (flat indices into ``shape``) grown by a
    morphological closing with a disc of ``radius_cells``: gaps and holes narrower than about
    ``2 x radius_cells`` between kept cells are kept too, the outer boundary does not grow.

    The measurement grid drops cells with no cloud point near them; a radiance field rounds the
    edge of a structure (the sharp two-facet patch lies outside the rounded surface there) and
    leaves holes in its depth, so without this a crack over an edge is cut in two at the edge."""
    import cv2

    r = int(np.ceil(radius_cells))
    if r < 1 or len(flat) == 0:
        return keep
    img = np.zeros(shape[0] * shape[1], np.uint8)
    img[flat[keep]] = 1
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = (xx ** 2 + yy ** 2 <= r * r).astype(np.uint8)
    # OpenCV's closing, not scipy.ndimage's: the same cells (outside the image counts as empty, as
    # in ndimage), but ndimage holds ~90 B a cell for a 39-cell disc (260 MB and 10 s on a 2.9 M-cell
    # crack grid of the 0.5 mm/px wall), OpenCV 2 B a cell in 0.05 s
    padded = np.pad(img.reshape(shape), r, mode="edge")
    closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, disc, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return keep | closed[r:-r, r:-r].ravel()[flat].astype(bool)


def orientation_deg(direction: np.ndarray, normal: np.ndarray) -> float:
    """Angle in [0, 180) of a 3-D ``direction`` in the plane of ``normal`` from horizontal
    (world +z is up); a horizontal facet measures from world +x."""
    n = _unit(np.asarray(normal, dtype=np.float64))
    horiz = np.cross(UP, n)
    if np.linalg.norm(horiz) < 1e-6:
        horiz = np.array([1.0, 0.0, 0.0]) - n[0] * n
    horiz = _unit(horiz)
    up = np.cross(n, horiz)
    ang = math.degrees(math.atan2(float(direction @ up), float(direction @ horiz)))
    return ang % 180.0
