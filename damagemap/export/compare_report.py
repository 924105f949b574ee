"""``compare.html``: one self-contained page of a comparison of two inspections (images embedded).

Contract:
    input   a :class:`damagemap.compare.Comparison` (its rows, and the before and after cracks.json
            entries it matched, the after ones in the before frame when registered) and, for the
            overview, the before folder's ``mesh.ply`` or ``cloud.ply`` beside its cracks.json
            (optional: without one the page says so and shows the rest).
    writes  ``OUT/compare.html`` atomically.
The page: what was compared and how (files, units, match distance, the registration's transform
and figures, a warning when it is doubtful), the counts, the rows as ``compare.csv`` has them
(millimetres when metric), two renders of the before structure with every after crack drawn in
its status's colour and the before cracks not found again in blue, and for each changed row (then
the rest, at most ``max_figures``) its before and after courses in their plane with the widths
along them. Every colour is named in a legend, so the page reads in black and white too.
"""

from __future__ import annotations

import datetime as _dt
import html
from pathlib import Path

from damagemap.atomic import write_text
from damagemap.export.report import CSS, _fmt, _geometry, _img, _kv_table
from damagemap.export.report_figures import _unit_scale

MAX_FIGURES = 24
STATUS_COLORS = {"longer": "#ff7f0e", "wider": "#d4b000", "longer, wider": "#e01010", "shorter": "#7a3db8",
                 "narrower": "#b07cd8", "shorter, narrower": "#4b1d80", "unchanged": "#2a9d2a",
                 "new": "#d020d0", "not found again": "#1060ff"}
OTHER_COLOR = "#7a3db8"  # mixed verdicts ("longer, narrower", "shorter, wider")


def status_color(status: str) -> str:
    return STATUS_COLORS.get(status, OTHER_COLOR)


def _rows_table(cmp, k: float, unit: str) -> str:
    nd_l, nd_w = (1, 2) if unit == "mm" else (None, None)
    head = (f"<tr><th>status</th><th>after</th><th>before</th><th>length before ({unit})</th><th>after</th>"
            f"<th>change</th><th>tolerance</th><th>mean width before ({unit})</th><th>after</th><th>change</th>"
            f"<th>± (1 σ)</th><th>max width before</th><th>after</th><th>match distance ({unit})</th></tr>")
    body = []
    for c in cmp.changes:
        sw = f'<span class="swatch" style="background:{status_color(c.status)}"></span>'
        after = "–" if c.after_id is None else f'<a href="#change-{c.after_id}">{c.after_id}</a>'
        body.append(
            f"<tr><td class=\"status\">{sw}{html.escape(c.status)}</td><td>{after}</td>"
            f"<td>{', '.join(map(str, c.before_ids)) or '–'}</td>"
            f"<td>{_fmt(c.length_before, k, nd_l)}</td><td>{_fmt(c.length_after, k, nd_l)}</td>"
            f"<td>{_signed(c.length_change, k, nd_l)}</td><td>{_fmt(c.length_tol, k, nd_l)}</td>"
            f"<td>{_fmt(c.mean_width_before, k, nd_w)}</td><td>{_fmt(c.mean_width_after, k, nd_w)}</td>"
            f"<td>{_signed(c.mean_width_change, k, nd_w)}</td><td>{_fmt(c.width_change_uncertainty, k, nd_w)}</td>"
            f"<td>{_fmt(c.max_width_before, k, nd_w)}</td><td>{_fmt(c.max_width_after, k, nd_w)}</td>"
            f"<td>{_fmt(c.distance, k, nd_w)}</td></tr>")
    return f'<table class="cracks changes"><thead>{head}</thead><tbody>{"".join(body)}</tbody></table>'


def _signed(v, k: float, nd) -> str:
    text = _fmt(v, k, nd)
    return text if v is None or v < 0 else "+" + text


def _span(before, after, k: float, nd: int | None) -> str:
    """"12.0 → 15.5", or the one value there is."""
    if before is not None and after is not None:
        return f"{_fmt(before, k, nd)} → {_fmt(after, k, nd)}"
    return _fmt(after if after is not None else before, k, nd)


def _registration_section(reg: dict | None, k: float, unit: str) -> str:
    if reg is None:
        return "<p>None: the two files were compared in the frame they share.</p>"
    from damagemap.register import GOOD_SCORE

    facts = {"rotation": f"{reg['rotation_deg']:.3f}°", "shift at the structure's centre":
             f"{reg['centre_shift_m'] * k:.1f} {unit}", "fitness (share of points matched)": f"{reg['fitness']:.3f}",
             "rms distance of matched points": f"{reg['rmse_m'] * k:.2f} {unit}",
             "grey-level correlation": f"{reg['colour_corr']:.3f}",
             "score (fitness × correlation)": f"{reg['score']:.3f} (doubtful under {GOOD_SCORE})",
             "voxel": f"{reg['voxel_m'] * k:.1f} {unit}"}
    if reg.get("slide_m"):
        facts["slide along a motion the shapes leave free"] = f"{reg['slide_m'] * k:.1f} {unit}"
    warn = ("" if reg["score"] >= GOOD_SCORE else
            '<p class="warn">Registration doubtful: the clouds may not overlap, or the structure is too '
            "plain to pin down. Check the transform (after_to_before.txt) in CloudCompare before trusting "
            "the rows.</p>")
    matrix = "\n".join(" ".join(f"{v: .6f}" for v in row) for row in reg["transform"])
    return (warn + _kv_table(facts) + "<h3>After-to-before transform (metres; after_to_before.txt)</h3>"
            f'<pre class="settings">{html.escape(matrix)}</pre>')


def _legend(statuses: list[str]) -> str:
    items = "".join(f'<span class="legend"><span class="swatch" style="background:{status_color(s)}"></span>'
                    f"{html.escape(s)}</span>" for s in statuses)
    return f'<p class="caption">{items}</p>'


def _by_id(cracks: list[dict]) -> dict[int, dict]:
    return {int(c["id"]): c for c in cracks}


def _overview(cmp, before_dir: Path, before: dict[int, dict], after: dict[int, dict]) -> tuple[list[bytes | None], str]:
    from damagemap.export import report_figures as figs

    poly, _, _, sources = _geometry(before_dir)
    if poly is None:
        return [None], "no mesh.ply or cloud.ply beside the before cracks.json"
    cracks, colors = [], []
    for row in cmp.changes:
        picks = [after[row.after_id]] if row.after_id is not None else [before[i] for i in row.before_ids]
        cracks += picks
        colors += [status_color(row.status)] * len(picks)
    scalar = "RGB" if "RGB" in poly.point_data else None
    pngs = [figs.overview_png(poly, cracks, direction=d, window_size=(800, 620), colors=colors, scalar=scalar)
            for d in figs.OVERVIEW_DIRECTIONS]
    return pngs, f"the before {sources[0].name}"


def _figures(cmp, before: dict[int, dict], after: dict[int, dict], k: float, unit: str, max_figures: int) -> str:
    from damagemap.export.report_figures import change_png

    units = cmp.units
    nd_l, nd_w = (1, 2) if units == "m" else (None, None)
    order = sorted(cmp.changes, key=lambda c: (c.status == "unchanged", -(c.length_after or c.length_before or 0)))
    blocks = []
    for row in order[:max_figures]:
        a = after.get(row.after_id) if row.after_id is not None else None
        name = f"after {row.after_id}" if a is not None else f"before {', '.join(map(str, row.before_ids))}"
        title = f"{name}: {row.status}; length {_span(row.length_before, row.length_after, k, nd_l)} {unit}, " \
                f"mean width {_span(row.mean_width_before, row.mean_width_after, k, nd_w)} {unit}"
        png = change_png([before[i] for i in row.before_ids], a, color=status_color(row.status), units=units)
        anchor = f"change-{row.after_id}" if a is not None else f"lost-{'-'.join(map(str, row.before_ids))}"
        blocks.append(f'<section class="crack" id="{anchor}"><h3>{html.escape(title)}</h3>'
                      + _img(png, f"courses and widths of {name}", "change") + "</section>")
    more = len(order) - len(blocks)
    tail = f'<p class="caption">{more} more unchanged row(s) not drawn.</p>' if more > 0 else ""
    return "".join(blocks) + tail if blocks else "<p>No cracks in either inspection.</p>"


def write_compare_report(out: str | Path, cmp, *, max_figures: int = MAX_FIGURES, progress=None) -> Path:
    """Write ``out/compare.html`` for ``cmp`` (:func:`damagemap.compare.compare_files`); return its path."""
    step = progress or (lambda name: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metric = cmp.units == "m"
    k, unit = _unit_scale(cmp.units)
    counts = cmp.to_dict()["counts"]
    before, after = _by_id(cmp.before_cracks), _by_id(cmp.after_cracks)
    step("overview")
    overviews, source = _overview(cmp, Path(cmp.before).parent, before, after)
    step("figures")
    figures = _figures(cmp, before, after, k, unit, max_figures)
    shown = [s for s in STATUS_COLORS if any(c.status == s for c in cmp.changes)]
    shown += sorted({c.status for c in cmp.changes} - set(STATUS_COLORS))
    note = "" if metric else (f'<p class="warn">Not metric: every length is in {html.escape(cmp.units)}; two '
                              "reconstructions' scene units agree only when they share poses or markers.</p>")
    facts = {"before": cmp.before, "after": cmp.after, "units": cmp.units,
             "match distance": f"{cmp.max_distance * k:g} {unit} (median distance of a before course to an after one)",
             "rows": len(cmp.changes), **{s: n for s, n in counts.items() if n}}
    body = f"""<h1>Crack comparison</h1>
<p class="meta">Generated {_dt.datetime.now(_dt.timezone.utc):%Y-%m-%d %H:%M UTC} by damagemap compare.
A length changed when it moved by more than the tolerance (four times the coarser ground-sampling
distance); a mean width when it moved by more than two combined standard uncertainties.</p>{note}
<h2>What was compared</h2>{_kv_table(facts)}
<h2>Registration</h2>{_registration_section(cmp.registration, k, unit)}
<h2>Rows ({len(cmp.changes)})</h2>{_rows_table(cmp, k, unit)}
<h2>Structure</h2><p class="caption">Each after crack in its status's colour, each before crack not found
again in blue, over {html.escape(source)}; two opposite views.</p>{_legend(shown)}
<div class="pair">{"".join(_img(o, "overview render", "overview") for o in overviews)}</div>
<h2>Each change</h2><p class="caption">Left: the before course(s) in black over the after course in its
status's colour, in their plane; growth at a tip shows as colour past the black. Right: the widths along
the after course, the before widths (dashed) placed where their vertices lie on it.</p>{figures}"""
    page = (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>damagemap comparison</title>"
            f"<style>{CSS}{EXTRA_CSS}</style></head><body>{body}</body></html>\n")
    step("write")
    path = out / "compare.html"
    write_text(path, page)
    return path


EXTRA_CSS = """
.swatch{display:inline-block;width:11px;height:11px;margin-right:5px;border:1px solid #555;vertical-align:middle}
.legend{margin-right:14px;white-space:nowrap}td.status{text-align:left;white-space:nowrap}img.change{width:100%}
"""
