"""measure: crack instances on a voted cloud, skeleton graph on the surface, length and width.

Public API::

    result = measure_cracks(cloud, votes, views, params=MeasureParams())   # CrackSet
    result.cracks[i].to_dict()                                            # cracks.json entry
    traces = trace_cracks(prob_2d, ...)                                   # 2-D kernel, in cells

See :mod:`damagemap.measure.cracks` (3-D: instances, surface grid, unfolding over edges) and
:mod:`damagemap.measure.trace2d` (2-D: hysteresis, skeleton, pruning, length, widths).
"""

from damagemap.measure.cracks import Crack, CrackSet, find_instances, measure_cracks
from damagemap.measure.params import MeasureParams, width_class
from damagemap.measure.surface import Patch, fit_patch, orientation_deg
from damagemap.measure.trace2d import Trace2D, trace_cracks

__all__ = ["Crack", "CrackSet", "MeasureParams", "Patch", "Trace2D", "find_instances", "fit_patch",
           "measure_cracks", "orientation_deg", "trace_cracks", "width_class"]
