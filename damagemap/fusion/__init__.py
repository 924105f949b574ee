"""fusion: dense points from depth maps, and multi-view crack-probability voting onto points.

Public API::

    views = load_views(scene, masks_dir=None, depth_dir=None, with_colors=True)   # ViewSet
    cloud = points_from_depth(views, voxel_m=None, stride=1, min_cos=0.1,        # DenseCloud
                              progress=None)
    res = vote(cloud.points, cloud.normals, views, depth_tol_rel=0.01,           # VoteResult
               depth_tol_px=3.0, min_cos=0.2, prob_clamp=(0.0, 1.0), chunk=65536,
               keep_per_view=False, cull=True, progress=None)
    probs, weights = vote_per_view(points, normals, views)                        # (V, N) each
    res = aggregate(probs, weights)                                               # same as vote
    views = stream_views(scene, masks_dir=None, depth_dir=None, view_chunk=8)     # StreamedViews

``vote`` takes ANY points and normals (a fused cloud, or a fine grid on one crack's surface for
measurement); ``vote_per_view`` returns the dense per-view probabilities of a small point set so
width uncertainty can come from the spread between views; both run the same per-view kernel, and
``aggregate(probs, weights)`` turns the dense record into the same :class:`VoteResult`.

Design note.

- **Visibility**: a view counts for a point when the point projects inside the image, in front of
  the camera, and its z-depth matches the view's depth map at that pixel within
  ``max(depth_tol_rel * z, depth_tol_px * GSD(z) / cos)``: the tolerance grows with depth (relative
  depth noise) and with the pixel footprint on the surface, which grows as the view becomes
  oblique (a pixel's depth varies by ~GSD / cos across it on a tilted surface). Grazing views
  (``cos < min_cos``) are cut: their masks smear a crack over many surface millimetres.
- **Weight** ``cos / GSD``: a view counts in proportion to how finely and how frontally it
  resolves the surface.
- **Sampling**: masks are sampled bilinearly (cracks are 1-5 px wide: nearest-pixel sampling would
  alias them, bilinear keeps a line's integral); depth maps at the nearest pixel (interpolating
  across a depth edge invents surfaces).
- **Why a weighted mean, not log-odds**: a product of per-view likelihoods (log-odds) lets one
  confident miss -- a view where the crack is occluded by a pose error of a pixel, blurred, or
  missed by the segmenter -- drive the fused probability to ~0 unless every probability is
  clamped away from 0 and 1, and then the result depends on the clamp. The weighted mean is
  bounded by the per-view values, degrades gracefully with one bad view out of many, and its
  weighted spread is a direct measure of disagreement (``VoteResult.spread``, ``confidence``).
- **Precision**: points and cameras are recentred on the mean camera centre before any
  arithmetic, so geo-referenced frames (ECEF, ~6.4e6 m) give the same answer as at the origin.
- **Memory and speed**: ``vote`` streams ``chunk`` points x one view at a time plus O(N)
  float64 accumulators. Points are visited in Morton order so each chunk is spatially compact,
  and a chunk x view pair whose bounding box projects outside the image is skipped (exact; 2x
  on a long wall where each view sees a tenth, docs/benchmarks/fusion.md). BLAS is held to one
  thread (threadpoolctl): the (n, 3) @ (3, 3) projections stalled with threads on a busy CPU.
- **Streaming** (:mod:`damagemap.fusion.stream`): :class:`StreamedViews` reads each view from
  disk when indexed (LRU cache of ``view_chunk`` views) and ``vote`` then visits the views in
  groups of ``view_chunk``: memory O(view_chunk views + N points), results bitwise the in-memory
  ones. ``ExtractParams.max_memory_mb`` switches extract to it when the views would not fit.
- **Spatial bins** (:mod:`damagemap.fusion.bins`): a cloud that does not fit under
  ``max_memory_mb`` is fused and voted in k-d bins of voxel keys planned from a strided pass;
  each view is back-projected once, in row bands, and its samples scattered to the bins' files;
  per bin merge + vote; bitwise the in-memory cloud and vote (``damagemap.extract_bins`` measures
  on the crack candidates' neighbourhood and streams cloud.ply). :mod:`damagemap.fusion.budget`
  sizes the views cached, the bands, the bins and the written chunks from the cap.
- **Dense points**: depth samples seen at a grazing angle (``cos < min_cos``, 0.1) are dropped
  before merging; rendered "flying pixels" between a foreground and a background get such
  normals. Voxels are merged in batches (memory O(voxels + one batch)).
"""

from damagemap.fusion.points import DenseCloud, points_from_depth
from damagemap.fusion.stream import StreamedViews, stream_views
from damagemap.fusion.views import ViewSet, load_views
from damagemap.fusion.voting import PerViewSamples, VoteResult, aggregate, sample_bilinear, vote, vote_per_view

__all__ = [
    "DenseCloud",
    "PerViewSamples",
    "StreamedViews",
    "ViewSet",
    "VoteResult",
    "aggregate",
    "load_views",
    "points_from_depth",
    "sample_bilinear",
    "stream_views",
    "vote",
    "vote_per_view",
]
