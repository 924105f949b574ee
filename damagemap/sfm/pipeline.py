"""``sfm``: camera poses from photos with pycolmap (CPU SIFT), then marker scale and up.

Steps: list and check the images -> SIFT features (one shared camera per image size; the model
``SIMPLE_RADIAL`` with COLMAP's focal guess 1.2 x max(w, h), or ``PINHOLE`` fixed by
``intrinsics``) -> matching (exhaustive up to ``exhaustive_max_images``, else sequential) ->
global mapping (twice without ``intrinsics``: the second pass takes the first pass's intrinsics as
focal priors) and incremental mapping, each bundle-adjusted to convergence (Cauchy loss, 0.5 px),
the better model kept (deterministic for a given ``seed``) -> the model's self-checks
(:mod:`damagemap.sfm.checks`: rigid pieces, verified pairs the poses contradict; rebuilt from its
largest rigid piece when both fail) ->
undistortion when the camera has distortion (:mod:`damagemap.sfm.undistort`: same size and
intrinsics, so masks of the original images stay aligned) -> optional ArUco marker scale and up
(:mod:`damagemap.sfm.markers`) -> the scene folder: ``transforms.json`` (OpenGL camera-to-world,
pixel-corner origin), ``images/`` (undistorted when needed), ``sparse.ply`` (SfM points, scene
frame). Without markers the frame is in arbitrary "scene units" (``units`` absent,
``scale_source = "unknown"``).

pycolmap is imported after Pillow (importing it first made PNG saves abort here, DESIGN.md).

Parts, in pipeline order: :mod:`~damagemap.sfm.options` (:class:`SfmOptions`, :class:`SfmResult`),
:mod:`~damagemap.sfm.features` (features, matching), :mod:`~damagemap.sfm.mapping` (mappers, bundle
adjustment, model -> poses); this module runs them, then undistortion, the marker frame and the
scene folder. ``SfmOptions``, ``SfmResult``, ``parse_intrinsics``, ``list_images``, ``image_sizes``,
``mapper_agreement_deg`` and ``MAX_MAPPER_DISAGREEMENT_DEG`` are re-exported here.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

from damagemap.errors import InputError
from damagemap.sfm.features import extract_features, match_features
from damagemap.sfm.inputs import find_valid_masks, image_sizes, list_images, parse_intrinsics
from damagemap.sfm.mapping import (MAX_MAPPER_DISAGREEMENT_DEG, bundle_adjust, map_images, mapper_agreement_deg,
                                   poses_from_reconstruction, retriangulate)
from damagemap.sfm.options import Progress, SfmOptions, SfmResult, no_progress
from damagemap.sfm.poses import PoseSet, write_scene

__all__ = ["MAX_MAPPER_DISAGREEMENT_DEG", "Progress", "SfmOptions", "SfmResult", "image_sizes", "list_images",
           "mapper_agreement_deg", "parse_intrinsics", "sfm"]


def sfm(images: str | Path, out: str | Path, *, options: SfmOptions = SfmOptions(),
        progress: Progress | None = None) -> SfmResult:
    """Recover camera poses of the photos in ``images`` and write the scene folder ``out``.

    Raises :class:`InputError` for fewer than 2 images, unreadable images, ``intrinsics`` with
    images of several sizes, or images that do not connect (no model with 2 or more images).
    """
    import PIL.Image  # noqa: F401  (before pycolmap: see the module docstring)
    import pycolmap

    progress = progress or no_progress
    folder, out = Path(images), Path(out)
    names = list_images(folder)
    sizes = image_sizes(folder, names)
    if options.intrinsics is not None and len(sizes) > 1:
        raise InputError(f"--intrinsics needs images of one size, found {len(sizes)} sizes "
                         f"({', '.join(f'{w}x{h}' for w, h in sizes)})", folder)
    valid = find_valid_masks(Path(options.valid_masks), folder, names) if options.valid_masks else {}
    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 0 if options.colmap_log else 3  # glog: 0 INFO ... 3 FATAL
    try:
        return _run(pycolmap, folder, out, names, sizes, options, progress, valid)
    finally:
        pycolmap.logging.minloglevel = level


def _run(pycolmap, folder: Path, out: Path, names: list[str], sizes, options: SfmOptions,
         progress: Progress, valid: dict[str, Path]) -> SfmResult:
    """The steps of :func:`sfm` once its inputs are checked and COLMAP's log level is set;
    ``valid``: the photos' validity masks by name."""
    pycolmap.set_random_seed(options.seed)  # RANSAC in matching/verification, not only the mapper
    with tempfile.TemporaryDirectory(prefix="damagemap-sfm-") as tmp:
        work = Path(tmp)
        db = work / "database.db"
        colmap_masks = _colmap_masks(valid, folder, names, work / "masks") if valid else None
        extract_features(pycolmap, db, folder, names, options, len(sizes) > 1, progress, colmap_masks)
        match_features(pycolmap, db, len(names), options, progress)
        rec, mapper, agreement, diverged = map_images(pycolmap, db, folder, work, len(names), options, progress)
        if rec is None or rec.num_reg_images() < 2:
            hint = "" if options.colmap_log else "; --colmap-log shows COLMAP's own lines"
            raise InputError("no two images could be matched into a model (the images share too few "
                             f"features: too little overlap or texture{hint})", folder)
        progress("mapping", len(names), len(names))
        rec, check = _checked(pycolmap, rec, db, folder, work, options, progress, diverged)
        if options.retriangulate:
            progress("bundle adjustment", 0, 1)
            rec = retriangulate(pycolmap, rec, db, folder, work, options)
            rec, _ = bundle_adjust(pycolmap, rec, options)
            progress("bundle adjustment", 1, 1)
        mean_err, n_pts, n_reg = rec.compute_mean_reprojection_error(), rec.num_points3D(), rec.num_reg_images()
        image_dir = folder
        poses = poses_from_reconstruction(rec)
        if valid:
            poses = replace(poses, valid_paths=[valid.get(name) for name in poses.names])
        # the estimated camera before undistortion: masks or depth of the original photos need it
        estimated = {"model": poses.cameras[0].model, "fx": poses.cameras[0].fx, "fy": poses.cameras[0].fy,
                     "cx": poses.cameras[0].cx, "cy": poses.cameras[0].cy,
                     "distortion": [float(v) for v in poses.cameras[0].distortion]}
        if options.undistort and any(c.has_distortion for c in poses.cameras):
            from damagemap.sfm.undistort import undistort_folder

            image_dir = work / "undistorted"
            poses = undistort_folder(poses, folder, image_dir, progress=lambda d, t: progress("undistorting", d, t))
        result = SfmResult(poses, len(names), n_reg, float(mean_err), int(n_pts), mapper, checks=check)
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
            "undistorted": image_dir != folder, "checks": check}})
        progress("writing", 0, 1)
        _write(result.poses, out, image_dir)
        progress("writing", 1, 1)
    return result


def _checked(pycolmap, rec, db: Path, folder: Path, work: Path, options: SfmOptions, progress: Progress,
             diverged: bool = False):
    """The model after the rigidity and pair checks (:mod:`damagemap.sfm.checks`), rebuilt from
    one rigid piece (:meth:`ModelCheck.keep_piece`) when its pieces are tied at single cameras
    (``options.rebuild``); and the checks' report for transforms.json."""
    import warnings

    from damagemap.sfm.checks import check_model, rebuild_from

    check = check_model(pycolmap, db, rec, diverged=diverged)
    report = check.to_json()
    if check.hinged and options.rebuild:
        progress("rebuilding", 0, 1)
        before = sorted(im.name for im in rec.images.values() if im.has_pose)
        keep = check.keep_piece()
        rebuilt = rebuild_from(pycolmap, rec, keep, db, folder, work, options)
        rebuilt, again = bundle_adjust(pycolmap, rebuilt, options)
        after = check_model(pycolmap, db, rebuilt, diverged=again)
        dropped = sorted(set(before) - {im.name for im in rebuilt.images.values() if im.has_pose})
        warnings.warn(f"{folder}: {check.describe()}; rebuilt from a piece of {len(keep)} images: "
                      f"{len(dropped)} image(s) could not be registered onto it and are left out"
                      + (f" ({', '.join(dropped[:8])}{', ...' if len(dropped) > 8 else ''}): more photos "
                         "overlapping both sides of each hinge (e.g. at a pier's corners) tie them in" if dropped else ""),
                      stacklevel=4)
        progress("rebuilding", 1, 1)
        rec, check = rebuilt, after
        report = {**after.to_json(), "rebuilt": {"before": report, "dropped": dropped}}
    if check.doubted:
        warnings.warn(f"{folder}: {check.describe()}: its poses are likely wrong "
                      f"({'even after the rebuild' if 'rebuilt' in report else 'rebuilding is off'})", stacklevel=4)
    elif check.hinged:
        warnings.warn(f"{folder}: {check.describe()}; nothing contradicts the poses, but the scale at those "
                      "cameras is unchecked: more overlap between the views ties them", stacklevel=4)
    return rec, report


def _colmap_masks(valid: dict[str, Path], folder: Path, names: list[str], dst: Path) -> Path:
    """The masks as COLMAP reads them, ``dst/<image name>.png`` at 0 / 255 (every photo gets one:
    all 255 where none was given)."""
    import numpy as np
    from PIL import Image

    from damagemap.scene import image_size
    from damagemap.valid import read_mask_file

    for name in names:
        shape = image_size(folder / name)
        keep = read_mask_file(valid[name], shape) if name in valid else np.ones(shape, bool)
        (dst / name).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(keep.astype(np.uint8) * 255).save(dst / f"{name}.png")
    return dst


def _write(poses: PoseSet, out: Path, image_dir: Path) -> None:
    """Write the scene folder: images (and validity masks) copied first into a staging folder,
    then transforms.json last."""
    from damagemap.atomic import staged_dir

    with staged_dir(out) as stage:
        write_scene(poses, stage, image_dir=image_dir, copy_images=True)
