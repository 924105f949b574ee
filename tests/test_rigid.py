"""damagemap/rigid.py: the batched rigid / similarity fit and the rotation angle, against exact motions."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from damagemap.rigid import fit, rotation_angle_deg


def _motion(seed: int, b: int):
    rng = np.random.default_rng(seed)
    return Rotation.random(b, random_state=seed).as_matrix(), rng.normal(size=(b, 3)) * 100, rng


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 50))
def test_a_rigid_motion_is_recovered_exactly(seed: int, k: int) -> None:
    rot, t, rng = _motion(seed, 2)
    src = rng.normal(size=(2, k, 3))
    scale, r, tr = fit(src, np.einsum("bij,bkj->bki", rot, src) + t[:, None])
    np.testing.assert_allclose(r, rot, atol=1e-9)
    np.testing.assert_allclose(tr, t, atol=1e-7)
    assert np.array_equal(scale, np.ones(2)) and np.allclose(np.linalg.det(r), 1.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 30), st.floats(1e-3, 1e3), st.floats(-1e6, 1e6))
def test_a_similarity_is_recovered_at_any_scale_and_offset(seed: int, k: int, s: float, offset: float) -> None:
    """Millimetre to kilometre scales, geo-referenced offsets: the fit works about the centroids."""
    rot, t, rng = _motion(seed, 1)
    src = rng.normal(size=(1, k, 3)) + offset
    dst = s * np.einsum("bij,bkj->bki", rot, src) + t[:, None]
    scale, r, tr = fit(src, dst, with_scale=True)
    np.testing.assert_allclose(scale, [s], rtol=1e-9)
    np.testing.assert_allclose(r, rot, atol=1e-8)
    moved = scale[0] * src[0] @ r[0].T + tr[0]
    np.testing.assert_allclose(moved, dst[0], atol=1e-8 * max(1.0, s * (abs(offset) + 1.0)))


def test_a_mirror_image_gets_the_best_rotation_not_a_reflection() -> None:
    rng = np.random.default_rng(1)
    src = rng.normal(size=(1, 20, 3))
    mirrored = src * np.array([1.0, 1.0, -1.0])
    _, r, _ = fit(src, mirrored)
    assert np.isclose(np.linalg.det(r[0]), 1.0)


def test_coincident_points_have_no_scale() -> None:
    src = np.ones((1, 5, 3))
    scale, r, _ = fit(src, np.random.default_rng(0).normal(size=(1, 5, 3)), with_scale=True)
    assert np.isnan(scale[0]) and np.isfinite(r).all()


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 180.0), st.integers(0, 1000))
def test_the_angle_of_a_rotation_is_exact_from_zero_to_a_half_turn(deg: float, seed: int) -> None:
    axis = np.random.default_rng(seed).normal(size=3)
    r = Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).as_matrix()
    assert abs(rotation_angle_deg(r) - deg) <= 1e-9 * max(1.0, deg) + 1e-12
