"""``extract`` for a cloud that does not fit in memory: fuse, vote and write it bin by bin.

Used by :func:`damagemap.extract.extract` when ``ExtractParams.max_memory_mb`` is set and the
cloud estimated by a cheap strided pass (:func:`damagemap.fusion.bins.plan_bins`) would need more
than half of it (:data:`~damagemap.fusion.bins.BYTES_PER_POINT` a point). The cap is then split:
half for the views held in memory (streamed from disk, :mod:`damagemap.fusion.stream`), half for
one bin's points. Steps:

1. per bin: dense points and votes (:func:`damagemap.fusion.bins.fuse_binned`) -> ``.npy`` files
   in a work folder next to ``out`` (removed at the end, also on failure);
2. measure on the crack candidates (``prob >= MeasureParams.low_threshold``) and their
   neighbourhood (:func:`damagemap.measure.near.neighbourhood_radius`: the points the measure
   stage reads; it checks each crack's grid stays inside, ``CrackSet.uncovered`` counts those that
   do not, and a warning says so);
3. ``cloud.ply`` streamed bin by bin (:func:`damagemap.export.ply.write_ply_chunks`), the crack
   outputs from the neighbourhood, all through the same staging folder as the in-memory path.

The outputs are those of the in-memory path (the same points and scalars, bitwise, up to the order
of cloud.ply's points: bin by bin instead of one voxel-key order; cracks.* identical); tests hold
this on toy scenes. Memory: one bin, one view's temporaries, the cached views, the neighbourhood.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np


def binned_plan(views, params, *, stride: int, progress=None):
    """The bin plan for ``params.max_memory_mb`` (None when the cloud fits in half the cap, or when
    the depths were replaced in memory -- consensus depth -- since bins re-read the views from disk)."""
    method = getattr(params, "consensus", "none")
    if method not in (None, False, "none"):
        from damagemap.fusion.consensus import resolve_method

        if resolve_method(method, from_field=False) != "none":  # extract's bins run on given depth maps only
            return None
    from damagemap.fusion.bins import BYTES_PER_POINT, plan_bins
    from damagemap.fusion.points import default_voxel

    voxel_m = params.voxel_m if params.voxel_m is not None else default_voxel(views, stride)
    max_points = 0.5 * params.max_memory_mb * 1e6 / BYTES_PER_POINT
    plan = plan_bins(views, voxel_m=voxel_m, stride=stride, max_points=max_points, progress=progress)
    return plan if len(plan.boxes) > 1 else None


def extract_binned(scene, plan, out_dir: Path, *, masks: Path, depth: Path, params, measure_params, timings: dict,
                   log=None, progress=None):
    """Steps 1-3 of the module docstring; returns :class:`damagemap.extract.ExtractResult`."""
    from damagemap.atomic import staged_dir, write_json
    from damagemap.export.ply import write_ply, write_ply_chunks
    from damagemap.export.tables import write_cracks_csv, write_cracks_json
    from damagemap.extract import ExtractResult
    from damagemap.fusion.bins import BYTES_PER_POINT, fuse_binned
    from damagemap.fusion.stream import stream_views, view_chunk_for
    from damagemap.measure import measure_cracks
    from damagemap.measure.near import neighbourhood_radius

    out_dir = Path(out_dir)
    chunk = view_chunk_for([f.camera for f in scene.frames], 0.5 * params.max_memory_mb)
    views = stream_views(scene, masks_dir=masks, depth_dir=depth, view_chunk=chunk)
    vote_options = {"depth_tol_rel": params.depth_tol_rel, "depth_tol_px": params.depth_tol_px,
                    "min_cos": params.min_cos}
    if log:
        log(f"dense points + voting in {len(plan.boxes)} spatial bins")
    work = out_dir.parent
    work.mkdir(parents=True, exist_ok=True)
    binned = fuse_binned(views, plan, stride=params.stride, vote_options=vote_options, work_dir=work,
                         batch=max(10_000, int(min(500_000, 0.25 * params.max_memory_mb * 1e6 / BYTES_PER_POINT))),
                         progress=progress)
    try:
        timings.update(binned.timings_s)
        t0 = time.perf_counter()
        if log:
            log("measure")
        cloud, votes, bin_of, index_in_bin = binned.neighbourhood(
            low=measure_params.low_threshold, radius=neighbourhood_radius(measure_params, binned.spacing_m))
        report = None if progress is None else (lambda done, total: progress("measure", done / max(total, 1)))
        result = measure_cracks(cloud, votes, views, params=measure_params, progress=report)
        if result.uncovered:  # measured on the neighbourhood only: may differ from the in-memory result
            import warnings

            warnings.warn(f"{result.uncovered} crack(s) reach beyond the candidates' neighbourhood "
                          "used for spatial bins; their measurement may differ from an in-memory run", stacklevel=2)
        timings["measure"] = round(time.perf_counter() - t0, 3)
        cracks = [c.to_dict() for c in result.cracks]
        crack_id = np.asarray(result.point_crack_id, dtype=np.int32)
        t0 = time.perf_counter()
        if log:
            log("write")
        units = scene.units
        settings = {"extract": asdict(params), "measure": asdict(measure_params), "depth_source": "depth maps",
                    "run": None, "masks": str(masks), "spatial_bins": len(plan.boxes)}
        comments = [f"damagemap extract; units: {units}; frame: scene ({scene.root.name})"]
        kinds = {"crack_prob": "f4", "views": "i4", "crack_id": "i4", "confidence": "f4", "prob_spread": "f4",
                 "support": "i4"}

        def chunks():
            for k, b in binned.iter_bins():
                ids = np.full(binned.sizes[k], -1, np.int32)
                mine = bin_of == k
                ids[index_in_bin[mine]] = crack_id[mine]
                yield {"points": b["points"], "normals": b["normals"], "colors": b["colors"],
                       "scalars": {"crack_prob": b["prob"], "views": b["views"], "crack_id": ids,
                                   "confidence": b["confidence"], "prob_spread": b["spread"], "support": b["support"]}}

        sel = crack_id >= 0
        with staged_dir(out_dir) as stage:
            write_ply_chunks(stage / "cloud.ply", chunks(), n=binned.n_points, large=binned.large, scalars=kinds,
                             comments=comments)
            scalars = {"crack_prob": votes.prob, "views": votes.views, "crack_id": crack_id,
                       "confidence": votes.confidence, "prob_spread": votes.spread, "support": cloud.support}
            write_ply(stage / "cracks.ply", cloud.points[sel], normals=cloud.normals[sel], colors=cloud.colors[sel],
                      scalars={k: np.asarray(v)[sel] for k, v in scalars.items()}, comments=comments)
            write_cracks_json(stage / "cracks.json", cracks, units=units, scene=str(scene.root), params=settings)
            write_cracks_csv(stage / "cracks.csv", cracks, units=units)
            timings["write"] = round(time.perf_counter() - t0, 3)
            summary = {"scene": str(scene.root), "n_images": len(scene.frames), "units": units,
                       "scale_source": scene.scale_source, "n_points": binned.n_points,
                       "spacing_m": float(binned.spacing_m), "n_crack_points": int(sel.sum()),
                       "n_cracks": len(cracks), "settings": settings, "timings_s": timings,
                       "spatial_bins": {"bins": len(plan.boxes), "estimated_points": plan.est_points,
                                        "neighbourhood_points": int(len(cloud.points))}}
            write_json(stage / "summary.json", summary)
    finally:
        binned.remove()
    return ExtractResult(out_dir, binned.n_points, int(sel.sum()), cracks, scene.units, timings)
