"""Crack masks made by other tools: the two conventions that fail without an error, caught.

damagemap's crack masks are probability PNGs read by :func:`damagemap.scene.read_probability_png`:
0 = no crack, full scale (255 at 8 bits, 65535 at 16) = crack, 0.5 the cut. Masks from other
segmenters or label tools break that in two ways that raise no error and give a wrong answer:

- **binary masks saved as 0/1** (or 0 and any one small value): every crack pixel reads 1/255,
  under every cut. ``extract`` then finds no crack at all, and a label set trains or scores
  nothing;
- **inverted masks** (black cracks on white): most of the structure reads as crack.

Labels (``segment-train``'s and ``segment-eval``'s true masks) are binary by nature, so
:func:`label_pixels` reads an image with exactly two values, 0 and ``v`` under the cut, as 0/1
labels marked by ``v``. Probability maps (``extract``'s masks, ``segment-eval``'s predictions) are
not reinterpreted: :func:`mask_stats` summarises each map, and :func:`mask_set_warnings` says what
the whole set looks like, naming its folder. A set of 0/1 maps is one whose every map holds 0 and
one value under 0.5 only; an inverted set is one where at least half the maps mark more than
half their pixels as crack (:data:`INVERTED_SHARE`: real cracks cover a few percent of a photo).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: a map marks "more than this share of its pixels" as crack -> it looks inverted
INVERTED_SHARE = 0.5


@dataclass(frozen=True)
class MaskStats:
    """One map: its largest value, whether it holds 0 and that value only, its crack share (>= 0.5)."""

    top: float
    two_valued: bool
    crack_share: float


def mask_stats(prob: np.ndarray) -> MaskStats:
    """:class:`MaskStats` of an (H, W) probability map in [0, 1]."""
    prob = np.asarray(prob)
    if prob.size == 0:
        return MaskStats(0.0, True, 0.0)
    top = float(prob.max())
    two_valued = top == 0.0 or bool(np.count_nonzero(prob) == np.count_nonzero(prob == top))
    return MaskStats(top, two_valued, float(np.count_nonzero(prob >= 0.5)) / prob.size)


def label_pixels(prob: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """(H, W) bool crack pixels of a label map in [0, 1]: ``>= threshold``; a map with exactly the
    two values 0 and ``v < threshold`` (a binary label saved as 0/1, say) is marked by ``v``."""
    prob = np.asarray(prob)
    s = mask_stats(prob)
    if 0.0 < s.top < threshold and s.two_valued:
        return prob == s.top
    return prob >= threshold


def _as_level(value: float) -> str:
    """A probability as the PNG value that gave it: ``1`` (of 255), ``1 of 65535``, else the number."""
    for full in (255, 65535):
        level = value * full
        if abs(level - round(level)) < 1e-3 * max(1.0, level):
            return f"{round(level)}" if full == 255 else f"{round(level)} of 65535"
    return f"{value:.4g}"


def mask_set_warnings(stats: list[MaskStats], folder: str | Path, *, labels: bool = False) -> list[str]:
    """What is wrong with a set of crack maps (``labels``: true masks, read by :func:`label_pixels`,
    so a 0/1 set is fine), as one-line messages that name ``folder``; empty when nothing is."""
    out = []
    if not stats:
        return out
    if not labels and all(s.two_valued and s.top < 0.5 for s in stats) and any(s.top > 0 for s in stats):
        levels = sorted({_as_level(s.top) for s in stats if s.top > 0})
        out.append(f"{folder}: every mask holds only 0 and {' / '.join(levels)}, under the 0.5 cut, so no pixel "
                   f"is a crack: binary masks saved as 0/1? damagemap reads 0 = no crack, 255 (65535 at 16 bits) "
                   f"= crack; scale them to 0/255")
    mostly = sum(s.crack_share > INVERTED_SHARE for s in stats)
    if 2 * mostly >= len(stats):
        kind = "labels" if labels else "masks"
        out.append(f"{folder}: {mostly} of {len(stats)} {kind} mark more than {INVERTED_SHARE:.0%} of their pixels "
                   f"as crack: are they inverted? damagemap reads white (255) as crack, black (0) as none")
    return out


def warn_of_masks(stats: list[MaskStats], folder: str | Path, *, labels: bool = False) -> list[str]:
    """:func:`warnings.warn` each of :func:`mask_set_warnings`; returns them."""
    said = mask_set_warnings(stats, folder, labels=labels)
    for message in said:
        warnings.warn(message, stacklevel=3)
    return said
