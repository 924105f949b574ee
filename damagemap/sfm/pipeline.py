"""``sfm``: camera poses from photos with pycolmap (CPU SIFT), then marker scale and up.

Steps: list and check the images -> SIFT features (one shared camera per image size; the model
``SIMPLE_RADIAL`` with COLMAP's focal guess 1.2 x max(w, h), or ``PINHOLE`` fixed by
``intrinsics``) -> matching (exhaustive up to ``exhaustive_max_images``, else sequential) ->
global mapping (twice without ``intrinsics``: the second pass takes the first pass's intrinsics as
focal priors) and incremental mapping, each bundle-adjusted to convergence (Cauchy loss, 0.5 px),
the better model kept (deterministic for a given ``seed``) ->
undistortion when the camera has distortion (:mod:`damagemap.sfm.undistort`: same size and
intrinsics, so masks of the original images stay aligned) -> optional ArUco marker scale and up
(:mod:`damagemap.sfm.markers`) -> the scene folder: ``transforms.json`` (OpenGL camera-to-world,
pixel-corner origin), ``images/`` (undistorted when needed), ``sparse.ply`` (SfM points, scene
frame). Without markers the frame is in arbitrary "scene units" (``units`` absent,
``scale_source = "unknown"``).

pycolmap is imported after Pillow (importing it first made PNG saves abort here, DESIGN.md).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from damagemap.errors import InputError
from damagemap.sfm.inputs import image_sizes, list_images, parse_intrinsics  # noqa: F401  (re-exported)
from damagemap.sfm.poses import PoseSet, write_scene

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
        marker_size_m: side of the ArUco markers' black square in metres, or None (no scale).
        marker_dict: OpenCV ArUco dictionary name.
        marker_up: also rotate the frame so the markers' normal is +z (markers on the ground).
        seed: random seed of the mapper (reproducible poses).
        max_runtime_s: wall-clock cap of the mapper, seconds.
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
    marker_size_m: float | None = None
    marker_dict: str = "DICT_4X4_50"
    marker_up: bool = True
    seed: int = 0
    max_runtime_s: float = 900.0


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

    def summary(self) -> str:
        scale = (f"metric scale from {self.markers.get('num_markers', 0)} marker(s) "
                 f"(spread {self.markers.get('scale_spread', 0.0) * 100:.2f} %)" if self.poses.units == "m"
                 else f"scene units (scale unknown{': ' + self.markers['reason'] if self.markers.get('reason') else ''})")
        return (f"registered {self.registered}/{self.total_images} images ({self.mapper} mapper), "
                f"mean reprojection error {self.mean_reprojection_px:.3f} px, {self.num_points} points; {scale}")


def _poses_from_reconstruction(rec) -> PoseSet:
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


def _extract(pycolmap, db: Path, folder: Path, names: list[str], opts: SfmOptions, mixed: bool, progress: Progress) -> None:
    reader = pycolmap.ImageReaderOptions()
    if opts.intrinsics is not None:
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(repr(float(v)) for v in opts.intrinsics)
    else:
        reader.camera_model = opts.camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = opts.num_threads
    extraction.sift.max_num_features = opts.max_features
    extraction.sift.peak_threshold = opts.sift_peak_threshold
    extraction.sift.estimate_affine_shape = opts.affine_sift
    extraction.sift.domain_size_pooling = opts.affine_sift
    mode = pycolmap.CameraMode.AUTO if mixed else pycolmap.CameraMode.SINGLE
    progress("features", 0, len(names))
    # Images first, in name order: the threaded extractor otherwise numbers them in the order its
    # threads finish, and a different numbering changed the model (1 run in ~8 lost an image).
    # One camera per image size: COLMAP's AUTO mode compares each image only with the previous one,
    # so alternating sizes gave every image its own camera (12 focal lengths for 12 photos, 1 deg).
    pycolmap.Database.open(db).close()
    groups = [names] if not mixed else [g for g in _size_groups(folder, names)]
    for group in groups:
        pycolmap.import_images(db, folder, camera_mode=pycolmap.CameraMode.SINGLE, image_names=group, options=reader)
    pycolmap.extract_features(db, folder, image_names=names, camera_mode=mode, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    progress("features", len(names), len(names))


def _size_groups(folder: Path, names: list[str]) -> list[list[str]]:
    """``names`` grouped by image size, each group in name order, groups by their first name."""
    return sorted((sorted(g) for g in image_sizes(folder, names).values()), key=lambda g: g[0])


def _match(pycolmap, db: Path, n: int, opts: SfmOptions, progress: Progress) -> None:
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = opts.num_threads
    matching.guided_matching = opts.guided_matching
    verification = pycolmap.TwoViewGeometryOptions()
    # RANSAC's default seed (-1) is the clock: two-view geometries, and so the whole model,
    # differed from run to run; a fixed seed makes matching reproducible
    verification.ransac.random_seed = opts.seed
    progress("matching", 0, 1)
    kind = opts.matcher if opts.matcher != "auto" else ("exhaustive" if n <= opts.exhaustive_max_images else "sequential")
    if kind == "exhaustive":
        pycolmap.match_exhaustive(db, matching_options=matching, verification_options=verification,
                                  device=pycolmap.Device.cpu)
    elif kind == "sequential":
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = 20
        pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing,
                                  verification_options=verification, device=pycolmap.Device.cpu)
    else:
        raise ValueError(f"unknown matcher {opts.matcher!r}")
    progress("matching", 1, 1)


def _mapping_threads(opts: SfmOptions) -> int:
    return 1 if opts.deterministic else opts.num_threads


def _incremental(pycolmap, db: Path, folder: Path, work: Path, n: int, opts: SfmOptions, progress: Progress) -> dict:
    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = _mapping_threads(opts)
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
    count = [0]

    def next_image() -> None:
        count[0] += 1
        progress("mapping", min(count[0] + 1, n), n)

    (work / "inc").mkdir(exist_ok=True)
    return pycolmap.incremental_mapping(db, folder, work / "inc", options=o, next_image_callback=next_image)


def _global(pycolmap, db: Path, folder: Path, work: Path, n: int, opts: SfmOptions, progress: Progress) -> dict:
    o = pycolmap.GlobalPipelineOptions()
    o.num_threads = _mapping_threads(opts)
    o.random_seed = opts.seed
    if opts.intrinsics is not None:
        o.mapper.bundle_adjustment.refine_focal_length = False
        o.mapper.bundle_adjustment.refine_extra_params = False
    progress("mapping", 0, n)
    (work / "glob").mkdir(exist_ok=True)
    recs = pycolmap.global_mapping(db, folder, work / "glob", options=o)
    first = _best(recs)
    if opts.intrinsics is not None or not opts.focal_prior_pass or first is None or first.num_reg_images() < 3:
        return recs
    # Second pass with the first pass's refined intrinsics as priors. Without a focal prior
    # (COLMAP guesses 1.2 x width, 15 % off on the toy pier) GLOMAP's positioning collapsed part
    # of the cameras of 2 of 4 35-view piers to a point (32 deg and 0.6 deg median rotation
    # error) while their intrinsics still came out within 0.1 %.
    _refine(pycolmap, first, opts)
    calibrated = work / "database_calibrated.db"
    shutil.copy(db, calibrated)
    _set_camera_priors(pycolmap, calibrated, first)
    (work / "glob2").mkdir(exist_ok=True)
    return pycolmap.global_mapping(calibrated, folder, work / "glob2", options=o)


def _set_camera_priors(pycolmap, db: Path, rec) -> None:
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


def _map(pycolmap, db: Path, folder: Path, work: Path, n: int, opts: SfmOptions, progress: Progress):
    """The best bundle-adjusted model and the mapper that made it.

    "auto" runs both mappers (incremental mapping costs seconds next to feature extraction) and
    keeps the model with the most registered images, then the lowest mean reprojection error:
    either mapper alone occasionally returns a poorer model on a tiny scene.
    """
    order = {"auto": ["global", "incremental"], "global": ["global"], "incremental": ["incremental"]}[opts.mapper]
    best, used, best_key, models = None, opts.mapper, None, {}
    for kind in order:
        run = _global if kind == "global" else _incremental
        rec = _best(run(pycolmap, db, folder, work, n, opts, progress))
        if rec is None or rec.num_reg_images() < 2:
            continue
        _refine(pycolmap, rec, opts)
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
                          f"images both registered); keeping the {used} model: check its poses", stacklevel=3)
    return best, used, agreement


#: Above this median rotation difference between the two mappers' models, ``sfm`` warns. Measured
#: on 35-view toy piers: healthy models agree within 0.05-0.12 deg; the one-pass GLOMAP models
#: that had collapsed (docs/benchmarks/sfm.md) differed from the incremental one by 1.4 and 60 deg.
MAX_MAPPER_DISAGREEMENT_DEG = 1.0


def mapper_agreement_deg(rec_a, rec_b) -> float | None:
    """Median rotation difference (deg) of two models over the images both registered, after a
    similarity alignment of their camera centres; None when they share fewer than 3 images."""
    from damagemap.sfm.accuracy import pose_errors

    a, b = _poses_from_reconstruction(rec_a), _poses_from_reconstruction(rec_b)
    pose_a = {name: cam.world_from_camera for name, cam in zip(a.names, a.cameras)}
    common = [(pose_a[name], cam.world_from_camera) for name, cam in zip(b.names, b.cameras) if name in pose_a]
    if len(common) < 3:
        return None
    try:
        errors = pose_errors(np.array([c[1] for c in common]), np.array([c[0] for c in common]))
    except (ValueError, np.linalg.LinAlgError):
        return None
    return float(np.median(errors["rotation_deg"])) if np.isfinite(errors["scale"]) else None


def _refine(pycolmap, rec, opts: SfmOptions) -> None:
    """A final bundle adjustment to convergence: the global mapper stops after a few iterations.

    Cauchy loss of scale ``opts.ba_loss_scale_px`` (0.5 px): on four 35-view toy piers the median
    rotation error was 0.078-0.090 deg, against 0.086-0.108 with Huber 1 px (a few observations
    with 1-3 px residuals, e.g. at the pier's silhouette, pull the poses otherwise)."""
    ba = pycolmap.BundleAdjustmentOptions()
    ba.print_summary = False
    ba.refine_focal_length = ba.refine_extra_params = opts.intrinsics is None
    ba.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    ba.ceres.loss_function_scale = opts.ba_loss_scale_px
    ba.ceres.solver_options.num_threads = _mapping_threads(opts)
    ba.ceres.solver_options.max_num_iterations = 100
    pycolmap.bundle_adjustment(rec, ba)


def _retriangulate(pycolmap, rec, db: Path, folder: Path, work: Path, opts: SfmOptions):
    """COLMAP's point triangulator on the mapped poses: tracks from every verified match (the
    global mapper keeps fewer), which the final bundle adjustment then uses."""
    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = _mapping_threads(opts)
    o.random_seed = opts.seed
    (work / "tri").mkdir(exist_ok=True)
    return pycolmap.triangulate_points(rec, db, folder, work / "tri", clear_points=True, options=o,
                                       refine_intrinsics=False)


def _best(recs: dict):
    return max(recs.values(), key=lambda r: (r.num_reg_images(), r.num_points3D())) if recs else None


def _noop(stage: str, done: int, total: int) -> None:
    return None


def sfm(images: str | Path, out: str | Path, *, options: SfmOptions = SfmOptions(),
        progress: Progress | None = None) -> SfmResult:
    """Recover camera poses of the photos in ``images`` and write the scene folder ``out``.

    Raises :class:`InputError` for fewer than 2 images, unreadable images, ``intrinsics`` with
    images of several sizes, or images that do not connect (no model with 2 or more images).
    """
    import PIL.Image  # noqa: F401  (before pycolmap: see the module docstring)
    import pycolmap

    progress = progress or _noop
    folder, out = Path(images), Path(out)
    names = list_images(folder)
    sizes = image_sizes(folder, names)
    if options.intrinsics is not None and len(sizes) > 1:
        raise InputError(f"--intrinsics needs images of one size, found {len(sizes)} sizes "
                         f"({', '.join(f'{w}x{h}' for w, h in sizes)})", folder)
    pycolmap.logging.minloglevel = 2  # warnings and errors only
    pycolmap.set_random_seed(options.seed)  # RANSAC in matching/verification, not only the mapper
    with tempfile.TemporaryDirectory(prefix="damagemap-sfm-") as tmp:
        work = Path(tmp)
        db = work / "database.db"
        _extract(pycolmap, db, folder, names, options, len(sizes) > 1, progress)
        _match(pycolmap, db, len(names), options, progress)
        rec, mapper, agreement = _map(pycolmap, db, folder, work, len(names), options, progress)
        if rec is None or rec.num_reg_images() < 2:
            raise InputError("no two images could be matched into a model (the images share too few "
                             "features: too little overlap or texture)", folder)
        progress("mapping", len(names), len(names))
        if options.retriangulate:
            progress("bundle adjustment", 0, 1)
            rec = _retriangulate(pycolmap, rec, db, folder, work, options)
            _refine(pycolmap, rec, options)
            progress("bundle adjustment", 1, 1)
        mean_err, n_pts, n_reg = rec.compute_mean_reprojection_error(), rec.num_points3D(), rec.num_reg_images()
        image_dir = folder
        poses = _poses_from_reconstruction(rec)
        # the estimated camera before undistortion: masks or depth of the original photos need it
        estimated = {"model": poses.cameras[0].model, "fx": poses.cameras[0].fx, "fy": poses.cameras[0].fy,
                     "cx": poses.cameras[0].cx, "cy": poses.cameras[0].cy,
                     "distortion": [float(v) for v in poses.cameras[0].distortion]}
        if options.undistort and any(c.has_distortion for c in poses.cameras):
            from damagemap.sfm.undistort import undistort_folder

            image_dir = work / "undistorted"
            poses = undistort_folder(poses, folder, image_dir, progress=lambda d, t: progress("undistorting", d, t))
        result = SfmResult(poses, len(names), n_reg, float(mean_err), int(n_pts), mapper)
        if options.marker_size_m is not None:
            from damagemap.sfm.markers import apply_marker_scale

            progress("markers", 0, len(poses.names))
            result.poses, result.markers = apply_marker_scale(
                poses, image_dir, size_m=options.marker_size_m, dictionary=options.marker_dict,
                set_up=options.marker_up, progress=lambda d, t: progress("markers", d, t))
        else:
            from damagemap.sfm.markers import marker_frame

            scale, rot, t, report = marker_frame(poses, {}, size_m=None, set_up=options.marker_up)
            result.poses = poses.transformed(scale, rot, t)
            result.markers = {**report, "reason": "no --marker-size given"}
        result.poses = replace(result.poses, meta={**result.poses.meta, "sfm": {
            "registered": n_reg, "total": len(names), "mean_reprojection_px": float(mean_err),
            "points": int(n_pts), "mapper": mapper, "mapper_agreement_deg": agreement, "estimated_camera": estimated,
            "undistorted": image_dir != folder}})
        progress("writing", 0, 1)
        _write(result.poses, out, image_dir)
        progress("writing", 1, 1)
    return result


def _write(poses: PoseSet, out: Path, image_dir: Path) -> None:
    """Write the scene folder: images first into a staging folder, then transforms.json last."""
    from damagemap.atomic import staged_dir

    with staged_dir(out) as stage:
        for name in poses.names:
            (stage / "images" / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(image_dir / name, stage / "images" / name)
        write_scene(poses, stage, image_dir=stage / "images")
