"""ABM-Nerfacto radiance field (PyTorch): train, render, and depth for ``extract --run``.

Public API (torch is imported only when these are called):

- ``train(scene_dir, out_dir, *, preset="auto", iters=None, device="cpu", resume=False, overrides={}, progress=None)``
- ``render(run_dir, cameras_json, out_dir, *, depth=False)``
- ``render_depth_maps(run_dir, cameras, *, device="cpu", chunk=4096, min_accumulation=0.5, scale=1.0, progress=None)``
- ``PRESETS`` names: nerfacto, modified-1, modified-2, abm, fast, auto.

Module map: encodings (hash grid, SH, contraction), attention, networks (proposal nets, DANN-A/B),
sampling (bins, PDF resampling), rendering (volume rendering), losses (+ metrics), model (the
whole field), frame (scene <-> field similarity, scene analysis), config (presets), checkpoint
(run folder I/O), trainer, inference (render, render_depth_maps).
"""

from __future__ import annotations

__all__ = ["train", "render", "render_depth_maps", "PRESET_NAMES"]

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
