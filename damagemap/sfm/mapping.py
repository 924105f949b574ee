"""SfM stage 2: mapping and bundle adjustment (pycolmap), and the model -> :class:`PoseSet` conversion.

Contract: functions take the imported ``pycolmap`` module, the database written by
:mod:`damagemap.sfm.features` and a work folder; they return pycolmap ``Reconstruction`` objects
(COLMAP's world-to-camera poses, pixels); :func:`bundle_adjust` edits one in place and returns it,
or a copy of it as it was when the adjustment diverged, with a flag; :func:`map_images` runs the
mapper(s) of ``opts.mapper`` and returns ``(model, mapper name, agreement in degrees or None,
diverged)``. :func:`poses_from_reconstruction` converts a model to damagemap's
convention (camera-to-world, OpenGL axes, pixel-corner origin) at this boundary. Mapping and bundle
adjustment run on one thread when ``opts.deterministic`` (bit-identical poses for a seed).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from damagemap.sfm.options import Progress, SfmOptions
from damagemap.sfm.poses import PoseSet


def poses_from_reconstruction(rec) -> PoseSet:
    from damagemap.sfm.colmap_io import camera_from_colmap

    cams, names = [], []
    for image in sorted(rec.images.values(), key=lambda im: im.name):
        if not image.has_pose:
            continue
        cam = rec.cameras[image.camera_id]
        cfw = np.eye(4)
        cfw[:3, :] = image.cam_from_world().matrix()
        cams.append(camera_from_colmap(cam.model.name, cam.width, cam.height, np.asarray(cam.params), cfw,
                                       where=f"SfM image {image.name}"))
        names.append(image.name)
    pts = list(rec.points3D.values())
    xyz = np.array([p.xyz for p in pts], dtype=np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in pts], dtype=np.uint8).reshape(-1, 3)
    return PoseSet(cams, names, points=xyz, colors=rgb)


def mapping_threads(opts: SfmOptions) -> int:
    return 1 if opts.deterministic else opts.num_threads


def incremental_options(pycolmap, opts: SfmOptions):
    """COLMAP's incremental pipeline options for small, low-texture captures."""
    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = mapping_threads(opts)
    o.random_seed = opts.seed
    o.min_model_size = 3
    o.max_runtime_seconds = int(opts.max_runtime_s)
    o.mapper.init_min_tri_angle = 8.0  # toy orbits and walk-arounds: modest baselines
    o.mapper.init_min_num_inliers = 40  # default 100: low-texture concrete at 480x360 gives ~50
    o.mapper.abs_pose_min_num_inliers = 15
    o.mapper.abs_pose_min_inlier_ratio = 0.15
    o.mapper.max_reg_trials = 5
    o.ba_global_frames_ratio = 1.05
    if opts.intrinsics is not None:
        o.ba_refine_focal_length = o.ba_refine_extra_params = False
        o.mapper.abs_pose_refine_focal_length = o.mapper.abs_pose_refine_extra_params = False
    return o


def incremental_mapping(pycolmap, db: Path, folder: Path, work: Path, n: int, opts: SfmOptions, progress: Progress) -> dict:
    o = incremental_options(pycolmap, opts)
    count = [0]

    def next_image() -> None:
        count[0] += 1
        progress("mapping", min(count[0] + 1, n), n)

    (work / "inc").mkdir(exist_ok=True)
    return pycolmap.incremental_mapping(db, folder, work / "inc", options=o, next_image_callback=next_image)


def global_mapping(pycolmap, db: Path, folder: Path, work: Path, n: int, opts: SfmOptions, progress: Progress) -> dict:
    o = pycolmap.GlobalPipelineOptions()
    o.num_threads = mapping_threads(opts)
    o.random_seed = opts.seed
    if opts.intrinsics is not None:
        o.mapper.bundle_adjustment.refine_focal_length = False
        o.mapper.bundle_adjustment.refine_extra_params = False
    progress("mapping", 0, n)
    (work / "glob").mkdir(exist_ok=True)
    recs = pycolmap.global_mapping(db, folder, work / "glob", options=o)
    first = best_model(recs)
    if opts.intrinsics is not None or not opts.focal_prior_pass or first is None or first.num_reg_images() < 3:
        return recs
    # Second pass with the first pass's refined intrinsics as priors. Without a focal prior
    # (COLMAP guesses 1.2 x width, 15 % off on the toy pier) GLOMAP's positioning collapsed part
    # of the cameras of 2 of 4 35-view piers to a point (32 deg and 0.6 deg median rotation
    # error) while their intrinsics still came out within 0.1 %.
    first, _ = bundle_adjust(pycolmap, first, opts)
    calibrated = work / "database_calibrated.db"
    shutil.copy(db, calibrated)
    set_camera_priors(pycolmap, calibrated, first)
    (work / "glob2").mkdir(exist_ok=True)
    return pycolmap.global_mapping(calibrated, folder, work / "glob2", options=o)


def set_camera_priors(pycolmap, db: Path, rec) -> None:
    """Write ``rec``'s camera parameters into ``db`` as prior focal lengths (same camera ids)."""
    database = pycolmap.Database.open(db)
    try:
        for cam in database.read_all_cameras():
            if cam.camera_id in rec.cameras:
                cam.params = rec.cameras[cam.camera_id].params
                cam.has_prior_focal_length = True
                database.update_camera(cam)
    finally:
        database.close()


def map_images(pycolmap, db: Path, folder: Path, work: Path, n: int, opts: SfmOptions, progress: Progress):
    """The best bundle-adjusted model, the mapper that made it, the two mappers' agreement (deg or
    None) and whether the model's final bundle adjustment diverged (:func:`bundle_adjust`).

    "auto" runs both mappers (incremental mapping costs seconds next to feature extraction) and
    keeps the model with the most registered images, then the lowest mean reprojection error:
    either mapper alone occasionally returns a poorer model on a tiny scene.
    """
    order = {"auto": ["global", "incremental"], "global": ["global"], "incremental": ["incremental"]}[opts.mapper]
    best, used, best_key, models, diverged = None, opts.mapper, None, {}, {}
    for kind in order:
        run = global_mapping if kind == "global" else incremental_mapping
        rec = best_model(run(pycolmap, db, folder, work, n, opts, progress))
        if rec is None or rec.num_reg_images() < 2:
            continue
        rec, diverged[kind] = bundle_adjust(pycolmap, rec, opts)
        models[kind] = rec
        key = (rec.num_reg_images(), -rec.compute_mean_reprojection_error())
        if best_key is None or key > best_key:
            best, used, best_key = rec, kind, key
    agreement = None
    if len(models) == 2:
        agreement = mapper_agreement_deg(models["global"], models["incremental"])
        if agreement is not None and agreement > MAX_MAPPER_DISAGREEMENT_DEG:
            import warnings

            warnings.warn(f"the global and incremental models disagree by {agreement:.2f} deg (median over the "
                          f"images both registered); keeping the {used} model: check its poses", stacklevel=4)
    return best, used, agreement, diverged.get(used, False)


#: Above this median rotation difference between the two mappers' models, ``sfm`` warns. Measured
#: on 35-view toy piers: healthy models agree within 0.05-0.12 deg; the one-pass GLOMAP models
#: that had collapsed (docs/benchmarks/sfm.md) differed from the incremental one by 1.4 and 60 deg.
MAX_MAPPER_DISAGREEMENT_DEG = 1.0


def mapper_agreement_deg(rec_a, rec_b) -> float | None:
    """Median rotation difference (deg) of two models over the images both registered, after a
    similarity alignment of their camera centres; None when they share fewer than 3 images."""
    from damagemap.sfm.accuracy import pose_errors

    a, b = poses_from_reconstruction(rec_a), poses_from_reconstruction(rec_b)
    pose_a = {name: cam.world_from_camera for name, cam in zip(a.names, a.cameras)}
    common = [(pose_a[name], cam.world_from_camera) for name, cam in zip(b.names, b.cameras) if name in pose_a]
    if len(common) < 3:
        return None
    try:
        errors = pose_errors(np.array([c[1] for c in common]), np.array([c[0] for c in common]))
    except (ValueError, np.linalg.LinAlgError):
        return None
    return float(np.median(errors["rotation_deg"])) if np.isfinite(errors["scale"]) else None


def bundle_adjust(pycolmap, rec, opts: SfmOptions) -> tuple[object, bool]:
    """A final bundle adjustment to convergence (the global mapper stops after a few iterations);
    returns (the adjusted model, False), or (``rec`` as it was, True) when the adjustment diverged.

    Cauchy loss of scale ``opts.ba_loss_scale_px`` (0.5 px): on four 35-view toy piers the median
    rotation error was 0.078-0.090 deg, against 0.086-0.108 with Huber 1 px (a few observations
    with 1-3 px residuals, e.g. at the pier's silhouette, pull the poses otherwise).

    Diverged: a mean reprojection error that is not finite or over twice the one before plus
    1 px. On a 24-view pier of four pieces hinged at single cameras (free scales: Ceres reported
    "Eigen failure" steps) it went from 0.257 px to 3e153 px, 272 of 1,076 points over 4 px, and
    the model it started from was 3.4 deg and 23 % of the scene off: the checks count a divergence
    as evidence against a hinged model (:class:`damagemap.sfm.checks.ModelCheck`).
    """
    import warnings

    before = rec.compute_mean_reprojection_error()
    backup = pycolmap.Reconstruction(rec)
    ba = pycolmap.BundleAdjustmentOptions()
    ba.print_summary = False
    ba.refine_focal_length = ba.refine_extra_params = opts.intrinsics is None
    ba.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    ba.ceres.loss_function_scale = opts.ba_loss_scale_px
    ba.ceres.solver_options.num_threads = mapping_threads(opts)
    ba.ceres.solver_options.max_num_iterations = 100
    _adjust(pycolmap, rec, ba)
    after = rec.compute_mean_reprojection_error()
    if np.isfinite(after) and after <= 2.0 * before + 1.0:
        return rec, False
    warnings.warn(f"bundle adjustment diverged (mean reprojection error {before:.3f} -> {after:.3g} px): "
                  "kept the model as it was", stacklevel=2)
    return backup, True


def _adjust(pycolmap, rec, ba) -> None:
    """What ``pycolmap.bundle_adjustment`` does (COLMAP's global bundle adjustment controller),
    without its log: that wrapper resets glog's level to INFO in pycolmap 4.2.1, so every later
    COLMAP step printed its INFO lines, and it printed its own heading and timer. Observations
    behind their camera are dropped, every registered image is adjusted, the gauge fixed by two
    cameras' poses, and the points' errors updated."""
    pycolmap.ObservationManager(rec).filter_observations_with_negative_depth()
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    pycolmap.create_default_bundle_adjuster(ba, config, rec).solve()
    rec.update_point_3d_errors()


def retriangulate(pycolmap, rec, db: Path, folder: Path, work: Path, opts: SfmOptions):
    """COLMAP's point triangulator on the mapped poses: tracks from every verified match (the
    global mapper keeps fewer), which the final bundle adjustment then uses."""
    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = mapping_threads(opts)
    o.random_seed = opts.seed
    (work / "tri").mkdir(exist_ok=True)
    return pycolmap.triangulate_points(rec, db, folder, work / "tri", clear_points=True, options=o,
                                       refine_intrinsics=False)


def best_model(recs: dict):
    return max(recs.values(), key=lambda r: (r.num_reg_images(), r.num_points3D())) if recs else None
