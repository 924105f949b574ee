"""``report``: one self-contained ``report.html`` (images embedded) an inspector can hand on.

Contract:
    reads   ``OUT/cracks.json`` (required, DESIGN.md contract), ``OUT/summary.json`` (optional:
            n_images, units, scale_source, poses, pose_warning, input_checks (its warnings shown),
            settings, timings_s as written by extract),
            ``OUT/mesh.ply`` (optional, overview and per-crack area on the mesh) and
            ``OUT/cloud.ply`` (optional, overview when there is no mesh, close-ups).
    writes  ``OUT/report.html`` atomically (and ``OUT/report.pdf`` with ``pdf=True`` when Debian's
            chromium is installed). The page carries printable CSS (A4, no page breaks inside a
            crack), so a browser's print-to-PDF gives a clean document too.
Lengths are shown in millimetres when ``units == "m"``, else in scene units with a note saying so.
Each crack is classed against the chosen code limit with its width uncertainty: "within" when
``max + uncertainty <= limit``, "exceeds" when ``max - uncertainty > limit``, else "borderline".
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from damagemap.atomic import atomic_path, read_json, write_text
from damagemap.errors import InputError

# Tolerable / limiting crack widths (metres). ACI 224R-01 Table 4.1; EN 1992-1-1 Table 7.1N (w_max).
WIDTH_LIMITS: dict[str, dict] = {
    "en1992": {"label": "EN 1992-1-1 Table 7.1N", "default": "XC2-XC4",
               "limits": {"X0-XC1": 0.4e-3, "XC2-XC4": 0.3e-3, "XD-XS": 0.3e-3, "prestressed": 0.2e-3}},
    "aci224r": {"label": "ACI 224R-01 Table 4.1", "default": "humid",
                "limits": {"dry-air": 0.41e-3, "humid": 0.30e-3, "deicing": 0.18e-3, "seawater": 0.15e-3,
                           "water-retaining": 0.10e-3}},
}
MAX_CLOSEUPS = 24


def width_limit(code: str, exposure: str | None = None) -> tuple[float, str]:
    """(limit in metres, label) for ``code`` ("en1992" or "aci224r") and its ``exposure`` key."""
    if code not in WIDTH_LIMITS:
        raise InputError(f"unknown code {code!r} (choose from {', '.join(WIDTH_LIMITS)})")
    spec = WIDTH_LIMITS[code]
    exposure = exposure or spec["default"]
    if exposure not in spec["limits"]:
        raise InputError(f"unknown exposure {exposure!r} for {code} (choose from {', '.join(spec['limits'])})")
    limit = spec["limits"][exposure]
    return limit, f"{spec['label']}, {exposure}: {limit * 1e3:.2f} mm"


def classify(max_width: float | None, uncertainty: float | None, limit: float) -> str:
    """'within', 'borderline' or 'exceeds' the limit given the width uncertainty (same units)."""
    if max_width is None:
        return "n/a"
    u = abs(uncertainty or 0.0)
    if max_width + u <= limit:
        return "within"
    if max_width - u > limit:
        return "exceeds"
    return "borderline"


def load_inputs(out_dir: Path) -> dict:
    """cracks.json (required) and summary.json (optional) of ``out_dir``; InputError when unusable."""
    path = out_dir / "cracks.json"
    if not path.is_file():
        raise InputError("no cracks.json here (run `damagemap extract` first)", out_dir)
    cracks_doc = read_json(path)
    if not isinstance(cracks_doc, dict) or not isinstance(cracks_doc.get("cracks"), list):
        raise InputError('expected an object with a "cracks" list', path)
    for i, c in enumerate(cracks_doc["cracks"]):
        missing = [k for k in ("id", "length_m", "max_width_m", "mean_width_m", "centroid") if k not in c]
        if missing:
            raise InputError(f"crack #{i} lacks {', '.join(missing)}", path)
    summary = {}
    spath = out_dir / "summary.json"
    if spath.is_file():
        summary = read_json(spath)
    return {"cracks": cracks_doc, "summary": summary}


def _data_uri(png: bytes | None) -> str:
    return "" if png is None else "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _img(png: bytes | None, alt: str, cls: str = "") -> str:
    if png is None:
        return f'<p class="missing">({html.escape(alt)}: not available)</p>'
    return f'<img class="{cls}" alt="{html.escape(alt)}" src="{_data_uri(png)}">'


def _fmt(v, k: float = 1.0, nd: int | None = 2) -> str:
    """``v * k`` with ``nd`` decimals, or 4 significant digits when ``nd`` is None."""
    if v is None:
        return "–"
    return f"{v * k:.4g}" if nd is None else f"{v * k:.{nd}f}"


def _mesh_areas(mesh_ply: Path) -> dict[int, float]:
    from damagemap.export.mesh import crack_areas
    from damagemap.export.ply import read_ply

    data = read_ply(mesh_ply)
    sc = data["scalars"]
    if data["faces"] is None or "crack_prob" not in sc:
        return {}
    _, _, by_id = crack_areas(data["points"], data["faces"], np.asarray(sc["crack_prob"], np.float64),
                              np.asarray(sc["crack_id"]) if "crack_id" in sc else None)
    return by_id


def _crack_rows(cracks: list[dict], *, units: str, limit: float, mesh_area: dict[int, float]) -> str:
    metric = units == "m"
    k, u = (1000.0, "mm") if metric else (1.0, units)
    nd_len, nd_w, nd_a = (1, 2, 0) if metric else (None, None, None)
    rows = []
    for c in cracks:
        unc = c.get("width_uncertainty_m")
        cls = classify(c.get("max_width_m"), unc, limit) if metric else "n/a (not metric)"
        pm = "" if unc is None else f" ± {_fmt(unc, k, nd_w)}"
        cen = ", ".join(f"{v:.3f}" for v in c["centroid"])
        area = mesh_area.get(int(c["id"]))
        pieces = int(c.get("pieces") or 1)
        linked = (f'<br><small>{pieces} pieces, {_fmt(c.get("bridged_m") or 0.0, k, nd_len)} bridged</small>'
                  if pieces > 1 else "")
        rows.append(
            f'<tr class="crack-row" id="row-{c["id"]}"><td>{c["id"]}</td><td>{_fmt(c["length_m"], k, nd_len)}{linked}</td>'
            f'<td>{_fmt(c["max_width_m"], k, nd_w)}{pm}</td><td>{_fmt(c["mean_width_m"], k, nd_w)}{pm}</td>'
            f'<td>{_fmt(c.get("orientation_deg"), 1.0, 0)}°</td>'
            f'<td>{html.escape(str(c.get("width_class", "–")))}</td><td class="cls-{cls.split()[0]}">{cls}</td>'
            f'<td>({cen})</td><td>{"–" if area is None else _fmt(area, k * k, nd_a)}</td>'
            f'<td>{c.get("n_points", "–")}</td><td>{c.get("n_views", "–")}</td>'
            f'<td>{"–" if c.get("gsd_m") is None else _fmt(c["gsd_m"], k, nd_w)}</td></tr>')
    head = (f"<tr><th>id</th><th>length ({u})</th><th>max width ({u})</th><th>mean width ({u})</th>"
            f"<th>orientation</th><th>class (measure)</th><th>vs limit</th><th>centroid x, y, z ({units})</th>"
            f"<th>area on mesh ({u}²)</th><th>points</th><th>views</th>"
            f'<th title="ground-sampling distance of the views that measured the crack, weighted as their '
            f'votes: the resolution it was measured at">GSD ({u}/px)</th></tr>')
    table = f'<table class="cracks"><thead>{head}</thead><tbody>{"".join(rows)}</tbody></table>'
    fine = [c["id"] for c in cracks if c.get("gsd_m") and c.get("max_width_m") is not None
            and c["max_width_m"] < c["gsd_m"]]
    if fine:
        many = len(fine) > 1
        table += (f'<p class="caption">Crack{"s" if many else ""} {", ".join(map(str, fine))}: narrower than one '
                  f"pixel of the views that measured {'them' if many else 'it'} (GSD column), so {'their' if many else 'its'} "
                  "widths rest on how the masks' probabilities grade across a pixel; photograph closer to measure "
                  f"{'them' if many else 'it'}.</p>")
    return table


def _kv_table(items: dict) -> str:
    rows = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in items.items())
    return f'<table class="kv">{rows}</table>'


def _geometry(out_dir: Path):
    """(overview PolyData or None, close-up PolyData or None, spacing, source names)."""
    from damagemap.export.mesh import cloud_spacing
    from damagemap.export.ply import load_polydata

    mesh = out_dir / "mesh.ply"
    cloud = out_dir / "cloud.ply"
    overview_src = mesh if mesh.is_file() else cloud if cloud.is_file() else None
    closeup_src = cloud if cloud.is_file() else overview_src
    overview = load_polydata(overview_src) if overview_src else None
    close = overview if closeup_src == overview_src else load_polydata(closeup_src)
    spacing = 0.0
    if close is not None and close.n_points > 1:
        pts = np.asarray(close.points)
        sample = pts[np.random.default_rng(0).choice(len(pts), min(len(pts), 20000), replace=False)]
        spacing = cloud_spacing(sample) * np.sqrt(len(sample) / len(pts))
    return overview, close, spacing, (overview_src, closeup_src)


def _scene_section(summary: dict, cracks_doc: dict, units: str) -> str:
    facts = {"scene": summary.get("scene", cracks_doc.get("scene", "–")),
             "images": summary.get("n_images", "–"), "units": units,
             **({"images with pixels masked out": summary["n_masked_images"]} if summary.get("n_masked_images") else {}),
             "scale source": summary.get("scale_source", "–"),
             **({"poses": summary["poses"]} if summary.get("poses") else {}),
             "points in cloud": summary.get("n_points", "–"), "cracks": len(cracks_doc["cracks"])}
    if summary.get("spacing_m") is not None:
        facts["point spacing"] = f"{summary['spacing_m'] * 1e3:.2f} mm" if units == "m" else summary["spacing_m"]
    if "n_unsupported" in summary or "n_ghosts" in summary:  # the measure stage's ghost rules
        facts["traces dropped"] = (f"{summary.get('n_unsupported', 0)} off their own points or seen by too few views, "
                                   f"{summary.get('n_ghosts', 0)} ghosts of a longer crack")
    if summary.get("n_linked"):
        facts["pieces linked"] = f"{summary['n_linked']} gap(s) bridged between pieces of one crack"
    agreement = (summary.get("input_checks") or {}).get("depth_agreement") or {}
    if agreement.get("contradicted") is not None:
        facts["depth between views"] = (f"{agreement['agree']:.0%} of {agreement['comparisons']:,} comparisons "
                                        f"agree, {agreement['contradicted']:.2%} contradict (one view sees "
                                        f"past another's surface)")
    timings = summary.get("timings_s") or {}
    settings = summary.get("settings") or cracks_doc.get("params") or {}
    parts = [_kv_table(facts)]
    if timings:
        parts.append("<h3>Timings</h3>" + _kv_table({k: f"{v:.1f} s" for k, v in timings.items()
                                                     if isinstance(v, (int, float))}))
    if settings:
        parts.append("<h3>Settings</h3><pre class=\"settings\">"
                     + html.escape(json.dumps(settings, indent=1, default=str)) + "</pre>")
    return "".join(parts)


def write_report(out_dir: str | Path, *, scene_summary: dict | None = None, code: str = "en1992",
                 exposure: str | None = None, max_closeups: int = MAX_CLOSEUPS, pdf: bool = False,
                 progress=None) -> Path:
    """Write ``out_dir/report.html`` from the outputs of extract (and mesh); return its path.

    Args:
        scene_summary: overrides/extends summary.json (keys n_images, units, scale_source,
            settings, timings_s, scene).
        code, exposure: the crack-width limit the table classes against (:data:`WIDTH_LIMITS`).
        max_closeups: close-up renders for at most this many cracks (the longest); the table and the
            width profiles always cover every crack.
        pdf: also print ``report.pdf`` with headless chromium (InputError if chromium is absent).
        progress: optional callable ``progress(stage_name)``.
    """
    from damagemap.export import report_figures as figs

    out_dir = Path(out_dir)
    step = progress or (lambda name: None)
    step("read")
    inputs = load_inputs(out_dir)
    cracks_doc, summary = inputs["cracks"], {**inputs["summary"], **(scene_summary or {})}
    cracks = sorted(cracks_doc["cracks"], key=lambda c: int(c["id"]))
    units = str(summary.get("units") or cracks_doc.get("units") or "scene units")
    limit, limit_label = width_limit(code, exposure)
    overview_poly, close_poly, spacing, sources = _geometry(out_dir)
    mesh_area = _mesh_areas(out_dir / "mesh.ply") if (out_dir / "mesh.ply").is_file() else {}

    step("overview")
    overviews = [figs.overview_png(overview_poly, cracks, direction=d, window_size=(800, 620))
                 for d in figs.OVERVIEW_DIRECTIONS] if overview_poly is not None else [None]
    step("close-ups")
    longest = {int(c["id"]) for c in sorted(cracks, key=lambda c: -(c["length_m"] or 0))[:max_closeups]}
    blocks = []
    for c in cracks:
        close = (figs.closeup_png(close_poly, c, spacing=spacing)
                 if close_poly is not None and int(c["id"]) in longest else None)
        prof = figs.width_profile_png(c, units=units, limit_m=limit, limit_label=limit_label)
        cid = c["id"]
        blocks.append(f'<section class="crack" id="crack-{cid}"><h3>Crack {cid}</h3><div class="pair">'
                      + _img(close, f"close-up of crack {cid}", "closeup")
                      + _img(prof, f"width profile of crack {cid}", "profile") + "</div></section>")
    step("plots")
    hist = figs.width_histogram_png(cracks, units=units, limit_m=limit, limit_label=limit_label)
    note = "" if units == "m" else (f'<p class="warn">The scene is not metric: every length is in {html.escape(units)}'
                                    ", and no code limit applies.</p>")
    if summary.get("pose_warning"):
        note += f'<p class="warn">Camera poses doubtful: {html.escape(summary["pose_warning"])}.</p>'
    for warning in (summary.get("input_checks") or {}).get("warnings") or []:
        note += f'<p class="warn">Inputs doubtful: {html.escape(warning)}.</p>'
    none = '<p class="nocracks">No cracks were found.</p>' if not cracks else ""
    src = ", ".join(sorted({p.name for p in sources if p is not None})) or "no geometry file"
    overview_imgs = "".join(_img(o, "overview render", "overview") for o in overviews)
    body = f"""<h1>Crack inspection report</h1>
<p class="meta">Generated {_dt.datetime.now(_dt.timezone.utc):%Y-%m-%d %H:%M UTC} by damagemap from
{html.escape(str(out_dir.resolve()))}. Width limit: {html.escape(limit_label)}.</p>{note}
<h2>Scene</h2>{_scene_section(summary, cracks_doc, units)}
<h2>Cracks ({len(cracks)})</h2>{none}{_crack_rows(cracks, units=units, limit=limit, mesh_area=mesh_area)}
<h2>Structure</h2><p class="caption">Coloured by crack probability (grey 0 → red 1), skeletons in blue;
from {html.escape(src)}; two opposite views.</p><div class="pair">{overview_imgs}</div>
<h2>Width distribution</h2>{_img(hist, "width histogram", "hist")}
<h2>Each crack</h2>{"".join(blocks) if blocks else "<p>None.</p>"}"""
    page = f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>damagemap report</title>" \
           f"<style>{CSS}</style></head><body>{body}</body></html>\n"
    step("write")
    out = out_dir / "report.html"
    write_text(out, page)
    if pdf:
        html_to_pdf(out, out_dir / "report.pdf")
    return out


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    return None


def chromium_args(exe: str, profile: str) -> list[str]:
    """Headless chromium flags that work as root, offline, without a GPU or display."""
    return [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}"]


def html_to_pdf(html_path: Path, pdf_path: Path, *, timeout_s: float = 120.0) -> Path:
    """Print ``html_path`` to ``pdf_path`` with headless chromium (printable CSS applies)."""
    exe = find_chromium()
    if exe is None:
        raise InputError("chromium not found: install it (make sysdeps) or leave out --pdf")
    with tempfile.TemporaryDirectory() as profile, atomic_path(pdf_path) as tmp:
        subprocess.run(chromium_args(exe, profile) + ["--no-pdf-header-footer", f"--print-to-pdf={tmp}",
                                                      html_path.resolve().as_uri()],
                       check=True, capture_output=True, timeout=timeout_s)
    return pdf_path


CSS = """
body{font-family:"DejaVu Sans",Helvetica,Arial,sans-serif;margin:24px auto;max-width:1150px;color:#222;font-size:14px}
h1{font-size:24px;margin-bottom:4px}h2{font-size:18px;border-bottom:2px solid #c02020;padding-bottom:2px;margin-top:28px}
h3{font-size:15px;margin:14px 0 6px}.meta,.caption{color:#555;font-size:12px}
.warn{background:#fff3cd;border:1px solid #e0c060;padding:6px 10px}.nocracks{font-weight:bold;color:#206020}
table{border-collapse:collapse;margin:6px 0}td,th{border:1px solid #bbb;padding:3px 7px;text-align:right;font-size:12px}
th{background:#f0f0f0}table.kv th{text-align:left}table.kv td{text-align:left}
.cls-exceeds{background:#f8d0d0;font-weight:bold}.cls-borderline{background:#fbe9c0}.cls-within{background:#d8f0d8}
img{max-width:100%;border:1px solid #ddd}img.overview{width:49%}img.closeup{width:48%}img.profile{width:50%}
.pair{display:flex;gap:10px;align-items:flex-start}pre.settings{font-size:10px;background:#f7f7f7;padding:6px;
max-height:260px;overflow:auto;white-space:pre-wrap}.missing{color:#888;font-style:italic;width:48%}
@page{size:A4;margin:12mm}
@media print{body{margin:0;max-width:none;font-size:11px}pre.settings{max-height:none;overflow:visible}
section.crack,table.kv,img{break-inside:avoid;page-break-inside:avoid}h2{break-after:avoid}}
"""
