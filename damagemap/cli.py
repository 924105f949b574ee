"""Command-line interface: a thin shell over the library (parse, load, call, write).

Every verb is a plain function of the library with the same name. Bad input raises
:class:`~damagemap.errors.InputError`; :func:`main` prints it as one line and exits with status 2.
Heavy imports happen inside the verbs so ``damagemap --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from damagemap.cli_segment import register as register_segment_verbs
from damagemap.cli_support import (check_choice, count_bars, echo_extract, echo_mesh, echo_synth, echo_train,
                                   key_values, pipeline_order, run_app, task_bar)
from damagemap.cli_support import stage_bars as _stage_bars
from damagemap.errors import InputError

# `damagemap --help` lists the verbs in pipeline order (photos -> poses -> field -> masks -> cracks ->
# mesh -> report); verbs not named here follow in the order they are defined.
VERB_ORDER = ("demo", "synth", "sfm", "import-cameras", "train", "render", "segment", "segment-train",
              "segment-eval", "extract", "compare", "mesh", "report", "view")


app = typer.Typer(cls=pipeline_order(VERB_ORDER), add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Photos of a concrete structure -> a 3D map of its cracks, measured in millimetres.")


@app.callback()
def _root() -> None:
    """damagemap: synth, extract, demo and the other stages (see each verb's --help)."""


# ---- verbs ------------------------------------------------------------------------------------
# Each verb: parse options, call one library function, print a short summary. Add new verbs above
# the "end of verbs" line.

@app.command("extract")
def extract_cmd(
    scene: Path = typer.Argument(..., help="Scene folder with transforms.json and images."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (created; files replaced atomically)."),
    masks: Optional[Path] = typer.Option(None, help="Crack-probability masks folder (default: SCENE/masks)."),
    depth: Optional[Path] = typer.Option(None, help="Depth maps folder of .npy z-depth or 16-bit mm PNG (default: SCENE/depth); one `damagemap render --depth` wrote is measured as a field's."),
    run: Optional[Path] = typer.Option(None, help="Trained field run folder: its rendered depth replaces --depth."),
    voxel_mm: Optional[float] = typer.Option(None, help="Voxel size of the cloud in mm (default: ground sampling distance)."),
    device: str = typer.Option("cpu", help="cpu or cuda (for --run)."),
    quality: str = typer.Option("standard", help="draft | standard | survey: point density and views used, measured "
                                "in docs/benchmarks/trade.md (--voxel-mm overrides the density)."),
    max_memory_mb: Optional[float] = typer.Option(None, help="Memory cap (MB above the ~260 MB of imports): views stream from disk, depth (also a field's) is back-projected in row bands, a cloud that does not fit is fused, voted and written in spatial bins (same outputs; the measure stage's largest crack grid is not split: a warning says when it alone is over the cap)."),
    consensus: str = typer.Option("auto", help="Make the views' depth agree before fusing: auto (= none, "
                                  "measured best with the plane sweep) | none | filter | tsdf | filter+tsdf "
                                  "(docs/benchmarks/consensus.md)."),
    sweep_rel: Optional[float] = typer.Option(None, help="Move each crack's measurement plane along its normal, within "
                                              "this fraction of the camera distance, to where the views' masks agree "
                                              "(0 = off; default: 0.03 with --run, else off)."),
    min_path_support: float = typer.Option(0.5, min=0.0, max=1.0, help="Drop a crack whose traced path lies on "
                                           "its own cloud points over less than this share of its length (a "
                                           "field floater's ghost; 0 = off; summary.json: n_unsupported)."),
    min_views: int = typer.Option(3, min=0, help="Drop a crack that fewer views see on its own grid (cracks.json "
                                  "n_views: a floater that one or two views put in front of a surface), or fewer "
                                  "than a fifth of the best-seen crack's views where that is less; 0 = off; "
                                  "summary.json: n_unsupported)."),
    ghost_share: float = typer.Option(0.8, min=0.0, max=1.0, help="Drop a crack that falls on a longer crack's "
                                      "image in this share of the views whose masks mark it (that crack seen "
                                      "through a floater; 0 = off; summary.json: n_ghosts)."),
    link_gap_mm: float = typer.Option(40.0, min=0.0, help="Link two cracks whose ends lie within this (mm, scene "
                                      "units x 1000 when not metric) end to end: pieces of one crack that a gap in "
                                      "its masks parted (cracks.json pieces, bridged_m; 0 = off)."),
    gsd_power: float = typer.Option(4.0, min=0.0, help="Each view's vote on a crack's grid weighs cos / GSD^this "
                                    "(1: as the cloud's vote): the views that see a crack finer decide its width."),
) -> None:
    """Fuse crack masks onto a dense point cloud and measure every crack (cloud.ply, cracks.json/csv/ply)."""
    from damagemap.extract import extract
    from damagemap.measure import MeasureParams
    from damagemap.quality import PRESETS, extract_params

    check_choice(quality, PRESETS, "--quality")
    params = extract_params(quality, voxel_m=None if voxel_mm is None else voxel_mm / 1000.0,
                            max_memory_mb=max_memory_mb, consensus=consensus)
    with _stage_bars() as progress:
        res = extract(scene, out, masks_dir=masks, depth_dir=depth, run_dir=run, params=params, device=device,
                      measure_params=MeasureParams(sweep_rel=sweep_rel, min_path_support=min_path_support,
                                                   min_views=min_views, ghost_share=ghost_share or None,
                                                   link_gap_m=link_gap_mm / 1000.0, gsd_power=gsd_power),
                      progress=progress)
    echo_extract(res, out)


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("demo_out"), "--out", "-o", help="Output folder."),
    scene: str = typer.Option("pier", help="Toy scene kind: pier or wall."),
    seed: int = typer.Option(0, help="Random seed of the toy scene."),
    masks: str = typer.Option("strnet", help="Crack masks to fuse: strnet (shipped weights) or truth (the scene's exact masks)."),
    depth: str = typer.Option("field", help="Depth to fuse: field (train ABM-Nerfacto, render its depth: the whole pipeline) or truth (the scene's exact depth maps: no training)."),
    train_seconds: float = typer.Option(240.0, help="Wall-clock budget for training the field (--depth field)."),
    quality: str = typer.Option("standard", help="draft | standard | survey: density, views used and STRNet TTA "
                                "(docs/benchmarks/trade.md)."),
) -> None:
    """Make a toy scene and run every stage on it, printing measured vs true crack geometry."""
    from damagemap.demo import demo
    from damagemap.quality import PRESETS

    check_choice(quality, PRESETS, "--quality")
    if masks not in ("strnet", "truth"):
        raise InputError(f"--masks must be 'strnet' or 'truth', got {masks!r}")
    if depth not in ("truth", "field"):
        raise InputError(f"--depth must be 'truth' or 'field', got {depth!r}")
    demo(out, kind=scene, seed=seed, masks=masks, depth=depth, train_seconds=train_seconds, quality=quality,
         log=typer.echo)


@app.command("import-cameras")
def import_cameras_cmd(
    src: Path = typer.Argument(..., help="COLMAP model folder (text or binary), Metashape cameras .xml, or nerfstudio transforms.json."),
    out: Path = typer.Option(..., "--out", help="Scene folder to write (transforms.json)."),
    images: Optional[Path] = typer.Option(None, help="Folder the source's image names are relative to (guessed if omitted)."),
    copy_images: bool = typer.Option(False, "--copy-images", help="Copy the images into OUT/images."),
    valid_masks: Optional[Path] = typer.Option(None, "--valid-masks",
                                               help="Folder of the images' validity masks, <name>.png or <stem>.png, "
                                                    "grey, 0 = ignore the pixel (a passer-by, the sky)."),
) -> None:
    """Convert camera poses a user already has into a damagemap scene folder."""
    from damagemap.sfm import import_cameras

    poses = import_cameras(src, out, images=images, copy_images=copy_images, valid_masks=valid_masks)
    offset = "" if poses.world_offset is None else f", re-centred by {[round(v, 3) for v in poses.world_offset]}"
    typer.echo(f"{len(poses.cameras)} cameras -> {out / 'transforms.json'} (units: {poses.units}, "
               f"scale: {poses.scale_source}{offset})")


@app.command("sfm")
def sfm_cmd(
    images: Path = typer.Argument(..., help="Folder of photos (PNG/JPEG/TIFF)."),
    out: Path = typer.Option(..., "--out", help="Scene folder to write (transforms.json, images/, sparse.ply)."),
    intrinsics: Optional[str] = typer.Option(None, help="Fix the camera: 'fx,fy,cx,cy' (pixels) or a transforms.json."),
    marker_size: Optional[float] = typer.Option(None, help="Side of the ArUco markers' black square, metres (gives metric scale)."),
    marker_dict: str = typer.Option("DICT_4X4_50", help="OpenCV ArUco dictionary of the markers."),
    marker_up: bool = typer.Option(True, "--marker-up/--no-marker-up", help="Rotate the frame to z-up (markers / cameras)."),
    camera_model: str = typer.Option("SIMPLE_RADIAL", help="COLMAP camera model estimated when --intrinsics is not given."),
    matcher: str = typer.Option("auto", help="auto | exhaustive | sequential."),
    mapper: str = typer.Option("auto", help="auto (both, the better model kept) | global | incremental."),
    threads: int = typer.Option(2, help="CPU threads."),
    seed: int = typer.Option(0, help="Random seed of the mapper."),
    rebuild: bool = typer.Option(True, "--rebuild/--no-rebuild",
                                 help="Rebuild the model from one rigid piece (the largest of the least contradicted) "
                                      "when its pieces are tied at single cameras, whose scale nothing fixes "
                                      "(images that cannot be registered onto it are left out); --no-rebuild "
                                      "keeps it and warns (default: rebuild)."),
    colmap_log: bool = typer.Option(False, "--colmap-log", help="Print COLMAP's own log lines on stderr (off: "
                                                                "damagemap reports each outcome itself)."),
    valid_masks: Optional[Path] = typer.Option(None, "--valid-masks",
                                               help="Folder of validity masks, <name>.png or <stem>.png, grey, "
                                                    "0 = ignore the pixel (a passer-by, the sky): no feature there, "
                                                    "and every later stage ignores it too."),
) -> None:
    """Camera poses from photos (pycolmap SfM), metric scale from ArUco markers."""
    from damagemap.sfm.pipeline import SfmOptions, parse_intrinsics, sfm

    if matcher not in ("auto", "exhaustive", "sequential") or mapper not in ("auto", "incremental", "global"):
        raise InputError(f"--matcher {matcher!r} / --mapper {mapper!r}: unknown choice")
    opts = SfmOptions(intrinsics=parse_intrinsics(intrinsics) if intrinsics else None, camera_model=camera_model,
                      matcher=matcher, mapper=mapper, num_threads=threads, marker_size_m=marker_size,  # type: ignore[arg-type]
                      marker_dict=marker_dict, marker_up=marker_up, seed=seed, rebuild=rebuild, colmap_log=colmap_log,
                      valid_masks=str(valid_masks) if valid_masks else None)
    with count_bars() as progress:
        result = sfm(images, out, options=opts, progress=progress)
    typer.echo(result.summary())
    typer.echo(f"scene -> {out / 'transforms.json'}")


@app.command("mesh")
def mesh_cmd(
    cloud: Path = typer.Argument(..., help="Point cloud PLY (cloud.ply of extract)."),
    out: Path = typer.Option(..., "--out", "-o", help="Mesh PLY to write (replaced atomically)."),
    depth: Optional[int] = typer.Option(None, help="Poisson octree depth (default: finest cell ~ cloud spacing)."),
    face_budget: Optional[int] = typer.Option(None, "--face-budget", help="Decimate to at most this many faces."),
    smooth: bool = typer.Option(False, "--smooth", help="Taubin smoothing (10 steps)."),
    support: float = typer.Option(2.0, help="Drop faces farther than this many cloud spacings from every point."),
    threads: int = typer.Option(1, min=1, help="Threads for screened Poisson: 2 was 1.5x faster on the demo's "
                                               "pier, but the mesh then differs slightly from run to run."),
) -> None:
    """Screened Poisson mesh, cleaned, with crack probability and crack id on its vertices."""
    from damagemap.export.mesh import make_mesh_isolated

    with task_bar("mesh", 5) as bar:
        res = make_mesh_isolated(cloud, out, depth=depth, face_budget=face_budget, smooth=smooth,
                                 support_factor=support, threads=threads, progress=bar.step)
    echo_mesh(res, out)


@app.command("view")
def view_cmd(
    ply: Path = typer.Argument(..., help="Any damagemap PLY (cloud, cracks or mesh)."),
    scalar: Optional[str] = typer.Option(None, help="Scalar to colour by (crack_prob, crack_id, views, RGB...)."),
    screenshot: Optional[Path] = typer.Option(None, help="Write this PNG instead of opening a window."),
) -> None:
    """Interactive window when a display exists, else a screenshot (PLY.png or --screenshot)."""
    from damagemap.export.view import view

    shot = view(ply, scalar=scalar, screenshot=screenshot)
    if shot is not None:
        typer.echo(f"screenshot -> {shot}")


@app.command("synth")
def synth_cmd(
    out: Path = typer.Argument(..., help="Scene folder to write (transforms.json, images/, masks/, depth/, test/, gt.json)."),
    scene: str = typer.Option("pier", "--scene", help="Toy scene: pier (box pier) or wall."),
    seed: int = typer.Option(0, help="Random seed (same seed, same files)."),
    views: int = typer.Option(35, help="Training views."),
    size: str = typer.Option("480x360", help="Image size WxH in pixels."),
    markers: bool = typer.Option(False, "--markers", help="Lay ArUco markers (DICT_4X4_50, 10 cm) in the scene."),
    test_views: int = typer.Option(5, "--test-views", help="Held-out views written to OUT/test."),
    gsd_mm: float = typer.Option(2.0, "--gsd-mm", help="Ground sampling distance on a fronto-parallel surface, mm/px."),
    stage: float = typer.Option(1.0, "--stage", help="Draw the cracks at this stage (0-1] of their growth: the middle share of each course, widths times it. A scene at --stage 0.8 is the earlier inspection of the same seed's scene (damagemap compare)."),
    occluders: float = typer.Option(0.0, "--occluders", help="Share of the training views with a striped box in front of the structure (a passer-by), hidden by validity masks in valid/ (damagemap/synth/occluders.py)."),
    occluders_persist: int = typer.Option(1, "--occluders-persist", help="Views each box stands for (consecutive views; > 1: someone who stood still)."),
    occluder_masks: bool = typer.Option(True, "--occluder-masks/--no-occluder-masks", help="Name the validity masks in transforms.json (mask_path); off, valid/ is still written."),
) -> None:
    """Toy scene with exact ground truth: images, true crack masks, true depth, gt.json."""
    import json
    import time

    from damagemap.synth import make_scene

    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise InputError(f"--size must look like 480x360, got {size!r}") from None
    t0 = time.perf_counter()
    with task_bar(f"synth {scene}", views + test_views) as bar:
        make_scene(out, kind=scene, seed=seed, views=views, size=(w, h), test_views=test_views, gsd_m=gsd_mm / 1000.0,
                   markers=markers, stage=stage, progress=bar.advance)
    if occluders > 0:
        from damagemap.synth.occluders import add_occluders

        boxed = add_occluders(out, share=occluders, seed=seed, with_masks=occluder_masks, persist=occluders_persist)
        typer.echo(f"passers-by in {len(boxed)} view(s); validity masks in {out / 'valid'}")
    echo_synth(json.loads((out / "gt.json").read_text(encoding="utf-8")), scene=scene, views=views,
               test_views=test_views, size=(w, h), gsd_mm=gsd_mm, seconds=time.perf_counter() - t0, out=out)


@app.command("report")
def report_cmd(
    out: Path = typer.Argument(..., help="Output folder of extract (cracks.json; mesh.ply and cloud.ply if present)."),
    code: str = typer.Option("en1992", help="Crack-width code: en1992 (EN 1992-1-1 Table 7.1N) or aci224r."),
    exposure: Optional[str] = typer.Option(None, help="Exposure key of the code (default: XC2-XC4 / humid)."),
    pdf: bool = typer.Option(False, "--pdf", help="Also print report.pdf with headless chromium."),
) -> None:
    """Self-contained report.html: scene summary, crack table, renders, width profiles, histogram."""
    from damagemap.export.report import write_report

    with task_bar("report", 6) as bar:
        path = write_report(out, code=code, exposure=exposure, pdf=pdf, progress=bar.step)
    typer.echo(f"report -> {path}" + (f" and {path.with_suffix('.pdf')}" if pdf else ""))


@app.command("compare")
def compare_cmd(
    before: Path = typer.Argument(..., help="The earlier inspection: extract's output folder or its cracks.json."),
    after: Path = typer.Argument(..., help="The later inspection, in the same frame (same markers, geo-reference or poses), or any metric frame with --register."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write compare.json, compare.csv and compare.html (a page with renders and each change's courses and widths) here (default: print only)."),
    max_distance_mm: float = typer.Option(10.0, "--max-distance-mm", help="A before crack is an after crack when its vertices lie within this median distance of it (mm; scene units x 1000 when not metric)."),
    register: bool = typer.Option(False, "--register", help="First bring AFTER into BEFORE's frame by registering the two folders' cloud.ply (metric only; docs/benchmarks/compare.md measures it); the transform goes to compare.json and after_to_before.txt."),
    voxel_mm: float = typer.Option(4.0, "--voxel-mm", help="With --register: the clouds' voxel (mm); the global step works at five times it."),
) -> None:
    """Match two inspections' cracks: which grew longer or wider, which are new, which were not found again."""
    from damagemap.compare import compare_files, format_changes, write_comparison

    if not max_distance_mm > 0:
        raise InputError(f"--max-distance-mm must be > 0, got {max_distance_mm}")
    if not voxel_mm > 0:
        raise InputError(f"--voxel-mm must be > 0, got {voxel_mm}")
    if register:
        typer.echo("registering the two clouds (20-60 s per 1.5 M points on 2 cores) ...")
    cmp = compare_files(before, after, max_distance_m=max_distance_mm / 1000.0, register=register,
                        voxel_m=voxel_mm / 1000.0)
    if cmp.registration is not None:
        r = cmp.registration
        typer.echo(f"registered: {r['rotation_deg']:.3f} deg, {r['centre_shift_m'] * 1000:.1f} mm at the centre; fitness "
                   f"{r['fitness']:.2f}, rms {r['rmse_m'] * 1000:.2f} mm, grey-level correlation {r['colour_corr']:.2f}"
                   + (f"; slid {r['slide_m'] * 1000:.1f} mm along a motion the shapes leave free" if r["slide_m"] else ""))
    typer.echo(format_changes(cmp))
    counts = ", ".join(f"{n} {s}" for s, n in cmp.to_dict()["counts"].items() if n)
    typer.echo(f"compare: {len(cmp.changes)} rows ({counts or 'no cracks'})")
    if out is not None:
        from damagemap.export.compare_report import write_compare_report

        paths = write_comparison(out, cmp)
        with task_bar("compare.html", 3) as bar:
            page = write_compare_report(out, cmp, progress=bar.step)
        typer.echo(f"compare -> {paths[0]}, {paths[1]} and {page}")


register_segment_verbs(app)  # segment, segment-train, segment-eval: damagemap/cli_segment.py


@app.command("train")
def train_cmd(
    scene: Path = typer.Argument(..., help="Scene folder (transforms.json, images/; test/ for held-out views)."),
    out: Path = typer.Option(..., "--out", help="Run folder to write (config, frame, checkpoint, metrics)."),
    preset: str = typer.Option("auto", help="auto | fast | nerfacto | modified-1 | modified-2 | abm."),
    iters: Optional[int] = typer.Option(None, help="Training steps (default: the preset's)."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
    resume: bool = typer.Option(False, "--resume", help="Continue the checkpoint in --out."),
    set_: list[str] = typer.Option([], "--set", help="Override a config field, e.g. --set nerf_samples=24."),
) -> None:
    """Train the ABM-Nerfacto radiance field on a scene (progress: rays/s, loss, PSNR)."""
    from damagemap.field import train

    overrides = key_values(set_, "--set")
    with task_bar("train", None, transient=False, columns="count", info="") as bar:
        def progress(step, total, info):
            bar.set(step, total, info=f"{info['rays_per_s']:,.0f} rays/s  loss {info['loss']:.4f}  PSNR {info['psnr']:.2f} dB")
        metrics = train(scene, out, preset=preset, iters=iters, device=device, resume=resume,
                        overrides=overrides, progress=progress)
    echo_train(metrics, out)


@app.command("render")
def render_cmd(
    run: Path = typer.Argument(..., help="Run folder written by 'damagemap train'."),
    cameras: Path = typer.Option(..., "--cameras", help="transforms.json with the cameras to render."),
    out: Path = typer.Option(..., "--out", help="Folder for <stem>.png (and <stem>.npy z-depth)."),
    depth: bool = typer.Option(False, "--depth", help="Also write z-depth .npy in scene units (and field_depth.json: `extract --depth OUT` then reads it as this field's depth)."),
    rgb: bool = typer.Option(True, "--rgb/--no-rgb", help="Write the RGB PNGs (--no-rgb with --depth: depth only)."),
    depth_scale: float = typer.Option(1.0, "--depth-scale", help="Render depth at this fraction of the image size, resized up (as extract's field_depth_scale)."),
    min_accumulation: float = typer.Option(0.5, "--min-accumulation", help="Rays less opaque than this give no depth (NaN)."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
) -> None:
    """Render RGB (and z-depth in scene units) of a trained field for any cameras."""
    from damagemap.field import render

    with task_bar("render", None, transient=False) as bar:
        written = render(run, cameras, out, depth=depth, rgb=rgb, depth_scale=depth_scale,
                         min_accumulation=min_accumulation, device=device, progress=bar.set)
    typer.echo(f"{len(written)} files -> {out}")


bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks: the speed/accuracy trade (bench trade).")
app.add_typer(bench_app, name="bench")


@bench_app.command("trade")
def bench_trade_cmd(
    scenes: int = typer.Option(3, "--scenes", help="Number of toy scenes (seeds seed0, seed0+1, ...)."),
    budget: Optional[float] = typer.Option(None, "--budget", help="Stop starting new settings after SECONDS."),
    out: Path = typer.Option(Path("trade"), "--out", help="Folder for trade.md, trade.csv, trade.json, trade.png."),
    settings: str = typer.Option("grid", "--settings",
                                 help="grid | strnet | presets | field | a JSON file with a list of settings."),
    seed0: int = typer.Option(20, "--seed0", help="Seed of the first scene."),
    kind: str = typer.Option("pier", "--kind", help="Toy scene kind (pier or wall)."),
    views: int = typer.Option(35, "--views", help="Views per toy scene."),
    size: tuple[int, int] = typer.Option((480, 360), "--size", help="Image width and height."),
    tol_mm: float = typer.Option(2.0, "--tol-mm", help="3D crack IoU tolerance (mm)."),
    work: Path = typer.Option(Path("/tmp/damagemap_trade"), "--work",
                              help="Cache of scenes, masks, fields and finished runs (resumes)."),
) -> None:
    """Measure the speed/accuracy trade on toy scenes: a table and a Pareto plot of error against CPU time."""
    from damagemap.bench import run_trade, settings_from, write_outputs

    chosen = settings_from(settings)
    with task_bar("trade", None, transient=False, columns="count", unit=" runs") as bar:
        result = run_trade(seeds=list(range(seed0, seed0 + scenes)), settings=chosen, work=work, kind=kind,
                           views=views, size=size, budget_s=budget, tol_mm=tol_mm,
                           progress=bar.set)
    command = (f"damagemap bench trade --scenes {scenes} --seed0 {seed0} --settings {settings} --kind {kind} --views "
               f"{views} --size {size[0]} {size[1]} --tol-mm {tol_mm:g} --out {out}"
               + (f" --budget {budget:g}" if budget is not None else ""))
    files = write_outputs(out, result, command=command)
    best = min(result["summary"], key=lambda s: s["cpu_s"], default=None)
    typer.echo(f"{len(result['summary'])} settings x {scenes} scene(s), {len(result['rows'])} runs"
               + (f"; cheapest: {best['label']} {best['cpu_s']:.1f} CPU s, IoU {best['iou']:.3f}" if best else "")
               + (f"; not run (budget) or failed: {len(result['skipped'])}" if result["skipped"] else "")
               + f" -> {', '.join(str(f) for f in files.values())}")


# ---- end of verbs -----------------------------------------------------------------------------


def main(argv: Optional[list[str]] = None) -> None:
    """Entry point of the ``damagemap`` console script (exit statuses: :func:`cli_support.run_app`)."""
    run_app(app, argv)


if __name__ == "__main__":
    main()
