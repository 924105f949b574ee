"""ArUco markers (OpenCV ``DICT_4X4_50``) lying flat on a surface, for metric scale from SfM.

A marker is a square of side ``size_m`` (the black outer border of the 6 x 6 cell ArUco pattern:
4 x 4 data bits plus a one-cell black frame) surrounded by a white quiet zone ``border`` x
``size_m`` wide. Its frame: ``origin`` is the marker image's top-left corner, ``ex`` the image's
+column direction and ``ey`` its +row direction (both unit, in the surface plane, with
``ex x ey`` pointing *into* the surface so the marker reads unmirrored from outside). The corners
in OpenCV's detector order are top-left, top-right, bottom-right, bottom-left of the marker
image: ``origin``, ``origin + s ex``, ``origin + s ex + s ey``, ``origin + s ey``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

DICTIONARY = "DICT_4X4_50"
CELLS = 6  # 4 data bits + 1-cell black frame on each side
WHITE, BLACK = 0.92, 0.05


@lru_cache(maxsize=64)
def marker_bits(marker_id: int) -> np.ndarray:
    """(6, 6) bool, True where the marker image is white (OpenCV's own rendering of the id)."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARY))
    bits = cv2.aruco.generateImageMarker(d, int(marker_id), CELLS) > 127
    bits.setflags(write=False)
    return bits


@dataclass(frozen=True)
class Marker:
    id: int
    size_m: float
    origin: np.ndarray  # (3,)
    ex: np.ndarray  # (3,)
    ey: np.ndarray  # (3,)
    border: float = 0.25  # white quiet zone, in units of size_m

    @property
    def corners(self) -> np.ndarray:
        """(4, 3) in OpenCV's detector order (TL, TR, BR, BL of the marker image)."""
        s = self.size_m
        o, ex, ey = self.origin, self.ex, self.ey
        return np.array([o, o + s * ex, o + s * ex + s * ey, o + s * ey])

    @property
    def center(self) -> np.ndarray:
        return self.origin + 0.5 * self.size_m * (self.ex + self.ey)

    @property
    def outline(self) -> np.ndarray:
        """(4, 3) corners of the white quiet zone (for keep-out tests)."""
        b = self.border * self.size_m
        o = self.origin - b * (self.ex + self.ey)
        s = self.size_m + 2 * b
        return np.array([o, o + s * self.ex, o + s * (self.ex + self.ey), o + s * self.ey])

    def to_json(self) -> dict:
        return {"id": self.id, "size_m": self.size_m, "dictionary": DICTIONARY,
                "corners": np.round(self.corners, 7).tolist()}

    def local(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N, 2) marker-image coordinates in units of size_m (0..1 inside the marker)."""
        d = np.asarray(points, dtype=np.float64) - self.origin
        return np.stack([d @ self.ex, d @ self.ey], axis=-1) / self.size_m

    def albedo(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``covered`` (N,) bool (inside the quiet zone) and grey albedo (N,) there."""
        uv = self.local(points)
        b = self.border
        covered = np.all((uv >= -b) & (uv <= 1.0 + b), axis=1)
        cell = np.floor(uv * CELLS).astype(np.int64)
        inside = np.all((cell >= 0) & (cell < CELLS), axis=1)
        bits = marker_bits(self.id)
        grey = np.full(len(uv), WHITE, dtype=np.float32)
        c = np.clip(cell, 0, CELLS - 1)
        grey[inside] = np.where(bits[c[inside, 1], c[inside, 0]], WHITE, BLACK)
        return covered, grey


def ground_markers(*, n: int, radius_m: float, size_m: float, rng: np.random.Generator,
                   first_id: int = 0) -> list[Marker]:
    """``n`` markers flat on the ground (z = 0) on a circle of ``radius_m`` round the origin,
    each turned by a random yaw. Seen from above they read unmirrored."""
    out = []
    for i in range(n):
        az = 2 * math.pi * i / n + rng.uniform(-0.1, 0.1)
        yaw = rng.uniform(0, 2 * math.pi)
        ex = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        ey = np.array([math.sin(yaw), -math.cos(yaw), 0.0])  # ex x ey = -z: into the ground
        c = radius_m * np.array([math.cos(az), math.sin(az), 0.0])
        origin = c - 0.5 * size_m * (ex + ey)
        out.append(Marker(first_id + i, size_m, origin, ex, ey))
    return out


def wall_markers(*, centers_xz: list[tuple[float, float]], y_face: float, size_m: float,
                 first_id: int = 0) -> list[Marker]:
    """Markers on a wall face ``y = y_face`` whose outside is -y (read from the front)."""
    ex = np.array([1.0, 0.0, 0.0])
    ey = np.array([0.0, 0.0, -1.0])  # ex x ey = +y: into the wall
    out = []
    for i, (x, z) in enumerate(centers_xz):
        c = np.array([x, y_face, z])
        out.append(Marker(first_id + i, size_m, c - 0.5 * size_m * (ex + ey), ex, ey))
    return out
