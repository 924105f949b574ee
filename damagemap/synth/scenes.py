"""The two toy scenes (``pier``, ``wall``): geometry, cracks, markers and camera rigs.

Frame: metres, z up, ground at z = 0 (see :mod:`damagemap.synth.geometry`).

- ``pier``: box ``[-0.3, 0.3] x [-0.3, 0.3] x [0, 1.2]`` on a 8 m x 8 m ground; cameras orbit it
  in three rings (two below 12 views, one below 4); the low ring looks at the foot, so ground
  markers are in view.
- ``wall``: box ``[-1, 1] x [0, 0.15] x [0, 1.2]`` whose front face ``y = 0`` (face "-y") carries
  the cracks; cameras stand in front on a gently curved arc, heights cycling over three levels,
  with small orientation jitter; markers (when asked) in a row along its foot, below the cracks.
Cracks and cameras do not depend on ``markers`` (separate random streams).

Intrinsics: ``fx = fy = 500 * W / 480`` px, principal point at the image centre. A camera stands
``gsd_m * fx`` metres from the surface it faces, so a fronto-parallel surface is ``gsd_m`` per
pixel there. Test views are a separate rig with other positions (half-step azimuths, in-between
heights, another random stream).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from damagemap.cameras import Camera, look_at
from damagemap.synth.cracks import Crack, CrackField, StripRegion, earlier, make_cracks
from damagemap.synth.geometry import Box
from damagemap.synth.markers import Marker, ground_markers, wall_markers
from damagemap.synth.render import World

PIER = Box((-0.3, -0.3, 0.0), (0.3, 0.3, 1.2))
WALL = Box((-1.0, 0.0, 0.0), (1.0, 0.15, 1.2))
GROUND_HALF_M = 4.0
MARKER_SIZE_M = 0.10


@dataclass(frozen=True)
class SceneSpec:
    """What :func:`build` returns: the world (geometry, cracks, markers) and its kind."""

    kind: str
    world: World
    cracks: list[Crack]
    markers: list[Marker]


def focal_px(width: int) -> float:
    return 500.0 * width / 480.0


def build(kind: str, *, seed: int, gsd_m: float, markers: bool, crack_width_mm: tuple[float, float],
          n_cracks: int | None, stage: float = 1.0) -> SceneSpec:
    """Geometry, cracks and markers of a scene (no cameras). Raises ValueError for a bad kind.

    ``stage`` < 1 gives the cracks at that stage of their growth (:func:`~damagemap.synth.cracks.earlier`),
    laid out as at ``stage = 1``: the random draws are the same, the cracks are cut after."""
    rng = np.random.default_rng([seed, 1])
    widths = (crack_width_mm[0] / 1000.0, crack_width_mm[1] / 1000.0)
    if kind == "pier":
        box = PIER
        mk = (ground_markers(n=5, radius_m=0.64, size_m=MARKER_SIZE_M, rng=np.random.default_rng([seed, 4]))
              if markers else [])
        region = StripRegion(0.0, box.perimeter, 0.10, 1.10, periodic=True)
        cracks = make_cracks(box, region, rng, n=6 if n_cracks is None else n_cracks, width_range_m=widths,
                             require_edge_crossing=True)
    elif kind == "wall":
        box = WALL
        # a row of markers along the foot of the wall, below the band where cracks are drawn
        mk = wall_markers(centers_xz=[(-0.8, 0.16), (-0.27, 0.16), (0.27, 0.16), (0.8, 0.16)], y_face=0.0,
                          size_m=MARKER_SIZE_M) if markers else []
        s0, s1 = box.face_s_range("-y")
        region = StripRegion(s0 + 0.22, s1 - 0.22, 0.27, 1.12, periodic=False)
        cracks = make_cracks(box, region, rng, n=5 if n_cracks is None else n_cracks, width_range_m=widths)
    else:
        raise ValueError(kind)
    cracks = [earlier(c, stage, box) for c in cracks]
    world = World(box=box, ground_half_m=GROUND_HALF_M, cracks=CrackField(cracks), markers=mk, seed=seed,
                  feature_m=gsd_m)
    return SceneSpec(kind, world, cracks, mk)


def _jitter_pose(rng: np.random.Generator, eye, target, roll_deg: float) -> np.ndarray:
    pose = look_at(np.asarray(eye), np.asarray(target))
    r = math.radians(rng.uniform(-roll_deg, roll_deg))
    c, s = math.cos(r), math.sin(r)
    roll = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    return pose @ roll


def pier_rig(n: int, *, dist_m: float, rng: np.random.Generator, test: bool = False) -> list[np.ndarray]:
    """``n`` camera-to-world poses orbiting the pier ``dist_m`` from its faces."""
    if n <= 0:
        return []
    radius = 0.3 + dist_m
    low, mid, top = (0.30, 0.08), (0.70, 0.55), (1.30, 0.95)  # (eye height, target height) in m
    if test:
        rings = [(0.50, 0.30), (1.00, 0.80)][: 1 if n < 2 else 2]
    else:
        # below 12 views: low + mid (each point of every crack in >= 2 of 8 views; low + top: 11 %)
        rings = [mid] if n < 4 else [low, mid] if n < 12 else [low, mid, top]
    counts = [n // len(rings) + (1 if i < n % len(rings) else 0) for i in range(len(rings))]
    poses = []
    for r, ((z_eye, z_target), m) in enumerate(zip(rings, counts)):
        phase = (0.5 if test else 0.0) + r / len(rings)
        for k in range(m):
            az = 2 * math.pi * (k + phase) / m + rng.uniform(-0.05, 0.05)
            rad = radius * rng.uniform(0.96, 1.04)
            eye = [rad * math.cos(az), rad * math.sin(az), z_eye + rng.uniform(-0.03, 0.03)]
            target = [rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), z_target + rng.uniform(-0.03, 0.03)]
            poses.append(_jitter_pose(rng, eye, target, 2.0))
    return poses


def wall_rig(n: int, *, dist_m: float, rng: np.random.Generator, test: bool = False) -> list[np.ndarray]:
    """``n`` poses in front of the wall on a gently curved arc, heights cycling over 3 levels."""
    if n <= 0:
        return []
    levels = (0.32, 0.62, 0.92) if not test else (0.47, 0.77)
    poses = []
    for k in range(n):
        u = -1.0 + 2.0 * (k + (0.5 if test else 0.0)) / max(n - (0 if test else 1), 1)
        x = 0.75 * u
        y = -dist_m * (1.0 + 0.12 * u * u)
        z = levels[k % len(levels)] + rng.uniform(-0.04, 0.04)
        target = [0.85 * x + rng.uniform(-0.05, 0.05), 0.0, z + rng.uniform(-0.08, 0.04)]
        poses.append(_jitter_pose(rng, [x + rng.uniform(-0.02, 0.02), y, z], target, 2.0))
    return poses


def cameras_for(kind: str, n: int, *, size: tuple[int, int], gsd_m: float, seed: int, test: bool) -> list[Camera]:
    w, h = size
    f = focal_px(w)
    rng = np.random.default_rng([seed, 2 if not test else 3])
    rig = pier_rig if kind == "pier" else wall_rig
    return [Camera(w, h, f, f, w / 2.0, h / 2.0, p) for p in rig(n, dist_m=gsd_m * f, rng=rng, test=test)]
