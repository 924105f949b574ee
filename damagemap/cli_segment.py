"""The segmentation verbs of the CLI: ``segment``, ``segment-train``, ``segment-eval``.

Kept apart from :mod:`damagemap.cli` for size only; :func:`register` adds them to its app, where
they behave as every other verb (InputError -> one line and exit status 2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from damagemap.cli_support import echo_segment_eval, task_bar
from damagemap.cli_support import float_pair as _float_pair


def register(app: typer.Typer) -> None:
    app.command("segment")(segment_cmd)
    app.command("segment-train")(segment_train_cmd)
    app.command("segment-eval")(segment_eval_cmd)


def segment_cmd(
    input: Path = typer.Argument(..., help="Scene folder (transforms.json) or a folder of images."),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for the probability PNGs (default: INPUT/masks)."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="STRNet weights: a file, or a shipped one by name: default (strnet.pt), crackforest (pavement imagery like CrackForest's)."),
    method: str = typer.Option("strnet", help="strnet or classical (multi-scale black-top-hat baseline)."),
    tta: bool = typer.Option(False, "--tta", help="Average the 8 flips/rotations (8x slower)."),
    batch: int = typer.Option(4, help="Tiles per forward pass."),
    tile: int = typer.Option(512, help="Largest window in px (multiple of 16): larger images are cut into the fewest such windows, overlapping by 64 px and blended. Memory grows with it; the map hardly changes (the net's attention averages over 160 px)."),
    workers: int = typer.Option(1, help="Images segmented at once, one torch thread each (e.g. one per core)."),
    bits: int = typer.Option(8, help="PNG bit depth: 8 or 16."),
    device: str = typer.Option("cpu", help="torch device, e.g. cpu or cuda."),
    upscale: str = typer.Option("auto", "--upscale", help="auto: x1, or x0.5/x0.35 when a quarter-size probe finds cracks wider than ~10 px. fine: as auto, and cracks <= 4 px wide at x1 are predicted again at x2 (widths closer to the truth, ~5x the CPU on those images). A number: predict at that many times the image size (1.5: cracks 1-4 px wide, e.g. CrackForest, ~3x the CPU time)."),
) -> None:
    """Crack probability per pixel (STRNet) for every image: OUT/<image stem>.png."""
    import time

    from damagemap.segment.api import list_images, segment_folder
    from damagemap.segment.scale import parse_upscale

    scale = parse_upscale(upscale)
    n, t0, chosen = len(list_images(input)), time.perf_counter(), []
    with task_bar(f"segment ({method})", n) as bar:
        written = segment_folder(input, out, bits=bits, weights=weights, method=method, tta=tta, batch=batch,
                                 tile=tile, device=device, workers=workers, upscale=scale, chosen=chosen,
                                 progress=bar.advance)
    dt = time.perf_counter() - t0
    typer.echo(f"{len(written)} masks ({method}{', TTA' if tta else ''}) in {dt:.1f} s "
               f"({len(written) / max(dt, 1e-9):.2f} images/s) -> {written[0].parent}")
    if method == "strnet":
        counts = {s: chosen.count(s) for s in sorted(set(chosen), reverse=True)}
        typer.echo("input scale: " + ", ".join(f"x{s:g} for {c} image{'s' * (c != 1)}" for s, c in counts.items())
                   + (f" ({scale})" if scale in ("auto", "fine") else ""))


def segment_train_cmd(
    data: Path = typer.Argument(..., help="Labelled folder with images/ and masks/ (e.g. CrackForest)."),
    out: Path = typer.Option(..., "--out", help="Weights file to write (fp16; rewritten after every epoch)."),
    stems: Optional[str] = typer.Option(None, help="Image stems to train on, e.g. 001-080 (default: all)."),
    textures: list[Path] = typer.Option([], "--textures", help="Scene/pair folders whose images become crack-free backgrounds."),
    toy_seeds: Optional[str] = typer.Option(None, "--toy-seeds", help="Render toy scenes of these seeds as backgrounds, e.g. 1-4."),
    toy_pairs: Optional[str] = typer.Option(None, "--toy-pairs", help="Render toy scenes of these seeds as labelled pairs (true masks, structure edges as hard negatives)."),
    toy_fraction: float = typer.Option(0.3, "--toy-fraction", help="Share of toy-pair samples."),
    max_minutes: Optional[float] = typer.Option(None, "--max-minutes", help="Wall-clock budget; the lr schedule anneals within it."),
    tversky_alpha: float = typer.Option(0.7, "--tversky-alpha", help="Focal-Tversky weight of misses (false alarms: 1 - alpha)."),
    tversky_weight: float = typer.Option(1.0, "--tversky-weight", help="Weight of the focal-Tversky term (0 with --bce-weight 1: plain BCE)."),
    bce_weight: float = typer.Option(0.5, "--bce-weight", help="Weight of the BCE term."),
    epochs: int = typer.Option(16), steps: int = typer.Option(60, "--steps-per-epoch"),
    batch: int = typer.Option(8), crop: int = typer.Option(128, help="Training window in px (multiple of 16)."),
    lr: float = typer.Option(2e-3), threads: int = typer.Option(2), seed: int = typer.Option(0),
    synth_fraction: float = typer.Option(0.5, "--synth-fraction", help="Share of synthesised samples."),
    pair_scale: str = typer.Option("0.6,1.4", "--pair-scale", help="Rescale range LO,HI of the real labelled windows (1,1: the labels' own pixel grid)."),
    wide_fraction: float = typer.Option(0.0, "--wide-fraction", help="Share of real and synthesised windows zoomed by --wide-scale, so wide (close-up) cracks are learnt too."),
    wide_scale: str = typer.Option("1.5,5", "--wide-scale", help="Log-uniform zoom range LO,HI of the --wide-fraction windows."),
    wide_toy: bool = typer.Option(False, "--wide-toy", help="Zoom the --wide-fraction share of the toy-pair windows too."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT.state."),
    init: Optional[Path] = typer.Option(None, "--init", help="Start from these weights (fine-tuning)."),
    se_context: int = typer.Option(160, "--se-context", help="Input px each attention (SE) block averages over at inference, stored in OUT (0: the whole window, as in the paper; the map then depends on the tiling). With --calibrate-only it is set on OUT before the cuts are fitted."),
    width: float = typer.Option(1.0, "--width", min=0.25, max=8.0, help="Scale every channel count of STRNet by this (2: about 4x the parameters; stored in OUT)."),
    fullres: int = typer.Option(0, "--fullres", help="Add STRNet's full-resolution residual refiner with this many channels (0: none)."),
    train_only: Optional[str] = typer.Option(None, "--train-only", help="Train only parameters whose names start with this (e.g. refine); freeze the rest."),
    device: str = typer.Option("cpu"),
    calibrate: bool = typer.Option(True, "--calibrate/--no-calibrate",
                                   help="Afterwards fit the decision threshold on the training images (stored in OUT)."),
    calibrate_only: bool = typer.Option(False, "--calibrate-only", help="Only calibrate the existing OUT."),
    calibrate_width: bool = typer.Option(False, "--calibrate-width", help="Cut where the toy pairs' (--toy-pairs) predicted crack area equals the true area (unbiased widths for extract), not at the best F1."),
    calibrate_upscale: list[float] = typer.Option([], "--calibrate-upscale", help="Also fit the threshold of `segment --upscale S` for this S (repeatable)."),
    calibrate_upscale_width: list[float] = typer.Option([], "--calibrate-upscale-width", help="Also fit the threshold of `segment --upscale S` for this S where the toy pairs' (--toy-pairs) predicted crack area equals the true area (repeatable; 2 is the pass of `--upscale fine`)."),
) -> None:
    """Train STRNet (focal-Tversky + BCE) on labelled crops plus synthesised cracks on clean concrete."""
    from damagemap.segment.calibrate import calibrate_threshold
    from damagemap.segment.train import TrainConfig, train_strnet

    if (calibrate_width or calibrate_upscale_width) and not toy_pairs:
        raise typer.BadParameter("needs --toy-pairs: their exact masks define the true crack width",
                                 param_hint="--calibrate-width / --calibrate-upscale-width")
    if min(tversky_weight, bce_weight) < 0 or tversky_weight == bce_weight == 0:
        raise typer.BadParameter(f"loss weights must be >= 0 and not both 0 (got {tversky_weight:g}, {bce_weight:g})",
                                 param_hint="--tversky-weight / --bce-weight")
    if se_context < 0:
        raise typer.BadParameter(f"must be >= 0 (got {se_context})", param_hint="--se-context")
    if calibrate_only:
        calibrate_threshold(out, data, stems=stems, toy_pairs=toy_pairs, for_width=calibrate_width,
                            se_context=se_context, log=typer.echo)
        _calibrate_upscales(out, data, stems, toy_pairs, calibrate_upscale, calibrate_upscale_width)
        return

    cfg = TrainConfig(stems=stems, textures=[str(t) for t in textures], toy_seeds=toy_seeds, epochs=epochs,
                      steps_per_epoch=steps, batch=batch, crop=crop, lr=lr, threads=threads, seed=seed,
                      synth_fraction=synth_fraction, resume=resume, init=str(init) if init else None, device=device,
                      toy_pairs=toy_pairs, toy_fraction=toy_fraction, max_minutes=max_minutes,
                      tversky_alpha=tversky_alpha, tversky_weight=tversky_weight, bce_weight=bce_weight,
                      fullres=fullres, train_only=train_only, se_context=se_context, width=width,
                      pair_scale=_float_pair(pair_scale, "--pair-scale"), wide_fraction=wide_fraction,
                      wide_scale=_float_pair(wide_scale, "--wide-scale"), wide_toy=wide_toy)
    with task_bar("segment-train", epochs * steps, transient=False) as bar:
        history = train_strnet(data, out, config=cfg, log=bar.print, progress=bar.advance)
    typer.echo(f"{len(history)} epochs, final loss {history[-1]:.4f} -> {out}" if history else f"nothing to do -> {out}")
    if calibrate:
        calibrate_threshold(out, data, stems=stems, toy_pairs=toy_pairs, for_width=calibrate_width, log=typer.echo)
        _calibrate_upscales(out, data, stems, toy_pairs, calibrate_upscale, calibrate_upscale_width)


def _calibrate_upscales(out, data, stems, toy_pairs, for_f1: list[float], for_width: list[float]) -> None:
    from damagemap.segment.calibrate import calibrate_upscale_threshold

    for s in for_f1:
        calibrate_upscale_threshold(out, data, upscale=s, stems=stems, log=typer.echo)
    for s in for_width:
        calibrate_upscale_threshold(out, data, upscale=s, toy_pairs=toy_pairs, for_width=True, log=typer.echo)


def segment_eval_cmd(
    pred: Path = typer.Argument(..., help="Folder of predicted probability PNGs."),
    true: Path = typer.Argument(..., help="Folder of true masks (PNG, same stems; a scene's masks/ works)."),
    threshold: float = typer.Option(0.5, help="Probability threshold for a crack pixel."),
    tol: float = typer.Option(2.0, "--tol-px", help="Tolerance in px for the tolerant F1."),
    per_image: bool = typer.Option(True, "--per-image/--overall-only"),
) -> None:
    """Recall, precision, F1, mIoU (seed eqs. 21-24), 2-px tolerant F1, per image and overall."""
    from damagemap.segment.api import segment_eval

    r = segment_eval(pred, true, threshold=threshold, tol_px=tol)
    echo_segment_eval(r, threshold=threshold, tol=tol, per_image=per_image)
