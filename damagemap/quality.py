"""Quality presets: named points on the measured speed/accuracy front (``--quality``).

A *setting* is a small flat dict; every key is optional and missing keys take the defaults:

- ``stride`` (int, 1): back-project every stride-th depth pixel (``ExtractParams.stride``);
- ``voxel_mm`` (float | None): voxel of the cloud in mm (None = median GSD x stride);
- ``max_views`` (int | None): views used, evenly spaced over the scene (None = all);
- ``masks``: "truth" | "strnet" | "strnet_fine" | "strnet_tta" | "strnet_tta_fine" | "classical"
  -- which crack probabilities are fused (``demo`` and the benchmark make them; ``extract`` fuses
  the masks it is given). ``_tta``: 8-fold test-time augmentation; ``_fine``: ``segment --upscale
  fine`` (thin cracks from a x2 pass, for their widths); plain "strnet" is ``--upscale auto``;
- ``depth``: "truth" | "field" (``demo`` and the benchmark);
- ``field_preset`` (str, "auto") and ``field_iters`` (int, 300): only with ``depth: "field"``, the
  field the benchmark trains on the scene (``damagemap bench trade``, :mod:`damagemap.bench`).

Field settings (preset, iterations) become keys of the same dict when the field's depth is usable
(see docs/benchmarks/trade.md). :data:`PRESETS` holds the three named settings; their measured
time and errors, and the run that chose them, are in docs/benchmarks/trade.md
(``benchmarks/trade.py``).
"""

from __future__ import annotations

from typing import Any, Literal

Quality = Literal["draft", "standard", "survey"]
MASK_SOURCES = ("truth", "strnet", "strnet_fine", "strnet_tta", "strnet_tta_fine", "classical")
DEPTH_SOURCES = ("truth", "field")
KEYS = ("stride", "voxel_mm", "max_views", "masks", "depth", "field_preset", "field_iters")
FIELD_KEYS = ("field_preset", "field_iters")

#: The named presets (chosen on the measured front, docs/benchmarks/trade.md). Measured on unseen
#: toy piers (35 views 480x360, 2 mm/px, seeds 60-62, true depth), session 19 (the session-17
#: weights, crack grids re-voted with cos / GSD^4), median |length err| / |mean-width err|, and CPU s
#: per scene (extract + segmentation) from session 17's quieter host: draft 7.5 CPU s, 3D IoU 0.997,
#: one false crack in 18, 1.97 % / 0.12 mm; standard 29 CPU s, IoU 0.999, 1.56 % / 0.10 mm; survey
#: (8-fold TTA) 103 CPU s, IoU 0.999, 1.47 % / 0.09 mm. Every preset segments with ``--upscale fine``
#: (thin cracks from a x2 pass): session 16's ``auto`` masks gave 2.96 % / 0.63 mm, 2.98 % / 0.42 mm
#: and 2.80 % / 0.35 mm. With true masks they give 1.5 % / 0.06 mm (draft) and 0.95 % / 0.036 mm.
PRESETS: dict[str, dict[str, Any]] = {
    "draft": {"stride": 2, "max_views": 12, "masks": "strnet_fine"},  # a quarter of standard's CPU time
    "standard": {"stride": 1, "max_views": None, "masks": "strnet_fine"},
    "survey": {"stride": 1, "max_views": None, "masks": "strnet_tta_fine"},  # for a GPU: TTA is 8 passes an image
}


def strnet_options(masks: str) -> dict[str, Any]:
    """``segment_images`` options (``tta``, ``upscale``) of a STRNet mask source, e.g. "strnet_tta_fine"."""
    return {"tta": "_tta" in masks, "upscale": "fine" if masks.endswith("_fine") else "auto"}


def check_setting(setting: dict[str, Any]) -> dict[str, Any]:
    """The setting with its defaults filled in; ValueError naming an unknown key or bad value."""
    unknown = set(setting) - set(KEYS) - {"name"}
    if unknown:
        raise ValueError(f"unknown setting key(s) {sorted(unknown)}; expected some of {list(KEYS)}")
    out = {"stride": 1, "voxel_mm": None, "max_views": None, "masks": "strnet", "depth": "truth", **setting}
    if not (isinstance(out["stride"], int) and out["stride"] >= 1):
        raise ValueError(f"stride must be an integer >= 1, got {out['stride']!r}")
    if out["voxel_mm"] is not None and not float(out["voxel_mm"]) > 0:
        raise ValueError(f"voxel_mm must be > 0 or None, got {out['voxel_mm']!r}")
    if out["max_views"] is not None and not (isinstance(out["max_views"], int) and out["max_views"] >= 1):
        raise ValueError(f"max_views must be an integer >= 1 or None, got {out['max_views']!r}")
    if out["masks"] not in MASK_SOURCES:
        raise ValueError(f"masks must be one of {MASK_SOURCES}, got {out['masks']!r}")
    if out["depth"] not in DEPTH_SOURCES:
        raise ValueError(f"depth must be one of {DEPTH_SOURCES}, got {out['depth']!r}")
    if out["depth"] == "field":
        out = {"field_preset": "auto", "field_iters": 300, **out}
        if not (isinstance(out["field_iters"], int) and out["field_iters"] >= 1):
            raise ValueError(f"field_iters must be an integer >= 1, got {out['field_iters']!r}")
    elif any(k in out for k in FIELD_KEYS):
        raise ValueError(f"{[k for k in FIELD_KEYS if k in out]} need depth 'field'")
    return out


def preset(name: str) -> dict[str, Any]:
    """The setting of a named preset (a copy, defaults filled in)."""
    if name not in PRESETS:
        raise ValueError(f"unknown quality {name!r}; expected one of {', '.join(PRESETS)}")
    return check_setting(dict(PRESETS[name]))


def extract_params(setting: dict[str, Any] | str, **overrides):
    """:class:`~damagemap.extract.ExtractParams` of a setting (or preset name); ``overrides``
    (ExtractParams fields, e.g. ``voxel_m`` or ``max_memory_mb``) win over the setting."""
    from damagemap.extract import ExtractParams

    s = preset(setting) if isinstance(setting, str) else check_setting(setting)
    fields = {"stride": s["stride"], "max_views": s["max_views"],
              "voxel_m": None if s["voxel_mm"] is None else float(s["voxel_mm"]) / 1000.0}
    fields.update({k: v for k, v in overrides.items() if v is not None})
    return ExtractParams(**fields)


def label(setting: dict[str, Any]) -> str:
    """A short name of a setting, e.g. ``s2 v12 strnet``."""
    s = check_setting(setting)
    parts = [f"s{s['stride']}"]
    if s["voxel_mm"] is not None:
        parts.append(f"vox{s['voxel_mm']:g}mm")
    parts.append(f"v{s['max_views'] or 'all'}")
    parts.append(s["masks"])
    if s["depth"] != "truth":
        parts.append(f"depth {s['depth']}")
    if s["depth"] == "field":
        parts.append(f"{s['field_preset']} {s['field_iters']} it")
    return " ".join(parts)
