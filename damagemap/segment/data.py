"""Training data for STRNet: labelled pairs, crack-free backgrounds, the synthesis trick, augmentation.

Arrays: images (H, W, 3) uint8 RGB; labels (H, W) bool (True = crack). A *pair folder* holds
``images/<stem>.<ext>`` and ``masks/<stem>.png`` (8-bit, > 127 = crack; CrackForest's layout and
a toy scene's). A *texture source* is any pair folder (or scene folder): its images, with the
pixels its masks mark (dilated) inpainted away, become crack-free backgrounds.

Synthesis trick: a crack crop (image window + label from a labelled pair) is turned into a
darkening map ``r = clip(crop / local background, 0, 1)`` (local background = median filter of
the crop), warped (flip, rotation, scale), and multiplied onto a background where its dilated,
feathered label lies: ``out = bg * (1 - a (1 - r**k))`` with a random contrast ``k``; the label
is the warped crack label. So the model sees real crack shapes on concrete it was never shown
cracks on, and learns texture (pores, stains) as background.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from damagemap.errors import InputError

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def parse_stems(spec: str | None) -> set[str] | None:
    """'001-080,090' -> that set of zero-padded stems; None -> None (all)."""
    if not spec:
        return None
    out: set[str] = set()
    for part in spec.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+))?\s*", part)
        if not m:
            raise InputError(f"bad stem range {part!r}; expected e.g. 001-080")
        a, b = m.group(1), m.group(2) or m.group(1)
        out.update(str(i).zfill(len(a)) for i in range(int(a), int(b) + 1))
    return out


def list_pairs(folder: str | Path, *, stems: set[str] | None = None) -> list[tuple[Path, Path]]:
    """(image, mask) paths of a pair folder, sorted by stem; raises when there are none."""
    folder = Path(folder)
    img_dir, mask_dir = folder / "images", folder / "masks"
    if not img_dir.is_dir() or not mask_dir.is_dir():
        raise InputError("expected images/ and masks/ sub-folders", folder)
    pairs = []
    for p in sorted(img_dir.iterdir()):
        if p.suffix.lower() in IMAGE_EXTS and (stems is None or p.stem in stems):
            m = mask_dir / f"{p.stem}.png"
            if m.exists():
                pairs.append((p, m))
    if not pairs:
        raise InputError("no image with a matching masks/<stem>.png", folder)
    return pairs


def load_pairs(folder: str | Path, *, stems: set[str] | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(RGB image, bool label) of each pair (:func:`list_pairs`); a 0/1 label is read as one
    (:func:`damagemap.crack_masks.label_pixels`), and labels that look inverted warn."""
    from damagemap.crack_masks import label_pixels, mask_stats, warn_of_masks
    from damagemap.scene import read_image, read_probability_png

    pairs = [(read_image(i), label_pixels(read_probability_png(m))) for i, m in list_pairs(folder, stems=stems)]
    warn_of_masks([mask_stats(lab) for _, lab in pairs], Path(folder) / "masks", labels=True)
    return pairs


def inpaint_cracks(image: np.ndarray, label: np.ndarray, *, grow_px: int = 4) -> np.ndarray:
    """The image with the (dilated) labelled pixels filled from their surroundings (cv2 Telea)."""
    import cv2

    mask = cv2.dilate(label.astype(np.uint8), np.ones((2 * grow_px + 1,) * 2, np.uint8))
    if not mask.any():
        return image.copy()
    return cv2.inpaint(np.ascontiguousarray(image), mask, 5, cv2.INPAINT_TELEA)


def crack_crops(pairs, *, size: int, per_image: int, rng: np.random.Generator, min_frac: float = 0.01):
    """Up to ``per_image`` windows (size x size) per labelled pair holding >= ``min_frac`` crack."""
    crops = []
    for img, lab in pairs:
        h, w = lab.shape
        ys, xs = np.nonzero(lab)
        if h < size or w < size or len(ys) == 0:
            continue
        found = 0
        for _ in range(per_image * 4):
            k = rng.integers(len(ys))
            y0 = int(np.clip(ys[k] - rng.integers(size), 0, h - size))
            x0 = int(np.clip(xs[k] - rng.integers(size), 0, w - size))
            cl = lab[y0:y0 + size, x0:x0 + size]
            if cl.mean() >= min_frac:
                crops.append((img[y0:y0 + size, x0:x0 + size], cl))
                found += 1
                if found == per_image:
                    break
    return crops


def darkening(crop: np.ndarray) -> np.ndarray:
    """(h, w) float32 ratio of the crop's grey level to its local background (median 21), <= 1."""
    import cv2

    g = cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY)
    bg = cv2.medianBlur(g, 21).astype(np.float32)
    return np.clip(g.astype(np.float32) / np.maximum(bg, 1.0), 0.0, 1.0)


def _warp(arrs: list[np.ndarray], rng: np.random.Generator, *, out: int, scale: tuple[float, float]):
    """Same random rotation (any angle), flip and scale for all arrays, cropped to out x out."""
    import cv2

    h, w = arrs[0].shape[:2]
    ang, s = rng.uniform(0, 360), rng.uniform(*scale)
    m = cv2.getRotationMatrix2D((w / 2, h / 2), ang, s)
    m[:, 2] += (out / 2 - w / 2, out / 2 - h / 2)
    flip = rng.random() < 0.5
    res = []
    for a in arrs:
        a = a[:, ::-1] if flip else a
        res.append(cv2.warpAffine(np.ascontiguousarray(a), m, (out, out), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0))
    return res


def paste_crack(bg: np.ndarray, crop: np.ndarray, lab: np.ndarray, rng: np.random.Generator,
                *, scale: tuple[float, float] = (0.5, 1.3)) -> tuple[np.ndarray, np.ndarray]:
    """Paste one crack crop onto a (S, S, 3) uint8 background: (image, label bool) of size S."""
    import cv2

    size = bg.shape[0]
    dark = 1.0 - darkening(crop)
    feather = cv2.GaussianBlur(cv2.dilate(lab.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(np.float32),
                               (5, 5), 1.0)
    dark_w, lab_w, feat_w = _warp([dark * feather, lab.astype(np.float32), feather], rng, out=size, scale=scale)
    k = rng.uniform(0.8, 2.0)
    gain = 1.0 - np.clip(dark_w * k, 0.0, 0.92)
    out = np.clip(bg.astype(np.float32) * gain[..., None], 0, 255).astype(np.uint8)
    return out, lab_w > 0.5


def photometric(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, gamma, colour cast or grey, blur, noise, JPEG-free: (S, S, 3) uint8."""
    import cv2

    x = img.astype(np.float32) / 255.0
    if rng.random() < 0.25:
        x = np.repeat(x.mean(axis=2, keepdims=True), 3, axis=2)
    x = x * rng.uniform(0.94, 1.06, size=3).astype(np.float32)
    x = (x - x.mean()) * rng.uniform(0.6, 1.5) + x.mean() * rng.uniform(0.7, 1.3)
    x = np.clip(x, 0, 1) ** rng.uniform(0.7, 1.4)
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.2))
    if rng.random() < 0.4:
        x = x + rng.normal(0, rng.uniform(0.005, 0.04), size=x.shape).astype(np.float32)
    return (np.clip(x, 0, 1) * 255).astype(np.uint8)


def geometric(img: np.ndarray, lab: np.ndarray, rng: np.random.Generator):
    """Random 90-degree rotation and flips (same for image and label)."""
    k = int(rng.integers(4))
    img, lab = np.rot90(img, k), np.rot90(lab, k)
    if rng.random() < 0.5:
        img, lab = img[:, ::-1], lab[:, ::-1]
    return np.ascontiguousarray(img), np.ascontiguousarray(lab)


def random_window(img: np.ndarray, lab: np.ndarray | None, rng: np.random.Generator, *, size: int,
                  scale: tuple[float, float] = (0.6, 1.4), crack_bias: float = 0.7):
    """A size x size window after a random rescale; with ``crack_bias`` it is centred near a crack."""
    import cv2

    s = rng.uniform(*scale)
    h, w = img.shape[:2]
    s = max(s, (size + 1) / min(h, w))
    nh, nw = int(round(h * s)), int(round(w * s))
    img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    if lab is not None:
        lab = cv2.resize(lab.astype(np.float32), (nw, nh), interpolation=cv2.INTER_LINEAR) > 0.4
    if lab is not None and lab.any() and rng.random() < crack_bias:
        ys, xs = np.nonzero(lab)
        k = rng.integers(len(ys))
        y0, x0 = ys[k] - rng.integers(size), xs[k] - rng.integers(size)
    else:
        y0, x0 = rng.integers(nh - size + 1), rng.integers(nw - size + 1)
    y0, x0 = int(np.clip(y0, 0, nh - size)), int(np.clip(x0, 0, nw - size))
    win = img[y0:y0 + size, x0:x0 + size]
    return win, (lab[y0:y0 + size, x0:x0 + size] if lab is not None else np.zeros((size, size), bool))


def edge_points(image: np.ndarray, label: np.ndarray, *, grow_px: int = 6, min_len: int = 40) -> np.ndarray:
    """(N, 2) int (y, x) of long grey-level edges (Canny after a sigma-2 blur, connected pieces of
    >= ``min_len`` px) at least ``grow_px`` from any crack: structure edges, box corners, the
    ground contact line, not texture specks; centres of hard-negative windows."""
    import cv2

    g = cv2.GaussianBlur(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY), (0, 0), 2.0)
    edges = (cv2.Canny(g, 20, 50) > 0).astype(np.uint8)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(edges, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_len
    near = cv2.dilate(label.astype(np.uint8), np.ones((2 * grow_px + 1,) * 2, np.uint8)) > 0
    return np.argwhere(keep[comp] & ~near).astype(np.int32)


def centred_window(img: np.ndarray, lab: np.ndarray, centre, rng: np.random.Generator, *, size: int):
    """A size x size window of ``img``/``lab`` (no rescale) holding ``centre`` (y, x) at a random place."""
    h, w = lab.shape
    y0 = int(np.clip(centre[0] - rng.integers(size), 0, h - size))
    x0 = int(np.clip(centre[1] - rng.integers(size), 0, w - size))
    return img[y0:y0 + size, x0:x0 + size], lab[y0:y0 + size, x0:x0 + size]


@dataclass
class Sampler:
    """Draws training samples: real labelled windows, synthesised ones (the trick above) and
    toy-scene windows with their true masks (``toy``: [(image, label, edge_points)]), a share
    ``toy_edge`` of them centred on a structure edge (hard negatives: edges are not cracks)."""

    pairs: list                 # [(image uint8, label bool)] labelled training images
    backgrounds: list           # [image uint8] crack-free backgrounds
    crops: list                 # [(crop uint8, label bool)] crack crops for pasting
    size: int = 160             # output window, px
    synth_fraction: float = 0.5  # share of synthesised samples
    seed: int = 0
    toy: list = field(default_factory=list)  # [(image uint8, label bool, (N, 2) edge points)]
    toy_fraction: float = 0.0   # share of toy-scene windows (taken before the other two kinds)
    toy_edge: float = 0.4       # share of toy windows centred on an edge, not on a crack
    pair_scale: tuple = (0.6, 1.4)  # rescale range of the real labelled windows ((1, 1): the labels'
                                    # own pixel grid, so hand-drawn borders are learnt where they were drawn)
    wide_fraction: float = 0.0  # share of the real and synthesised windows zoomed by ``wide_scale``
    wide_scale: tuple = (1.5, 5.0)  # log-uniform zoom of those: CrackForest's ~3 px cracks become 4.5-15 px
                                    # wide, as in close-up photos (other datasets, close views of a wall)
    wide_toy: bool = False      # zoom a ``wide_fraction`` of the toy windows too (their thin cracks widen)

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)

    def _toy_sample(self, rng):
        img, lab, edges = self.toy[rng.integers(len(self.toy))]
        h, w = lab.shape
        if h < self.size or w < self.size:
            img, lab = random_window(img, lab, rng, size=self.size, scale=(1.0, 1.0))
            return img, lab
        r = rng.random()
        if r < self.toy_edge and len(edges):
            return centred_window(img, lab, edges[rng.integers(len(edges))], rng, size=self.size)
        if r < 0.85 and lab.any():
            ys, xs = np.nonzero(lab)
            k = rng.integers(len(ys))
            return centred_window(img, lab, (ys[k], xs[k]), rng, size=self.size)
        return centred_window(img, lab, (rng.integers(h), rng.integers(w)), rng, size=self.size)

    def _zoom(self, rng) -> float | None:
        """A wide-crack zoom (log-uniform in ``wide_scale``) for a ``wide_fraction`` of windows, else None.
        No random number is drawn when ``wide_fraction`` is 0, so older runs' samples are unchanged."""
        if self.wide_fraction <= 0 or rng.random() >= self.wide_fraction:
            return None
        lo, hi = self.wide_scale
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        rng = self.rng
        if self.toy and rng.random() < self.toy_fraction:
            z = self._zoom(rng) if self.wide_toy else None
            if z is None:
                img, lab = self._toy_sample(rng)
            else:
                img, lab, _ = self.toy[rng.integers(len(self.toy))]
                img, lab = random_window(img, lab, rng, size=self.size, scale=(z, z), crack_bias=0.85)
        elif not self.backgrounds or not self.crops or rng.random() >= self.synth_fraction:
            img, lab = self.pairs[rng.integers(len(self.pairs))]
            z = self._zoom(rng)
            img, lab = random_window(img, lab, rng, size=self.size,
                                     scale=tuple(self.pair_scale) if z is None else (z, z))
        else:
            bg = self.backgrounds[rng.integers(len(self.backgrounds))]
            img, _ = random_window(bg, None, rng, size=self.size, scale=(0.7, 1.5))
            lab = np.zeros((self.size, self.size), bool)
            z = self._zoom(rng)
            for _ in range(int(rng.choice([0, 1, 1, 2, 2, 3]))):
                crop, clab = self.crops[rng.integers(len(self.crops))]
                img, pl = paste_crack(img, crop, clab, rng, **({} if z is None else {"scale": (0.8 * z, 1.25 * z)}))
                lab |= pl
        img, lab = geometric(img, lab, rng)
        return photometric(img, rng), lab

    def batch(self, n: int):
        """(n, 3, S, S) float32 0..1 and (n, 1, S, S) float32 labels, as numpy."""
        xs, ys = zip(*(self.sample() for _ in range(n)))
        x = np.stack(xs).astype(np.float32).transpose(0, 3, 1, 2) / 255.0
        y = np.stack(ys).astype(np.float32)[:, None]
        return x, y


def texture_backgrounds(folders, *, rng: np.random.Generator, max_images: int = 60) -> list[np.ndarray]:
    """Crack-free backgrounds from pair/scene folders (labelled cracks inpainted away)."""
    out = []
    for folder in folders:
        pairs = list_pairs(folder)
        for k in rng.permutation(len(pairs))[:max_images]:
            img, lab = load_pairs_one(*pairs[k])
            out.append(inpaint_cracks(img, lab))
    return out


def load_pairs_one(image_path: Path, mask_path: Path):
    from damagemap.crack_masks import label_pixels
    from damagemap.scene import read_image, read_probability_png

    return read_image(image_path), label_pixels(read_probability_png(mask_path), 0.02)
