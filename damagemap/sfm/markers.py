"""Metric scale and up direction from ArUco markers of known size seen by posed cameras.

Contract:

- :func:`detect_markers` (H, W[, 3]) uint8 image -> ``{id: (4, 2) corners}`` in damagemap pixels
  (pixel-corner origin: OpenCV's pixel-centre coordinates + 0.5), corners in OpenCV's order
  (top-left, top-right, bottom-right, bottom-left of the marker image), sub-pixel refined.
- :func:`triangulate_markers` cameras + detections -> ``{id: (4, 3) corners}`` in the cameras'
  frame (scene units): each corner is the least-squares intersection of its rays, with views
  whose reprojection error exceeds ``max_reproj_px`` dropped; a corner needs 2 views.
- :func:`marker_frame` -> the similarity ``x_new = scale * R @ x + t`` that makes the frame
  metric (``scale = size_m / measured side``, the median over markers) and z-up. Up is the mean
  "up" axis of the cameras (photos are taken roughly upright), replaced by the markers' normal
  when the markers lie within 30 deg of horizontal (markers on the ground; with 3 or more
  coplanar markers, the normal of the plane fitted to all their corners); ground markers also
  put z = 0 on their plane. Otherwise z = 0 is the 1st percentile of the sparse points' height.
  x, y are centred on the mean camera centre.
- :func:`apply_marker_scale` runs the three on a :class:`PoseSet` and an image folder, and falls
  back to unknown scale (said so in its report) when no marker is triangulated.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from damagemap.cameras import Camera
from damagemap.errors import InputError
from damagemap.sfm.poses import PoseSet

GROUND_MAX_TILT_DEG = 30.0


def _dictionary(name: str):
    import cv2

    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise InputError(f"unknown ArUco dictionary {name!r} (e.g. DICT_4X4_50, DICT_5X5_100, DICT_6X6_250)")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def detect_markers(image: np.ndarray, *, dictionary: str = "DICT_4X4_50") -> dict[int, np.ndarray]:
    """ArUco markers in one image: ``{id: (4, 2) float64 corners}`` (pixel-corner origin).

    OpenCV finds and decodes the markers; each corner is then the intersection of straight
    lines fitted to the 50 % crossings of the black square's four edges (:func:`refine_corners`):
    OpenCV's own sub-pixel refinement (cornerSubPix, made for X-corners) is 0.1-0.25 px off on
    these L-shaped corners in the area-sampled test markers, against 0.01-0.05 px for the edge
    fit; 0.25 px is ~0.6 % of a 40 px marker. Markers whose edges cannot be fitted are dropped.
    """
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    corners, ids, _ = cv2.aruco.ArucoDetector(_dictionary(dictionary), cv2.aruco.DetectorParameters()).detectMarkers(grey)
    if ids is None:
        return {}
    found: dict[int, list[np.ndarray]] = {}
    for c, i in zip(corners, ids.ravel()):
        found.setdefault(int(i), []).append(c.reshape(4, 2).astype(np.float64) + 0.5)
    out = {}
    for mid, cs in found.items():
        if len(cs) != 1:  # the same id twice in one image is ambiguous
            continue
        refined = refine_corners(grey, cs[0])
        if refined is not None:
            out[mid] = refined
    return out


def _edge_points(grey: np.ndarray, a: np.ndarray, b: np.ndarray, *, half_px: float, step_px: float,
                 samples: int, margin: float) -> np.ndarray:
    """Sub-pixel points of the dark/bright edge near segment a-b: (K, 2), K <= samples."""
    from scipy.ndimage import map_coordinates

    d = b - a
    length = float(np.linalg.norm(d))
    d = d / length
    normal = np.array([-d[1], d[0]])
    offs = np.arange(-half_px, half_px + 1e-9, step_px)
    base = a[None] + np.linspace(margin, 1.0 - margin, samples)[:, None] * length * d[None]  # (S, 2)
    q = base[:, None, :] + offs[None, :, None] * normal[None, None, :]  # (S, O, 2)
    # damagemap pixels (corner origin) -> array indices (centre origin): -0.5
    prof = map_coordinates(grey, [q[..., 1].ravel() - 0.5, q[..., 0].ravel() - 0.5], order=1,
                           mode="nearest").reshape(q.shape[:2])
    pts = []
    for p0, pr in zip(base, prof):
        lo, hi = pr.min(), pr.max()
        if hi - lo < 20.0:  # no edge contrast here (8-bit levels)
            continue
        sign = np.sign(pr - 0.5 * (lo + hi))
        cross = np.nonzero(sign[:-1] != sign[1:])[0]
        if len(cross) == 0:
            continue
        j = cross[np.argmin(np.abs(offs[cross]))]
        frac = (0.5 * (lo + hi) - pr[j]) / (pr[j + 1] - pr[j])
        pts.append(p0 + (offs[j] + frac * step_px) * normal)
    return np.array(pts).reshape(-1, 2)


def refine_corners(grey: np.ndarray, corners: np.ndarray, *, half_px: float = 3.0, step_px: float = 0.25,
                   samples: int = 24, margin: float = 0.15) -> np.ndarray | None:
    """(4, 2) corners of a dark quadrilateral on a bright surround, refined to sub-pixel.

    Along each edge (ends trimmed by ``margin``), ``samples`` intensity profiles ``half_px``
    either side of the edge give the 50 % level crossings (exact for area-sampled step edges);
    a total-least-squares line through them per edge, and adjacent lines intersected, give the
    corners. None when an edge has fewer than 4 points or two edges are parallel.
    """
    g = np.asarray(grey, dtype=np.float64)
    lines = []
    for k in range(4):
        pts = _edge_points(g, corners[k], corners[(k + 1) % 4], half_px=half_px, step_px=step_px,
                           samples=samples, margin=margin)
        if len(pts) < 4:
            return None
        c = pts.mean(axis=0)
        lines.append((c, np.linalg.svd(pts - c)[2][0]))
    out = []
    for k in range(4):  # corner k joins edge k-1 (into it) and edge k (out of it)
        (c1, d1), (c2, d2) = lines[(k - 1) % 4], lines[k]
        a = np.stack([d1, -d2], axis=1)
        if abs(np.linalg.det(a)) < 1e-3:
            return None
        s = np.linalg.solve(a, c2 - c1)
        out.append(c1 + s[0] * d1)
    out = np.array(out)
    if np.max(np.linalg.norm(out - corners, axis=1)) > 3.0:  # a line fitted to something else
        return None
    return out


def _ray_intersection(cameras: list[Camera], uvs: np.ndarray) -> np.ndarray | None:
    a, b = np.zeros((3, 3)), np.zeros(3)
    for cam, uv in zip(cameras, uvs):
        o, d = cam.rays(uv[None], unit=True)
        p = np.eye(3) - np.outer(d[0], d[0])
        a += p
        b += p @ o[0]
    if np.linalg.cond(a) > 1e8:  # (nearly) parallel rays
        return None
    return np.linalg.solve(a, b)


def triangulate_point(cameras: list[Camera], uvs: np.ndarray, *, max_reproj_px: float = 2.0) -> np.ndarray | None:
    """Least-squares intersection of the rays through ``uvs`` (K, 2) of ``cameras`` (K).

    While the worst view's reprojection error exceeds ``max_reproj_px`` it is dropped and the
    point solved again; None when fewer than 2 views remain or the rays are (nearly) parallel.
    """
    cams, uvs = list(cameras), np.asarray(uvs, dtype=np.float64)
    while len(cams) >= 2:
        x = _ray_intersection(cams, uvs)
        if x is None:
            return None
        err = []
        for c, uv in zip(cams, uvs):
            proj, z = c.project(x[None])
            err.append(np.linalg.norm(proj[0] - uv) if z[0] > 0 else np.inf)
        worst = int(np.argmax(err))
        if err[worst] <= max_reproj_px:
            return x
        cams.pop(worst)
        uvs = np.delete(uvs, worst, axis=0)
    return None


def triangulate_markers(cameras: list[Camera], detections: list[dict[int, np.ndarray]],
                        *, max_reproj_px: float = 2.0) -> dict[int, np.ndarray]:
    """``{id: (4, 3) corners}`` for markers whose four corners triangulate (scene units)."""
    ids = sorted({i for det in detections for i in det})
    out = {}
    for mid in ids:
        views = [(cam, det[mid]) for cam, det in zip(cameras, detections) if mid in det]
        if len(views) < 2:
            continue
        corners = []
        for k in range(4):
            x = triangulate_point([v[0] for v in views], np.array([v[1][k] for v in views]), max_reproj_px=max_reproj_px)
            if x is None:
                break
            corners.append(x)
        if len(corners) == 4:
            out[mid] = np.array(corners)
    return out


def marker_side(corners: np.ndarray) -> float:
    """Side of a square from its (4, 3) corners: the mean of 4 sides and 2 diagonals / sqrt 2."""
    c = np.asarray(corners)
    sides = [np.linalg.norm(c[(k + 1) % 4] - c[k]) for k in range(4)]
    diags = [np.linalg.norm(c[2] - c[0]) / np.sqrt(2.0), np.linalg.norm(c[3] - c[1]) / np.sqrt(2.0)]
    return float(np.mean(sides + diags))


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c < -1.0 + 1e-12:  # opposite: turn half-way round any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def marker_frame(poses: PoseSet, markers: dict[int, np.ndarray], *, size_m: float | None,
                 set_up: bool = True) -> tuple[float, np.ndarray, np.ndarray, dict[str, Any]]:
    """Similarity (scale, R, t) to the metric z-up frame, and a report (see module docstring)."""
    centers = poses.centers
    cam_up = np.mean([c.world_from_camera[:3, 1] for c in poses.cameras], axis=0)
    cam_up /= np.linalg.norm(cam_up)
    report: dict[str, Any] = {"num_markers": len(markers)}
    scale = 1.0
    if markers and size_m is not None:
        per_marker = np.array([size_m / marker_side(c) for c in markers.values()])
        scale = float(np.median(per_marker))
        report.update(scale=scale, marker_ids=sorted(markers),
                      scale_spread=float((per_marker.max() - per_marker.min()) / scale))
    up, ground = cam_up, False
    if markers:
        normals = []
        for c in markers.values():
            n = np.cross(c[3] - c[0], c[1] - c[0])  # ey x ex: out of the surface the marker lies on
            normals.append(n / np.linalg.norm(n))
        normal = np.mean(normals, axis=0)
        normal /= np.linalg.norm(normal)
        pts = np.concatenate(list(markers.values()))
        if len(markers) >= 3:  # coplanar markers spread out: their common plane is much better
            _, sv, vt = np.linalg.svd(pts - pts.mean(0))
            if sv[2] < 0.05 * sv[1] and abs(np.dot(vt[2], normal)) > np.cos(np.radians(20.0)):
                normal = vt[2] * np.sign(np.dot(vt[2], normal))
        if np.dot(normal, centers.mean(0) - np.mean([c.mean(0) for c in markers.values()], axis=0)) < 0:
            normal = -normal
        if np.degrees(np.arccos(np.clip(np.dot(normal, cam_up), -1, 1))) < GROUND_MAX_TILT_DEG:
            up, ground = normal, True
        else:  # markers on a wall: up is perpendicular to their normal
            up = cam_up - np.dot(cam_up, normal) * normal
            up /= np.linalg.norm(up)
    rot = _rotation_between(up, np.array([0.0, 0.0, 1.0])) if set_up else np.eye(3)
    if ground:
        z0 = float(np.median([(rot @ p)[2] for c in markers.values() for p in c]))
    elif poses.points is not None and len(poses.points) > 10:
        z0 = float(np.percentile(poses.points @ rot[2], 1.0))
    else:
        z0 = 0.0
    mean_c = rot @ centers.mean(0)
    t = -scale * np.array([mean_c[0], mean_c[1], z0])
    report["up_from"] = "ground markers" if ground else "cameras"
    return scale, rot, t, report


def apply_marker_scale(poses: PoseSet, image_dir: str | Path, *, size_m: float, dictionary: str = "DICT_4X4_50",
                       set_up: bool = True, progress: Callable[[int, int], None] | None = None) -> tuple[PoseSet, dict]:
    """Detect, triangulate and apply the marker frame. Falls back to scene units (with a warning
    and ``report["reason"]``) when no marker is triangulated."""
    from damagemap.scene import read_image

    if not size_m > 0:
        raise InputError(f"marker size must be positive, got {size_m}")
    _dictionary(dictionary)
    detections = []
    for k, name in enumerate(poses.names):
        detections.append(detect_markers(read_image(Path(image_dir) / name), dictionary=dictionary))
        if progress:
            progress(k + 1, len(poses.names))
    markers = triangulate_markers(poses.cameras, detections)
    seen = sorted({i for d in detections for i in d})
    scale, rot, t, report = marker_frame(poses, markers, size_m=size_m if markers else None, set_up=set_up)
    report["detections"] = int(sum(len(d) for d in detections))
    out = poses.transformed(scale, rot, t)
    if markers:
        report["corners"] = {int(i): (scale * c @ rot.T + t).tolist() for i, c in markers.items()}
        return replace(out, units="m", scale_source="markers"), report
    report["reason"] = (f"no {dictionary} marker found in the images" if not seen
                        else f"markers {seen} were not seen in 2 or more registered views")
    warnings.warn(f"{image_dir}: {report['reason']}; the scene stays in scene units", stacklevel=2)
    return replace(out, units="scene units", scale_source="unknown"), report
