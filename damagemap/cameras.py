"""The one camera model of damagemap: pinhole with optional OpenCV radial-tangential distortion.

Conventions (used by every other module):

- ``world_from_camera`` is a 4x4 camera-to-world matrix in **OpenGL axes** (x right, y up,
  z backwards), as in nerfstudio's transforms.json. The camera looks along its -z axis.
  ``cv_world_from_camera`` is the same pose in **OpenCV axes** (x right, y down, z forward), used
  for projection; the two differ by ``OPENGL_FROM_OPENCV = diag(1, -1, -1)`` on the camera side.
- Pixel coordinates ``uv`` are continuous with the origin at the top-left *corner* of the image:
  the centre of pixel (row i, column j) is ``(j + 0.5, i + 0.5)``. ``cx, cy`` use the same origin.
  (COLMAP uses the same origin; see :mod:`damagemap.sfm` for importers.)
- Depth is **z-depth**: distance along the optical axis, in scene units, positive in front.
- Distortion (``model == "OPENCV"``): ``k1, k2, p1, p2, k3`` (OpenCV's five-coefficient order:
  radial ``1 + k1 r^2 + k2 r^4 + k3 r^6``, tangential ``p1, p2``) applied to normalised
  coordinates exactly as OpenCV's ``projectPoints`` does. A four-tuple means ``k3 = 0``.

All arrays are numpy float64 unless said otherwise; shapes are given as ``(N, 3)`` etc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal

import numpy as np

from damagemap.errors import InputError

CameraModel = Literal["PINHOLE", "OPENCV"]
CAMERA_MODELS: tuple[str, ...] = ("PINHOLE", "OPENCV")

#: Right-multiplying a camera-to-world matrix by this flips the camera's y and z axes, which turns
#: OpenGL camera axes into OpenCV camera axes and back (it is its own inverse).
OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


def check_pose(matrix: np.ndarray, *, source: str = "pose") -> np.ndarray:
    """Return ``matrix`` as a float64 4x4 rigid transform, or raise :class:`InputError`.

    Accepts 3x4 or 4x4. Rejects non-finite entries and rotations that are not orthonormal with
    determinant +1 (tolerance 1e-3, enough for poses printed with 6 decimals).
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4):
        raise InputError(f"{source}: expected a 4x4 or 3x4 matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise InputError(f"{source}: pose contains NaN or infinity")
    rot = m[:3, :3]
    if abs(np.linalg.det(rot) - 1.0) > 1e-3 or not np.allclose(rot.T @ rot, np.eye(3), atol=1e-3):
        raise InputError(f"{source}: pose rotation is not a rotation (singular, scaled or mirrored)")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InputError(f"{source}: last row of the pose must be [0, 0, 0, 1]")
    return m


@dataclass(frozen=True)
class Camera:
    """A calibrated, posed camera.

    Attributes:
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels; cx, cy: principal point (pixel-corner origin).
        world_from_camera: (4, 4) camera-to-world, OpenGL axes, scene units.
        model: "PINHOLE" or "OPENCV".
        distortion: (k1, k2, p1, p2, k3), OpenCV order (a 4-tuple is read as k3 = 0); all zero
            for PINHOLE.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray = field(repr=False)
    model: CameraModel = "PINHOLE"
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.model not in CAMERA_MODELS:
            raise InputError(f"unknown camera model {self.model!r} (expected one of {CAMERA_MODELS})")
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"image size must be positive, got {self.width}x{self.height}")
        for name in ("fx", "fy", "cx", "cy"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"intrinsic {name} is not finite")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"focal length must be positive, got fx={self.fx}, fy={self.fy}")
        object.__setattr__(self, "world_from_camera", check_pose(self.world_from_camera))
        dist = tuple(float(d) for d in self.distortion)
        if len(dist) not in (4, 5):
            raise InputError(f"distortion must be (k1, k2, p1, p2[, k3]), got {len(dist)} values")
        if not all(math.isfinite(d) for d in dist):
            raise InputError("distortion coefficients must be finite")
        object.__setattr__(self, "distortion", dist + (0.0,) * (5 - len(dist)))

    # ---- derived quantities -------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix (pixel-corner origin)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return self.world_from_camera[:3, 3].copy()

    @property
    def cv_world_from_camera(self) -> np.ndarray:
        """(4, 4) camera-to-world with OpenCV camera axes (z forward, y down)."""
        return self.world_from_camera @ OPENGL_FROM_OPENCV

    @property
    def cv_camera_from_world(self) -> np.ndarray:
        """(4, 4) world-to-camera with OpenCV camera axes (what COLMAP and OpenCV call [R|t])."""
        return np.linalg.inv(self.cv_world_from_camera)

    @property
    def optical_axis(self) -> np.ndarray:
        """(3,) unit viewing direction in world coordinates (camera -z in OpenGL axes)."""
        return -self.world_from_camera[:3, 2]

    @property
    def has_distortion(self) -> bool:
        return self.model == "OPENCV" and any(d != 0.0 for d in self.distortion)

    def with_pose(self, world_from_camera: np.ndarray) -> Camera:
        return replace(self, world_from_camera=world_from_camera)

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (e.g. 0.5 for half resolution)."""
        w, h = max(1, round(self.width * factor)), max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return replace(self, width=w, height=h, fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy)

    # ---- pixels <-> normalised image coordinates --------------------------------------
    def pixel_centers(self, stride: int = 1, rows: tuple[int, int] | None = None) -> np.ndarray:
        """(H', W', 2) pixel-centre coordinates ``(u, v)`` on a grid of every ``stride``-th pixel
        (only image rows ``rows = (r0, r1)``, r0 a multiple of ``stride``, when given)."""
        r0, r1 = (0, self.height) if rows is None else rows
        u = np.arange(0, self.width, stride, dtype=np.float64) + 0.5
        v = np.arange(r0, r1, stride, dtype=np.float64) + 0.5
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv], axis=-1)

    def _radial(self, r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``1 + k1 r^2 + k2 r^4 + k3 r^6`` and its derivative with respect to ``r^2``."""
        k1, k2, _, _, k3 = self.distortion
        return 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)), k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)

    def _distort(self, xy: np.ndarray) -> np.ndarray:
        _, _, p1, p2, _ = self.distortion
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = self._radial(r2)[0]
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def _undistort(self, xy_d: np.ndarray, iterations: int = 20, newton: int = 3) -> np.ndarray:
        """Invert :meth:`_distort`: fixed-point iteration (as OpenCV's undistortPoints), then
        Newton steps on the 2x2 system. The fixed point converges slowly where the distortion is
        strong (an image corner with k1 = -0.19, k2 = -0.05 was still 0.03 px off after 20 steps,
        found by the hypothesis test of tests/test_cameras.py); Newton's steps finish it."""
        _, _, p1, p2, _ = self.distortion
        xy = xy_d.copy()
        for _ in range(iterations):
            x, y = xy[..., 0], xy[..., 1]
            r2 = x * x + y * y
            radial = self._radial(r2)[0]
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            xy = np.stack([(xy_d[..., 0] - dx) / radial, (xy_d[..., 1] - dy) / radial], axis=-1)
        for _ in range(newton):
            x, y = xy[..., 0], xy[..., 1]
            r2 = x * x + y * y
            radial, slope = self._radial(r2)
            g = 2.0 * slope  # d(radial)/dx = g x, d(radial)/dy = g y
            res = self._distort(xy) - xy_d
            a = radial + g * x * x + 2.0 * p1 * y + 6.0 * p2 * x  # d xd / dx
            b = g * x * y + 2.0 * p1 * x + 2.0 * p2 * y            # d xd / dy = d yd / dx
            d = radial + g * y * y + 6.0 * p1 * y + 2.0 * p2 * x   # d yd / dy
            det = a * d - b * b
            ok = np.isfinite(det) & (np.abs(det) > 1e-12)
            safe = np.where(ok, det, 1.0)
            step = np.stack([(d * res[..., 0] - b * res[..., 1]) / safe,
                             (a * res[..., 1] - b * res[..., 0]) / safe], axis=-1)
            xy = xy - np.where(ok[..., None], step, 0.0)
        return xy

    def pixel_to_normalized(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) pixels -> (..., 2) undistorted normalised coordinates (OpenCV: x right, y down)."""
        uv = np.asarray(uv, dtype=np.float64)
        xy = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], axis=-1)
        return self._undistort(xy) if self.has_distortion else xy

    def normalized_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        xy = self._distort(xy) if self.has_distortion else xy
        return np.stack([xy[..., 0] * self.fx + self.cx, xy[..., 1] * self.fy + self.cy], axis=-1)

    # ---- rays and projection -------------------------------------------------------------
    def rays(self, uv: np.ndarray, *, unit: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """World rays through pixels ``uv`` (..., 2).

        Returns ``origins`` (..., 3) and ``directions`` (..., 3). With ``unit=False`` a direction's
        component along the optical axis is 1, so ``origin + z_depth * direction`` is the surface
        point of a z-depth; with ``unit=True`` directions are unit vectors (for volume rendering).
        This is the only ray generator in damagemap.
        """
        xy = self.pixel_to_normalized(uv)
        d_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)  # OpenCV axes
        pose = self.cv_world_from_camera
        d_world = d_cam @ pose[:3, :3].T
        if unit:
            d_world = d_world / np.linalg.norm(d_world, axis=-1, keepdims=True)
        origins = np.broadcast_to(pose[:3, 3], d_world.shape).copy()
        return origins, d_world

    @cached_property
    def _cv_camera_from_world(self) -> np.ndarray:
        """:attr:`cv_camera_from_world`, inverted once per camera (read-only): project() is called
        ~70,000 times in one extract and inverted the pose each time before."""
        m = self.cv_camera_from_world
        m.flags.writeable = False
        return m

    def world_to_camera_cv(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) points in OpenCV camera axes (z = depth)."""
        m = self._cv_camera_from_world
        return np.asarray(points, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) world points. Returns ``uv`` (N, 2) pixels and ``z`` (N,) z-depth.

        Points behind the camera get ``z <= 0``; their ``uv`` is meaningless (callers test ``z``).
        """
        u, v, z = self.project_uvz(points)
        return np.stack([u, v], axis=-1), z

    def project_uvz(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`project` as three (N,) arrays ``u``, ``v``, ``z``, bitwise the same values,
        without the (N, 2) copies (the voting kernel's hot path)."""
        pc = self.world_to_camera_cv(points)
        z = pc[:, 2]
        safe = np.where(np.abs(z) > 1e-12, z, 1e-12)
        x, y = pc[:, 0] / safe, pc[:, 1] / safe
        if self.has_distortion:
            xy = self._distort(np.stack([x, y], axis=-1))
            x, y = xy[:, 0], xy[:, 1]
        return x * self.fx + self.cx, y * self.fy + self.cy, z

    def depth_to_points(self, depth: np.ndarray, *, stride: int = 1,
                        rows: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Back-project an (H, W) z-depth map. Returns world points (M, 3) and their (M, 2) pixel
        indices ``(row, col)`` for pixels with a finite, positive depth. ``rows = (r0, r1)`` (r0 a
        multiple of ``stride``) back-projects only those image rows, bitwise the same points as
        the full map's (memory-banded fusion, damagemap.fusion.points)."""
        if depth.shape != (self.height, self.width):
            raise InputError(f"depth map is {depth.shape[1]}x{depth.shape[0]}, image is {self.width}x{self.height}")
        r0, r1 = (0, self.height) if rows is None else rows
        d = depth[r0:r1:stride, ::stride]
        uv = self.pixel_centers(stride, rows=(r0, r1))
        ok = np.isfinite(d) & (d > 0)
        origins, dirs = self.rays(uv[ok])
        rows_, cols = np.nonzero(ok)
        return origins + dirs * d[ok][:, None], np.stack([rows_ * stride + r0, cols * stride], axis=-1)

    def ground_sampling_distance(self, z: np.ndarray) -> np.ndarray:
        """Size on a fronto-parallel surface of one pixel at z-depth ``z`` (scene units)."""
        return np.asarray(z, dtype=np.float64) / math.sqrt(self.fx * self.fy)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) camera-to-world (OpenGL axes) of a camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking along up: pick any perpendicular
        right = np.cross(forward, [1.0, 0.0, 0.0] if abs(forward[0]) < 0.9 else [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, -forward, eye
    return m
