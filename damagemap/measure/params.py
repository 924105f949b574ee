"""Measurement settings and width classes.

Width classes (``width_thresholds_mm``, default 0.1 / 0.2 / 0.3 / 0.4 mm: the EN 1992-1-1
Table 7.1N limits 0.2 / 0.3 / 0.4 mm and the ACI 224R tolerable widths 0.10 ... 0.41 mm, see
DESIGN.md) are named by their bounds in millimetres: ``"<=0.1 mm"``, ``"0.1-0.2 mm"``,
``"0.2-0.3 mm"``, ``"0.3-0.4 mm"``, ``">0.4 mm"``; a crack's class is that of its max width.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

#: auto sweep range for field depth: its surfaces sit ~2 % of the depth off (docs/benchmarks/consensus.md)
FIELD_SWEEP_REL = 0.03


@dataclass(frozen=True)
class MeasureParams:
    """Settings of :func:`damagemap.measure.measure_cracks` (lengths in scene units, metres)."""

    seed_threshold: float = 0.5  #: probability (0..1) a point / grid cell needs to seed a crack
    low_threshold: float = 0.2  #: probability (0..1) to which a seeded crack grows (hysteresis)
    cluster_radius_m: float | None = None  #: crack points closer than this join one instance; None: 3 x cloud spacing
    min_length_m: float = 0.03  #: cracks shorter than this (m) are dropped
    grid_cell_m: float | None = None  #: cell of the 2-D surface grid (m); None: spacing / 2, at least 0.25 mm
    spur_length_factor: float = 2.0  #: end branches shorter than this x the local width are pruned (-)
    smooth_sigma_cells: float = 1.5  #: Gaussian smoothing of skeleton paths along their arc (grid cells)
    margin_m: float | None = None  #: grid reaches this far (m) from the instance's points; None: max(20 mm, 8 x spacing)
    max_width_window_m: float = 0.005  #: the width profile is averaged over this arc (m) before taking its max
    width_thresholds_mm: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4)  #: width-class bounds (mm), increasing
    #: sweep a crack's plane along its normal over +- this fraction of the camera distance, to where
    #: the views' masks agree (measure/sweep.py); 0 = off; None = auto: ``FIELD_SWEEP_REL`` when the
    #: depth comes from a field (``extract --run``), else off (exact or given depth needs none)
    sweep_rel: float | None = None
    #: grid cells without cloud near them are kept when they fill a gap narrower than twice this
    #: between kept cells (m; a field's rounded edge or depth hole); None: margin / 2; 0: off
    fill_gap_m: float | None = None
    #: a trace is kept only when at least this fraction of its main path (by length) lies within
    #: ``cluster_radius`` of its instance's cloud points; 0 = off. A path the views trace where
    #: the cloud shows no crack is a ghost (a floater's grid re-voting a real crack behind it)
    min_path_support: float = 0.5
    #: a crack is a longer crack's ghost (dropped) when in this share of the views whose masks mark
    #: it, this share of its polyline projects onto that crack's image (measure/ghosts.py); None = off
    ghost_share: float | None = 0.8
    #: a crack is kept only when at least this many views see its path on its own grid (its
    #: ``n_views``), or a fifth of the best-seen crack's when that is fewer (cracks.views_floor); 0 = off.
    #: A field's floater in front of a wall is seen by the one or two views that made it
    min_views: int = 3
    #: two cracks whose ends lie within this (m) of each other, end to end (``link_angle_deg``), are
    #: pieces of one crack parted by a gap in its masks, and are linked (measure/link.py); 0 = off
    link_gap_m: float = 0.04
    #: the chord across such a gap leaves each piece within this angle (degrees) of its end tangent
    link_angle_deg: float = 35.0
    #: a view's vote on a crack's grid weighs ``cos / GSD ** gsd_power`` (the cloud's own vote: power
    #: 1). Views that see the crack coarser read a thin crack too wide (STRNet's thinnest stroke is
    #: ~2 px), so the finer views decide its width and trace (docs/benchmarks/measure.md, session 18)
    gsd_power: float = 4.0
    #: a crack grid's cell is voted with its cloud's normal where that turns more than this
    #: (degrees) from its facet's: a rounded edge, or past a facet's edge (measure/grid.py
    #: surface_normals; docs/benchmarks/measure.md, session 23); 180 = always the facet's
    surface_normal_deg: float = 30.0

    def resolved(self, *, from_field: bool) -> "MeasureParams":
        """These settings with ``sweep_rel=None`` (auto) decided for the depth source."""
        if self.sweep_rel is not None:
            return self
        return dataclasses.replace(self, sweep_rel=FIELD_SWEEP_REL if from_field else 0.0)

    def cluster_radius(self, spacing_m: float) -> float:
        return float(self.cluster_radius_m) if self.cluster_radius_m else 3.0 * spacing_m

    def grid_cell(self, spacing_m: float) -> float:
        return float(self.grid_cell_m) if self.grid_cell_m else max(spacing_m / 2.0, 0.00025)

    def margin(self, spacing_m: float) -> float:
        return float(self.margin_m) if self.margin_m else max(0.02, 8.0 * spacing_m)

    def fill_gap(self, spacing_m: float) -> float | None:
        if self.fill_gap_m is None:
            return 0.5 * self.margin(spacing_m)
        return float(self.fill_gap_m) if self.fill_gap_m > 0 else None


def width_class(width_m: float, thresholds_mm: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4)) -> str:
    """Name of the class of a width in metres (see the module docstring)."""
    mm = width_m * 1000.0
    t = [float(x) for x in thresholds_mm]
    if not t:
        return "all"
    if mm <= t[0]:
        return f"<={t[0]:g} mm"
    for lo, hi in zip(t[:-1], t[1:]):
        if mm <= hi:
            return f"{lo:g}-{hi:g} mm"
    return f">{t[-1]:g} mm"
