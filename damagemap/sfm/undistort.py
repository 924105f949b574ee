"""Undistort images in place of their size and intrinsics, with damagemap's one camera model.

``undistort_image(rgb, camera)`` returns the (H, W, C) image a PINHOLE camera with the same
``width, height, fx, fy, cx, cy`` would have taken: each output pixel centre is mapped through
:meth:`Camera.normalized_to_pixel` (which applies the OPENCV distortion) to the input image and
sampled bilinearly (cv2.remap, whose pixel centres are at integers: damagemap pixels - 0.5).
Keeping size and principal point (unlike COLMAP's undistorter, which crops a 480x360 image to
479x359 and moves cx by 0.5 px) keeps masks and depth maps of the original images aligned.
Pixels that map outside the input are black, and :func:`undistort_folder` writes a validity mask
(:mod:`damagemap.valid`) for each image that has such pixels, so no stage takes the black border
for the scene (its colour for the field, its edge for a crack).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from damagemap.cameras import Camera
from damagemap.sfm.poses import PoseSet


def pinhole(camera: Camera) -> Camera:
    """The same camera without distortion."""
    return replace(camera, model="PINHOLE", distortion=(0.0, 0.0, 0.0, 0.0))


def undistort_image(rgb: np.ndarray, camera: Camera, *, nearest: bool = False) -> np.ndarray:
    """(H, W[, C]) image of ``camera`` -> the image of :func:`pinhole` (``camera``), same size.

    ``nearest``: nearest-neighbour sampling (for depth maps, whose edges must not blend).
    """
    import cv2

    if rgb.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"image is {rgb.shape[1]}x{rgb.shape[0]}, camera is {camera.width}x{camera.height}")
    if not camera.has_distortion:
        return rgb.copy()
    uv = camera.pixel_centers().reshape(-1, 2)
    xy = np.stack([(uv[:, 0] - camera.cx) / camera.fx, (uv[:, 1] - camera.cy) / camera.fy], axis=-1)
    src = camera.normalized_to_pixel(xy).reshape(camera.height, camera.width, 2) - 0.5
    return cv2.remap(rgb, src[..., 0].astype(np.float32), src[..., 1].astype(np.float32),
                     interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def inside_input(camera: Camera, valid: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: the pixels of the undistorted image whose bilinear sample lies wholly on the
    input image (and, given the input's ``valid`` mask, wholly on its valid pixels)."""
    ones = np.ones((camera.height, camera.width), np.float32) if valid is None else valid.astype(np.float32)
    return undistort_image(ones, camera) > 1.0 - 1e-4


def undistort_folder(poses: PoseSet, src_dir: Path, dst_dir: Path,
                     progress: Callable[[int, int], None] | None = None) -> PoseSet:
    """Undistort every image of ``poses`` from ``src_dir`` into ``dst_dir`` (same names). Where an
    undistorted image has pixels off the input (or off its validity mask, undistorted too), its
    validity mask is written to ``dst_dir/valid/<name>.png`` and named in ``valid_paths``."""
    from PIL import Image

    from damagemap.scene import read_image
    from damagemap.valid import read_valid

    cams, valid_paths = [], []
    given = poses.valid_paths or [None] * len(poses.names)
    for k, (cam, name, vp) in enumerate(zip(poses.cameras, poses.names, given)):
        out = dst_dir / name
        out.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(undistort_image(read_image(src_dir / name), cam)).save(out, quality=95)
        valid = inside_input(cam, read_valid(src_dir / name, vp, (cam.height, cam.width)))
        valid_paths.append(None if valid.all() else dst_dir / "valid" / Path(name).with_suffix(".png"))
        if valid_paths[-1] is not None:
            valid_paths[-1].parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(valid.astype(np.uint8) * 255).save(valid_paths[-1])
        cams.append(pinhole(cam))
        if progress:
            progress(k + 1, len(poses.names))
    return replace(poses, cameras=cams, valid_paths=valid_paths if any(v is not None for v in valid_paths) else None)
