"""Undistortion keeps size and intrinsics and inverts the camera's distortion."""

from __future__ import annotations

import numpy as np
import pytest

from damagemap.cameras import Camera
from damagemap.sfm.undistort import pinhole, undistort_image


def pattern(xy: np.ndarray) -> np.ndarray:
    return (np.sin(xy[..., 0] * 9.0) * np.cos(xy[..., 1] * 7.0)).astype(np.float32)


@pytest.mark.parametrize("dist", [(-0.12, 0.03, 0.0, 0.0), (0.05, -0.01, 0.002, -0.003)])
def test_undistort_inverts_distortion(dist) -> None:
    cam = Camera(200, 150, 180.0, 182.0, 101.3, 74.2, np.eye(4), model="OPENCV", distortion=dist)
    uv = cam.pixel_centers()
    distorted = pattern(cam.pixel_to_normalized(uv))  # what the distorting camera sees
    ideal = pattern(pinhole(cam).pixel_to_normalized(uv))  # what a pinhole camera sees
    out = undistort_image(distorted, cam)
    assert out.shape == distorted.shape
    inner = (slice(15, -15), slice(15, -15))
    err = np.abs(out[inner] - ideal[inner])
    assert err.max() < 0.01 and np.abs(distorted[inner] - ideal[inner]).max() > 0.05


def test_undistort_identity_and_size_check() -> None:
    cam = Camera(20, 10, 30.0, 30.0, 10.0, 5.0, np.eye(4))
    img = np.arange(200, dtype=np.uint8).reshape(10, 20)
    np.testing.assert_array_equal(undistort_image(img, cam), img)
    with pytest.raises(ValueError, match="image is 10x20"):
        undistort_image(img.T, cam)


def test_undistort_nearest_keeps_depth_values() -> None:
    """Depth maps are resampled nearest-neighbour: no value between a near and a far surface."""
    cam = Camera(200, 150, 180.0, 182.0, 101.3, 74.2, np.eye(4), model="OPENCV", distortion=(-0.12, 0.03, 0.0, 0.0))
    depth = np.where(np.arange(200)[None, :] < 100, 1.0, 5.0).astype(np.float32).repeat(150, axis=0)
    near = undistort_image(depth, cam, nearest=True)
    assert set(np.unique(near)) <= {0.0, 1.0, 5.0} and (near == 1.0).sum() > 5000 and (near == 5.0).sum() > 5000
    blended = undistort_image(depth, cam)
    assert ((blended > 1.01) & (blended < 4.99)).sum() > 0  # bilinear mixes the two surfaces at the edge
