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
