"""ABM-Nerfacto radiance field (PyTorch): train, render, and depth for ``extract --run``.

Public API (torch is imported only when these are called):

- ``train(scene_dir, out_dir, *, preset="auto", iters=None, device="cpu", resume=False, overrides={}, progress=None)``
- ``render(run_dir, cameras_json, out_dir, *, depth=False, rgb=True, depth_scale=1.0, min_accumulation=0.5)``:
  RGB PNGs and/or z-depth ``.npy`` with ``field_depth.json`` (``extract --depth`` reads it as a field's depth)
- ``render_depth_maps(run_dir, cameras, *, device="cpu", chunk=None, min_accumulation=0.5, scale=1.0, progress=None)``
- ``field_depth_source(depth_dir)``: the manifest of a depth folder ``render`` wrote, or None
- ``PRESETS`` names: nerfacto, modified-1, modified-2, abm, fast, auto.

Module map: encodings (hash grid, SH, contraction), attention, networks (proposal nets, DANN-A/B),
sampling (bins, PDF resampling), rendering (volume rendering), losses (+ metrics), model (the
whole field), frame (scene <-> field similarity, scene analysis), config (presets), checkpoint
(run folder I/O), trainer, inference (render, render_depth_maps).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["train", "render", "render_depth_maps", "field_depth_source", "FIELD_DEPTH_MANIFEST", "PRESET_NAMES"]

PRESET_NAMES = ("auto", "fast", "nerfacto", "modified-1", "modified-2", "abm")


def train(*args, **kwargs):
    from damagemap.field.trainer import train as _train

    return _train(*args, **kwargs)


def render(*args, **kwargs):
    from damagemap.field.inference import render as _render

    return _render(*args, **kwargs)


def render_depth_maps(*args, **kwargs):
    from damagemap.field.inference import render_depth_maps as _rdm

    return _rdm(*args, **kwargs)


#: written by ``render(..., depth=True)`` beside the depth maps: they are a field's, and
#: ``extract --depth`` measures them as ``extract --run`` does (the plane sweep on)
FIELD_DEPTH_MANIFEST = "field_depth.json"


def field_depth_source(depth_dir: str | Path | None) -> dict | None:
    """The manifest of a depth folder :func:`render` wrote from a field, None for other depth."""
    import json

    from damagemap.errors import InputError

    path = Path(depth_dir) / FIELD_DEPTH_MANIFEST if depth_dir is not None else None
    if path is None or not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"unreadable field-depth manifest ({exc})", path) from exc
    if not isinstance(meta, dict) or "run" not in meta:
        raise InputError("field-depth manifest has no 'run'", path)
    return meta
