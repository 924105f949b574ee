"""Which pixels of a photo count: validity masks and the alpha channel.

A pixel is *valid* when it shows the scene: not a person walking past, the sky, the inspector's
hand, or the black border an undistortion leaves. Two sources, combined by AND:

- the frame's ``mask_path`` in transforms.json (nerfstudio's key and meaning, relative to the
  json's folder): a grey image of the photo's size (one channel, or R = G = B), 0 = ignore the
  pixel, anything else = valid. It is not a crack mask (those live in ``masks/<stem>.png``, see :mod:`damagemap.scene`).
- the photo's own alpha channel (RGBA, LA, or a palette with transparency): alpha < 128 = ignore.

:func:`read_valid` gives (H, W) bool, or None when every pixel counts (no mask, no alpha or alpha
opaque everywhere), so scenes without masks cost nothing downstream. Who reads it:

- the field's ray batcher samples valid pixels only, held-out PSNR / SSIM / MSE are computed
  over them (:mod:`damagemap.field.trainer`), and so are ``auto``'s scene statistics (exposure,
  whether every pixel sees a surface: :func:`damagemap.field.frame.analyse_scene`);
- the sparse depth prior detects SIFT features on valid pixels only (:mod:`damagemap.sfm.sparse_depth`);
- fusion sets the depth of invalid pixels to NaN (:func:`without_invalid`): they make no point
  and cast no vote (:mod:`damagemap.fusion.views`, :mod:`damagemap.fusion.stream`);
- ``damagemap segment`` writes probability 0 there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from damagemap.errors import InputError

ALPHA_CUT = 128  # alpha below this (of 255) is transparent: the pixel does not count
_ONE_CHANNEL = ("1", "L", "I", "I;16", "I;16B", "I;16L", "F")
_WITH_ALPHA = ("RGBA", "LA", "PA", "RGBa", "La")


def read_mask_file(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool of a validity mask file (nonzero = valid); ``shape`` is its image's (H, W).
    One channel (a palette is read as its grey levels), or colour with R = G = B (masks saved by
    tools that write RGB); an alpha channel of the mask itself is ignored."""
    from damagemap.scene import open_image

    path = Path(path)
    img = open_image(path)
    if img.mode == "P":
        img = img.convert("L")
    if img.mode in _ONE_CHANNEL:
        arr = np.asarray(img)
    else:
        rgb = np.asarray(img.convert("RGB"))
        if not (np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2])):
            raise InputError(f"a validity mask must be grey (one channel, or R = G = B), this one is {img.mode} "
                             "in colour", path)
        arr = rgb[..., 0]
    if arr.shape != tuple(shape):
        raise InputError(f"validity mask is {arr.shape[1]}x{arr.shape[0]}, its image is {shape[1]}x{shape[0]}", path)
    return np.asarray(arr != 0)


def read_alpha(path: str | Path) -> np.ndarray | None:
    """(H, W) uint8 alpha of an image file, or None when it has no alpha channel (a header read)."""
    from damagemap.scene import image_mode, open_image

    path = Path(path)
    mode, transparency = image_mode(path)
    if mode not in _WITH_ALPHA and not (mode == "P" and transparency):
        return None
    img = open_image(path)
    return np.asarray((img if mode in _WITH_ALPHA else img.convert("RGBA")).getchannel("A"))


def read_valid(image_path: str | Path, valid_path: str | Path | None, shape: tuple[int, int]) -> np.ndarray | None:
    """(H, W) bool of the pixels that count, or None when all of them do (see the module docstring)."""
    valid = None if valid_path is None else read_mask_file(valid_path, shape)
    alpha = read_alpha(image_path)
    if alpha is not None:
        opaque = alpha >= ALPHA_CUT
        valid = opaque if valid is None else valid & opaque
    return None if valid is None or valid.all() else valid


def frame_valid(frame) -> np.ndarray | None:
    """:func:`read_valid` of a :class:`damagemap.scene.Frame` at its camera's size."""
    shape = (frame.camera.height, frame.camera.width)
    return read_valid(frame.image_path, frame.valid_path, shape)


def masked_frames(frames) -> int:
    """How many of ``frames`` have pixels that do not count (for summary.json)."""
    return sum(frame_valid(f) is not None for f in frames)


def without_invalid(depth: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """``depth`` with NaN (no surface) at the invalid pixels; the same array when all are valid."""
    if valid is None:
        return depth
    out = np.array(depth, dtype=np.float32, copy=True)
    out[~valid] = np.nan
    return out
