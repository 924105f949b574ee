"""How well the views' depth maps agree with each other: a check of the depth that ``extract`` fuses.

Depth maps from another tool (``extract --depth DIR``) can be in other units, at another scale than
the poses, inverse depth, or paired with poses in OpenCV axes. Each map is then consistent with its
own image, so nothing fails, but the views no longer put the surface at one place: the cloud
thickens into one copy per view and the masks vote apart (false and split cracks).

:func:`depth_agreement` measures it with the views' free space. Each view's depth is
back-projected at about ``samples`` pixels (an even grid) and projected into its ``neighbours``
views with the closest optical axes (:func:`damagemap.fusion.consensus.nearest_views`). Where a
point lands on a pixel with depth ``z_j``, one comparison, the gap ``z_j - z`` to the point's own
depth ``z`` is counted in *steps*: the depth change one pixel away in that view's map, at least its
ground sampling distance, so a grazing surface is judged at its own resolution. Within one step the
views agree; ``z_j`` more than one step short is an occlusion (that view sees something in front:
another face, the structure before the ground), which says nothing; more than one step beyond is a
contradiction: that view sees through where the point is. Consistent depth has next to none,
however sparse the capture, since occlusions never count against it. A depth scaled down in a
sparse capture puts each point in front of the other views' surfaces, which reads as occlusion;
so the share of agreeing comparisons between views that look the same way (optical axes within
:data:`CLOSE_DEG`) is checked too: exact depth 28-99 %, such depth 0 %.

Measured (``benchmarks/bench_input_checks.py``, docs/benchmarks/fusion.md, session 28):

- exact toy depth contradicts in 0.00-0.01 % of the comparisons, over piers and walls of 4 to 35
  views;
- the pier's exact depth scaled by 1.01 / 1.02 / 1.05 / 0.95: 11 / 20 / 27 / 40 %; in millimetres
  48 %; inverse depth 36 %; poses in OpenCV axes 22 %. Already at 1.02 the cloud holds 1.9 times
  the points and no true crack is matched;
- the 12-view pier at 240x180 with its depth halved: 1.2 % contradicted, and 0.0 % of the
  comparisons between views that look alike agree (exact depth: 62 %);
- a field's depth contradicts too, where the field is still semi-transparent: toy pier fields
  after 205 / 920 / 1,770 (the demo's) / 1,894 steps 21 / 4.8 / 3.0 / 2.5 %.

Over :data:`WARN_CONTRADICTED` contradicted (:data:`WARN_FIELD_CONTRADICTED` for a field's depth,
and the warning then says to train longer), or under :data:`WARN_AGREE_CLOSE` agreeing between
views that look alike, ``extract`` warns, and report.html says so.

Blind spot: a depth scale about each camera moves a plane seen square-on as one, so a wall hides
small scale errors from this check (toy wall: x1.02 0.03 %, x0.98 1.0 %, x1.1 28 %).

Memory: the sampled points of every view (``samples`` x 24 bytes each) and one depth map at a
time; ``depths`` is read twice in order, so streamed views (:mod:`damagemap.fusion.stream`) load
each map twice.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from damagemap.cameras import Camera

#: share of contradicted comparisons above which given depth maps are called inconsistent
WARN_CONTRADICTED = 0.05
#: the same for a field's rendered depth, which contradicts a little while it is semi-transparent
WARN_FIELD_CONTRADICTED = 0.10
#: fewer comparisons than this say nothing
MIN_SAMPLES = 200
#: views whose optical axes are at most this far apart look the same way: they see the same
#: surfaces, so most of their comparisons should agree
CLOSE_DEG = 50.0
#: share of agreeing comparisons between such views under which the depth maps are called inconsistent
WARN_AGREE_CLOSE = 0.05


@dataclass(frozen=True)
class DepthAgreement:
    """Of the ``comparisons`` (a sampled point landing on a neighbour's depth), the share where the
    neighbour's surface lies within one step of the point (``agree``), and the share where it lies
    more than one step beyond it (``contradicted``: that view sees through where the point is);
    both None with fewer than :data:`MIN_SAMPLES`. The rest are occluded. ``sampled``: the points
    that had a neighbour to land in. ``agree_close`` and ``close_comparisons``: the same share and
    count between views that look the same way (:data:`CLOSE_DEG`)."""

    agree: float | None
    contradicted: float | None
    comparisons: int
    sampled: int
    agree_close: float | None = None
    close_comparisons: int = 0

    def as_dict(self) -> dict:
        return asdict(self)

    def warning(self, where: str, *, field: bool = False) -> str | None:
        """One line when hardly any of many sampled points lands on another view's depth, when
        under :data:`WARN_AGREE_CLOSE` of the comparisons between views that look the same way
        agree, or when over :data:`WARN_CONTRADICTED` of all comparisons contradict; else None.
        ``field``: the depth was rendered from a trained field (``where`` its run): the cut on
        contradictions is then :data:`WARN_FIELD_CONTRADICTED`, and the line blames the field."""
        if self.contradicted is None and self.sampled >= MIN_SAMPLES:
            return (f"{where}: no view's depth lands on another view's surface ({self.comparisons} of "
                    f"{self.sampled} sampled points): poses in another axis convention (OpenGL camera-to-world "
                    f"expected), or views that do not overlap, so no crack is seen twice")
        whose, cut = ("field's", WARN_FIELD_CONTRADICTED) if field else ("views'", WARN_CONTRADICTED)
        cause = ("The field is undertrained or semi-transparent there: train it longer" if field else
                 "Depth in other units or at another scale than the poses, inverse depth, or poses in another "
                 "axis convention?")
        if self.contradicted is not None and self.contradicted > cut:
            usual = ("a trained toy field: about 2.5 %" if field else
                     "exact depth: under 0.1 %, a trained field's: 2-5 %")
            return (f"{where}: the {whose} depth maps contradict each other: where one view's surface lands in "
                    f"another, that view sees past it in {self.contradicted:.0%} of the cases ({usual}). {cause}")
        if self.agree_close is not None and self.agree_close < WARN_AGREE_CLOSE:
            return (f"{where}: the {whose} depth maps disagree: of {self.close_comparisons:,} comparisons between "
                    f"views that look the same way (axes within {CLOSE_DEG:.0f}°), {self.agree_close:.1%} agree "
                    f"(exact depth: 28-99 %). {cause}")
        return None


def depth_agreement(depths: Sequence[np.ndarray], cameras: Sequence[Camera], *, neighbours: int = 4,
                    samples: int = 5000) -> DepthAgreement:
    """:class:`DepthAgreement` of V (H, W) z-depth maps (NaN or <= 0 = none) and their cameras."""
    from damagemap.fusion.consensus import nearest_views, surface_at

    if len(depths) != len(cameras):
        raise ValueError(f"{len(depths)} depth maps for {len(cameras)} cameras")
    near = nearest_views(cameras, neighbours) if len(cameras) > 1 else [np.zeros(0, int)] * len(cameras)
    points = []
    for cam, depth in zip(cameras, depths):  # pass 1: each view's sample points
        stride = max(1, math.ceil(math.sqrt(cam.width * cam.height / max(samples, 1))))
        points.append(cam.depth_to_points(np.asarray(depth), stride=stride)[0])
    asked: list[list[int]] = [[] for _ in cameras]  # asked[j]: the views whose points land in view j
    for i, views in enumerate(near):
        for j in views:
            asked[int(j)].append(i)
    axes = np.array([c.optical_axis for c in cameras]).reshape(-1, 3)
    close_cos = math.cos(math.radians(CLOSE_DEG))
    agree = beyond = landed = agree_close = landed_close = 0
    for j, cam in enumerate(cameras):  # pass 2: each view's depth once, against the points sent to it
        if not asked[j]:
            continue
        depth = np.asarray(depths[j], dtype=np.float32)
        step = _depth_step(depth)
        for i in asked[j]:
            z, zj, (r, c) = surface_at(points[i], cam, depth, pixels=True)
            has = zj > 0
            gap = (zj[has] - z[has]) / np.fmax(step[r[has], c[has]], cam.ground_sampling_distance(z[has]))
            n, ok = int(has.sum()), int(np.count_nonzero(np.abs(gap) <= 1.0))
            landed, agree, beyond = landed + n, agree + ok, beyond + int(np.count_nonzero(gap > 1.0))
            if axes[i] @ axes[j] >= close_cos:
                landed_close, agree_close = landed_close + n, agree_close + ok
    sampled = sum(len(points[i]) for i in range(len(points)) if len(near[i]))
    close = agree_close / landed_close if landed_close >= MIN_SAMPLES else None
    if landed < MIN_SAMPLES:
        return DepthAgreement(None, None, landed, sampled, close, landed_close)
    return DepthAgreement(agree / landed, beyond / landed, landed, sampled, close, landed_close)


def _depth_step(depth: np.ndarray) -> np.ndarray:
    """(H, W) how much the depth changes one pixel away (the largest change to a 4-neighbour; NaN
    where none has depth)."""
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    step = np.full(z.shape, np.nan, np.float32)
    for d in (np.abs(np.diff(z, axis=0)), np.abs(np.diff(z, axis=1))):
        lo, hi = (step[:-1], step[1:]) if d.shape[0] < z.shape[0] else (step[:, :-1], step[:, 1:])
        np.fmax(lo, d, out=lo)
        np.fmax(hi, d, out=hi)
    return step
