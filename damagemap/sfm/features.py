"""SfM stage 1: SIFT features and matching into a COLMAP database (pycolmap, CPU).

Contract: ``pycolmap`` is the imported module (the caller imports it after Pillow, see
:mod:`damagemap.sfm.pipeline`); ``db`` is the database path in a work folder, ``folder`` holds the
images named ``names``. :func:`extract_features` imports the images in name order (one shared camera
per image size: ``SIMPLE_RADIAL`` or the given PINHOLE ``intrinsics``, pixels, pixel-corner origin)
and extracts DSP-SIFT features; :func:`match_features` matches them exhaustively or sequentially
and verifies two-view geometry with RANSAC seeded by ``opts.seed``. Both write the database only.
"""

from __future__ import annotations

from pathlib import Path

from damagemap.sfm.inputs import image_sizes
from damagemap.sfm.options import Progress, SfmOptions


def extract_features(pycolmap, db: Path, folder: Path, names: list[str], opts: SfmOptions, mixed: bool,
                     progress: Progress, masks: Path | None = None) -> None:
    """``masks``: a folder of ``<image name>.png`` (0 = no feature there), or None."""
    reader = pycolmap.ImageReaderOptions()
    if masks is not None:
        reader.mask_path = str(masks)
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
    groups = [names] if not mixed else [g for g in size_groups(folder, names)]
    for group in groups:
        pycolmap.import_images(db, folder, camera_mode=pycolmap.CameraMode.SINGLE, image_names=group, options=reader)
    pycolmap.extract_features(db, folder, image_names=names, camera_mode=mode, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    progress("features", len(names), len(names))


def size_groups(folder: Path, names: list[str]) -> list[list[str]]:
    """``names`` grouped by image size, each group in name order, groups by their first name."""
    return sorted((sorted(g) for g in image_sizes(folder, names).values()), key=lambda g: g[0])


def match_features(pycolmap, db: Path, n: int, opts: SfmOptions, progress: Progress) -> None:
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
