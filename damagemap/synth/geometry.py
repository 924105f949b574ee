"""Analytic geometry of the toy scenes: one axis-aligned box (the structure) on a square ground.

Frame: world metres, z up, the ground is the plane z = 0. The structure is an axis-aligned box
``[lo, hi]`` (a pier, or a thin box for a wall). Surfaces are numbered ``SKY = -1`` (ray missed),
``GROUND = 0``, ``STRUCTURE = 1``; box faces are ``FACES = ("+x", "-x", "+y", "-y", "+z", "-z")``
(index into that tuple); ground hits have face 4 ("+z").

The box's four vertical faces are *developed* (unrolled) onto a strip with coordinates
``(s, z)``: ``s`` is the arc length along the box perimeter, counter-clockwise seen from above,
starting at the corner ``(xmax, ymin)``: face +x is ``s in [0, Ly]``, +y ``[Ly, Ly+Lx]``,
-x ``[Ly+Lx, 2Ly+Lx]``, -y ``[2Ly+Lx, P]``, ``P = 2(Lx+Ly)``. The map ``(s, z) -> xyz`` is an
isometry on each face, so a curve drawn on the strip lies exactly on the surface and keeps its
length (vertices are inserted at the vertical edges ``s = EDGE_S``). Cracks and textures of the
vertical faces use these coordinates.

Rays are ``origin + t * direction`` with the directions of :meth:`damagemap.cameras.Camera.rays`
(``unit=False``), so ``t`` is the z-depth. Everything is vectorised over rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SKY, GROUND, STRUCTURE = -1, 0, 1
FACES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")
FACE_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``lo <= xyz <= hi`` in metres (``lo[2]`` is 0: it stands on the ground)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def size(self) -> np.ndarray:
        return np.subtract(self.hi, self.lo).astype(np.float64)

    @property
    def perimeter(self) -> float:
        lx, ly, _ = self.size
        return float(2.0 * (lx + ly))

    @property
    def edge_s(self) -> np.ndarray:
        """(4,) strip coordinates of the vertical edges (start of faces +x, +y, -x, -y)."""
        lx, ly, _ = self.size
        return np.array([0.0, ly, ly + lx, 2.0 * ly + lx])

    def face_s_range(self, face: str) -> tuple[float, float]:
        """Strip interval ``[s0, s1]`` of a vertical face."""
        order = ("+x", "+y", "-x", "-y")
        k = order.index(face)
        e = np.append(self.edge_s, self.perimeter)
        return float(e[k]), float(e[k + 1])

    def strip_face(self, s: np.ndarray) -> np.ndarray:
        """(N,) face index (into FACES) of strip coordinates ``s`` (taken modulo the perimeter)."""
        s = np.mod(np.asarray(s, dtype=np.float64), self.perimeter)
        k = np.clip(np.searchsorted(self.edge_s, s, side="right") - 1, 0, 3)
        return np.array([0, 2, 1, 3])[k]

    def strip_to_world(self, s: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(N,) strip coordinates -> (N, 3) points exactly on the vertical faces."""
        s = np.mod(np.asarray(s, dtype=np.float64), self.perimeter)
        z = np.asarray(z, dtype=np.float64)
        (x0, y0, _), (x1, y1, _) = self.lo, self.hi
        lx, ly, _ = self.size
        e = self.edge_s
        x = np.select([s < e[1], s < e[2], s < e[3]], [np.full_like(s, x1), x1 - (s - e[1]), np.full_like(s, x0)],
                      x0 + (s - e[3]))
        y = np.select([s < e[1], s < e[2], s < e[3]], [y0 + s, np.full_like(s, y1), y1 - (s - e[2])],
                      np.full_like(s, y0))
        return np.stack([x, y, z], axis=-1)

    def world_to_strip(self, points: np.ndarray, face: np.ndarray) -> np.ndarray:
        """(N, 3) points on vertical faces with their (N,) face index -> (N,) strip coordinate s."""
        p = np.asarray(points, dtype=np.float64)
        (x0, y0, _), (x1, y1, _) = self.lo, self.hi
        e = self.edge_s
        return np.select([face == 0, face == 2, face == 1], [p[:, 1] - y0, e[1] + (x1 - p[:, 0]), e[2] + (y1 - p[:, 1])],
                         e[3] + (p[:, 0] - x0))


@dataclass(frozen=True)
class Hits:
    """Nearest intersections of N rays. ``t`` (N,) z-depth (inf on a miss), ``surface`` (N,) SKY /
    GROUND / STRUCTURE, ``face`` (N,) index into FACES (-1 on a miss), ``points`` (N, 3)
    (NaN on a miss), ``normals`` (N, 3) outward unit normals."""

    t: np.ndarray
    surface: np.ndarray
    face: np.ndarray
    points: np.ndarray
    normals: np.ndarray


def intersect_box(box: Box, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slab test for rays starting outside the box. Returns ``t`` (N,) (inf on a miss) and the
    entry ``face`` (N,) index into FACES (-1 on a miss)."""
    lo, hi = np.asarray(box.lo, dtype=np.float64), np.asarray(box.hi, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # a subnormal direction: inf, as 0 gives
        inv = 1.0 / dirs
        t0 = (lo - origins) * inv
        t1 = (hi - origins) * inv
    tnear_ax = np.fmin(t0, t1)
    tfar_ax = np.fmax(t0, t1)
    # rays parallel to a slab: inside it -> no constraint, outside -> miss
    parallel = dirs == 0.0
    inside = (origins >= lo) & (origins <= hi)
    tnear_ax = np.where(parallel, np.where(inside, -np.inf, np.inf), tnear_ax)
    tfar_ax = np.where(parallel, np.where(inside, np.inf, -np.inf), tfar_ax)
    axis = np.argmax(tnear_ax, axis=1)
    tnear = np.take_along_axis(tnear_ax, axis[:, None], axis=1)[:, 0]
    tfar = tfar_ax.min(axis=1)
    hit = (tnear <= tfar) & (tnear > 0.0)
    d_ax = np.take_along_axis(dirs, axis[:, None], axis=1)[:, 0]
    face = 2 * axis + (d_ax > 0)  # entering through the +axis face when moving towards -axis
    return np.where(hit, tnear, np.inf), np.where(hit, face, -1)


def intersect_ground(half_extent: float, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """``t`` (N,) where rays meet the ground square ``|x|, |y| <= half_extent`` at z = 0 from above."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = -origins[:, 2] / dirs[:, 2]
    ok = (dirs[:, 2] < 0) & (origins[:, 2] > 0) & np.isfinite(t) & (t > 0)
    p = origins + np.where(ok, t, 0.0)[:, None] * dirs
    ok &= (np.abs(p[:, 0]) <= half_extent) & (np.abs(p[:, 1]) <= half_extent)
    return np.where(ok, t, np.inf)


def intersect(box: Box, ground_half_extent: float, origins: np.ndarray, dirs: np.ndarray) -> Hits:
    """Nearest hit of (N, 3) rays against the structure box and the ground square."""
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    t_box, f_box = intersect_box(box, origins, dirs)
    t_gnd = intersect_ground(ground_half_extent, origins, dirs)
    use_box = t_box <= t_gnd
    t = np.where(use_box, t_box, t_gnd)
    miss = ~np.isfinite(t)
    surface = np.where(miss, SKY, np.where(use_box, STRUCTURE, GROUND))
    face = np.where(miss, -1, np.where(use_box, f_box, 4))
    points = origins + np.where(miss, np.nan, t)[:, None] * dirs
    # snap the coordinate fixed by the face so points lie exactly on the surface
    on_box = surface == STRUCTURE
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    for k in range(6):
        sel = on_box & (face == k)
        if sel.any():
            points[sel, k // 2] = hi[k // 2] if k % 2 == 0 else lo[k // 2]
    points[surface == GROUND, 2] = 0.0
    normals = np.zeros_like(points)
    normals[~miss] = FACE_NORMALS[face[~miss]]
    return Hits(t=t, surface=surface, face=face, points=points, normals=normals)
