"""Figures of the inspection report, each returned as PNG bytes (the report embeds them).

Contract: geometry in the scene frame and units (``units``, metres when metric); widths in the
plots are shown in millimetres when ``units == "m"``, else in scene units. 3D renders go through
:func:`damagemap.export.view.render` (the one off-screen renderer); plots use matplotlib's
``Figure`` directly (no pyplot, so no global backend state is touched).
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path

import numpy as np

from damagemap.export.view import focus_box, focus_camera, render


def _unit_scale(units: str) -> tuple[float, str]:
    return (1000.0, "mm") if units == "m" else (1.0, units)


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def _render_bytes(poly, **kwargs) -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        path = render(poly, Path(tmp) / "r.png", **kwargs)
        return path.read_bytes()


OVERVIEW_DIRECTIONS = ((1.0, 1.0, 1.0), (-1.0, -1.0, 1.0))  # front-right-above, then the far side


def overview_png(poly, cracks: list[dict], *, direction=(1.0, 1.0, 1.0), window_size=(1100, 800),
                 colors: list[str] | None = None, scalar: str | None = "auto") -> bytes:
    """The structure (:func:`focus_box`) coloured by crack probability, skeletons on top.

    ``direction`` points from the structure's centre to the camera, in the scene frame (view-up +z).
    ``colors``: one line colour per crack (default: all blue), later cracks drawn over earlier ones.
    ``scalar``: what colours the structure ("auto": crack probability when there, as :func:`render`).
    """
    lines = [np.asarray(c.get("polyline") or [c["centroid"]], dtype=np.float64).reshape(-1, 3) for c in cracks]
    lo, hi = focus_box(np.asarray(poly.points), np.concatenate(lines + [np.zeros((0, 3))]))
    poly = crop(poly, lo, hi)
    diag = float(np.linalg.norm(hi - lo))
    lift = 0.003 * diag  # skeletons a little above the surface they lie on
    drawn = [i for i, c in enumerate(cracks) if len(c.get("polyline") or []) >= 2]
    lines = [np.asarray(cracks[i]["polyline"], dtype=np.float64)
             + lift * _basis(np.asarray(cracks[i].get("normal") or (0, 0, 1.0)))[0] for i in drawn]
    if scalar == "auto":
        scalar = "crack_prob" if "crack_prob" in poly.point_data else "auto"
    color = "#1060ff" if colors is None else [colors[i] for i in drawn]
    return _render_bytes(poly, scalar=scalar, lines=lines, camera=focus_camera(lo, hi, direction),
                         window_size=window_size, line_width=3.0, line_color=color)


def view_direction(poly, line: np.ndarray, fallback: np.ndarray, *, radius: float) -> np.ndarray:
    """Mean of the surface normals within ``radius`` of the polyline (the bisector for a crack that
    turns round an edge onto the next face), else ``fallback``."""
    from scipy.spatial import cKDTree

    if "Normals" not in poly.point_data or poly.n_points == 0:
        return fallback
    near = cKDTree(np.asarray(poly.points)).query_ball_point(line, r=radius)
    ids = np.unique(np.concatenate([np.asarray(i, dtype=np.int64) for i in near] + [np.zeros(0, np.int64)]))
    if len(ids) == 0:
        return fallback
    mean = np.asarray(poly.point_data["Normals"], dtype=np.float64)[ids].mean(axis=0)
    return mean if np.linalg.norm(mean) > 0.3 else fallback


def _basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A view-up vector perpendicular to ``normal``: world z unless the normal is near-vertical."""
    n = normal / max(np.linalg.norm(normal), 1e-12)
    up = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    up = up - (up @ n) * n
    return n, up / np.linalg.norm(up)


def crop(poly, lo: np.ndarray, hi: np.ndarray):
    """The part of ``poly`` (points, or triangles with all three corners) inside the box [lo, hi]."""
    import pyvista as pv

    pts = np.asarray(poly.points)
    inside = np.all((pts >= lo) & (pts <= hi), axis=1)
    if not inside.any():  # pyvista refuses empty data arrays: an empty part has none
        return pv.PolyData()
    faces = poly.regular_faces if poly.n_faces > 0 else None
    new_index = np.cumsum(inside) - 1
    if faces is not None and len(faces):
        keep = inside[faces].all(axis=1)
        out = pv.PolyData(pts[inside], np.hstack([np.full((keep.sum(), 1), 3), new_index[faces[keep]]]).ravel())
    else:
        out = pv.PolyData(pts[inside])
    for name in poly.point_data.keys():
        out.point_data[name] = np.asarray(poly.point_data[name])[inside]
    return out


def closeup_png(poly, crack: dict, *, spacing: float, window_size=(700, 520)) -> bytes | None:
    """Crack ``crack`` seen head-on along its normal, its skeleton in blue; None if nothing is near."""
    line = np.asarray(crack.get("polyline") or [crack["centroid"]], dtype=np.float64).reshape(-1, 3)
    lo, hi = line.min(axis=0), line.max(axis=0)
    size = float(np.linalg.norm(hi - lo))
    margin = max(0.25 * size, 15.0 * spacing, 1e-6)
    part = crop(poly, lo - margin, hi + margin)
    if part.n_points == 0:
        return None
    fallback = np.asarray(crack.get("normal") or (0, 0, 1), dtype=np.float64)
    normal, up = _basis(view_direction(part, line, fallback, radius=max(3.0 * spacing, 1e-6)))
    centre = 0.5 * (lo + hi)
    dist = (size + 2 * margin) * 1.6
    camera = (tuple(centre + dist * normal), tuple(centre), tuple(up))
    lifted = line + 0.5 * spacing * normal  # keep the skeleton above the surface it lies on
    scalar = "crack_prob" if "crack_prob" in part.point_data else "auto"
    point_size = 5.0 if part.n_faces == 0 else 3.0
    return _render_bytes(part, scalar=scalar, camera=camera, lines=[lifted], window_size=window_size,
                         point_size=point_size, line_width=3.0, scalar_bar=False)


def arc_length(polyline: np.ndarray) -> np.ndarray:
    """(K,) distance along the polyline from its first vertex."""
    p = np.asarray(polyline, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def width_profile_png(crack: dict, *, units: str, limit_m: float | None = None, limit_label: str = "") -> bytes | None:
    """Width along the crack (``width_profile_m`` per polyline vertex); None without a profile."""
    from matplotlib.figure import Figure

    widths = np.asarray(crack.get("width_profile_m") or [], dtype=np.float64)
    if widths.size == 0:
        return None
    k, u = _unit_scale(units)
    s = arc_length(crack.get("polyline") or [])
    if len(s) != len(widths):
        s = np.linspace(0.0, float(crack.get("length_m") or 0.0), len(widths))
    gaps = [g + 1 for g in crack.get("gap_starts") or [] if 0 <= g < len(widths) - 1]
    if gaps:  # a linked crack: no line across the gaps no mask marked
        s, widths = np.insert(s, gaps, np.nan), np.insert(widths, gaps, np.nan)
    fig = Figure(figsize=(5.2, 2.4))
    ax = fig.add_subplot()
    ax.plot(s * k, widths * k, color="#c02020", lw=1.5, label="width")
    unc = crack.get("width_uncertainty_m")
    if unc:
        ax.fill_between(s * k, (widths - unc) * k, (widths + unc) * k, color="#c02020", alpha=0.15, lw=0,
                        label="± uncertainty")
    if crack.get("mean_width_m") is not None:
        ax.axhline(crack["mean_width_m"] * k, color="#555555", ls=":", lw=1, label="mean")
    if limit_m is not None and units == "m":
        ax.axhline(limit_m * k, color="#1060ff", ls="--", lw=1, label=limit_label or "limit")
    ax.set_xlabel(f"distance along crack ({u})")
    ax.set_ylabel(f"width ({u})")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=6.5, ncol=4, loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False)
    ax.grid(alpha=0.3)
    return _png(fig)


def width_histogram_png(cracks: list[dict], *, units: str, limit_m: float | None = None,
                        limit_label: str = "") -> bytes:
    """Histogram of widths: every profile sample when profiles exist, else each crack's max width."""
    from matplotlib.figure import Figure

    k, u = _unit_scale(units)
    samples = np.concatenate([np.asarray(c.get("width_profile_m") or [], dtype=np.float64) for c in cracks]
                             + [np.zeros(0)])
    what = "width samples along all cracks"
    if samples.size == 0:
        samples = np.asarray([c["max_width_m"] for c in cracks if c.get("max_width_m") is not None], np.float64)
        what = "max width per crack"
    fig = Figure(figsize=(5.2, 2.6))
    ax = fig.add_subplot()
    if samples.size:
        ax.hist(samples * k, bins=min(30, max(5, samples.size // 3)), color="#c02020", alpha=0.8)
    else:
        ax.text(0.5, 0.5, "no cracks", ha="center", va="center", transform=ax.transAxes)
    if limit_m is not None and units == "m":
        ax.axvline(limit_m * k, color="#1060ff", ls="--", lw=1, label=limit_label or "limit")
        ax.legend(fontsize=7)
    ax.set_xlabel(f"width ({u})")
    ax.set_ylabel("count")
    ax.set_title(what, fontsize=9)
    ax.grid(alpha=0.3)
    return _png(fig)


def _plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre, 2 x 3 in-plane axes) of (N, 3) points: their principal directions, the first along
    the longest spread (x and y when the points do not span a line)."""
    centre = points.mean(axis=0)
    if len(points) < 2 or np.ptp(points, axis=0).max() <= 0:
        return centre, np.eye(3)[:2]
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)  # >= 2 points: >= 2 rows
    return centre, vt[:2]


def _along(polyline: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance along ``polyline`` (K, 3) of the point of it nearest each of ``points`` (M, 3)."""
    from scipy.spatial import cKDTree

    from damagemap.measure.surface import densify_polyline

    s = arc_length(polyline)
    step = max(float(s[-1]) / 2000.0, 1e-9) if len(s) > 1 else 1.0
    fine = densify_polyline(polyline, step)
    return arc_length(fine)[cKDTree(fine).query(points)[1]]


def change_png(before: list[dict], after: dict | None, *, color: str, units: str) -> bytes:
    """One row of a comparison: the before courses (black) over the after course (``color``), seen
    in their plane, and the widths along the after course, the before widths placed where their
    vertices lie on it (a crack's growth at its tips shows as colour past the black)."""
    from matplotlib.figure import Figure

    k, u = _unit_scale(units)
    polys = [np.asarray(c.get("polyline") or [c["centroid"]], np.float64).reshape(-1, 3) for c in before]
    a_poly = None if after is None else np.asarray(after.get("polyline") or [after["centroid"]], np.float64).reshape(-1, 3)
    centre, axes = _plane(np.concatenate(polys + ([a_poly] if a_poly is not None else [])))
    fig = Figure(figsize=(9.0, 2.6))
    plan, prof = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    if a_poly is not None:
        uv = (a_poly - centre) @ axes.T * k
        plan.plot(uv[:, 0], uv[:, 1], color=color, lw=5, solid_capstyle="butt", label=f"after {after['id']}")
    for c, p in zip(before, polys):
        uv = (p - centre) @ axes.T * k
        plan.plot(uv[:, 0], uv[:, 1], color="black", lw=1.6, marker="." if len(p) == 1 else None,
                  label=f"before {c['id']}")
    plan.set_aspect("equal", adjustable="datalim")
    plan.set_xlabel(f"along the crack ({u})")
    plan.set_ylabel(f"across ({u})")
    plan.legend(fontsize=7, loc="best")
    plan.grid(alpha=0.3)
    widths = False
    ref = a_poly if a_poly is not None and len(a_poly) > 1 else None
    if after is not None and len(after.get("width_profile_m") or []) == len(a_poly):
        prof.plot(arc_length(a_poly) * k, np.asarray(after["width_profile_m"]) * k, color=color, lw=1.8,
                  label=f"after {after['id']}")
        widths = True
    for c, p in zip(before, polys):
        w = np.asarray(c.get("width_profile_m") or [], np.float64)
        if len(w) == len(p) and len(p):
            s = _along(ref, p) if ref is not None else arc_length(p)
            prof.plot(s * k, w * k, color="black", lw=1.2, ls="--", label=f"before {c['id']}")
            widths = True
    if widths:
        prof.set_xlabel(f"distance along the {'after' if ref is not None else 'before'} crack ({u})")
        prof.set_ylabel(f"width ({u})")
        prof.set_ylim(bottom=0)
        prof.legend(fontsize=7, loc="best")
        prof.grid(alpha=0.3)
    else:
        prof.text(0.5, 0.5, "no width profiles", ha="center", va="center", transform=prof.transAxes)
        prof.set_axis_off()
    fig.tight_layout()
    return _png(fig)
