"""Library entry points of the segment stage (the CLI verbs call these).

``segment_images(images, ...)`` -> list of (H, W) float32 crack probabilities in [0, 1], one per
input image (path or array, see :func:`damagemap.segment.infer.as_rgb`), same size as it.
``segment_folder(input, out, ...)`` writes ``out/<image stem>.png`` (8- or 16-bit probability,
:func:`damagemap.scene.write_probability_png`) for a scene folder (the frames of its
transforms.json) or a plain folder of images; all files appear together or none (staged_dir).
``segment_eval(pred, true, ...)`` scores probability PNGs against true masks matched by stem.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Literal, Sequence

import numpy as np

from damagemap.errors import InputError

Method = Literal["strnet", "classical"]
_MODELS: dict = {}


def _model(weights, device: str):
    from damagemap.segment.infer import fuse_batchnorm
    from damagemap.segment.weights import load_model, resolve_weights

    path = resolve_weights(weights)
    key = (str(path.resolve()), path.stat().st_mtime_ns if path.exists() else 0, device)
    if key not in _MODELS:
        _MODELS.clear()
        import torch

        _MODELS[key] = fuse_batchnorm(load_model(path, device=device)).to(memory_format=torch.channels_last)
    return _MODELS[key]


def segment_images(images: Sequence, *, weights: str | Path | None = None, tta: bool = False,
                   method: Method = "strnet", device: str = "cpu", batch: int = 4, tile: int = 512,
                   overlap: int = 64, threads: int | None = None, workers: int = 1,
                   upscale: float | str = "auto", chosen: list[float] | None = None,
                   progress: Callable[[int], None] | None = None) -> list[np.ndarray]:
    """Crack probability maps for ``images``; ``progress(1)`` is called after each image.

    ``upscale`` (STRNet only): ``"auto"`` (default) predicts at x1 unless a cheap quarter-size probe
    finds cracks wider than the network was trained on, then at x0.5 or x0.35
    (:mod:`damagemap.segment.scale`). ``"fine"``: as auto, and the thin cracks (<= 4 px at x1) of an
    image are taken from a x2 pass, whose widths are closer to the truth (~4x the network time on
    images holding such cracks). A number predicts at that many times the image size and
    averages back, with the threshold fitted for it (:mod:`damagemap.segment.infer`); 1.5 suits
    images whose cracks are 1-4 px wide, like CrackForest's 480x320 (docs/segment.md), at ~3x the
    CPU time. ``chosen``, when given, receives the scale used for each image, in order.

    ``workers`` > 1 runs that many images at once, each on one torch thread (throughput on a
    multi-core CPU: one image per core avoids the intra-op threads' synchronisation); the result
    is the same list in the same order.
    """
    from damagemap.segment.infer import as_rgb, predict_strnet
    from damagemap.segment.scale import parse_upscale, predict_auto

    if method not in ("strnet", "classical"):
        raise InputError(f"unknown method {method!r}; expected 'strnet' or 'classical'")
    upscale = parse_upscale(upscale)
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    model = _model(weights, device) if method == "strnet" else None

    def one(item):
        i, image = item
        rgb = as_rgb(image, name=str(image) if isinstance(image, (str, Path)) else f"image {i}")
        if method == "classical":
            from damagemap.segment.classical import classical_probability

            return classical_probability(rgb), 1.0
        kw = dict(tile=tile, overlap=overlap, batch=batch, tta=tta, device=device)
        if upscale in ("auto", "fine"):
            return predict_auto(model, rgb, fine=upscale == "fine", **kw)
        return predict_strnet(model, rgb, upscale=upscale, **kw), upscale

    out = []
    for prob, scale in map_images(one, list(enumerate(images)), workers=workers):
        out.append(prob)
        if chosen is not None:
            chosen.append(scale)
        if progress:
            progress(1)
    return out


def map_images(fn, items: list, *, workers: int = 1):
    """Yield ``fn(item)`` in order; with ``workers`` > 1 from a thread pool, torch limited to one
    intra-op thread meanwhile (torch ops release the GIL, so the images really run in parallel)."""
    if workers <= 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    from concurrent.futures import ThreadPoolExecutor

    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with ThreadPoolExecutor(max_workers=int(workers)) as pool:
            yield from pool.map(fn, items)
    finally:
        torch.set_num_threads(before)


def list_images(folder: str | Path) -> list[tuple[str, Path, Path | None]]:
    """(stem, path, validity-mask path or None) of a scene folder's frames, or of the images in a
    plain folder (sorted; no validity masks there, only the images' alpha: :mod:`damagemap.valid`)."""
    from damagemap.segment.data import IMAGE_EXTS

    folder = Path(folder)
    if not folder.exists():
        raise InputError("input folder not found", folder)
    if folder.is_file():
        return [(folder.stem, folder, None)]
    if (folder / "transforms.json").exists():
        from damagemap.scene import load_scene

        return [(f.name, f.image_path, f.valid_path) for f in load_scene(folder).frames]
    base = folder / "images" if (folder / "images").is_dir() else folder
    found = [(p.stem, p, None) for p in sorted(base.iterdir()) if p.is_file() and p.suffix.lower() in IMAGE_EXTS]
    if not found:
        raise InputError("no images (png, jpg, tif, bmp) in this folder", base)
    return found


def segment_folder(input: str | Path, out: str | Path | None = None, *, bits: int = 8,
                   progress: Callable[[int], None] | None = None, **options) -> list[Path]:
    """Write ``out/<stem>.png`` for every image of ``input`` (default ``out``: input/masks);
    ``options`` as :func:`segment_images` (``chosen`` receives the scale used per image).
    Pixels that do not count (validity mask, alpha: :mod:`damagemap.valid`) get probability 0."""
    from damagemap.atomic import staged_dir
    from damagemap.scene import write_probability_png
    from damagemap.valid import read_valid

    items = list_images(input)
    out = Path(out) if out is not None else Path(input) / "masks"
    workers = int(options.pop("workers", 1))
    chosen = options.pop("chosen", None)
    written = []

    def one(item):
        scale: list[float] = []
        prob = segment_images([item[1]], progress=None, chosen=scale, **options)[0]
        valid = read_valid(item[1], item[2], prob.shape)
        return (prob if valid is None else np.where(valid, prob, 0.0)), scale[0]

    with staged_dir(out) as stage:
        for (stem, _, _), (prob, scale) in zip(items, map_images(one, items, workers=workers)):
            write_probability_png(stage / f"{stem}.png", prob, bits=bits)
            if chosen is not None:
                chosen.append(scale)
            written.append(out / f"{stem}.png")
            if progress:
                progress(1)
    return written


def read_masks(folder: str | Path, stems: list[str] | None = None) -> dict[str, np.ndarray]:
    """{stem: (H, W) float32 0..1} of the PNGs of a folder (or its masks/ sub-folder)."""
    from damagemap.scene import read_probability_png

    folder = Path(folder)
    if (folder / "masks").is_dir() and not any(folder.glob("*.png")):
        folder = folder / "masks"
    if not folder.is_dir():
        raise InputError("mask folder not found", folder)
    files = {p.stem: p for p in sorted(folder.glob("*.png"))}
    if stems is not None:
        files = {s: files[s] for s in stems if s in files}
    if not files:
        raise InputError("no PNG masks here", folder)
    return {s: read_probability_png(p) for s, p in files.items()}


def segment_eval(pred: str | Path, true: str | Path, *, threshold: float = 0.5, tol_px: float = 2.0,
                 true_threshold: float = 0.5) -> dict:
    """Scores of the probability PNGs in ``pred`` against the true masks in ``true`` (by stem);
    true pixels are those >= ``true_threshold`` (a 0/1 label marks them by its 1s,
    :func:`damagemap.crack_masks.label_pixels`); masks that look like 0/1 or inverted ones warn.
    Adds ``names`` to :func:`metrics.evaluate`."""
    from damagemap.crack_masks import label_pixels, mask_stats, warn_of_masks
    from damagemap.segment.metrics import evaluate

    preds = read_masks(pred)
    trues = read_masks(true, stems=list(preds))
    names = [s for s in preds if s in trues]
    if not names:
        raise InputError(f"no predicted mask has a true mask of the same name in {true}", pred)
    for s in names:
        if preds[s].shape != trues[s].shape:
            raise InputError(f"{s}.png is {preds[s].shape[::-1]} but its true mask is {trues[s].shape[::-1]}", pred)
    labels = [label_pixels(trues[s], true_threshold) for s in names]
    warn_of_masks([mask_stats(preds[s]) for s in names], pred)
    warn_of_masks([mask_stats(lab) for lab in labels], true, labels=True)
    result = evaluate([preds[s] for s in names], labels, threshold=threshold, tol_px=tol_px)
    result["names"] = names
    return result
