"""What :func:`damagemap.sfm.pipeline.sfm` takes and returns: :class:`SfmOptions` (flat, frozen,
one documented field per option, pixel and metre units said per field), :class:`SfmResult` (counts,
mean reprojection error in pixels, the marker report) and the ``Progress`` callback type
``(stage description, done, total)``. Re-exported by :mod:`damagemap.sfm.pipeline`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from damagemap.sfm.poses import PoseSet

Progress = Callable[[str, int, int], None]  # (stage description, done, total)


@dataclass(frozen=True)
class SfmOptions:
    """Options of :func:`sfm`.

    Attributes:
        intrinsics: (fx, fy, cx, cy) in pixels (pixel-corner origin) to fix the camera, or None.
        camera_model: COLMAP model estimated when ``intrinsics`` is None ("SIMPLE_RADIAL",
            "RADIAL", "OPENCV", "SIMPLE_PINHOLE", "PINHOLE").
        matcher: "auto" (exhaustive up to ``exhaustive_max_images``, else sequential),
            "exhaustive" or "sequential".
        mapper: "global" (pycolmap's GLOMAP), "incremental", or "auto": both, keeping the model
            with more registered images, then the lower reprojection error. The incremental mapper
            splits a toy pier into one model per face; global mapping keeps it whole.
        max_features: SIFT features per image.
        sift_peak_threshold: SIFT's contrast threshold (COLMAP's default 0.0067 finds ~800
            features in a 480x360 photo of smooth concrete; 0.002 finds several times more).
        affine_sift: affine-shape estimation and domain-size pooling (DSP-SIFT): slower
            extraction, but faces seen 30-60 deg apart still match (a box pier's corners).
        num_threads: CPU threads for pycolmap's feature extraction and matching (and for the
            mapper and bundle adjustment when ``deterministic`` is False).
        deterministic: mapping and bundle adjustment on one thread, so that the same images and
            ``seed`` give bit-identical poses (with 2 threads they differ by ~1e-9 from run to run;
            mapping costs ~3 s of CPU against ~45 s for features and matching on 35 images).
        undistort: write undistorted PINHOLE images when the camera has distortion.
        focal_prior_pass: without ``intrinsics``, map globally twice, the second time with the
            first pass's bundle-adjusted intrinsics as priors (GLOMAP needs a good focal prior).
        ba_loss_scale_px: scale of the Cauchy loss of the final bundle adjustment, pixels.
        guided_matching: re-match each verified pair along its epipolar geometry (more inliers).
        retriangulate: re-triangulate all verified matches on the mapped poses before the final
            bundle adjustment.
        rebuild: when the model is rigid pieces tied at single cameras (:mod:`damagemap.sfm.checks`),
            rebuild it from one piece, the largest of the least contradicted (images that cannot
            be registered onto it are left out); False keeps the model and warns ("likely wrong"
            when pairs or a diverged adjustment contradict it, else "unchecked").
        marker_size_m: side of the ArUco markers' black square in metres, or None (no scale).
        marker_dict: OpenCV ArUco dictionary name.
        marker_up: also rotate the frame so the markers' normal is +z (markers on the ground).
        seed: random seed of the mapper (reproducible poses).
        max_runtime_s: wall-clock cap of the mapper, seconds.
        valid_masks: folder of validity masks of the photos (``<name>.png`` or ``<stem>.png``, grey,
            0 = ignore the pixel: a passer-by, the sky; :mod:`damagemap.valid`), or None.
            No feature is detected where a mask is 0, and the scene's frames name their masks
            (``mask_path``, copied into ``valid/``; undistorted with the images).
        colmap_log: print COLMAP's own log lines (INFO and up) on stderr. Off, only its fatal
            errors print: damagemap reports each outcome itself (``InputError`` when no model
            forms, warnings from the self-checks), and COLMAP's "Global mapping failed" lines
            would repeat that.
    """

    intrinsics: tuple[float, float, float, float] | None = None
    camera_model: str = "SIMPLE_RADIAL"
    matcher: Literal["auto", "exhaustive", "sequential"] = "auto"
    exhaustive_max_images: int = 150
    mapper: Literal["auto", "incremental", "global"] = "auto"
    max_features: int = 8192
    sift_peak_threshold: float = 0.002
    affine_sift: bool = True
    num_threads: int = 2
    deterministic: bool = True
    focal_prior_pass: bool = True
    ba_loss_scale_px: float = 0.5
    undistort: bool = True
    retriangulate: bool = False
    guided_matching: bool = False
    rebuild: bool = True
    marker_size_m: float | None = None
    marker_dict: str = "DICT_4X4_50"
    marker_up: bool = True
    seed: int = 0
    max_runtime_s: float = 900.0
    colmap_log: bool = False
    valid_masks: str | None = None


@dataclass
class SfmResult:
    """What :func:`sfm` did: counts, errors and the scale found."""

    poses: PoseSet
    total_images: int
    registered: int
    mean_reprojection_px: float
    num_points: int
    mapper: str
    markers: dict[str, Any] = field(default_factory=dict)
    checks: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> str:
        scale = (f"metric scale from {self.markers.get('num_markers', 0)} marker(s) "
                 f"(spread {self.markers.get('scale_spread', 0.0) * 100:.2f} %)" if self.poses.units == "m"
                 else f"scene units (scale unknown{': ' + self.markers['reason'] if self.markers.get('reason') else ''})")
        return (f"registered {self.registered}/{self.total_images} images ({self.mapper} mapper), "
                f"mean reprojection error {self.mean_reprojection_px:.3f} px, {self.num_points} points; {scale}"
                f"{self._rigidity()}")

    def _rigidity(self) -> str:
        pieces = self.checks.get("rigid_pieces")
        if pieces is None:
            return ""
        rebuilt = self.checks.get("rebuilt")
        from damagemap.sfm.checks import reported_doubt

        doubted = reported_doubt(self.checks)
        text = "one rigid piece" if len(pieces) == 1 and not self.checks.get("loose_images") else (
            f"{len(pieces)} rigid pieces {pieces}, {len(self.checks.get('loose_images', []))} loose "
            f"({'poses likely wrong' if doubted else 'scale at their hinges unchecked'})")
        if rebuilt:
            text += f", rebuilt from one of {rebuilt['before']['rigid_pieces']} ({len(rebuilt['dropped'])} left out)"
        return f"; {text}"


def no_progress(stage: str, done: int, total: int) -> None:
    return None
