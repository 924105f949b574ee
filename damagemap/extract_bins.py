"""``extract`` under a memory cap (``ExtractParams.max_memory_mb``): views streamed from disk, depth
maps back-projected in row bands, and a cloud that does not fit fused, voted and written bin by bin.

:func:`damagemap.fusion.budget.plan_memory` sizes every stage from the cap (its docstring says
which stage holds what). Steps of :func:`extract_capped`:

0. **Depth.** Given maps are read from their folder when a view needs them. A field's depth
   (``run_dir``) is rendered once per view into a temporary folder next to ``out``; consensus depth
   (``ExtractParams.consensus`` other than none) is computed from every view's depth map -- held
   in memory together for that step, which the cap does not bound -- and written there too. The
   folder is removed at the end, also on failure.
1. **Plan.** A strided probe estimates the cloud (:func:`~damagemap.fusion.bins.plan_bins`). When
   the cloud and all views fit in the in-memory share of the cap, the in-memory path runs
   (:func:`damagemap.extract.extract_views`, with banded back-projection); else:
2. **Bins.** Per bin, dense points and votes (:func:`~damagemap.fusion.bins.fuse_binned`) ->
   ``.npy`` files in a work folder next to ``out`` (removed at the end, also on failure).
3. **Measure** on the crack candidates (``prob >= MeasureParams.low_threshold``) and their
   neighbourhood (:func:`damagemap.measure.near.neighbourhood_radius`: the points the measure
   stage reads; it checks each crack's grid stays inside, ``CrackSet.uncovered`` counts those that
   do not, and a warning says so). The views stay cached only when they fit beside the measure
   stage's estimated working set (:func:`damagemap.fusion.budget.measure_bytes`); a warning says
   when that estimate alone is over the cap (the measure stage cannot be split: its largest
   crack's grid sets its size).
4. **Outputs.** cracks.* from the neighbourhood, then ``cloud.ply`` streamed ``write_rows`` rows
   at a time (:func:`damagemap.export.ply.write_ply_chunks`), all through one staging folder.

The outputs are those of the in-memory path (the same points and scalars, bitwise, up to the order
of cloud.ply's points: bin by bin instead of one voxel-key order; cracks.* identical); tests hold
this on toy scenes, with given depth and with a field's.
"""

from __future__ import annotations

import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


#: scalars of cloud.ply and the bin fields they come from
_SCALARS = {"crack_prob": ("prob", "f4"), "views": ("views", "i4"), "crack_id": (None, "i4"),
            "confidence": ("confidence", "f4"), "prob_spread": ("spread", "f4"), "support": ("support", "i4")}


def extract_capped(scene, out_dir: Path, *, masks: Path, depth: Path | None, run_dir, params, measure_params, device: str,
                   timings: dict, log=None, progress=None, rendered: dict | None = None, mask_warnings: list[str] = ()):
    """Steps 0-4 of the module docstring; returns :class:`damagemap.extract.ExtractResult`."""
    from damagemap.extract import _progress, _timed, extract_views, input_checks, run_settings
    from damagemap.fusion import load_views
    from damagemap.fusion.bins import plan_bins
    from damagemap.fusion.budget import hold_allocator, plan_memory
    from damagemap.fusion.consensus import resolve_method
    from damagemap.fusion.points import default_voxel
    from damagemap.fusion.stream import stream_views

    hold_allocator()  # freed arrays leave the RSS (see budget.hold_allocator)
    consensus = resolve_method(params.consensus, from_field=run_dir is not None or rendered is not None)
    out_dir = Path(out_dir)
    work = out_dir.parent
    work.mkdir(parents=True, exist_ok=True)
    tmp, given = None, depth  # the depth folder named in warnings (not the temporary one below)
    try:
        if run_dir is not None or consensus != "none":
            tmp = Path(tempfile.mkdtemp(prefix="damagemap-depth-", dir=work))
            depth = _prepare_depth(scene, masks, depth, tmp, run_dir=run_dir, consensus=consensus, params=params,
                                   device=device, timings=timings, log=log, progress=progress)
        settings = run_settings(params, measure_params, masks=masks, run_dir=run_dir, consensus=consensus,
                                rendered=rendered)
        views = stream_views(scene, masks_dir=masks, depth_dir=depth, view_chunk=1)
        checks = input_checks(views, mask_warnings, depth_of=run_dir or given,
                              from_field=run_dir is not None or rendered is not None)
        mem = plan_memory(params.max_memory_mb, views.cameras, stride=params.stride)
        with _timed(timings, "plan bins", log):
            voxel_m = params.voxel_m if params.voxel_m is not None else default_voxel(views, params.stride)
            plan = plan_bins(views, voxel_m=voxel_m, stride=params.stride, max_points=mem.bin_points,
                             progress=_progress(progress, "plan bins"))
        settings["memory_plan"] = {**mem.as_dict(), "estimated_points": plan.est_points}
        if mem.fits_in_memory(plan.est_points):
            del views
            views = load_views(scene, masks_dir=masks, depth_dir=depth)
            return extract_views(scene, views, out_dir, params=params, measure_params=measure_params,
                                 settings=settings, timings=timings, log=log, progress=progress,
                                 band_rows=mem.band_rows, checks=checks)
        views.set_cache(mem.view_cache)
        return _extract_binned(scene, views, plan, mem, out_dir, params=params, measure_params=measure_params,
                               settings=settings, timings=timings, log=log, progress=progress, checks=checks)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _prepare_depth(scene, masks: Path, depth: Path | None, tmp: Path, *, run_dir, consensus: str, params, device: str,
                   timings: dict, log, progress) -> Path:
    """Step 0: the field's depth rendered and/or the consensus depth, as ``.npy`` maps in ``tmp``."""
    from damagemap.extract import _count_progress, _progress, _timed
    from damagemap.fusion.consensus import apply_consensus
    from damagemap.fusion.stream import stream_views

    if run_dir is not None:
        from damagemap.field.inference import camera_depth, load_run

        report = _count_progress(progress, "render depth")
        with _timed(timings, "render depth", log):
            run = load_run(Path(run_dir), device=device)  # once, not once per view
            for i, frame in enumerate(scene.frames):  # one view at a time: never all maps in memory
                z, _acc, _ = camera_depth(run, frame.camera, min_accumulation=params.min_accumulation,
                                          scale=params.field_depth_scale)
                np.save(tmp / f"{frame.name}.npy", np.asarray(z, np.float32))
                if report is not None:
                    report(i + 1, len(scene.frames))
        depth = tmp
    if consensus != "none":
        with _timed(timings, "consensus", log):
            src = stream_views(scene, masks_dir=masks, depth_dir=depth, with_colors=False, view_chunk=1)
            made = apply_consensus([src.depths[i] for i in range(len(src))], src.cameras, method=consensus,
                                   voxel_m=params.consensus_voxel_m, trunc_rel=params.consensus_trunc_rel,
                                   tol_rel=params.consensus_tol_rel, progress=_progress(progress, "consensus"))
            for frame, z in zip(scene.frames, made):
                np.save(tmp / f"{frame.name}.npy", np.asarray(z, np.float32))
            del made, src
        depth = tmp
    return depth


def _largest_grid_cells(cloud, prob: np.ndarray, params) -> int:
    """Cells of the largest crack's surface grid (its bounding box in the crack's plane, grown by the
    margin), estimated from the crack instances as the measure stage will find them."""
    from damagemap.measure.cracks import find_instances
    from damagemap.measure.surface import fit_patch

    spacing = float(cloud.spacing_m)
    cell, margin = params.grid_cell(spacing), params.margin(spacing)
    largest = 0
    for inst in find_instances(cloud.points, prob, radius=params.cluster_radius(spacing), seed=params.seed_threshold,
                               low=params.low_threshold):
        pts = cloud.points[inst]
        uv = fit_patch(pts, cloud.normals[inst], crack_points=pts).to_2d(pts)
        n = np.ceil((uv.max(axis=0) - uv.min(axis=0) + 2.0 * margin) / cell) + 1.0
        largest = max(largest, int(min(n[0] * n[1], 4e6)))  # measure coarsens grids above 4 M cells
    return largest


def _extract_binned(scene, views, plan, mem, out_dir: Path, *, params, measure_params, settings: dict, timings: dict,
                    log=None, progress=None, checks: dict | None = None):
    """Steps 2-4 of the module docstring."""
    from damagemap.atomic import staged_dir, write_json
    from damagemap.export.ply import write_ply, write_ply_chunks
    from damagemap.export.tables import write_cracks_csv, write_cracks_json
    from damagemap.extract import ExtractResult, scene_summary
    from damagemap.fusion.bins import fuse_binned
    from damagemap.fusion.budget import measure_bytes, release_memory
    from damagemap.measure import measure_cracks
    from damagemap.measure.near import neighbourhood_radius

    vote_options = {"depth_tol_rel": params.depth_tol_rel, "depth_tol_px": params.depth_tol_px,
                    "min_cos": params.min_cos}
    if log:
        log(f"dense points + voting in {len(plan.boxes)} spatial bins")
    binned = fuse_binned(views, plan, stride=params.stride, vote_options=vote_options, work_dir=out_dir.parent,
                         batch=mem.merge_batch, band_rows=mem.band_rows, progress=progress)
    try:
        timings.update(binned.timings_s)
        t0 = time.perf_counter()
        if log:
            log("measure")
        views.set_cache(1, colors=False)  # the images were only needed to colour the points
        release_memory()
        cloud, votes, bin_of, index_in_bin = binned.neighbourhood(
            low=measure_params.low_threshold, radius=neighbourhood_radius(measure_params, binned.spacing_m))
        need = measure_bytes(len(cloud.points), _largest_grid_cells(cloud, votes.prob, measure_params))
        views.set_cache(mem.measure_cache(need), colors=False)
        if need > mem.cap_bytes:
            warnings.warn(f"the measure stage needs ~{need / 1e6:.0f} MB (the cracks' neighbourhood of "
                          f"{len(cloud.points)} points and the largest crack's surface grid), more than the "
                          f"{mem.cap_mb:g} MB cap", stacklevel=2)
        report = None if progress is None else (lambda done, total: progress("measure", done / max(total, 1)))
        result = measure_cracks(cloud, votes, views, params=measure_params, progress=report)
        if result.uncovered:  # measured on the neighbourhood only: may differ from the in-memory result
            warnings.warn(f"{result.uncovered} crack(s) reach beyond the candidates' neighbourhood "
                          "used for spatial bins; their measurement may differ from an in-memory run", stacklevel=2)
        timings["measure"] = round(time.perf_counter() - t0, 3)
        cracks = [c.to_dict() for c in result.cracks]
        crack_id = np.asarray(result.point_crack_id, dtype=np.int32)
        sel = crack_id >= 0
        n_nb, n_crack, dropped = len(cloud.points), int(sel.sum()), (result.unsupported, result.ghosts)
        n_linked = result.linked
        t0 = time.perf_counter()
        if log:
            log("write")
        units = scene.units
        settings["spatial_bins"] = len(plan.boxes)
        comments = [f"damagemap extract; units: {units}; frame: scene ({scene.root.name})"]
        with staged_dir(out_dir) as stage:
            scalars = {"crack_prob": votes.prob, "views": votes.views, "crack_id": crack_id,
                       "confidence": votes.confidence, "prob_spread": votes.spread, "support": cloud.support}
            write_ply(stage / "cracks.ply", cloud.points[sel], normals=cloud.normals[sel], colors=cloud.colors[sel],
                      scalars={k: np.asarray(v)[sel] for k, v in scalars.items()}, comments=comments)
            write_cracks_json(stage / "cracks.json", cracks, units=units, scene=str(scene.root), params=settings)
            write_cracks_csv(stage / "cracks.csv", cracks, units=units)
            where = (bin_of[sel], index_in_bin[sel], crack_id[sel])  # all the cloud needs from measure
            del cloud, votes, scalars, result, bin_of, index_in_bin, crack_id
            release_memory()
            write_ply_chunks(stage / "cloud.ply", _cloud_rows(binned, where, mem.write_rows), n=binned.n_points,
                             large=binned.large, scalars={k: kind for k, (_, kind) in _SCALARS.items()},
                             comments=comments)
            timings["write"] = round(time.perf_counter() - t0, 3)
            summary = {**scene_summary(scene), "n_points": binned.n_points,
                       "spacing_m": float(binned.spacing_m), "n_crack_points": n_crack,
                       "n_cracks": len(cracks), "n_unsupported": dropped[0], "n_ghosts": dropped[1],
                       "n_linked": n_linked, "input_checks": checks or {},
                       "settings": settings, "timings_s": timings,
                       "spatial_bins": {"bins": len(plan.boxes), "estimated_points": plan.est_points,
                                        "neighbourhood_points": n_nb, "measure_mb_estimate": round(need / 1e6, 1)}}
            write_json(stage / "summary.json", summary)
    finally:
        binned.remove()
    return ExtractResult(out_dir, binned.n_points, n_crack, cracks, scene.units, timings, dropped)


def _cloud_rows(binned, where, rows: int):
    """cloud.ply's chunks: ``rows`` rows of one bin at a time, crack ids from ``where`` = (bin,
    index in bin, crack id) of the crack points."""
    cb, ci, cid = where
    fields = ["points", "normals", "colors"] + [f for f, _ in _SCALARS.values() if f]
    for k, start, b in binned.iter_rows(fields, rows):
        n = len(b["points"])
        ids = np.full(n, -1, np.int32)
        mine = (cb == k) & (ci >= start) & (ci < start + n)
        ids[ci[mine] - start] = cid[mine]
        yield {"points": b["points"], "normals": b["normals"], "colors": b["colors"],
               "scalars": {name: (ids if f is None else b[f]) for name, (f, _) in _SCALARS.items()}}
