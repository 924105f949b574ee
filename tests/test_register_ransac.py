"""The seeded RANSAC of damagemap/register_ransac.py: exact fits, outliers, repeatability, extremes."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from damagemap.register_ransac import correspondences, ransac


def _moved(seed: int, n: int = 400, outliers: float = 0.5, scale: float = 1.0, offset: float = 0.0):
    """Points on a 1 m structure, their copy moved by a known rigid transform, and features that
    match for ``1 - outliers`` of them (the rest are shuffled: false correspondences)."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.5, 0.5, (n, 3)) * scale + offset
    rot = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(0, 0.3, 3) * scale
    moved = pts @ rot.T + t
    feats = rng.normal(size=(n, 33))
    dst_feats = feats + rng.normal(0, 1e-3, feats.shape)
    bad = rng.random(n) < outliers
    dst_feats[bad] = rng.normal(size=(bad.sum(), 33))
    truth = np.eye(4)
    truth[:3, :3], truth[:3, 3] = rot, t
    return pts, moved, feats, dst_feats, truth


def test_ransac_recovers_the_move_through_half_false_matches_and_repeats_it() -> None:
    src, dst, fs, fd, truth = _moved(0)
    found = ransac(src, dst, fs, fd, dist=0.005, seed=3)
    np.testing.assert_allclose(found, truth, atol=1e-6)
    # one random stream: the same seed gives the same pose bit for bit; another seed the same pose
    np.testing.assert_array_equal(found, ransac(src, dst, fs, fd, dist=0.005, seed=3))
    np.testing.assert_allclose(ransac(src, dst, fs, fd, dist=0.005, seed=4), truth, atol=1e-6)


def test_the_geometry_outvotes_a_consistent_decoy_of_more_correspondences() -> None:
    """6 right correspondences and 7 that agree on a wrong pose (a half turn, as a symmetric wall
    offers): counted by correspondences the decoy wins; counted by the source points each pose
    lays on the target, the truth does."""
    rng = np.random.default_rng(5)
    src = rng.uniform(-0.5, 0.5, (400, 3))
    truth = np.eye(4)
    truth[:3, :3], truth[:3, 3] = Rotation.from_euler("z", 30, degrees=True).as_matrix(), [0.2, 0.1, 0.0]
    wrong = np.eye(4)
    wrong[:3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()
    right, decoy = np.arange(6), np.arange(6, 13)
    dst = np.vstack([src @ truth[:3, :3].T + truth[:3, 3], src[decoy] @ wrong[:3, :3].T])
    fs = rng.normal(size=(400, 33))
    fd = rng.normal(size=(407, 33))
    fd[right] = fs[right] + 1e-4
    fd[400:] = fs[decoy] + 1e-4
    found = ransac(src, dst, fs, fd, dist=0.01, seed=0)
    np.testing.assert_allclose(found, truth, atol=1e-6)


def test_ransac_with_geo_referenced_and_tiny_coordinates() -> None:
    for scale, offset in ((1.0, 4.5e6), (1e-3, 0.0)):
        src, dst, fs, fd, truth = _moved(1, scale=scale, offset=offset)
        found = ransac(src, dst, fs, fd, dist=0.005 * scale, seed=0)
        assert np.abs(found[:3, :3] - truth[:3, :3]).max() < 1e-6
        moved = src @ found[:3, :3].T + found[:3, 3]
        assert np.abs(moved - dst).max() < 1e-3 * scale


def test_ransac_degenerate_inputs_give_the_identity() -> None:
    assert np.array_equal(ransac(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 33)), np.zeros((0, 33)),
                                 dist=0.01, seed=0), np.eye(4))
    two = np.array([[0.0, 0, 0], [1, 0, 0]])
    assert np.array_equal(ransac(two, two, np.eye(2), np.eye(2), dist=0.01, seed=0), np.eye(4))
    # features that never agree: no triangle passes the checks
    src, dst, fs, fd, _ = _moved(2, n=50, outliers=1.0)
    found = ransac(src, dst, fs, fd, dist=1e-6, seed=0, max_iter=2000)
    assert np.allclose(found[:3, :3] @ found[:3, :3].T, np.eye(3))  # whatever it returns is rigid


def test_correspondences_are_mutual_unless_too_few() -> None:
    f = np.array([[0.0], [1.0], [2.0], [10.0]])
    g = np.array([[0.1], [1.1], [2.1]])
    i, j = correspondences(f, g, min_mutual=3)
    assert i.tolist() == [0, 1, 2] and j.tolist() == [0, 1, 2]  # 10 -> 2.1 is not mutual
    i, j = correspondences(f, g)  # fewer than MIN_MUTUAL mutual: all kept
    assert i.tolist() == [0, 1, 2, 3] and j.tolist() == [0, 1, 2, 2]
    i, j = correspondences(np.array([[0.0], [0.05]]), np.array([[0.0], [5.0]]), min_mutual=1)
    assert i.tolist() == [0] and j.tolist() == [0]
    assert correspondences(np.zeros((0, 4)), g)[0].shape == (0,)
