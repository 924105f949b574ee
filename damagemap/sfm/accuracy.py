"""Accuracy of recovered camera poses against true ones (used by tests and benchmarks/bench_sfm.py).

:func:`similarity_align` is Umeyama's closed form (:func:`damagemap.rigid.fit`): the ``scale,
rotation (3, 3), translation (3,)`` minimising ``sum |scale * R @ src_i + t - dst_i|²``.
:func:`pose_errors` aligns recovered camera centres onto the true ones and reports, per camera,
the rotation error (degrees, the angle of ``R_trueᵀ R_align R_est``) and the position error (same
units as the truth), plus the scene size used for relative errors: the diagonal of the bounding
box of the true camera centres.
"""

from __future__ import annotations

import numpy as np

from damagemap.rigid import fit, rotation_angle_deg


def similarity_align(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Umeyama alignment of (N, 3) ``src`` onto (N, 3) ``dst`` (N >= 3, not collinear):
    :func:`damagemap.rigid.fit` with scale, for one set."""
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"need two (N>=3, 3) arrays of the same shape, got {src.shape} and {dst.shape}")
    scale, rot, trans = fit(src[None], dst[None], with_scale=True)
    return float(scale[0]), rot[0], trans[0]


def pose_errors(est_world_from_camera: np.ndarray, true_world_from_camera: np.ndarray) -> dict[str, np.ndarray | float]:
    """Errors of (N, 4, 4) estimated poses against (N, 4, 4) true ones, matched by index.

    Returns ``rotation_deg`` (N,), ``position`` (N,) in true units, ``scene_size`` (true units),
    ``scale`` (the alignment's scale: 1 when the estimate already has the true units) and
    ``rotation, translation`` of the alignment.
    """
    est = np.asarray(est_world_from_camera, dtype=np.float64)
    true = np.asarray(true_world_from_camera, dtype=np.float64)
    scale, rot, trans = similarity_align(est[:, :3, 3], true[:, :3, 3])
    aligned = scale * est[:, :3, 3] @ rot.T + trans
    rot_err = np.array([rotation_angle_deg(t[:3, :3].T @ rot @ e[:3, :3]) for e, t in zip(est, true)])
    extent = true[:, :3, 3].max(0) - true[:, :3, 3].min(0)
    return {"rotation_deg": rot_err, "position": np.linalg.norm(aligned - true[:, :3, 3], axis=1),
            "scene_size": float(np.linalg.norm(extent)), "scale": scale, "rotation": rot, "translation": trans}
