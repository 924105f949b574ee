"""STRNet training on CPU (or any torch device): labelled pairs + synthesised samples.

``train_strnet(data, out, config=TrainConfig(...))``: ``data`` is a pair folder (images/,
masks/; e.g. CrackForest) restricted to ``config.stems`` (e.g. "001-080"); ``config.textures``
are pair or scene folders whose images become crack-free backgrounds for the synthesis trick
(:mod:`damagemap.segment.data`). Every epoch (``steps_per_epoch`` steps) the exponential moving
average of the weights is written to ``out`` (fp16, :mod:`damagemap.segment.weights`) and the
full state to ``out`` + ".state" (fp32 + optimiser, for ``resume``), so a stopped run still
leaves usable weights. Returns the per-epoch mean losses.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

# the cuts moved to their own module (session 17); their old import path still works
from damagemap.segment.calibrate import area_ratio, calibrate_threshold, calibrate_upscale_threshold  # noqa: F401


@dataclass
class TrainConfig:
    """Options of :func:`train_strnet`."""

    stems: str | None = None          # stem ranges of ``data`` to train on, e.g. "001-080"; None = all
    textures: list[str] = field(default_factory=list)  # pair/scene folders for crack-free backgrounds
    toy_seeds: str | None = None      # also render toy scenes (pier + wall) of these seeds as textures
    toy_pairs: str | None = None      # render toy scenes of these seeds as labelled pairs (true masks)
    toy_fraction: float = 0.3         # share of toy-pair windows (40 % of them centred on structure edges)
    epochs: int = 18                  # epochs; weights are written after each
    steps_per_epoch: int = 25         # optimiser steps per epoch
    batch: int = 8                    # samples per step
    crop: int = 128                   # training window, px (multiple of model.STRIDE = 16)
    lr: float = 2e-3                  # peak AdamW learning rate (cosine decay to 2 % after warm-up)
    weight_decay: float = 1e-4
    synth_fraction: float = 0.5       # share of synthesised samples
    pair_scale: tuple[float, float] = (0.6, 1.4)  # rescale range of the real labelled windows
    wide_fraction: float = 0.0        # share of real and synthesised windows zoomed by ``wide_scale`` (wide cracks)
    wide_scale: tuple[float, float] = (1.5, 5.0)  # log-uniform zoom range of those windows
    wide_toy: bool = False            # zoom that share of the toy-pair windows too
    bce_weight: float = 0.5           # BCE term added to focal-Tversky
    tversky_weight: float = 1.0       # focal-Tversky term (0 with bce_weight 1: plain BCE)
    tversky_alpha: float = 0.7        # focal-Tversky weight of misses (false alarms: 1 - alpha); 0.5 = no
                                      # bias towards wide masks (thin toy cracks then keep their width)
    ema: float = 0.995                # EMA decay of the saved weights (0 = save raw weights)
    threads: int = 1                  # torch CPU threads (1 is faster than 2 on a shared, busy CPU)
    seed: int = 0
    device: str = "cpu"
    resume: bool = False              # continue from ``out``.state when it exists
    init: str | None = None           # warm start from these weights (tensors of the same name and shape)
    se_context: int = 160             # STRNet(se_context=PX) (model.SE_CONTEXT; 0 = the whole window), stored in meta
    width: float = 1.0                # STRNet(width=W): every channel count x W (a larger net), stored in meta
    fullres: int = 0                  # STRNet(fullres=C): full-resolution residual refiner of C channels (0 = none)
    train_only: str | None = None     # train only the parameters whose names start with this (e.g. "refine");
                                      # the rest is frozen, its BatchNorm statistics included
    max_minutes: float | None = None  # wall-clock budget: the lr follows max(step, time) progress, and the
                                      # run ends after the epoch that crosses it (annealed either way)


def _build_sampler(data: Path, cfg: TrainConfig):
    import numpy as np

    from damagemap.segment import data as D

    rng = np.random.default_rng(cfg.seed)
    pairs = D.load_pairs(data, stems=D.parse_stems(cfg.stems))
    backgrounds = [D.inpaint_cracks(i, l) for i, l in pairs]
    backgrounds += D.texture_backgrounds(cfg.textures, rng=rng)
    if cfg.toy_seeds:
        backgrounds += toy_backgrounds(sorted(int(v) for v in D.parse_stems(cfg.toy_seeds)), rng=rng)
    crops = D.crack_crops(pairs, size=96, per_image=6, rng=rng)
    toy = []
    if cfg.toy_pairs:
        seeds = sorted(int(v) for v in D.parse_stems(cfg.toy_pairs))
        toy = [(i, l, D.edge_points(i, l)) for i, l in render_toy_pairs(seeds)]
    return D.Sampler(pairs, backgrounds, crops, size=cfg.crop, synth_fraction=cfg.synth_fraction,
                     seed=cfg.seed + 1, toy=toy, toy_fraction=cfg.toy_fraction if toy else 0.0,
                     pair_scale=tuple(cfg.pair_scale), wide_fraction=cfg.wide_fraction,
                     wide_scale=tuple(cfg.wide_scale), wide_toy=cfg.wide_toy), \
        len(pairs) + len(toy), len(backgrounds), len(crops)


TOY_PAIR_VIEWS = ((("pier", (320, 240), 0.002), 8), (("pier", (480, 360), 0.002), 6),
                  (("wall", (320, 240), 0.002), 6), (("wall", (480, 360), 0.0015), 6))


def render_toy_pairs(seeds: list[int]) -> list:
    """Labelled toy-scene views [(image uint8, label bool)] of ``seeds``: piers and walls at
    320x240 and 480x360 (:data:`TOY_PAIR_VIEWS`), label = true crack coverage >= 0.5, so the net
    learns the toy scenes' thin widths and sees their structure edges and ground contact lines
    next to true negatives. Cached per seed list in the temp folder (rendering is deterministic)."""
    import tempfile

    import numpy as np

    from damagemap.scene import read_image, read_probability_png
    from damagemap.synth import make_scene

    cache = Path(tempfile.gettempdir()) / f"damagemap-strnet-toy-pairs-{'-'.join(map(str, seeds))}.npz"
    if cache.exists():
        with np.load(cache) as z:
            n = len(z.files) // 2
            return [(z[f"i{k:04d}"], z[f"l{k:04d}"]) for k in range(n)]
    out = []
    with tempfile.TemporaryDirectory(prefix="strnet-toy-pairs-") as tmp:
        for seed in seeds:
            for (kind, size, gsd), views in TOY_PAIR_VIEWS:
                folder = make_scene(Path(tmp) / f"{kind}{seed}-{size[0]}", kind=kind, seed=seed, views=views,
                                    size=size, test_views=0, gsd_m=gsd)
                for img in sorted((folder / "images").glob("*.png")):
                    out.append((read_image(img), read_probability_png(folder / "masks" / img.name) >= 0.5))
    arrays = {f"i{k:04d}": i for k, (i, _) in enumerate(out)} | {f"l{k:04d}": l for k, (_, l) in enumerate(out)}
    np.savez(cache, **arrays)
    return out


def toy_backgrounds(seeds: list[int], *, rng) -> list:
    """Crack-free concrete backgrounds from toy scenes (:func:`damagemap.synth.make_scene`) of
    ``seeds``, pier and wall, at two ground sampling distances; their cracks are inpainted away."""
    import tempfile

    from damagemap.segment import data as D
    from damagemap.synth import make_scene

    import numpy as np

    cache = Path(tempfile.gettempdir()) / f"damagemap-strnet-toy-bg-{'-'.join(map(str, seeds))}.npz"
    if cache.exists():  # rendering costs minutes on a busy CPU; the result is deterministic per seed
        with np.load(cache) as z:
            return [z[k] for k in sorted(z.files)]
    out = []
    with tempfile.TemporaryDirectory(prefix="strnet-toy-") as tmp:
        for seed in seeds:
            for kind, gsd in (("pier", 0.002), ("wall", 0.0015 if seed % 2 else 0.003)):
                folder = make_scene(Path(tmp) / f"{kind}{seed}", kind=kind, seed=seed, views=6,
                                    size=(480, 360), test_views=0, gsd_m=gsd)
                out += D.texture_backgrounds([folder], rng=rng)
    np.savez(cache, **{f"{i:04d}": a for i, a in enumerate(out)})
    return out


def _lr_at(step: int, total: int, peak: float) -> float:
    warm = max(1, min(100, total // 20))
    if step < warm:
        return peak * (step + 1) / warm
    t = (step - warm) / max(1, total - warm)
    return peak * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))


def train_strnet(data: str | Path, out: str | Path, *, config: TrainConfig | None = None,
                 log: Callable[[str], None] | None = print,
                 progress: Callable[[int], None] | None = None) -> list[float]:
    import torch

    from damagemap.segment.losses import segmentation_loss
    from damagemap.segment.model import STRNet, count_parameters
    from damagemap.segment.weights import save_weights

    from damagemap.segment.model import STRIDE

    cfg = config or TrainConfig()
    if cfg.crop % STRIDE:
        raise ValueError(f"crop must be a multiple of {STRIDE}, got {cfg.crop}")
    if len(cfg.pair_scale) != 2 or not 0 < cfg.pair_scale[0] <= cfg.pair_scale[1]:
        raise ValueError(f"pair_scale must be (lo, hi) with 0 < lo <= hi, got {cfg.pair_scale}")
    if len(cfg.wide_scale) != 2 or not 0 < cfg.wide_scale[0] <= cfg.wide_scale[1]:
        raise ValueError(f"wide_scale must be (lo, hi) with 0 < lo <= hi, got {cfg.wide_scale}")
    if not 0 <= cfg.wide_fraction <= 1:
        raise ValueError(f"wide_fraction must be in [0, 1], got {cfg.wide_fraction}")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    out, state_path = Path(out), Path(str(out) + ".state")
    sampler, n_pairs, n_bg, n_crops = _build_sampler(Path(data), cfg)
    model = STRNet(fullres=cfg.fullres, se_context=cfg.se_context, width=cfg.width)
    if cfg.init:
        n_init = init_matching(model, cfg.init)
        if log:
            log(f"initialised {n_init} of {len(model.state_dict())} tensors from {cfg.init} (same name and shape)")
    model = model.to(cfg.device).train()
    ema = copy.deepcopy(model).eval()
    if cfg.train_only:
        for name, p in model.named_parameters():
            p.requires_grad_(name.startswith(cfg.train_only))
        if not any(p.requires_grad for p in model.parameters()):
            raise ValueError(f"no parameter name starts with train_only={cfg.train_only!r}")
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    total, start_epoch, history = cfg.epochs * cfg.steps_per_epoch, 0, []
    if cfg.resume and state_path.exists():
        st = torch.load(state_path, map_location=cfg.device, weights_only=True)
        model.load_state_dict(st["model"]); ema.load_state_dict(st["ema"]); opt.load_state_dict(st["opt"])
        start_epoch, history = int(st["epoch"]), list(st["history"])
        sampler.rng = __import__("numpy").random.default_rng(cfg.seed + 1 + start_epoch)
    if log:
        log(f"STRNet {count_parameters(model):,} parameters; {n_pairs} labelled images, {n_bg} backgrounds, "
            f"{n_crops} crack crops; {total} steps of {cfg.batch} x {cfg.crop}^2")
    budget_s = cfg.max_minutes * 60.0 if cfg.max_minutes else None
    t_start = time.time() - (st.get("elapsed_s", 0.0) if cfg.resume and state_path.exists() else 0.0)
    for epoch in range(start_epoch, cfg.epochs):
        t0, losses = time.time(), []
        model.train(not cfg.train_only)  # frozen layers keep their BatchNorm statistics
        for s in range(cfg.steps_per_epoch):
            step = epoch * cfg.steps_per_epoch + s
            if budget_s:  # progress by wall time when that is further on than by steps
                step = max(step, int(total * min(1.0, (time.time() - t_start) / budget_s)))
            for g in opt.param_groups:
                g["lr"] = _lr_at(step, total, cfg.lr)
            x, y = sampler.batch(cfg.batch)
            x, y = torch.from_numpy(x).to(cfg.device), torch.from_numpy(y).to(cfg.device)
            loss = segmentation_loss(model(x), y, bce_weight=cfg.bce_weight, alpha=cfg.tversky_alpha,
                                      tversky_weight=cfg.tversky_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            if progress:
                progress(1)
            with torch.no_grad():
                d = cfg.ema if cfg.ema and step > 50 else 0.0
                for pe, pm in zip(ema.state_dict().values(), model.state_dict().values()):
                    if pe.is_floating_point():
                        pe.mul_(d).add_(pm.detach(), alpha=1 - d)
                    else:
                        pe.copy_(pm)
        history.append(sum(losses) / len(losses))
        meta = {"epoch": epoch + 1, "steps": (epoch + 1) * cfg.steps_per_epoch, "loss": history[-1],
                "data": str(data), "config": asdict(cfg), "parameters": count_parameters(model)}
        if cfg.fullres:
            meta["fullres"] = int(cfg.fullres)  # weights.load_model builds STRNet(fullres=C) from it
        meta["se_context"] = int(cfg.se_context)  # ... and STRNet(se_context=PX)
        if cfg.width != 1:
            meta["width"] = float(cfg.width)  # ... and STRNet(width=W)
        meta["elapsed_s"] = round(time.time() - t_start, 1)
        meta["lr_last"] = float(opt.param_groups[0]["lr"])
        save_weights(ema if cfg.ema else model, out, meta=meta)
        _save_state(state_path, model, ema, opt, epoch + 1, history, elapsed_s=time.time() - t_start)
        if log:
            log(f"epoch {epoch + 1}/{cfg.epochs} loss {history[-1]:.4f} ({time.time() - t0:.0f} s, "
                f"lr {meta['lr_last']:.2e}, {meta['elapsed_s'] / 60:.1f} min) -> {out}")
        if budget_s and time.time() - t_start >= budget_s:
            break
    return history


def init_matching(model, path: str | Path) -> int:
    """Copy every tensor of the weights file ``path`` whose name and shape match ``model``'s (a
    warm start across architecture changes); returns how many were copied."""
    import torch

    from damagemap.errors import InputError

    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        src = blob["state_dict"]
    except Exception as err:
        raise InputError(f"not a readable weights file ({err.__class__.__name__})", path) from None
    own = model.state_dict()
    hits = {k: v.to(own[k].dtype) for k, v in src.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(hits, strict=False)
    return len(hits)


def _save_state(path: Path, model, ema, opt, epoch: int, history: list[float], *, elapsed_s: float = 0.0) -> None:
    import torch

    from damagemap.atomic import atomic_path

    with atomic_path(path) as tmp:
        torch.save({"model": model.state_dict(), "ema": ema.state_dict(), "opt": opt.state_dict(),
                    "epoch": epoch, "history": history, "elapsed_s": float(elapsed_s)}, tmp)


def config_json(cfg: TrainConfig) -> str:
    return json.dumps(asdict(cfg), sort_keys=True)
