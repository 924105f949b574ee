"""Training a field on a scene folder: ``train(scene_dir, out_dir, ...)``.

The run folder gets ``config.json`` (the resolved config), ``frame.json`` (scene -> field
similarity), ``checkpoint.pt`` (every ``checkpoint_every`` steps and at the end; ``resume=True``
continues from it with the same step count) and ``metrics.json`` (held-out PSNR / SSIM / MSE when
the scene has a ``test/`` folder, training throughput, and with the sparse depth prior
(``depth_weight`` > 0, on in ``auto``) how many rays it had). Rays come from
:meth:`damagemap.cameras.Camera.rays` (unit directions) and are moved to the field frame.

Everything is checked before the run folder is touched: one image, identical images, NaN poses
(rejected by :func:`damagemap.scene.load_scene`), a CUDA device that is not there.
"""

from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from damagemap.errors import InputError
from damagemap.field.config import FieldConfig, preset_config, resolve_auto

# lr_final: with a wall-clock budget of a few hundred steps, decaying 100x (nerfacto's 1e-2 -> 1e-4)
# froze the pier field as a far shell; 5x keeps it learning (measured, docs/benchmarks/field.md).
# rays_per_batch: 2048-ray steps see too few views each and the field memorises each view on
# floaters in front of it (pier proxy, 300 steps: train PSNR 25 dB, held-out 17.5 dB, depth error
# 13 %); 4096-ray steps: held-out 21.8 dB, 3.1 % median depth error.
AUTO_BASE = dict(iters=4000, max_time_s=540.0, rays_per_batch=4096, lr_final=2e-3)


class RayBatcher:
    """Random pixels of the training images -> field-frame rays and target colours (float32 tensors).

    Only valid pixels are drawn (``valid[i]``: (H, W) bool of image ``i``, or None when all of its
    pixels count; see :mod:`damagemap.valid`).
    """

    def __init__(self, cameras, images: list[np.ndarray], frame, seed: int,
                 valid: list[np.ndarray | None] | None = None):
        self.cameras, self.frame = cameras, frame
        if valid is None or all(v is None for v in valid):
            kept = None  # every pixel counts: no index table
            self.sizes = np.array([img.shape[0] * img.shape[1] for img in images])
            self.pixels = np.concatenate([img.reshape(-1, 3) for img in images])  # (P, 3) uint8
        else:  # the kept pixels' flat index within their image (int32: 4 bytes a pixel)
            kept = [np.arange(img.shape[0] * img.shape[1], dtype=np.int32) if v is None
                    else np.flatnonzero(v).astype(np.int32) for img, v in zip(images, valid)]
            self.sizes = np.array([len(k) for k in kept])
            self.pixels = np.concatenate([img.reshape(-1, 3)[k] for img, k in zip(images, kept)])
        if self.sizes.sum() == 0:
            raise ValueError("no valid pixel in any image")
        self.kept = None if kept is None else np.concatenate(kept)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)])
        self.widths = np.array([img.shape[1] for img in images])
        self.rng = np.random.default_rng(seed)

    def sample(self, n: int):
        import torch

        flat = self.rng.integers(0, self.offsets[-1], n)
        img = np.searchsorted(self.offsets, flat, side="right") - 1
        order = np.argsort(img, kind="stable")
        flat, img = flat[order], img[order]
        local = flat - self.offsets[img] if self.kept is None else self.kept[flat]
        uv = np.stack([local % self.widths[img] + self.rng.random(n), local // self.widths[img] + self.rng.random(n)], -1)
        origins, dirs = np.empty((n, 3)), np.empty((n, 3))
        bounds = np.searchsorted(img, np.arange(len(self.cameras) + 1))
        for i in np.flatnonzero(np.diff(bounds)):
            sl = slice(bounds[i], bounds[i + 1])
            origins[sl], dirs[sl] = self.cameras[i].rays(uv[sl], unit=True)
        o = torch.from_numpy(self.frame.points_to_field(origins).astype(np.float32))
        d = torch.from_numpy(dirs.astype(np.float32))
        rgb = torch.from_numpy(self.pixels[flat].astype(np.float32) / 255.0)
        return o, d, rgb, torch.from_numpy(img.astype(np.int64))


class SparseRays:
    """Rays through the scene's triangulated SIFT matches (:mod:`damagemap.sfm.sparse_depth`) in the
    field frame, for the sparse depth prior: ``sample(n)`` gives ``(R, S, 3)`` points spread evenly
    over ``+- window_rel`` of each ray's distance ``t`` to its point and the ``(R,)`` segment
    lengths, then the same for the free space in front of it (``FREE_FROM`` x t to the segment)."""

    #: free space is asked for from this fraction of the point's distance to its segment
    FREE_FROM = 0.25

    def __init__(self, sparse, cameras, frame, *, window_rel: float, samples: int, seed: int):
        centres = np.array([cameras[k].center for k in sparse.camera]).reshape(-1, 3)
        d = np.asarray(sparse.points) - centres
        self.dirs = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        self.origins = frame.points_to_field(centres)
        self.t = np.asarray(sparse.t, np.float64) * frame.scale
        self.offsets = np.linspace(-window_rel, window_rel, samples)
        self.window_rel = window_rel
        self.rng = np.random.default_rng(seed + 7919)

    def __len__(self) -> int:
        return len(self.t)

    def sample(self, n: int):
        import torch

        k = self.rng.integers(0, len(self.t), n)
        s = len(self.offsets)
        end = 1.0 - self.window_rel
        free = self.FREE_FROM + (end - self.FREE_FROM) * (np.arange(s) + self.rng.random((n, s))) / s
        t = self.t[k, None] * np.concatenate([1.0 + self.offsets[None, :].repeat(n, 0), free], axis=1)
        pts = self.origins[k, None, :] + self.dirs[k, None, :] * t[..., None]
        seg = np.stack([2.0 * self.window_rel * self.t[k], (end - self.FREE_FROM) * self.t[k]])
        pts, seg = torch.from_numpy(pts.astype(np.float32)), torch.from_numpy(seg.astype(np.float32))
        return pts[:, :s], seg[0], pts[:, s:], seg[1]


def _sparse_rays(scene, images, frame, cfg, valid=None):
    """:class:`SparseRays` of the scene when the depth prior is on (None when off or nothing matched)."""
    if cfg.depth_weight <= 0:
        return None, {}
    from damagemap.sfm.sparse_depth import sparse_points

    t0 = time.perf_counter()
    sparse = sparse_points(scene.cameras, images, valid=valid)
    info = {"rows": len(sparse), "time_s": round(time.perf_counter() - t0, 2)}
    if len(sparse) == 0:
        return None, info
    return SparseRays(sparse, scene.cameras, frame, window_rel=cfg.depth_window_rel, samples=cfg.depth_samples,
                      seed=cfg.seed), info


def _load_images(scene) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
    """The frames' RGB images and validity masks (None where every pixel counts)."""
    from damagemap.scene import check_image_size, read_image
    from damagemap.valid import frame_valid

    images, valid = [], []
    for f in scene.frames:
        img = read_image(f.image_path)
        check_image_size(f.image_path, img.shape, f.camera)
        images.append(img)
        valid.append(frame_valid(f))
    return images, valid


def _check_trainable(scene, images: list[np.ndarray], valid: list[np.ndarray | None]) -> None:
    path = scene.root / "transforms.json"
    if len(images) < 2:
        raise InputError(f"a field needs at least 2 images, the scene has {len(images)}", path)
    if sum(v is None or bool(v.any()) for v in valid) < 2:
        raise InputError("fewer than 2 images have a valid pixel (their validity masks or alpha hide the rest)", path)
    digests = {hashlib.sha1(img.tobytes()).hexdigest() for img in images}
    if len(digests) == 1:
        raise InputError("all images are identical: nothing to reconstruct", path)
    centers = np.array([c.center for c in scene.cameras])
    if np.ptp(centers, axis=0).max() <= 0:
        raise InputError("all cameras stand at the same place: no parallax to reconstruct depth", path)


def resolve_config(scene, images, *, preset: str, iters: int | None, overrides: dict[str, Any], valid=None):
    """Resolved config and scene statistics (the normalised frame); ``valid`` as :class:`RayBatcher`'s."""
    from damagemap.field.frame import analyse_scene

    stats = analyse_scene(scene, images, valid=valid)
    cfg = preset_config(preset)
    if preset == "auto":
        cfg = FieldConfig(**{**preset_config("fast").to_dict(), **AUTO_BASE, "preset": "auto"})
        cfg = resolve_auto(cfg, gsd_field=stats.gsd_field, depth_range_field=stats.depth_range_field,
                           bounded=stats.bounded, exposure_varies=stats.exposure_varies)
    if iters is not None:
        if iters < 1:
            raise InputError(f"--iters must be positive, got {iters}")
        cfg = cfg.with_overrides({"iters": iters})
    return cfg.with_overrides(overrides), stats


def _anneal(step: int, cfg: FieldConfig) -> float:
    x = min(1.0, step / max(1, cfg.proposal_anneal_iters))
    return (10.0 * x) / (9.0 * x + 1.0)


def _step_loss(model, batch, cfg: FieldConfig, step: int, sparse=None):
    import torch

    from damagemap.field.losses import distortion_loss, free_space_loss, interlevel_loss, opacity_loss

    o, d, rgb, idx = batch
    out = model(o, d, idx, training=True, anneal=_anneal(step, cfg))
    mse = ((out["rgb"] - rgb) ** 2).mean()
    loss = mse
    if cfg.interlevel_weight > 0:
        loss = loss + cfg.interlevel_weight * interlevel_loss(out["bins"], out["weights"], out["proposal_bins"],
                                                              out["proposal_weights"])
    if cfg.distortion_weight > 0:
        loss = loss + cfg.distortion_weight * distortion_loss(out["bins"], out["weights"])
    if sparse is not None:  # opaque at the sparse points, empty in front of them
        pts, seg, free, free_len = sparse
        density = model.density_at(torch.cat([pts, free], dim=1))
        s = pts.shape[1]
        loss = loss + cfg.depth_weight * (opacity_loss(density[:, :s], seg) + free_space_loss(density[:, s:], free_len))
    return loss, mse


def _depth_errors(rendered: dict, true_z: np.ndarray) -> dict[str, float]:
    """Median relative error of expected / median z-depth against the true z-depth, on pixels with a surface."""
    ok = np.isfinite(true_z) & (true_z > 0)
    if not ok.any():
        return {}
    rel = lambda z: float(np.median(np.abs(z[ok] - true_z[ok]) / true_z[ok]))  # noqa: E731
    return {"depth_rel_err": rel(rendered["depth"]), "median_depth_rel_err": rel(rendered["median_depth"]),
            "accumulation": float(np.median(rendered["accumulation"][ok]))}


def evaluate(run, scene_dir: Path, *, max_views: int | None = None, scale: float = 1.0) -> dict[str, Any]:
    """PSNR / SSIM / MSE (seed eqs. 17, 19, 20) of the run's renders at the frames of ``scene_dir``.

    ``scale`` < 1 renders the cameras at that fraction of their size (against area-averaged true
    images): the cheap periodic evaluation. Where the folder has true ``depth/`` maps (toy scenes)
    the median relative depth errors and accumulation are reported too. Only valid pixels count
    (:mod:`damagemap.valid`); a view with none is left out.
    """
    from damagemap.field.losses import mse, psnr, ssim
    from damagemap.field.inference import render_camera
    from damagemap.scene import load_scene, read_depth, read_image
    from damagemap.valid import frame_valid, without_invalid

    scene = load_scene(scene_dir)
    frames = scene.frames[:max_views] if max_views else scene.frames
    per = []
    for f in frames:
        cam = f.camera if scale == 1.0 else f.camera.scaled(scale)
        valid = frame_valid(f)
        valid = None if valid is None else _resize(valid, cam, nearest=True)
        if valid is not None and not valid.any():
            continue  # nothing of this view counts
        rendered = render_camera(run, cam)
        true = _resize(read_image(f.image_path).astype(np.float32) / 255.0, cam)
        pred = rendered["rgb"]
        item = {"image": f.name, "psnr": psnr(pred, true, valid), "ssim": ssim(pred, true, valid),
                "mse": mse(pred, true, valid)}
        depth_path = scene.depth_path(f)
        if depth_path is not None:
            true_z = read_depth(depth_path, (f.camera.height, f.camera.width))
            item.update(_depth_errors(rendered, without_invalid(_resize(true_z, cam, nearest=True), valid)))
        if valid is not None:
            item["valid_fraction"] = float(valid.mean())
        per.append(item)
    keys = [k for k in per[0] if k not in ("image", "valid_fraction")] if per else []
    return {"views": len(per), "scale": scale, **{k: float(np.mean([p[k] for p in per if k in p])) for k in keys},
            "per_image": per}


def _resize(img: np.ndarray, cam, *, nearest: bool = False) -> np.ndarray:
    """``img`` at ``cam``'s size: area average (integer factors) or nearest sample."""
    h, w = img.shape[:2]
    if (h, w) == (cam.height, cam.width):
        return img
    fy, fx = h // cam.height, w // cam.width
    if nearest or fy * cam.height != h or fx * cam.width != w:
        rows = ((np.arange(cam.height) + 0.5) * h / cam.height).astype(int)
        cols = ((np.arange(cam.width) + 0.5) * w / cam.width).astype(int)
        return img[rows][:, cols]
    return img.reshape(cam.height, fy, cam.width, fx, *img.shape[2:]).mean(axis=(1, 3))


def train(scene_dir: str | Path, out_dir: str | Path, *, preset: str = "auto", iters: int | None = None,
          device: str = "cpu", resume: bool = False, overrides: dict[str, Any] | None = None,
          progress=None, eval_views: int | None = None) -> dict[str, Any]:
    """Train a field on ``scene_dir`` into the run folder ``out_dir``; returns the metrics dict.

    ``progress(step, total, info)`` is called every few steps with ``info`` = rays_per_s, loss, psnr.
    """
    import torch

    from damagemap.atomic import write_json
    from damagemap.field.checkpoint import (CHECKPOINT, check_compatible, load_checkpoint, save_checkpoint,
                                            write_frame)
    from damagemap.field.model import FieldModel
    from damagemap.field.inference import Run, check_device
    from damagemap.scene import load_scene

    device = check_device(device)
    scene_dir, out_dir = Path(scene_dir), Path(out_dir)
    scene = load_scene(scene_dir)
    images, valid = _load_images(scene)
    _check_trainable(scene, images, valid)
    cfg, stats = resolve_config(scene, images, preset=preset, iters=iters, overrides=dict(overrides or {}),
                                valid=valid)
    payload = None
    if resume and (out_dir / CHECKPOINT).exists():
        payload = load_checkpoint(out_dir)
        check_compatible(payload["config"], cfg, out_dir / CHECKPOINT)
        if payload["num_images"] != len(images):
            raise InputError(f"checkpoint was trained on {payload['num_images']} images, the scene has {len(images)}",
                             out_dir / CHECKPOINT)
    elif (out_dir / CHECKPOINT).exists():
        raise InputError("run folder already holds a checkpoint: pass --resume to continue it, or another --out",
                         out_dir / CHECKPOINT)

    torch.manual_seed(cfg.seed)
    model = FieldModel(cfg, len(images)).to(device)
    optim = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr, eps=1e-15)
    step, elapsed_before = 0, 0.0
    if payload is not None:
        model.load_state_dict(payload["model"])
        optim.load_state_dict(payload["optim"])
        step, elapsed_before = payload["step"], payload["elapsed_s"]
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "config.json", cfg.to_dict())
    write_frame(out_dir, stats.frame)
    write_json(out_dir / "scene_stats.json", {"source": stats.source, "gsd_field": stats.gsd_field,
                                               "depth_range_field": list(stats.depth_range_field),
                                               "bounded": bool(stats.bounded), "exposure_varies": bool(stats.exposure_varies)})

    batcher = RayBatcher(scene.cameras, images, stats.frame, seed=cfg.seed + step, valid=valid)
    sparse_rays, sparse_info = _sparse_rays(scene, images, stats.frame, cfg, valid)
    model.train()
    test_dir = scene_dir / "test"
    has_test = (test_dir / "transforms.json").exists()
    t_start, rays_done, history, periodic = time.perf_counter(), 0, [], []
    loss_ema = psnr_ema = None
    ckpt = lambda: save_checkpoint(out_dir, cfg=cfg, step=step, elapsed_s=elapsed_before + time.perf_counter() - t_start,  # noqa: E731
                                   model=model, optim=optim, num_images=len(images))
    while step < cfg.iters:
        elapsed = elapsed_before + time.perf_counter() - t_start
        if cfg.max_time_s > 0 and elapsed >= cfg.max_time_s:
            break
        frac = max(step / cfg.iters, elapsed / cfg.max_time_s if cfg.max_time_s > 0 else 0.0)
        lr = cfg.lr * (cfg.lr_final / cfg.lr) ** min(1.0, frac)
        for g in optim.param_groups:
            g["lr"] = lr
        o, d, rgb, idx = (t.to(device) for t in batcher.sample(cfg.rays_per_batch))
        sparse = None if sparse_rays is None else tuple(t.to(device) for t in sparse_rays.sample(cfg.depth_rays))
        loss, mse = _step_loss(model, (o, d, rgb, idx), cfg, step, sparse)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        step += 1
        rays_done += cfg.rays_per_batch
        psnr_now = -10.0 * math.log10(max(float(mse.detach()), 1e-10))
        loss_value = float(loss.detach())
        loss_ema = loss_value if loss_ema is None else 0.9 * loss_ema + 0.1 * loss_value
        psnr_ema = psnr_now if psnr_ema is None else 0.9 * psnr_ema + 0.1 * psnr_now
        if step % 25 == 0 or step == cfg.iters:
            rate = rays_done / max(time.perf_counter() - t_start, 1e-9)
            history.append({"step": step, "elapsed_s": elapsed_before + time.perf_counter() - t_start,
                            "loss": loss_ema, "train_psnr": psnr_ema, "rays_per_s": rate})
            if progress is not None:
                progress(step, cfg.iters, {"rays_per_s": rate, "loss": loss_ema, "psnr": psnr_ema})
        if cfg.checkpoint_every > 0 and step % cfg.checkpoint_every == 0:
            ckpt()
        if cfg.eval_every > 0 and step % cfg.eval_every == 0 and has_test:
            t_eval = time.perf_counter()
            model.eval()
            quick = evaluate(Run(model, cfg, stats.frame, step, device), test_dir, max_views=1, scale=cfg.eval_scale)
            model.train()
            t_start += time.perf_counter() - t_eval  # evaluation time does not count as training time
            periodic.append({"step": step, "elapsed_s": elapsed_before + time.perf_counter() - t_start,
                             **{k: v for k, v in quick.items() if k != "per_image"}})
    train_time = time.perf_counter() - t_start
    ckpt()
    model.eval()
    metrics: dict[str, Any] = {"preset": cfg.preset, "step": step, "train_time_s": elapsed_before + train_time,
                               "rays_per_s": rays_done / max(train_time, 1e-9), "device": device,
                               "threads": torch.get_num_threads(), "history": history, "periodic_eval": periodic}
    if sparse_info:
        metrics["sparse_depth"] = sparse_info
    if has_test:
        t_eval = time.perf_counter()
        metrics["eval"] = evaluate(Run(model, cfg, stats.frame, step, device), test_dir, max_views=eval_views)
        metrics["eval"]["time_s"] = time.perf_counter() - t_eval
    write_json(out_dir / "metrics.json", metrics)
    return metrics
