"""The images of a scene prepared for voting: cameras, crack probabilities, depth maps, colours.

A :class:`ViewSet` holds, per view ``i`` (all lists have the same length ``V``):

- ``cameras[i]``: :class:`damagemap.cameras.Camera` (OpenGL camera-to-world, pixel-corner origin);
- ``probs[i]``: (H, W) float32 crack probability in [0, 1] (NaN is read as 0, values clipped);
- ``depths[i]``: (H, W) float32 z-depth in scene units, NaN where there is no surface;
- ``colors[i]``: (H, W, 3) uint8 RGB, or ``colors is None`` when colours were not loaded;
- ``names[i]``: the image stem (key of ``masks/`` and ``depth/``);
- ``valid[i]``: (H, W) bool of the pixels that count, None when all do, or ``valid is None``
  (:mod:`damagemap.valid`). Depths are NaN at invalid pixels, so they make no point and cast no
  vote; depths assigned later (rendered from a field, consensus) go through :meth:`ViewSet.without_invalid`.

``(H, W)`` is ``(camera.height, camera.width)`` of that view. :func:`load_views` reads a scene
folder with the readers of :mod:`damagemap.scene`; a missing or mis-sized file raises
:class:`~damagemap.errors.InputError` naming it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from damagemap.cameras import Camera
from damagemap.errors import InputError
from damagemap.scene import Scene, check_image_size, image_size, read_depth, read_image, read_probability_png
from damagemap.valid import frame_valid, without_invalid


@dataclass
class ViewSet:
    """Per-view cameras, probabilities, depths and optional colours (see the module docstring)."""

    cameras: list[Camera]
    probs: list[np.ndarray]
    depths: list[np.ndarray]
    colors: list[np.ndarray] | None
    names: list[str]
    valid: list[np.ndarray | None] | None = None

    def __post_init__(self) -> None:
        n = len(self.cameras)
        lists = {"probs": self.probs, "depths": self.depths, "names": self.names}
        if self.colors is not None:
            lists["colors"] = self.colors
        if self.valid is not None:
            lists["valid"] = self.valid
        for key, values in lists.items():
            if len(values) != n:
                raise ValueError(f"ViewSet.{key} has {len(values)} entries, cameras has {n}")
        self.probs = [_as_probability(p) for p in self.probs]
        self.depths = [np.asarray(d, dtype=np.float32) for d in self.depths]
        for i, cam in enumerate(self.cameras):
            shape = (cam.height, cam.width)
            if self.probs[i].shape != shape:
                raise ValueError(f"ViewSet.probs[{i}] ('{self.names[i]}') is {self.probs[i].shape}, camera is {shape}")
            if self.depths[i].shape != shape:
                raise ValueError(f"ViewSet.depths[{i}] ('{self.names[i]}') is {self.depths[i].shape}, "
                                 f"camera is {shape}")
            if self.colors is not None and self.colors[i].shape != shape + (3,):
                raise ValueError(f"ViewSet.colors[{i}] ('{self.names[i]}') is {self.colors[i].shape}, "
                                 f"expected {shape + (3,)}")
            if self.valid is not None and self.valid[i] is not None and self.valid[i].shape != shape:
                raise ValueError(f"ViewSet.valid[{i}] ('{self.names[i]}') is {self.valid[i].shape}, camera is {shape}")
        self.depths = self.without_invalid(self.depths)

    def __len__(self) -> int:
        return len(self.cameras)

    def without_invalid(self, depths: list[np.ndarray]) -> list[np.ndarray]:
        """``depths`` (one per view) with NaN at each view's invalid pixels."""
        if self.valid is None:
            return list(depths)
        return [without_invalid(d, v) for d, v in zip(depths, self.valid)]

    def local_frame(self) -> tuple[np.ndarray, list[Camera]]:
        """``(offset (3,), cameras)``: the cameras shifted by ``-offset``, the mean camera centre,
        so that voting on geo-referenced coordinates keeps float64's precision. Cached until
        ``cameras`` changes (the plane sweep of measure/ votes ~1,000 small grids on one ViewSet)."""
        cached = self.__dict__.get("_local_frame")
        if cached is not None and len(cached[0]) == len(self.cameras) and all(
                a is b for a, b in zip(cached[0], self.cameras)):
            return cached[1], cached[2]
        offset = np.mean([c.center for c in self.cameras], axis=0) if self.cameras else np.zeros(3)
        shifted = []
        for cam in self.cameras:
            pose = cam.world_from_camera.copy()
            pose[:3, 3] -= offset
            shifted.append(cam.with_pose(pose))
        self.__dict__["_local_frame"] = (tuple(self.cameras), offset, shifted)
        return offset, shifted

    def median_gsd(self) -> float:
        """Median over views of the ground sampling distance (scene units per pixel) at each
        view's median depth; NaN when no view has any depth."""
        values = []
        for cam, depth in zip(self.cameras, self.depths):
            finite = depth[np.isfinite(depth) & (depth > 0)]
            if finite.size:
                values.append(float(cam.ground_sampling_distance(np.median(finite))))
        return float(np.median(values)) if values else float("nan")


def seen_from(cameras, point: np.ndarray) -> list[tuple[Camera, float]]:
    """``(camera, z-depth)`` of every camera whose image frame holds the (3,) ``point`` in front of
    it (no occlusion test: a centre-of-crack check for scales such as GSD and depth range)."""
    out = []
    for cam in cameras:
        uv, z = cam.project(np.asarray(point, dtype=np.float64)[None, :])
        if z[0] > 0 and 0 <= uv[0, 0] < cam.width and 0 <= uv[0, 1] < cam.height:
            out.append((cam, float(z[0])))
    return out


def _as_probability(prob) -> np.ndarray:
    """float32 in [0, 1]; NaN becomes 0 (a new array only when something had to change)."""
    prob = np.asarray(prob, dtype=np.float32)
    if prob.size and not (np.isfinite(prob).all() and prob.min() >= 0 and prob.max() <= 1):
        prob = np.clip(np.nan_to_num(prob, nan=0.0), 0.0, 1.0)
    return prob


def load_views(scene: Scene, *, masks_dir: Path | None = None, depth_dir: Path | None = None,
               with_colors: bool = True) -> ViewSet:
    """Load every frame's crack probability (``masks/<stem>.png``), depth (``depth/<stem>.npy``
    or ``.png``) and, with ``with_colors``, its image.

    ``masks_dir`` / ``depth_dir`` default to ``scene.root / "masks"`` and ``scene.root / "depth"``.
    Every file must have the size of its image (and camera); a missing mask or depth map for a
    frame, or a size mismatch, raises :class:`InputError` naming the file. Only when
    ``depth_dir`` is None and the scene has no ``depth/`` folder at all are the depths left
    all-NaN, to be filled by the caller (e.g. depth rendered from a trained field). Each frame's
    validity mask and alpha (:mod:`damagemap.valid`) become ``valid``.
    """
    no_depth = depth_dir is None and not (scene.root / "depth").is_dir()
    cameras, probs, depths, names, valid = [], [], [], [], []
    colors: list[np.ndarray] | None = [] if with_colors else None
    for frame in scene.frames:
        cam = frame.camera
        shape = (cam.height, cam.width)
        if colors is not None:
            rgb = read_image(frame.image_path)
            check_image_size(frame.image_path, rgb.shape, cam)
            colors.append(rgb)
        elif frame.image_path.exists():
            check_image_size(frame.image_path, image_size(frame.image_path), cam)
        mask_path = scene.mask_path(frame, masks_dir)
        if not mask_path.exists():
            raise InputError(f"no crack-probability mask for frame '{frame.name}'", mask_path)
        depth_path = None if no_depth else scene.depth_path(frame, depth_dir)
        if depth_path is None and not no_depth:
            expected = Path(depth_dir or scene.root / "depth") / f"{frame.name}.npy"
            raise InputError(f"no depth map for frame '{frame.name}' (.npy or 16-bit .png)", expected)
        probs.append(read_probability_png(mask_path, shape))
        depths.append(np.full(shape, np.nan, np.float32) if no_depth else read_depth(depth_path, shape))
        cameras.append(cam)
        names.append(frame.name)
        valid.append(frame_valid(frame))
    return ViewSet(cameras=cameras, probs=probs, depths=depths, colors=colors, names=names,
                   valid=valid if any(v is not None for v in valid) else None)
