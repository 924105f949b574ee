"""Automatic input scale (``upscale="auto"``): wide cracks are predicted at a scale the network knows.

The shipped network saw cracks ~1-15 px wide in training. A crack much wider than that (a close
photo: 20-30 px) is only partly found: enlarged texture turns into false cracks and the net
traces the two dark borders of the crack instead of the crack (docs/benchmarks/segment.md,
"Eighth session"). Shrinking the image first brings such cracks back into range.

``predict_auto(model, rgb, **kw)`` -> ``((H, W) float32 probability, chosen scale)``:

1. probe: predict at ``PROBE`` x the image size (cheap: ``PROBE``^2 of the network time), map back
   to (H, W) and measure the mean crack width ``w`` of ``prob >= 0.5`` in image pixels
   (:func:`crack_width_px`: crack area / skeleton length);
2. ``w <= THIN_PX``, or too little crack to tell (skeleton < ``MIN_SKELETON_PX``): predict at x1, the
   ordinary path (the image's cracks are within the trained range);
3. otherwise ``s = 0.5`` for ``w <= WIDE_PX`` and ``0.35`` above, and the image is also predicted
   at x1; the two maps are fused per crack (:func:`fuse_scales`): a crack the shrunk pass finds
   wide keeps the shrunk map; one it finds thin (``<= FUSE_WIDE_PX``, area / length, so within
   the network's range at x1) takes the x1 map within ``FUSE_REACH_PX`` of it. Everywhere else the
   shrunk map stands, so x1's false cracks in enlarged texture stay out. That result is returned.

``fine=True`` (``upscale="fine"``): also enlarge thin cracks. The net's strokes are at least
~2-2.5 px wide at x1, so cracks thinner than ~3 px come out too wide: on the toy pier's views,
cracks 1.5-2.5 px wide held 1.1-2.2x their true probability mass, those over 3 px 0.9-1.0x
(docs/benchmarks/segment.md, "Sixteenth session"). With ``fine`` every crack of the x1 map
(``>= 0.5``, one connected component) that is at most ``FINE_PX`` wide (area / length) takes the
map predicted at ``FINE_SCALE`` (x2, its own cut ``upscale_bias["2"]``, fitted for width) over
the x2 map's own crack pixels that touch it, and within ``FUSE_REACH_PX`` of either. x2 cracks
touching no thin x1 crack stay out, so x2's false cracks in enlarged texture do too. The x2 pass
runs only on images that hold such a crack: ~4x the network time on those images (x1 + x2: 5x).

The probe's widths are biased (it sees the image at a quarter of its size), so the cuts are in
the probe's own units. They were chosen on the CrackForest validation stems enlarged x1-x10 and
the close toy views (``benchmarks/fit_auto_scale.py``), then checked on the test stems
(``benchmarks/bench_segment_scale.py --upscale 1,auto``). The rule is fitted for the shipped
default file; it applies to files trained with wide windows (``segment-train --wide-fraction`` >
0, weights meta ``config``, ``model.trained_wide``). Other files (``crackforest``, which never saw
a crack wider than ~6 px, and older ones) are always predicted at x1.

Before the fusion (session 9; ``fuse=False`` still gives it) one scale was used for the whole
image, so a photo with hairlines beside a wide crack lost the hairlines: on CrackForest composites
(a x1 image beside a x8-enlarged one) the hairline half's 2-px F1 fell from 0.896 at x1 to 0.780.
The fusion costs a x1 pass on the images that are shrunk (those with wide cracks) and none on the
others (docs/benchmarks/segment.md, "Ninth session").
"""

from __future__ import annotations

import numpy as np

PROBE = 0.25          # probe scale
THIN_PX = 10.0        # probe width (image px) up to which the image is predicted at x1
WIDE_PX = 16.0        # probe width up to which x0.5 is used; x0.35 above
MIN_SKELETON_PX = 20  # less crack skeleton than this (image px) says nothing about the width
FUSE_WIDE_PX = 10.0   # a crack of the shrunk map wider than this (px, area / length) keeps that map
FUSE_REACH_PX = 3     # a shrunk-pass crack's choice of map holds this far (px) around it
FINE_PX = 4.0         # fine: an x1 crack at most this wide (px, area / length) takes the x2 map
FINE_SCALE = 2.0      # fine: the enlarged pass's scale


def crack_width_px(mask: np.ndarray, *, min_skeleton: int = MIN_SKELETON_PX) -> float:
    """Mean width (px) of the cracks of a (H, W) bool mask: area / skeleton length
    (:func:`skeleton_length`); 0.0 when the skeleton is shorter than ``min_skeleton`` px (no crack,
    or specks)."""
    from skimage.morphology import skeletonize

    mask = np.asarray(mask, bool)
    if mask.sum() < min_skeleton:
        return 0.0
    # skimage's (Zhang) thinning erases long stretches of a regular digital band within ~1 deg of
    # 45 deg, but not of 135 deg: a 4 px bar at 44.5 deg read 5.46 px, a 7 px one 10.0 (session 10).
    # The longer of the mask's and its 90-deg-turned copy's skeleton is within 15 % at every angle;
    # on the CrackForest maps it moved no width by more than 1.4 % and flipped no decision.
    length = max(skeleton_length(skeletonize(mask)), skeleton_length(skeletonize(np.rot90(mask))))
    return float(mask.sum()) / length if length >= min_skeleton else 0.0


def skeleton_length(skeleton: np.ndarray) -> float:
    """Length (px) of a one-pixel-wide (H, W) bool skeleton: Kulpa's 0.948 x (4-neighbour links +
    sqrt(2) x diagonal links not already bridged by two 4-neighbour links), within ~6 % of the true
    length at any angle. A pixel count would make diagonal cracks sqrt(2) times shorter, so wider."""
    s = np.asarray(skeleton, bool)
    axial = np.count_nonzero(s[:, :-1] & s[:, 1:]) + np.count_nonzero(s[:-1] & s[1:])
    a, b, c, d = s[:-1, :-1], s[:-1, 1:], s[1:, :-1], s[1:, 1:]  # the 2x2 block's corners
    diagonal = np.count_nonzero(a & d & ~b & ~c) + np.count_nonzero(b & c & ~a & ~d)
    return 0.948 * float(axial + np.sqrt(2.0) * diagonal)


def choose_scale(probe_width_px: float) -> float:
    """The input scale for an image whose probe measured cracks ``probe_width_px`` wide."""
    if probe_width_px <= THIN_PX:
        return 1.0
    return 0.5 if probe_width_px <= WIDE_PX else 0.35


AUTO_MODES = ("auto", "fine")


def parse_upscale(value) -> float | str:
    """``"auto"``, ``"fine"`` or a float scale within 0.25..4 from a CLI/API value; InputError otherwise."""
    from damagemap.errors import InputError

    if isinstance(value, str) and value.strip().lower() in AUTO_MODES:
        return value.strip().lower()
    try:
        s = float(value)
    except (TypeError, ValueError):
        raise InputError(f"upscale must be 'auto', 'fine' or a number within 0.25..4, got {value!r}") from None
    if not 0.25 <= s <= 4.0:
        raise InputError(f"upscale must be 'auto', 'fine' or a number within 0.25..4, got {value!r}")
    return s


def fuse_scales(full: np.ndarray, shrunk: np.ndarray) -> np.ndarray:
    """Fuse the x1 probability map ``full`` with the shrunk pass's ``shrunk`` (both (H, W) at the
    image's size) per crack, as the module docstring says; returns a new float32 (H, W) map."""
    import cv2

    thin = thin_cracks(shrunk, max_width_px=FUSE_WIDE_PX)
    wide = (shrunk >= 0.5) & ~thin
    wide = cv2.dilate(wide.astype(np.uint8), _reach_disk()) > 0
    thin = (cv2.dilate(thin.astype(np.uint8), _reach_disk()) > 0) & ~wide
    out = shrunk.astype(np.float32, copy=True)
    out[thin] = full[thin]
    return out


def _reach_disk() -> np.ndarray:
    """The structuring element of ``FUSE_REACH_PX``: how far a crack's choice of map holds."""
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * FUSE_REACH_PX + 1,) * 2)


def thin_cracks(prob: np.ndarray, *, max_width_px: float = FINE_PX) -> np.ndarray:
    """(H, W) bool: the cracks (``>= 0.5``, 8-connected components) of the map ``prob`` that are
    at most ``max_width_px`` wide (area / skeleton length; a component too short to measure counts
    as thin)."""
    import cv2

    cracks = (prob >= 0.5).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cracks, connectivity=8)
    thin = np.zeros(prob.shape, bool)
    for c in range(1, n):
        x, y, w, h = stats[c, :4]
        comp = labels[y:y + h, x:x + w] == c
        if crack_width_px(comp, min_skeleton=1) <= max_width_px:
            thin[y:y + h, x:x + w] |= comp
    return thin


def fuse_fine(full: np.ndarray, fine: np.ndarray, thin: np.ndarray) -> np.ndarray:
    """``full`` (x1) with ``fine`` (the enlarged pass, at the image's size) over each thin x1 crack:
    the x2 map's crack pixels (``>= 0.5``) connected to a ``thin`` pixel, and everything within
    ``FUSE_REACH_PX`` of those or of ``thin``. A new float32 (H, W) map."""
    import cv2

    big = (fine >= 0.5).astype(np.uint8)
    n, labels = cv2.connectedComponents(big, connectivity=8)
    touched = np.unique(labels[thin & (big > 0)])
    keep = np.isin(labels, touched[touched > 0]) | thin
    region = cv2.dilate(keep.astype(np.uint8), _reach_disk()) > 0
    out = full.astype(np.float32, copy=True)
    out[region] = fine[region]
    return out


def _refine_thin(model, rgb: np.ndarray, full: np.ndarray, kw: dict) -> tuple[np.ndarray, bool]:
    """``fine``: the x1 map with its thin cracks taken from the x2 pass (run only when there are any)."""
    from damagemap.segment.infer import predict_strnet

    thin = thin_cracks(full)
    if not thin.any():
        return full, False
    return fuse_fine(full, predict_strnet(model, rgb, upscale=FINE_SCALE, **kw), thin), True


def predict_auto(model, rgb: np.ndarray, *, fuse: bool = True, fine: bool = False, **kw) -> tuple[np.ndarray, float]:
    """(probability (H, W) float32, chosen scale) for an (H, W, 3) float RGB image; ``kw`` as
    :func:`damagemap.segment.infer.predict_strnet` (tile, overlap, batch, tta, device).
    ``fuse=False``: the shrunk map alone for the whole image (the eighth session's rule).
    ``fine``: thin cracks from the x2 pass (module docstring); the chosen scale is then
    ``FINE_SCALE`` for an image that got it (and not shrunk)."""
    from damagemap.segment.infer import predict_strnet

    if not getattr(model, "trained_wide", False):
        return predict_strnet(model, rgb, **kw), 1.0
    probe = predict_strnet(model, rgb, upscale=PROBE, **{**kw, "tta": False})
    s = choose_scale(crack_width_px(probe >= 0.5))
    prob = predict_strnet(model, rgb, upscale=s, **kw)
    if s == 1 and fine:
        prob, enlarged = _refine_thin(model, rgb, prob, kw)
        return prob, FINE_SCALE if enlarged else 1.0
    if s < 1 and fuse:
        full = predict_strnet(model, rgb, **kw)
        if fine:
            full = _refine_thin(model, rgb, full, kw)[0]
        prob = fuse_scales(full, prob)
    return prob, s
