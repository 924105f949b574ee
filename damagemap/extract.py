"""``extract``: a scene with crack masks and depth (given maps or a trained field) -> outputs.

Inputs: a scene folder (transforms.json + images), crack-probability masks (``masks/<stem>.png``),
and either z-depth maps (``depth/<stem>.npy`` or 16-bit mm PNG) or a field run folder whose
rendered depth replaces them. Outputs, all in the scene frame and units, written together through
a staging folder (a failure leaves ``out`` as it was):

- ``cloud.ply``  dense semantic point cloud: x y z, nx ny nz, red green blue, scalar_crack_prob,
  scalar_views, scalar_crack_id (-1 = none), scalar_confidence, scalar_prob_spread, scalar_support
- ``cracks.ply`` the crack points only, same properties
- ``cracks.json`` / ``cracks.csv`` one entry per crack (see :mod:`damagemap.export.tables`)
- ``summary.json`` scene, settings, counts and per-stage timings (read by ``report``)
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from damagemap.errors import InputError
from damagemap.sfm.checks import pose_provenance

Log = Callable[[str], None]
#: ``progress(stage, fraction_done)``, called during the long stages (for a progress bar).
Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class ExtractParams:
    """Settings of the dense cloud and the voting (measurement has its own MeasureParams)."""

    voxel_m: float | None = None  # voxel size of the merged cloud (m); None = median ground sampling distance
    stride: int = 1  # back-project every stride-th pixel of each depth map
    depth_tol_rel: float = 0.01  # visibility: depth tolerance as a fraction of the depth
    depth_tol_px: float = 3.0  # visibility: depth tolerance in ground-sampling distances
    min_cos: float = 0.2  # views at a grazing angle (cos below this) do not vote
    min_accumulation: float = 0.5  # field depth only: rays less opaque than this give no point
    field_depth_scale: float = 1.0  # field depth only: render depth at this fraction of the image size, resized up
    max_views: int | None = None  # use this many of the scene's views, evenly spaced (None = all; masks needed only for those)
    max_memory_mb: float | None = None  # memory cap (MB above the imports' fixed cost): views stream from disk,
    # depth maps are back-projected in row bands, a cloud that does not fit is fused, voted and written in
    # spatial bins (damagemap.extract_bins, damagemap.fusion.budget), the same outputs
    # depth maps made to agree between views before fusing (damagemap.fusion.consensus): "none", "filter"
    # (multi-view consistency), "tsdf" (one fused surface ray-cast into every view), "filter+tsdf", or
    # "auto" = none (with the plane sweep of measure/sweep.py the field's own maps measure better)
    consensus: str = "auto"
    consensus_voxel_m: float | None = None  # TSDF voxel (m); None = 2 x the median ground sampling distance
    consensus_trunc_rel: float = 0.04  # TSDF truncation distance as a fraction of the median depth
    consensus_tol_rel: float = 0.01  # filter: views agree when within this fraction of the depth


@dataclass
class ExtractResult:
    out_dir: Path
    n_points: int
    n_crack_points: int
    cracks: list[dict]
    units: str
    timings_s: dict[str, float] = field(default_factory=dict)
    #: traces the measure stage's ghost rules dropped: (off their own points, ghosts of a longer crack)
    dropped: tuple[int, int] = (0, 0)


def _timed(timings: dict, name: str, log: Log | None):
    class _T:
        def __enter__(self):
            if log:
                log(name)
            self.t = time.perf_counter()

        def __exit__(self, *exc):
            timings[name] = round(time.perf_counter() - self.t, 3)

    return _T()


def _warn_of_poses(scene) -> None:
    """Say so when the scene's own SfM checks (transforms.json ``sfm.checks``) doubt its poses."""
    import warnings

    note = pose_provenance(scene.meta)
    if note.get("pose_warning"):
        warnings.warn(f"{scene.root}: {note['pose_warning']} ({note['poses']})", stacklevel=3)


def _warn_of_masks(scene, masks: Path, views) -> list[str]:
    """Say so, and return what was said, when the masks look like 0/1 or inverted masks
    (:mod:`damagemap.crack_masks`): from the loaded views, or, when they stream (``views`` None),
    by reading each mask once."""
    from damagemap.crack_masks import mask_stats, warn_of_masks
    from damagemap.scene import read_probability_png

    if views is not None:
        stats = [mask_stats(p) for p in views.probs]
    else:
        paths = [scene.mask_path(frame, masks) for frame in scene.frames]
        stats = [mask_stats(read_probability_png(p)) for p in paths if p.exists()]
    return warn_of_masks(stats, masks)


def select_frames(scene, max_views: int | None):
    """The scene with only ``max_views`` of its frames, evenly spaced (all when None)."""
    import dataclasses

    from damagemap.fusion.stream import evenly_spaced

    keep = evenly_spaced(len(scene.frames), max_views)
    return dataclasses.replace(scene, frames=[scene.frames[i] for i in keep])


def extract(scene_dir: str | Path, out_dir: str | Path, *, masks_dir: str | Path | None = None,
            depth_dir: str | Path | None = None, run_dir: str | Path | None = None,
            params: ExtractParams = ExtractParams(), measure_params: Any = None, device: str = "cpu",
            log: Log | None = None, progress: Progress | None = None) -> ExtractResult:
    """Fuse masks onto a dense cloud, find and measure the cracks, write the outputs to ``out_dir``."""
    from damagemap.fusion import load_views
    from damagemap.fusion.consensus import apply_consensus, resolve_method
    from damagemap.measure import MeasureParams
    from damagemap.scene import load_scene

    from damagemap.field import field_depth_source

    timings: dict[str, float] = {}
    scene_dir = Path(scene_dir)
    with _timed(timings, "load", log):
        scene = load_scene(scene_dir)
        scene = select_frames(scene, params.max_views)
        _warn_of_poses(scene)
        masks = Path(masks_dir) if masks_dir else scene.root / "masks"
        if not masks.is_dir():
            raise InputError("masks folder not found" if masks_dir else
                             "no masks/ folder in the scene (give --masks, or run `damagemap segment`)", masks)
        depth, rendered = None, None
        if run_dir is None:
            depth = Path(depth_dir) if depth_dir else scene.root / "depth"
            if not depth.is_dir():
                raise InputError("depth folder not found" if depth_dir else
                                 "no depth/ folder in the scene (give --depth, or --run with a trained field)", depth)
            rendered = field_depth_source(depth)  # `damagemap render --depth` wrote it: a field's depth
        from_field = run_dir is not None or rendered is not None
        measure_params = (measure_params or MeasureParams()).resolved(from_field=from_field)
        views = load_views(scene, masks_dir=masks, depth_dir=depth) if params.max_memory_mb is None else None
        mask_warnings = _warn_of_masks(scene, masks, views)
    if views is None:  # under a memory cap: views streamed, field depth rendered to disk, spatial bins
        from damagemap.extract_bins import extract_capped

        return extract_capped(scene, Path(out_dir), masks=masks, mask_warnings=mask_warnings, depth=depth,
                              run_dir=run_dir, params=params,
                              measure_params=measure_params, device=device, timings=timings, log=log,
                              progress=progress, rendered=rendered)
    if run_dir is not None:
        from damagemap.field import render_depth_maps

        with _timed(timings, "render depth", log):
            depths, _acc = render_depth_maps(Path(run_dir), views.cameras, device=device,
                                             min_accumulation=params.min_accumulation, scale=params.field_depth_scale,
                                             progress=_count_progress(progress, "render depth"))
            views.depths = views.without_invalid(depths)
    consensus = resolve_method(params.consensus, from_field=from_field)
    if consensus != "none":
        with _timed(timings, "consensus", log):
            views.depths = views.without_invalid(apply_consensus(
                views.depths, views.cameras, method=consensus, voxel_m=params.consensus_voxel_m,
                trunc_rel=params.consensus_trunc_rel, tol_rel=params.consensus_tol_rel,
                progress=_progress(progress, "consensus")))
    settings = run_settings(params, measure_params, masks=masks, run_dir=run_dir, consensus=consensus,
                            rendered=rendered)
    checks = input_checks(views, mask_warnings, depth_of=run_dir or depth, from_field=from_field)
    return extract_views(scene, views, Path(out_dir), params=params, measure_params=measure_params, settings=settings,
                         timings=timings, log=log, progress=progress, checks=checks)


def _progress(progress: Progress | None, stage: str):
    return None if progress is None else (lambda fraction: progress(stage, float(fraction)))


def _count_progress(progress: Progress | None, stage: str):
    return None if progress is None else (lambda done, total: progress(stage, done / max(total, 1)))


def scene_summary(scene) -> dict:
    """The scene's part of summary.json: where, how many images (and how many have pixels masked
    out, :mod:`damagemap.valid`), units, scale and how the poses were made."""
    from damagemap.valid import masked_frames

    return {"scene": str(scene.root), "n_images": len(scene.frames), "n_masked_images": masked_frames(scene.frames),
            "units": scene.units, "scale_source": scene.scale_source, **pose_provenance(scene.meta)}


def input_checks(views, mask_warnings: list[str], *, depth_of, from_field: bool) -> dict:
    """summary.json's ``input_checks``: how well the views' depth maps agree
    (:mod:`damagemap.fusion.agreement`, warned of when they do not) and every warning about the
    inputs, the masks' (:func:`_warn_of_masks`) included, for report.html."""
    import warnings

    from damagemap.fusion.agreement import depth_agreement

    agreement = depth_agreement(views.depths, views.cameras)
    said = list(mask_warnings)
    depth_warning = agreement.warning(str(depth_of), field=from_field)
    if depth_warning:
        warnings.warn(depth_warning, stacklevel=3)
        said.append(depth_warning)
    return {"depth_agreement": agreement.as_dict(), "warnings": said}


def run_settings(params: ExtractParams, measure_params, *, masks: Path, run_dir, consensus: str,
                 rendered: dict | None = None) -> dict:
    """The settings recorded in cracks.json and summary.json; ``rendered`` the manifest of a depth
    folder rendered from a field (:func:`damagemap.field.field_depth_source`)."""
    out = {"extract": asdict(params), "measure": asdict(measure_params),
           "depth_source": "field" if run_dir else "depth maps", "consensus": consensus,
           "run": str(run_dir) if run_dir else None, "masks": str(masks)}
    if rendered is not None:
        out.update(depth_source="field (rendered)", run=rendered["run"],
                   rendered_depth={k: rendered.get(k) for k in ("depth_scale", "min_accumulation")})
    return out


def extract_views(scene, views, out_dir: Path, *, params: ExtractParams, measure_params, settings: dict,
                  timings: dict, log: Log | None = None, progress: Progress | None = None,
                  band_rows: int | None = None, checks: dict | None = None) -> ExtractResult:
    """Dense points, voting, measurement and outputs of views whose depth is ready, the cloud in memory."""
    from damagemap.atomic import staged_dir, write_json
    from damagemap.export.ply import write_ply
    from damagemap.export.tables import write_cracks_csv, write_cracks_json
    from damagemap.fusion import points_from_depth, vote
    from damagemap.measure import measure_cracks

    with _timed(timings, "dense points", log):
        cloud = points_from_depth(views, voxel_m=params.voxel_m, stride=params.stride,
                                  progress=_progress(progress, "dense points"), band_rows=band_rows)
    with _timed(timings, "voting", log):
        votes = vote(cloud.points, cloud.normals, views, depth_tol_rel=params.depth_tol_rel,
                     depth_tol_px=params.depth_tol_px, min_cos=params.min_cos, progress=_progress(progress, "voting"))
    with _timed(timings, "measure", log):
        result = measure_cracks(cloud, votes, views, params=measure_params,
                                progress=_count_progress(progress, "measure"))
    cracks = [c.to_dict() for c in result.cracks]
    crack_id = np.asarray(result.point_crack_id, dtype=np.int32)

    units = scene.units
    comments = [f"damagemap extract; units: {units}; frame: scene ({scene.root.name})"]
    scalars = {"crack_prob": votes.prob, "views": votes.views, "crack_id": crack_id,
               "confidence": votes.confidence, "prob_spread": votes.spread, "support": cloud.support}
    with _timed(timings, "write", log), staged_dir(out_dir) as stage:
        write_ply(stage / "cloud.ply", cloud.points, normals=cloud.normals, colors=cloud.colors,
                  scalars=scalars, comments=comments)
        sel = crack_id >= 0
        write_ply(stage / "cracks.ply", cloud.points[sel], normals=cloud.normals[sel], colors=cloud.colors[sel],
                  scalars={k: np.asarray(v)[sel] for k, v in scalars.items()}, comments=comments)
        write_cracks_json(stage / "cracks.json", cracks, units=units, scene=str(scene.root), params=settings)
        write_cracks_csv(stage / "cracks.csv", cracks, units=units)
        summary = {**scene_summary(scene), "n_points": int(len(cloud.points)),
                   "spacing_m": float(cloud.spacing_m), "n_crack_points": int(sel.sum()),
                   "n_cracks": len(cracks), "n_unsupported": result.unsupported, "n_ghosts": result.ghosts,
                   "n_linked": result.linked, "input_checks": checks or {},
                   "settings": settings, "timings_s": timings}
        write_json(stage / "summary.json", summary)
    return ExtractResult(Path(out_dir), int(len(cloud.points)), int(sel.sum()), cracks, units, timings,
                         (result.unsupported, result.ghosts))
