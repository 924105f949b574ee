"""Views read from disk on demand, so a scene whose images do not fit in memory still fuses.

:class:`StreamedViews` has the interface of :class:`~damagemap.fusion.views.ViewSet` that
``points_from_depth``, ``vote`` and ``measure_cracks`` use -- ``cameras`` and ``names`` (lists,
all in memory: a camera is a few hundred bytes), ``probs[i]`` / ``depths[i]`` / ``colors[i]``
(read from the scene folder when indexed, through an LRU cache of ``view_chunk`` views), ``len``
and ``median_gsd()`` -- plus ``view_chunk``, which ``vote`` reads to visit the views in groups of
that many (each view is then read once per vote instead of once per point chunk).

Memory: ``view_chunk`` x one view's arrays (H x W x 12 bytes: float32 probability and depth,
uint8 RGB, the validity mask) instead of V x that. The results are bitwise those of the in-memory ``ViewSet``:
the same readers produce the same arrays, and ``vote`` adds each point's views in the same order.

:func:`view_chunk_for` turns a memory cap into a chunk size; :func:`evenly_spaced` picks ``k``
of ``n`` views (``ExtractParams.max_views``).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from damagemap.cameras import Camera
from damagemap.errors import InputError
from damagemap.fusion.views import ViewSet, _as_probability
from damagemap.scene import Scene, check_image_size, read_depth, read_image, read_probability_png
from damagemap.valid import frame_valid, without_invalid

#: probability float32 + depth float32 + RGB uint8 + the validity mask (bool; held by an in-memory
#: ViewSet of a scene with masks, read with each depth map here)
BYTES_PER_PIXEL = 4 + 4 + 3 + 1


class _LazyList(Sequence):
    """A read-only list whose items are ``load(i)``, at most ``cache`` of them kept (LRU)."""

    def __init__(self, n: int, load: Callable[[int], np.ndarray], cache: int):
        self._n, self._load, self._cap = n, load, max(1, int(cache))
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.loads = 0  # number of reads from disk (for tests and benchmarks)

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(self._n))]
        i = range(self._n)[i]  # bounds check, negative indices
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        value = self._load(i)
        self.loads += 1
        self._cache[i] = value
        if len(self._cache) > self._cap:
            self._cache.popitem(last=False)
        return value

    def set_cache(self, cache: int) -> None:
        """Hold at most ``cache`` items from now on (the least recently used are dropped)."""
        self._cap = max(1, int(cache))
        while len(self._cache) > self._cap:
            self._cache.popitem(last=False)

    def clear(self) -> None:
        self._cache.clear()


class StreamedViews:
    """A scene's views read on demand (see the module docstring); build with :func:`stream_views`."""

    def __init__(self, cameras: list[Camera], names: list[str], load_prob, load_depth, load_color, *,
                 view_chunk: int):
        if view_chunk < 1:
            raise ValueError(f"view_chunk must be >= 1, got {view_chunk}")
        n = len(cameras)
        self.cameras, self.names, self.view_chunk = cameras, names, int(view_chunk)
        self.probs = _LazyList(n, load_prob, view_chunk)
        self.depths = _LazyList(n, load_depth, view_chunk)
        self.colors = None if load_color is None else _LazyList(n, load_color, view_chunk)

    def __len__(self) -> int:
        return len(self.cameras)

    median_gsd = ViewSet.median_gsd  # the same rule, reading each depth map once
    local_frame = ViewSet.local_frame  # the same voting frame and cache (cameras are in memory)

    def set_cache(self, view_chunk: int, *, colors: bool = True) -> None:
        """Cache (and let ``vote`` group) ``view_chunk`` views from now on; ``colors=False`` also
        drops the cached images (only back-projection reads them). Results never change."""
        if view_chunk < 1:
            raise ValueError(f"view_chunk must be >= 1, got {view_chunk}")
        self.view_chunk = int(view_chunk)
        for lazy in (self.probs, self.depths, self.colors):
            if lazy is not None:
                lazy.set_cache(view_chunk)
        if not colors and self.colors is not None:
            self.colors.clear()


def stream_views(scene: Scene, *, masks_dir: Path | None = None, depth_dir: Path | None = None,
                 with_colors: bool = True, view_chunk: int = 8) -> StreamedViews:
    """Like :func:`~damagemap.fusion.load_views` (same files, same checks for missing files up
    front, same readers), but nothing is read until a view is indexed."""
    frames, masks, depths = [], [], []
    for frame in scene.frames:
        mask_path = scene.mask_path(frame, masks_dir)
        if not mask_path.exists():
            raise InputError(f"no crack-probability mask for frame '{frame.name}'", mask_path)
        depth_path = scene.depth_path(frame, depth_dir)
        if depth_path is None:
            expected = Path(depth_dir or scene.root / "depth") / f"{frame.name}.npy"
            raise InputError(f"no depth map for frame '{frame.name}' (.npy or 16-bit .png)", expected)
        frames.append(frame), masks.append(mask_path), depths.append(depth_path)

    def shape(i: int) -> tuple[int, int]:
        return frames[i].camera.height, frames[i].camera.width

    def load_color(i: int) -> np.ndarray:
        rgb = read_image(frames[i].image_path)
        check_image_size(frames[i].image_path, rgb.shape, frames[i].camera)
        return rgb

    def load_depth(i: int) -> np.ndarray:  # NaN at invalid pixels, as ViewSet's
        return without_invalid(np.asarray(read_depth(depths[i], shape(i)), dtype=np.float32), frame_valid(frames[i]))

    return StreamedViews([f.camera for f in frames], [f.name for f in frames],
                         lambda i: _as_probability(read_probability_png(masks[i], shape(i))),
                         load_depth, load_color if with_colors else None, view_chunk=view_chunk)


def view_bytes(cameras: Sequence[Camera]) -> list[int]:
    """Bytes one view's probability, depth and colour take in memory, per camera."""
    return [c.width * c.height * BYTES_PER_PIXEL for c in cameras]


def view_chunk_for(cameras: Sequence[Camera], max_memory_mb: float) -> int:
    """How many views (of the largest size) fit in ``max_memory_mb`` (at least 1)."""
    if not max_memory_mb > 0:
        raise ValueError(f"max_memory_mb must be > 0, got {max_memory_mb}")
    largest = max(view_bytes(cameras), default=1)
    return max(1, int(max_memory_mb * 1e6 // largest))


def evenly_spaced(n: int, k: int | None) -> np.ndarray:
    """Indices of ``k`` of ``n`` items spread evenly (all of them when ``k`` is None or >= n)."""
    if k is None or k >= n:
        return np.arange(n)
    if k < 1:
        raise ValueError(f"the number of views must be >= 1, got {k}")
    return np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))
