"""A radiance field's floater, made by hand: a plate in the depth maps that the images do not show.

:func:`add_plate` renders a square plate into a view set's z-depth maps wherever it lies in front
of what they hold, and leaves the masks (and images) as they are. That is what a floater of a
trained field does to ``extract``: the rendered depth has it, the photos and their crack masks do
not, so the plate's cloud points take the probability of whatever crack lies behind it. Used by
``tests/test_measure_support.py`` and ``benchmarks/bench_ghosts.py`` to make ghost cracks.

Units and frames: the views' (scene frame, metres in a metric scene); depth maps are z-depth.
"""

from __future__ import annotations

import numpy as np


def add_plate(views, centre, normal, half: float) -> None:
    """Render a square plate (side ``2 * half``, centred at ``centre`` (3,), facing ``normal``
    (3,)) into every z-depth map of ``views``, in place: where it lies in front of the surface
    held there, or where the map is empty (<= 0). NaN pixels stay NaN."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    a = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    centre = np.asarray(centre, dtype=np.float64)
    for k, cam in enumerate(views.cameras):
        o, d = cam.rays(cam.pixel_centers().reshape(-1, 2))  # unit optical-axis component: t is z-depth
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((centre - o) @ n) / (d @ n)
        p = o + t[:, None] * d - centre
        z = np.asarray(views.depths[k], dtype=np.float32).reshape(-1).copy()
        front = (t > 0) & (np.abs(p @ a) <= half) & (np.abs(p @ b) <= half) & ((z <= 0) | (t < z))
        z[front] = t[front]
        views.depths[k] = z.reshape(views.depths[k].shape)
