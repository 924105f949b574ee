"""What :mod:`damagemap.cli`'s verbs share and that is not a verb: the help order of the verbs,
option parsing helpers, progress bars, summary printing, and the error handling of ``main``.

Contract: nothing here parses a verb's options or calls the library's stages; the verbs in cli.py
do. Progress bars draw on the terminal (rich); ``stage_bars`` on stderr, the others on stdout as
rich's default. Summaries go to stdout through ``typer.echo``; lengths arrive in scene units and are
printed in mm when the scene is metric (``units == "m"``). :func:`run_app` maps an
:class:`~damagemap.errors.InputError` to one line on stderr and exit status 2, a click usage error
to status 2, an abort to 130, success to 0. rich is imported inside the functions so that
``damagemap --help`` stays fast.
"""

from __future__ import annotations

import contextlib
import math
import sys
import warnings
from collections.abc import Sequence

import typer
import typer.core

from damagemap.errors import InputError
from damagemap.isolate import NativeCrash


def pipeline_order(order: Sequence[str]) -> type[typer.core.TyperGroup]:
    """A click group class whose ``--help`` lists the verbs named in ``order`` first, in that order,
    and the others after them in the order they were defined."""

    class PipelineOrder(typer.core.TyperGroup):
        def list_commands(self, ctx):
            names = list(self.commands)
            rank = {name: i for i, name in enumerate(order)}
            return sorted(names, key=lambda n: (rank.get(n, len(order)), names.index(n)))

    return PipelineOrder


# ---- option parsing -----------------------------------------------------------------------------

def float_pair(text: str, option: str) -> tuple[float, float]:
    """``"LO,HI"`` -> (lo, hi); anything else is a usage error of ``option`` (exit status 2)."""
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise typer.BadParameter(f"expected LO,HI (two numbers), got {text!r}", param_hint=option) from None
    return lo, hi


def check_choice(value: str, choices: Sequence[str], option: str) -> str:
    """``value`` if it is one of ``choices``, else InputError ``--option must be one of ...``."""
    if value not in choices:
        raise InputError(f"{option} must be one of {', '.join(choices)}, got {value!r}")
    return value


def key_values(items: Sequence[str], option: str) -> dict[str, str]:
    """``["a=1", "b = x"]`` -> ``{"a": "1", "b": "x"}``; an item without ``=`` is an InputError."""
    out = {}
    for item in items:
        if "=" not in item:
            raise InputError(f"{option} {item!r}: expected FIELD=VALUE")
        key, value = item.split("=", 1)
        out[key.strip()] = value.strip()
    return out


# ---- progress bars ------------------------------------------------------------------------------

@contextlib.contextmanager
def _stage_tasks(columns, console):
    """Yield ``task(stage, total) -> (bars, task id)``: one rich bar per stage, the display started
    at the first stage, so a verb that fails before any prints nothing but its error line."""
    from rich.progress import Progress

    bars = Progress(*columns, console=console, transient=False)
    tasks: dict[str, int] = {}

    def task(stage: str, total) -> int:
        if not tasks:
            bars.start()
        if stage not in tasks:
            tasks[stage] = bars.add_task(stage, total=total)
        return tasks[stage]

    try:
        yield bars, task
    finally:
        if tasks:
            bars.stop()


@contextlib.contextmanager
def stage_bars(*, console=None):
    """Yield ``progress(stage, fraction)`` that draws one rich progress bar per stage (on stderr,
    or on the rich ``console`` given)."""
    from rich.console import Console
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

    columns = (TextColumn("{task.description:<14}"), BarColumn(), TextColumn("{task.percentage:>5.1f} %"),
               TimeElapsedColumn())
    with _stage_tasks(columns, console or Console(stderr=True)) as (bars, task):
        def progress(stage: str, fraction: float) -> None:
            bars.update(task(stage, 1.0), completed=min(1.0, fraction))

        yield progress


@contextlib.contextmanager
def count_bars(*, console=None):
    """Yield ``progress(stage, done, total)`` that draws one ``done/total`` bar per stage (sfm)."""
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

    columns = (TextColumn("{task.description:<18}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TimeElapsedColumn())
    with _stage_tasks(columns, console) as (bars, task):
        def progress(stage: str, done: int, total: int) -> None:
            bars.update(task(stage, total), completed=done, total=total)

        yield progress


class TaskBar:
    """One rich task: :meth:`advance` by k, :meth:`step` to the next named stage, :meth:`set` done
    of total; :attr:`print` writes above the bar."""

    def __init__(self, bars, task):
        self._bars, self._task = bars, task
        self.print = bars.console.print

    def advance(self, k: int = 1) -> None:
        self._bars.update(self._task, advance=k)

    def step(self, stage: str) -> None:
        self._bars.update(self._task, advance=1, description=stage)

    def set(self, done: float, total: float | None, **fields) -> None:
        self._bars.update(self._task, completed=done, total=total, **fields)

    @property
    def task(self):
        """The rich ``Task`` (``completed``, ``total``, ``description``, ``fields``)."""
        return next(t for t in self._bars.tasks if t.id == self._task)


@contextlib.contextmanager
def task_bar(description: str, total: float | None, *, transient: bool = True, columns: str = "default", console=None,
             **fields):
    """Yield a :class:`TaskBar` of one task. ``columns``: "default" (rich's), or "count" (a label,
    the bar, ``done/total`` and the time; the label is ``description``, with ``fields["unit"]``
    after the count, and ``{task.fields[info]}`` shown when an ``info`` field is given). ``console``:
    a rich Console to draw on (default: rich's, stdout)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    if columns == "default":
        cols: tuple = ()
    elif columns == "count":
        unit = fields.pop("unit", "")
        cols = (TextColumn(description), BarColumn(), TextColumn("{task.completed}/{task.total}" + unit),
                *((TextColumn("{task.fields[info]}"),) if "info" in fields else ()), TimeElapsedColumn())
    else:
        raise ValueError(f"unknown columns {columns!r}; expected default or count")
    with Progress(*cols, transient=transient, console=console) as bars:
        yield TaskBar(bars, bars.add_task(description, total=total, **fields))


# ---- summaries ----------------------------------------------------------------------------------

def mm_units(units: str) -> tuple[float, str]:
    """(factor, name) that print a length of a scene in ``units``: mm for metres, else scene units."""
    return (1000.0, "mm") if units == "m" else (1.0, "scene units")


def echo_extract(res, out) -> None:
    """The summary of ``damagemap extract``: counts, then one line per crack."""
    k, unit = mm_units(res.units)
    typer.echo(f"{res.n_points:,} points, {res.n_crack_points:,} crack points, {len(res.cracks)} cracks -> {out}")
    unsupported, ghosts = res.dropped
    if unsupported or ghosts:
        typer.echo(f"  dropped: {unsupported} trace(s) off their own points or seen by too few views, {ghosts} "
                   "ghost(s) of a longer crack (--min-path-support, --min-views, --ghost-share)")
    for c in res.cracks:
        typer.echo(f"  crack {c['id']}: length {c['length_m'] * k:.1f} {unit}, mean width {c['mean_width_m'] * k:.2f}"
                   f" {unit}, max {c['max_width_m'] * k:.2f} {unit}, class {c['width_class']}"
                   + (f", at {c['gsd_m'] * k:.2f} {unit}/px" if math.isfinite(c.get("gsd_m") or math.nan) else "")
                   + (f" ({c['pieces']} pieces, {c['bridged_m'] * k:.1f} {unit} of gaps bridged)"
                      if c.get("pieces", 1) > 1 else ""))


def echo_mesh(res, out) -> None:
    """The summary of ``damagemap mesh``: size, clean-up, areas (mm² for a metric scene)."""
    u = res.units
    a = 1e6 if u == "m" else 1.0
    au = "mm²" if u == "m" else f"{u}²"
    typer.echo(f"{res.n_vertices:,} vertices, {res.n_faces:,} faces (Poisson depth {res.depth}, spacing "
               f"{res.spacing:.4g} {u}{', normals estimated' if res.normals_estimated else ''}) -> {out}")
    typer.echo(f"removed {res.faces_low_support:,} low-support and {res.faces_small_components:,} small-component faces;"
               f" two-manifold: {res.two_manifold}, boundary edges: {res.boundary_edges}")
    typer.echo(f"area {res.area:.4g} {u}²; crack area {res.crack_area * a:.1f} {au} (probability-weighted), "
               f"{res.crack_area_thresholded * a:.1f} {au} (crack_prob >= 0.5)")


def echo_synth(gt: dict, *, scene: str, views: int, test_views: int, size: tuple[int, int], gsd_mm: float,
               seconds: float, out) -> None:
    """The summary of ``damagemap synth``: the scene, then one line per true crack (mm)."""
    w, h = size
    typer.echo(f"{scene}: {views} views + {test_views} test views at {w}x{h}, {gsd_mm:g} mm/px, "
               f"{len(gt['markers'])} markers, {seconds:.1f} s -> {out}")
    for c in gt["cracks"]:
        typer.echo(f"  crack {c['id']}: {c['orientation']:<10} length {c['length_m'] * 1000:6.0f} mm, width mean "
                   f"{c['mean_width_m'] * 1000:4.1f} max {c['max_width_m'] * 1000:4.1f} mm, faces {','.join(c['faces'])}")


def echo_train(metrics: dict, out) -> None:
    """The summary of ``damagemap train``: steps, time, rays/s, and the held-out scores when there are test views."""
    msg = f"{metrics['step']} steps in {metrics['train_time_s']:.0f} s ({metrics['rays_per_s']:,.0f} rays/s)"
    if "eval" in metrics:
        e = metrics["eval"]
        msg += f"; held-out PSNR {e['psnr']:.2f} dB, SSIM {e['ssim']:.3f} on {e['views']} views"
    if "sparse_depth" in metrics:
        msg += f"; sparse depth prior on {metrics['sparse_depth']['rows']:,} rays"
    typer.echo(f"{msg} -> {out}")


def echo_segment_eval(r: dict, *, threshold: float, tol: float, per_image: bool) -> None:
    """The table of ``damagemap segment-eval``: one row per image (optional), the overall row, the best thresholds."""
    head = f"{'image':<16}{'P':>7}{'R':>7}{'F1':>7}{'mIoU':>7}{'P@tol':>7}{'R@tol':>7}{'F1@tol':>8}"

    def row(n, s) -> str:
        return (f"{n:<16}{s.precision:7.3f}{s.recall:7.3f}{s.f1:7.3f}{s.miou:7.3f}"
                f"{s.precision_tol:7.3f}{s.recall_tol:7.3f}{s.f1_tol:8.3f}")

    typer.echo(head)
    if per_image:
        for n, s in zip(r["names"], r["per_image"]):
            typer.echo(row(n, s))
    typer.echo(row(f"overall ({len(r['names'])})", r["overall"]))
    typer.echo(f"threshold {threshold:g}, tolerance {tol:g} px; best threshold {r['best_threshold']:g} "
               f"(F1 {r['best_f1']:.3f}), best for tolerant F1 {r['best_threshold_tol']:g} (F1@tol {r['best_f1_tol']:.3f})")


# ---- errors and exit status ---------------------------------------------------------------------

@contextlib.contextmanager
def _one_line_warnings():
    """Warnings formatted as ``damagemap: warning: MESSAGE`` (shown where Python shows them, so
    that a caller recording them, pytest say, still does)."""
    before = warnings.formatwarning
    warnings.formatwarning = lambda message, *_args, **_kw: f"damagemap: warning: {message}\n"
    try:
        yield
    finally:
        warnings.formatwarning = before


def run_app(app: typer.Typer, argv: list[str] | None) -> None:
    """Run ``app`` and exit: 0 on success, 2 with one line on stderr for an InputError or a usage
    error, 1 with one line for a worker killed inside native code (:class:`NativeCrash`), the verb's
    own status for ``typer.Exit``, 130 when aborted; other exceptions propagate. A warning the
    library raises prints as one line, ``damagemap: warning: ...``, not Python's file, line and
    source line."""
    try:
        # non-standalone: typer returns the status of typer.Exit and of Ctrl-C (130) instead of exiting
        with _one_line_warnings():
            status = app(args=argv, standalone_mode=False)
    except InputError as err:
        print(f"damagemap: error: {err}", file=sys.stderr)
        sys.exit(2)
    except NativeCrash as err:  # a native library killed a worker process: one line, no useless traceback
        print(f"damagemap: error: {err}", file=sys.stderr)
        sys.exit(1)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except typer.Abort:
        print("damagemap: aborted", file=sys.stderr)
        sys.exit(130)
    except Exception as err:  # click usage errors come here in non-standalone mode
        try:
            from typer._click.exceptions import ClickException  # typer >= 0.2x carries its own click
        except ImportError:
            from click import ClickException

        if isinstance(err, ClickException):
            err.show()
            sys.exit(2)
        raise
    sys.exit(status if isinstance(status, int) else 0)
