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
           lines: list[np.ndarray] | None = None, line_color: str = "#1060ff", line_width: float = 4.0,
           window_size: tuple[int, int] = (1200, 900), point_size: float = 3.0,
           title: str | None = None, scalar_bar: bool = True) -> Path:
    """Render ``poly`` (a ``pyvista.PolyData``) off-screen to the PNG ``path``.

    Args:
        scalar: point-data name to colour by; "auto" picks :func:`default_scalar`; None = grey.
        camera: (position, focal_point, view_up) in the data's frame; default: isometric.
        lines: polylines, each (K, 3), drawn on top (crack skeletons).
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
                         style="points" if is_cloud else None, smooth_shading=not is_cloud, **style)
        for line in lines or []:
            line = np.asarray(line, dtype=np.float64)
            if len(line) >= 2:
                plotter.add_mesh(pv.lines_from_points(line), color=line_color, line_width=line_width)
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
    the file) and returns its path; otherwise opens an interactive window and returns None.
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
    return render(poly, out, scalar=name, title=ply.name)
