"""Camera model: projection, rays and axis conventions, by hand-computed cases and round trips."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.cameras import OPENGL_FROM_OPENCV, Camera, check_pose, look_at
from damagemap.errors import InputError


def _cam(model="PINHOLE", dist=(0, 0, 0, 0), pose=None, w=64, h=48):
    pose = np.eye(4) if pose is None else pose
    return Camera(w, h, 50.0, 55.0, 32.0, 24.0, pose, model=model, distortion=dist)


def test_identity_camera_looks_down_minus_z():
    cam = _cam()
    # OpenGL: the camera looks along -z; a point 2 units in front projects to the principal point.
    uv, z = cam.project(np.array([[0.0, 0.0, -2.0]]))
    assert np.allclose(uv, [[32.0, 24.0]]) and np.allclose(z, [2.0])
    # +y world is up in the image (smaller v); +x is right (larger u).
    uv, _ = cam.project(np.array([[0.2, 0.1, -2.0]]))
    assert uv[0, 0] == pytest.approx(32 + 50 * 0.1) and uv[0, 1] == pytest.approx(24 - 55 * 0.05)


def test_pixel_centre_convention():
    cam = _cam()
    uv = cam.pixel_centers()
    assert uv.shape == (48, 64, 2)
    assert tuple(uv[0, 0]) == (0.5, 0.5) and tuple(uv[2, 3]) == (3.5, 2.5)


def test_opengl_opencv_flip_is_involution():
    assert np.allclose(OPENGL_FROM_OPENCV @ OPENGL_FROM_OPENCV, np.eye(4))
    cam = _cam(pose=look_at([1, 2, 3], [0, 0, 0]))
    assert np.allclose(cam.cv_world_from_camera @ OPENGL_FROM_OPENCV, cam.world_from_camera)
    assert np.allclose(cam.optical_axis, -np.array([1, 2, 3]) / np.linalg.norm([1, 2, 3]))


def test_look_at_sees_target_at_centre():
    cam = _cam(pose=look_at([3.0, -2.0, 1.5], [0.1, 0.2, 0.3]))
    uv, z = cam.project(np.array([[0.1, 0.2, 0.3]]))
    assert np.allclose(uv, [[32.0, 24.0]]) and z[0] > 0


@settings(max_examples=60, deadline=None)
@given(
    u=st.floats(0, 64), v=st.floats(0, 48), depth=st.floats(0.01, 1e4),
    k1=st.floats(-0.2, 0.2), k2=st.floats(-0.05, 0.05), p1=st.floats(-0.01, 0.01), p2=st.floats(-0.01, 0.01),
    k3=st.floats(-0.02, 0.02), tx=st.floats(-1e6, 1e6),
)
def test_unproject_then_project_is_identity(u, v, depth, k1, k2, p1, p2, k3, tx):
    """Wherever the distortion can be inverted: a pixel inside 85 % of the distorted radius where
    the radial map r (1 + k1 r^2 + k2 r^4 + k3 r^6) folds back (beyond it no ray reaches the pixel;
    the corner of this 64 x 48, f = 50 camera reaches the fold at k1 = -0.19, k2 = -0.047)."""
    from hypothesis import assume

    r = np.linspace(0.0, 3.0, 3001)
    f = r * (1.0 + k1 * r ** 2 + k2 * r ** 4 + k3 * r ** 6)
    folds = np.flatnonzero(np.diff(f) <= 0)
    r_max = f[folds[0]] if len(folds) else np.inf
    assume(np.hypot((u - 32.0) / 50.0, (v - 24.0) / 55.0) < 0.85 * r_max)
    pose = look_at([tx, 1.0, 2.0], [tx + 0.3, 0.0, 0.0])
    cam = _cam("OPENCV", (k1, k2, p1, p2, k3), pose)
    origins, dirs = cam.rays(np.array([[u, v]]))
    pts = origins + dirs * depth
    uv, z = cam.project(pts)
    assert z[0] == pytest.approx(depth, rel=1e-6)
    # float64 positions 1e6 m from the origin still hold a millimetre-level ray.
    tol = 1e-4 + 1e-9 * abs(tx) * 50 / max(depth, 1e-2)
    assert np.allclose(uv, [[u, v]], atol=max(tol, 2e-3))


def test_unit_rays_and_depth_to_points():
    cam = _cam(pose=look_at([0, 0, 5], [0, 0, 0], up=[0, 1, 0]))
    _, d = cam.rays(cam.pixel_centers().reshape(-1, 2), unit=True)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    depth = np.full((48, 64), 5.0, dtype=np.float32)
    depth[0, 0] = np.nan
    pts, rc = cam.depth_to_points(depth)
    assert len(pts) == 48 * 64 - 1 and np.allclose(pts[:, 2], 0.0, atol=1e-9)
    with pytest.raises(InputError, match="depth map is"):
        cam.depth_to_points(np.ones((10, 10)))


def test_scaled_camera_projects_consistently():
    cam = _cam(pose=look_at([0.3, 0.2, 4], [0, 0, 0]))
    half = cam.scaled(0.5)
    p = np.array([[0.1, -0.2, 0.05]])
    assert np.allclose(half.project(p)[0], cam.project(p)[0] * 0.5)


@pytest.mark.parametrize("bad, msg", [
    (np.full((4, 4), np.nan), "NaN"),
    (np.zeros((4, 4)), "not a rotation"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "not a rotation"),
    (np.eye(3), "expected a 4x4"),
])
def test_bad_poses_are_rejected(bad, msg):
    with pytest.raises(InputError, match=msg):
        check_pose(bad)


def test_unknown_model_rejected():
    with pytest.raises(InputError, match="unknown camera model"):
        _cam(model="FISHEYE")


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.booleans())
def test_project_uvz_is_project_bitwise(seed, distorted):
    rng = np.random.default_rng(seed)
    dist = tuple(rng.uniform(-0.1, 0.1, 4)) if distorted else (0, 0, 0, 0)
    cam = _cam("OPENCV" if distorted else "PINHOLE", dist, look_at([0.3, -1.0, 2.0], [0.0, 0.0, 0.0]))
    pts = rng.normal(0, 2, (500, 3))
    uv, z = cam.project(pts)
    u, v, z2 = cam.project_uvz(pts)
    assert np.array_equal(uv[:, 0], u) and np.array_equal(uv[:, 1], v) and np.array_equal(z, z2)


def test_undistort_converges_up_to_the_fold():
    """Strong barrel distortion (k1 = -0.19, k2 = -0.047): at 99 % of the radius where the radial
    map folds, the fixed-point iteration alone left the pixel 2.3e-3 px off after 20 steps;
    Newton's steps after it bring the round trip under 1e-6 px."""
    k1, k2 = -0.1875, -0.046875
    r = np.linspace(0.0, 3.0, 3001)
    f = r * (1.0 + k1 * r ** 2 + k2 * r ** 4)
    r_max = f[np.flatnonzero(np.diff(f) <= 0)[0]]
    cam = _cam("OPENCV", (k1, k2, 0.0, 0.0))
    for frac in (0.5, 0.9, 0.99):
        xy_d = np.array([[frac * r_max / np.sqrt(2.0), frac * r_max / np.sqrt(2.0)]])
        assert np.abs(cam._distort(cam._undistort(xy_d)) - xy_d).max() * cam.fx < 1e-6, frac


@pytest.mark.parametrize("dist", [(-0.12, 0.03, 0.001, -0.002), (-0.12, 0.03, 0.001, -0.002, -0.015),
                                  (0.05, -0.2, -0.003, 0.002, 0.3)])
def test_projection_is_opencvs(dist):
    """The one camera model against cv2.projectPoints with the same five (or four) coefficients."""
    import cv2

    pose = look_at([0.5, -2.0, 1.0], [0.0, 0.0, 0.2])
    cam = _cam("OPENCV", dist, pose)
    pts = np.random.default_rng(0).uniform(-0.6, 0.6, (50, 3))
    rt = cam.cv_camera_from_world
    rvec, _ = cv2.Rodrigues(rt[:3, :3])
    uv_cv, _ = cv2.projectPoints(pts, rvec, rt[:3, 3], cam.K, np.array(dist, dtype=np.float64))
    np.testing.assert_allclose(cam.project(pts)[0], uv_cv.reshape(-1, 2), atol=1e-8)
    assert len(cam.distortion) == 5 and cam.distortion[:len(dist)] == tuple(dist)


def test_distortion_needs_four_or_five_finite_coefficients():
    with pytest.raises(InputError, match=r"\(k1, k2, p1, p2\[, k3\]\), got 3"):
        _cam("OPENCV", (0.1, 0.0, 0.0))
    with pytest.raises(InputError, match="finite"):
        _cam("OPENCV", (0.1, 0.0, 0.0, 0.0, float("nan")))
