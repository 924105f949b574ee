"""The field's normalised frame and what the ``auto`` preset measures of a scene.

``FieldFrame(center, scale)`` is the similarity between the scene frame and the field's frame:
``x_field = scale * (x_scene - center)`` (no rotation, so directions are the same in both), hence a
distance along a ray is ``t_scene = t_field / scale``. The region of interest fills ``[-1, 1]^3``.
Saved in the run as ``frame.json`` (``field_from_scene``, a 4x4) so every output returns to the
scene frame and units.

:func:`analyse_scene` measures a scene from its cameras, and from its ``depth/`` maps when present:
surface points, ground sampling distance, ray depth range, whether every ray ends inside the region
(bounded) and whether exposure varies between images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from damagemap.errors import InputError


@dataclass(frozen=True)
class FieldFrame:
    center: np.ndarray  # (3,) scene units
    scale: float  # field units per scene unit

    @property
    def field_from_scene(self) -> np.ndarray:
        m = np.eye(4) * self.scale
        m[3, 3] = 1.0
        m[:3, 3] = -self.scale * np.asarray(self.center)
        return m

    def points_to_field(self, points_scene: np.ndarray) -> np.ndarray:
        return (np.asarray(points_scene, np.float64) - self.center) * self.scale

    def points_to_scene(self, points_field: np.ndarray) -> np.ndarray:
        return np.asarray(points_field, np.float64) / self.scale + self.center

    def to_json(self) -> dict:
        return {"field_from_scene": self.field_from_scene.tolist(), "center": list(map(float, self.center)),
                "scale": float(self.scale), "note": "x_field = scale * (x_scene - center); t_scene = t_field / scale"}

    @classmethod
    def from_json(cls, d: dict, *, source: str = "frame.json") -> FieldFrame:
        try:
            center, scale = np.asarray(d["center"], dtype=np.float64), float(d["scale"])
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{source}: expected 'center' (3 numbers) and 'scale'") from None
        if center.shape != (3,) or not np.all(np.isfinite(center)) or not np.isfinite(scale) or scale <= 0:
            raise InputError(f"{source}: 'center' must be 3 finite numbers and 'scale' positive")
        return cls(center, scale)


@dataclass(frozen=True)
class SceneStats:
    frame: FieldFrame
    gsd_field: float  # median ground sampling distance at the surfaces, field units
    depth_range_field: tuple[float, float]  # ray distances (near, far), field units
    bounded: bool  # every sampled ray ends on a surface inside [-1, 1]^3
    exposure_varies: bool
    source: str  # "depth maps" or "cameras"


def focus_point(centers: np.ndarray, axes: np.ndarray) -> np.ndarray | None:
    """Least-squares point closest to all optical axes, or None when they are (nearly) parallel."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in zip(centers, axes):
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ c
    evals = np.linalg.eigvalsh(a)
    if evals[0] < 0.05 * len(centers):
        return None
    return np.linalg.solve(a, b)


def _median_brightness(img: np.ndarray, valid: np.ndarray | None) -> float:
    """Median grey level (0..255) of an image's valid pixels; mid-grey when none is valid."""
    grey = (img.reshape(-1, 3) if valid is None else img[valid]).mean(axis=1)
    return float(np.median(grey)) if grey.size else 128.0


def analyse_scene(scene, images: list[np.ndarray], *, stride: int = 8, max_views: int = 24,
                  valid: list[np.ndarray | None] | None = None) -> SceneStats:
    """Measure ``scene`` (a :class:`damagemap.scene.Scene`) for the normalised frame and ``auto``;
    only the ``valid`` pixels ((H, W) bool per image, None = all; :mod:`damagemap.valid`) count."""
    from damagemap.scene import read_depth
    from damagemap.valid import without_invalid

    valid = valid or [None] * len(images)

    cams = scene.cameras
    centers = np.array([c.center for c in cams])
    axes = np.array([c.optical_axis for c in cams])
    pick = np.linspace(0, len(scene.frames) - 1, min(max_views, len(scene.frames))).round().astype(int)
    pts, dists, gsds, hit_all = [], [], [], True
    for i in np.unique(pick):
        frame = scene.frames[i]
        path = scene.depth_path(frame)
        if path is None:
            continue
        depth = read_depth(path, (frame.camera.height, frame.camera.width))
        sub = depth[::stride, ::stride]
        seen = np.ones(sub.shape, bool) if valid[i] is None else valid[i][::stride, ::stride]
        hit_all &= bool(np.isfinite(sub[seen]).all())
        depth = without_invalid(depth, valid[i])
        sub = depth[::stride, ::stride]
        p, _ = frame.camera.depth_to_points(depth, stride=stride)
        pts.append(p)
        dists.append(np.linalg.norm(p - frame.camera.center, axis=1))
        gsds.append(frame.camera.ground_sampling_distance(sub[np.isfinite(sub)]))
    f_mean = float(np.mean([np.sqrt(c.fx * c.fy) for c in cams]))
    if pts and sum(len(p) for p in pts) > 100:
        pts_all = np.concatenate(pts)
        lo, hi = np.percentile(pts_all, 5, axis=0), np.percentile(pts_all, 95, axis=0)
        d_all = np.concatenate(dists)
        gsd, near, far = float(np.median(np.concatenate(gsds))), float(np.percentile(d_all, 1)), float(np.percentile(d_all, 99))
        source = "depth maps"
        bounded = hit_all  # every sampled pixel sees a surface: no background to model
        if bounded:  # then the whole surface, not 90 % of it, must fit
            lo, hi = pts_all.min(axis=0), pts_all.max(axis=0)
    else:
        focus = focus_point(centers, axes)
        if focus is None:  # parallel axes: assume the surface one mean camera spacing ahead
            spacing = float(np.median(np.linalg.norm(centers - centers.mean(0), axis=1))) or 1.0
            focus = centers.mean(0) + axes.mean(0) * spacing
        dist = float(np.median(np.linalg.norm(centers - focus, axis=1)))
        lo, hi = focus - 0.5 * dist, focus + 0.5 * dist
        gsd, near, far, source, bounded = dist / f_mean, 0.1 * dist, 4.0 * dist, "cameras", False
    if not bounded:  # the cameras belong to the region, the background goes to the contracted shell
        lo, hi = np.minimum(lo, centers.min(0)), np.maximum(hi, centers.max(0))
    center = 0.5 * (lo + hi)
    half = float(np.max(hi - lo)) / 2.0 * (1.05 if bounded else 1.0)
    scale = 1.0 / max(half, 1e-9)
    if bounded:
        near, far = max(0.0, near * 0.8), far * 1.2
    means = np.array([_median_brightness(img, v) for img, v in zip(images, valid)], dtype=np.float64)
    exposure_varies = bool(np.std(np.log(np.maximum(means, 1.0))) > 0.25)
    return SceneStats(FieldFrame(center, scale), float(gsd * scale), (float(near * scale), float(far * scale)), bool(bounded),
                      exposure_varies, source)
