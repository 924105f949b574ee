"""STRNet inference: any image -> (H, W) float32 crack probability in [0, 1], same size.

Input handling (:func:`as_rgb`): (H, W) grey, (H, W, 1), (H, W, 3) RGB, (H, W, 4) RGBA (alpha
dropped here; :func:`damagemap.segment.api.segment_folder` writes 0 where it is transparent);
uint8, uint16 (scaled by 1/65535) or float in 0..1; or a path read with
:func:`damagemap.scene.read_image`. Images smaller than the network's stride or not a multiple
of it are edge-padded and the output cropped back.

Tiling: images larger than ``tile`` are cut into the fewest windows of at most ``tile`` x ``tile``
that overlap by at least ``overlap`` px, their size evened out (:func:`_windows`: 1280x720 at tile
512 is 2 x 3 windows of 400 x 480, not of 512 x 512); each window's probabilities are weighted by a
separable ramp (1 in the middle, falling towards the window's inner edges) and the weighted mean is
taken, so memory is bounded by ``batch`` windows whatever the image size. The network's SE blocks
average over 160 px around each pixel (:mod:`damagemap.segment.model`), so the map hardly depends
on where the windows fall. TTA averages the probabilities of the 8 dihedral
transforms (4 rotations x optional horizontal flip), each mapped back.

Upscaled input (``upscale`` = s > 1): the image is resized by s (bicubic) and predicted at that
size (tiled as above), and the map is area-averaged back to (H, W). For images whose cracks are
only 1-4 px wide (CrackForest at 480x320) this places the borders better (strict F1 on
CrackForest: docs/benchmarks/segment.md). The net's probabilities at s differ from those at 1x,
so the decision threshold fitted for s on training images (weights meta ``upscale_bias``,
:func:`damagemap.segment.train.calibrate_upscale`) is applied as a logit shift after the
averaging: 0.5 stays the cut. Costs about s^2 the network time (x1.5: 3.3x the CPU per 480x320 image, resizing included).
An image whose enlarged copy would exceed ``BAND_PIXELS`` is enlarged and predicted in row bands
(``BAND_OVERLAP`` rows of overlap, linear ramps), so memory stays bounded whatever the photo's size.
"""

from __future__ import annotations

import numpy as np

from damagemap.errors import InputError

DIHEDRAL = [(k, f) for f in (False, True) for k in range(4)]  # (quarter turns, flip first)


def as_rgb(image, *, name: str = "image") -> np.ndarray:
    """(H, W, 3) float32 RGB in 0..1 from an array or a path (see the module docstring)."""
    from pathlib import Path

    if isinstance(image, (str, Path)):
        from damagemap.scene import read_image

        arr = read_image(image)
        name = str(image)
    else:
        arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or arr.size == 0:
        raise InputError(f"expected an (H, W), (H, W, 3) or (H, W, 4) image, got shape {arr.shape}", name)
    arr = arr[..., :3]
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / 255.0
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) / 65535.0
    if np.issubdtype(arr.dtype, np.floating):
        if not np.isfinite(arr).all():
            raise InputError("image has non-finite values", name)
        return np.clip(arr.astype(np.float32), 0.0, 1.0)
    if arr.dtype == bool:
        return arr.astype(np.float32)
    raise InputError(f"unsupported pixel type {arr.dtype}", name)


def _pad_to(x: np.ndarray, h: int, w: int) -> np.ndarray:
    if x.shape[0] == h and x.shape[1] == w:
        return x
    return np.pad(x, ((0, h - x.shape[0]), (0, w - x.shape[1]), (0, 0)), mode="edge")


def _ramp(n: int, overlap: int, lo_edge: bool, hi_edge: bool) -> np.ndarray:
    """1-D window weight: linear ramps of ``overlap`` px at inner edges, floor 1e-3."""
    w = np.ones(n, np.float32)
    r = np.linspace(1e-3, 1.0, overlap, dtype=np.float32) if overlap > 0 else None
    if r is not None and not lo_edge:
        w[:overlap] = r
    if r is not None and not hi_edge:
        w[-overlap:] = np.minimum(w[-overlap:], r[::-1])
    return w


def _starts(n: int, tile: int, step: int) -> list[int]:
    if n <= tile:
        return [0]
    s = list(range(0, n - tile, step)) + [n - tile]
    return sorted(set(s))


def _windows(n: int, most: int, overlap: int, multiple: int = 1) -> tuple[int, list[int]]:
    """(size, starts) of the fewest windows of at most ``most`` px that cover ``n`` px with
    ``overlap`` px shared between neighbours: their size is evened out (rounded up to
    ``multiple``), so that the last one does not overlap its neighbour by most of its width."""
    if n <= most:
        return n, [0]
    k = _ceil_div(n - overlap, most - overlap)
    size = min(most, _ceil_div(_ceil_div(n + (k - 1) * overlap, k), multiple) * multiple)
    return size, _starts(n, size, size - overlap)


def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def _forward(model, windows: list[np.ndarray], *, tta: bool, device: str) -> list[np.ndarray]:
    """Probabilities (h, w) for equally sized (h, w, 3) windows, h, w multiples of the stride."""
    import torch

    # (B, H, W, 3) memory viewed as (B, 3, H, W) is channels-last already (faster convs on CPU,
    # oneDNN), so no copy is made here; one window needs no stacking either
    nhwc = windows[0][None] if len(windows) == 1 else np.stack(windows)
    x = torch.from_numpy(np.ascontiguousarray(nhwc)).permute(0, 3, 1, 2).to(device)
    x = x.contiguous(memory_format=torch.channels_last)  # a no-op on CPU
    bias = float(getattr(model, "logit_bias", 0.0))  # calibrated decision threshold, as a logit
    with torch.inference_mode():
        if not tta:
            p = torch.sigmoid_(model(x).sub_(bias))
        else:
            p = torch.zeros_like(x[:, :1])
            for k, f in DIHEDRAL:
                xt = torch.flip(x, dims=(3,)) if f else x
                yt = torch.sigmoid(model(torch.rot90(xt, k, dims=(2, 3))) - bias)
                yt = torch.rot90(yt, -k, dims=(2, 3))
                p += torch.flip(yt, dims=(3,)) if f else yt
            p /= len(DIHEDRAL)
    return [a[0] for a in p.float().cpu().numpy()]


def predict_strnet(model, rgb: np.ndarray, *, tile: int = 512, overlap: int = 64, batch: int = 4,
                   tta: bool = False, device: str = "cpu", upscale: float = 1.0) -> np.ndarray:
    """(H, W) float32 probability for an (H, W, 3) float RGB image (tiled when larger than ``tile``;
    predicted at ``upscale`` x the size and averaged back when ``upscale`` != 1)."""
    from damagemap.segment.model import STRIDE

    if upscale != 1.0:
        return _predict_upscaled(model, rgb, upscale, tile=tile, overlap=overlap, batch=batch, tta=tta,
                                 device=device)

    if tile % STRIDE or tile < 2 * STRIDE or not 0 <= overlap < tile // 2:
        raise ValueError(f"tile must be a multiple of {STRIDE} (>= {2 * STRIDE}) and 0 <= overlap < tile/2")
    H, W = rgb.shape[:2]
    up = lambda n: max(STRIDE * 2, _ceil_div(n, STRIDE) * STRIDE)  # noqa: E731
    if H <= tile and W <= tile:
        return _forward(model, [_pad_to(rgb, up(H), up(W))], tta=tta, device=device)[0][:H, :W]
    img = _pad_to(rgb, up(H), up(W))  # a thin image gets thin tiles
    Hp, Wp = img.shape[:2]
    (th, ys), (tw, xs) = _windows(Hp, tile, overlap, STRIDE), _windows(Wp, tile, overlap, STRIDE)
    acc = np.zeros((Hp, Wp), np.float32)
    wsum = np.zeros((Hp, Wp), np.float32)
    jobs = [(y, x) for y in ys for x in xs]
    for i in range(0, len(jobs), batch):
        chunk = jobs[i:i + batch]
        probs = _forward(model, [img[y:y + th, x:x + tw] for y, x in chunk], tta=tta, device=device)
        for (y, x), p in zip(chunk, probs):
            wy = _ramp(th, min(overlap, th // 2), y == 0, y + th >= Hp)
            wx = _ramp(tw, min(overlap, tw // 2), x == 0, x + tw >= Wp)
            wgt = wy[:, None] * wx[None, :]
            acc[y:y + th, x:x + tw] += p * wgt
            wsum[y:y + th, x:x + tw] += wgt
    return (acc / np.maximum(wsum, 1e-6))[:H, :W]


def upscale_bias(model, upscale: float) -> float:
    """The logit shift fitted for ``upscale`` (``model.upscale_bias`` from the weights meta; 0 if none)."""
    table = getattr(model, "upscale_bias", None) or {}
    return float(table.get(f"{float(upscale):g}", 0.0))


#: an upscaled pass resizes at most this many pixels (at the enlarged size) at once: taller images
#: go in row bands overlapping by ``BAND_OVERLAP`` image rows, blended with linear ramps as tiles are
BAND_PIXELS = 1 << 24
BAND_OVERLAP = 64


def _resized_pass(model, rgb: np.ndarray, upscale: float, **kw) -> np.ndarray:
    """The network's map of ``rgb`` resized by ``upscale`` (bicubic), area-averaged back to its size."""
    import cv2

    H, W = rgb.shape[:2]
    size = (max(1, round(W * upscale)), max(1, round(H * upscale)))
    big = np.clip(cv2.resize(rgb, size, interpolation=cv2.INTER_CUBIC), 0.0, 1.0)
    return cv2.resize(predict_strnet(model, big, **kw), (W, H), interpolation=cv2.INTER_AREA)


def _predict_upscaled(model, rgb: np.ndarray, upscale: float, *, bias: float | None = None, **kw) -> np.ndarray:
    if not 0.25 <= upscale <= 4.0:
        raise ValueError(f"upscale must be within 0.25..4, got {upscale}")
    H, W = rgb.shape[:2]
    rows = max(4 * BAND_OVERLAP, int(BAND_PIXELS / (W * upscale * upscale)))
    if H <= rows:
        prob = _resized_pass(model, rgb, upscale, **kw)
    else:  # the enlarged copy of a large photo would not fit the tiles' bound: one band at a time
        rows, starts = _windows(H, rows, BAND_OVERLAP)
        acc, wsum = np.zeros((H, W), np.float32), np.zeros((H, 1), np.float32)
        for y in starts:
            w = _ramp(rows, BAND_OVERLAP, y == 0, y + rows >= H)[:, None]
            acc[y:y + rows] += _resized_pass(model, rgb[y:y + rows], upscale, **kw) * w
            wsum[y:y + rows] += w
        prob = acc / np.maximum(wsum, 1e-6)
    b = upscale_bias(model, upscale) if bias is None else bias
    if b:
        p = np.clip(prob, 1e-7, 1 - 1e-7)
        prob = 1.0 / (1.0 + np.exp(b - np.log(p / (1 - p))))
    return prob.astype(np.float32)


def fuse_batchnorm(model):
    """Fold every eval-mode BatchNorm that follows a conv (our ``_conv_bn`` pairs) into the conv.

    Returns the model (modified in place: call it on a model loaded for inference only).
    """
    import torch
    from torch import nn

    for module in model.modules():
        if isinstance(module, nn.Sequential) and len(module) == 2 and isinstance(module[0], nn.Conv2d) \
                and isinstance(module[1], nn.BatchNorm2d):
            conv, bn = module[0], module[1]
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            with torch.no_grad():
                conv.weight.mul_(scale.view(-1, 1, 1, 1))
                bias = bn.bias - bn.running_mean * scale
                if conv.bias is not None:
                    bias = bias + conv.bias * scale
                conv.bias = nn.Parameter(bias)
            module[1] = nn.Identity()
    return model
