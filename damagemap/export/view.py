"""Look at a damagemap PLY (cloud, crack points or mesh): a window when a display exists, else a PNG.

Contract:
    :func:`view` reads any PLY through :func:`damagemap.export.ply.load_polydata` (so every
    ``scalar_*`` field is there, which ``pv.read`` would drop) and colours it by one scalar:
    ``crack_prob`` on a grey-to-red map over [0, 1], ``crack_id`` by instance (grey = -1), any
    other scalar on viridis over its range, or ``RGB`` for the stored colours.
    :func:`render` is the one off-screen renderer of damagemap (the report uses it too); it writes a
    PNG of ``window_size`` pixels and returns its path. Cameras are given in the PLY's frame and
    units: ``(position, focal_point, view_up)``, each an (x, y, z) triple.
Off-screen rendering needs no display: VTK (>= 9.4) uses EGL, chosen here explicitly when no
``DISPLAY``/``WAYLAND_DISPLAY`` is set so VTK does not try X first.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from damagemap.errors import InputError

CRACK_COLORS = ["#c8c8c8", "#f0b000", "#d01010"]  # grey (no crack) -> amber -> red (crack)
Camera = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def has_display() -> bool:
    """True when an interactive window can open (an X or Wayland display is set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _pyvista():
    if not has_display():
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    return pv


def focus_box(points: np.ndarray, extra: np.ndarray | None = None, *, pad: float = 0.25):
    """(lo, hi) of the box a screenshot frames: the 25-75 % percentile box of ``points`` joined with
    ``extra`` (N, 3) (crack points or skeletons), grown by ``pad`` x its diagonal on each side, so
    far, sparsely seen surroundings (the ground around a pier, out along each camera's footprint)
    stay out of the frame while the structure and every crack stay in."""
    lo, hi = np.percentile(points, 25, axis=0), np.percentile(points, 75, axis=0)
    if extra is not None and len(extra):
        lo, hi = np.minimum(lo, extra.min(axis=0)), np.maximum(hi, extra.max(axis=0))
    grow = pad * float(np.linalg.norm(hi - lo))
    return lo - grow, hi + grow


def focus_camera(lo: np.ndarray, hi: np.ndarray, direction=(1.0, 1.0, 1.0)) -> Camera:
    """Camera looking at the centre of [lo, hi] from ``direction`` (scene frame), view-up +z
    (+y when the direction is near-vertical), far enough for the whole box to fit."""
    d = np.asarray(direction, dtype=np.float64)
    d /= np.linalg.norm(d)
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    up = up - (up @ d) * d
    centre = 0.5 * (np.asarray(lo) + np.asarray(hi))
    diag = float(np.linalg.norm(np.asarray(hi) - np.asarray(lo)))
    return tuple(centre + 2.2 * diag * d), tuple(centre), tuple(up / np.linalg.norm(up))


def default_scalar(poly) -> str | None:
    """``crack_prob`` if present, else ``RGB``, else None (plain surface colour)."""
    for name in ("crack_prob", "RGB"):
        if name in poly.point_data:
            return name
    return None


def _style(poly, scalar: str | None) -> dict:
    """Keyword arguments of ``Plotter.add_mesh`` that colour ``poly`` by ``scalar``."""
    from matplotlib.colors import LinearSegmentedColormap, ListedColormap

    if scalar is None:
        return {"color": "#bdbdbd"}
    if scalar not in poly.point_data:
        available = ", ".join(sorted(poly.point_data.keys())) or "none"
        raise InputError(f"no scalar {scalar!r} in this PLY (available: {available})")
    if scalar == "RGB":
        return {"scalars": "RGB", "rgb": True}
    values = np.asarray(poly.point_data[scalar], dtype=np.float64)
    bar = {"title": scalar, "n_labels": 3, "fmt": "%.2g"}
    if scalar == "crack_prob":
        cmap = LinearSegmentedColormap.from_list("crack", CRACK_COLORS)
        return {"scalars": scalar, "cmap": cmap, "clim": (0.0, 1.0), "scalar_bar_args": bar}
    if scalar == "crack_id":
        top = int(max(values.max(initial=-1), 0))
        palette = [(0.78, 0.78, 0.78)] + [_id_color(i) for i in range(top + 1)]
        return {"scalars": scalar, "cmap": ListedColormap(palette), "clim": (-1.5, top + 0.5),
                "n_colors": top + 2, "show_scalar_bar": False}
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    return {"scalars": scalar, "cmap": "viridis", "clim": (lo, hi if hi > lo else lo + 1.0), "scalar_bar_args": bar}


def _id_color(i: int) -> tuple[float, float, float]:
    from matplotlib import colormaps

    return tuple(colormaps["tab10"](i % 10)[:3])


def render(poly, path: str | Path, *, scalar: str | None = "auto", camera: Camera | None = None,
           lines: list[np.ndarray] | None = None, line_color: str | list[str] = "#1060ff", line_width: float = 4.0,
           window_size: tuple[int, int] = (1200, 900), point_size: float = 3.0,
           title: str | None = None, scalar_bar: bool = True) -> Path:
    """Render ``poly`` (a ``pyvista.PolyData``) off-screen to the PNG ``path``.

    Args:
        scalar: point-data name to colour by; "auto" picks :func:`default_scalar`; None = grey.
        camera: (position, focal_point, view_up) in the data's frame; default: isometric.
        lines: polylines, each (K, 3), drawn on top (crack skeletons), in order (a later one over an
            earlier one).
        line_color: one colour for every line, or one per line.
        point_size: pixels, for clouds (meshes ignore it).
        scalar_bar: show the colour bar of the scalar.
    """
    pv = _pyvista()
    path = Path(path)
    name = default_scalar(poly) if scalar == "auto" else scalar
    style = _style(poly, name)
    if not scalar_bar:
        style["show_scalar_bar"] = False
    plotter = pv.Plotter(off_screen=True, window_size=list(window_size))
    try:
        plotter.set_background("white")
        is_cloud = poly.n_cells == 0 or poly.n_faces == 0
        plotter.add_mesh(poly, point_size=point_size, render_points_as_spheres=False,
                         style="points" if is_cloud else None, smooth_shading=not is_cloud, ambient=0.35,
                         diffuse=0.75, **style)
        lines = lines or []
        colors = [line_color] * len(lines) if isinstance(line_color, str) else list(line_color)
        if len(colors) != len(lines):
            raise ValueError(f"{len(colors)} line colours for {len(lines)} lines")
        for line, color in zip(lines, colors):
            line = np.asarray(line, dtype=np.float64)
            if len(line) >= 2:
                plotter.add_mesh(pv.lines_from_points(line), color=color, line_width=line_width)
        if title:
            plotter.add_text(title, font_size=10, color="black")
        if camera is None:
            plotter.view_isometric()
        else:
            plotter.camera_position = [tuple(map(float, c)) for c in camera]
            plotter.reset_camera_clipping_range()
        path.parent.mkdir(parents=True, exist_ok=True)
        from damagemap.atomic import atomic_path

        with atomic_path(path) as tmp:
            plotter.screenshot(str(tmp))
    finally:
        plotter.close()
    return path


def view(ply: str | Path, *, scalar: str | None = None, screenshot: str | Path | None = None) -> Path | None:
    """Show ``ply`` coloured by ``scalar`` (default: crack_prob, else RGB).

    With ``screenshot`` or without a display, writes a PNG (``screenshot``, or ``<ply>.png`` next to
    the file), framed on the structure and its crack points (:func:`focus_box`), and returns its
    path; otherwise opens an interactive window on the whole file and returns None.
    """
    from damagemap.export.ply import load_polydata

    ply = Path(ply)
    poly = load_polydata(ply)
    if poly.n_points == 0:
        raise InputError("PLY has no points", ply)
    name = default_scalar(poly) if scalar is None else scalar
    try:
        _style(poly, name)
    except InputError as err:
        raise InputError(str(err), ply) from None
    if screenshot is None and has_display():
        pv = _pyvista()
        plotter = pv.Plotter(title=f"damagemap: {ply.name}")
        is_cloud = poly.n_faces == 0
        plotter.add_mesh(poly, point_size=3.0, style="points" if is_cloud else None, **_style(poly, name))
        plotter.show()
        return None
    out = Path(screenshot) if screenshot is not None else ply.with_suffix(".png")
    pts = np.asarray(poly.points)
    hot = pts[np.asarray(poly.point_data["crack_prob"]) >= 0.5] if "crack_prob" in poly.point_data else None
    lo, hi = focus_box(pts, hot)
    return render(poly, out, scalar=name, title=ply.name, camera=focus_camera(lo, hi))
