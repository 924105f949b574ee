"""Run folder I/O: ``config.json``, ``frame.json``, ``checkpoint.pt``, ``metrics.json``.

``checkpoint.pt`` is a ``torch.save`` of plain containers only (tensors, numbers, strings), loaded
with ``weights_only=True``: ``{"format", "config" (dict), "step", "elapsed_s", "model", "optim",
"num_images"}``. Every problem (missing, truncated, another preset or version) raises
:class:`~damagemap.errors.InputError` naming the file. Writes are atomic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from damagemap.atomic import atomic_path, read_json, write_json
from damagemap.errors import InputError
from damagemap.field.config import CONFIG_VERSION, FieldConfig
from damagemap.field.frame import FieldFrame

FORMAT = "damagemap-field"
CHECKPOINT = "checkpoint.pt"
# Fields that change the shapes of the parameters: a checkpoint must match them to be resumed.
STRUCTURAL = ("levels", "features", "log2_table", "base_res", "max_res", "hidden", "layers", "hidden_color",
              "layers_color", "geo_features", "appearance_dim", "sh_degree", "attention", "heads", "proposal_levels",
              "proposal_log2_table", "proposal_max_res_1", "proposal_max_res_2", "proposal_hidden",
              "contract", "background")


def save_checkpoint(run_dir: Path, *, cfg: FieldConfig, step: int, elapsed_s: float, model, optim,
                    num_images: int) -> None:
    import torch

    payload = {"format": FORMAT, "config": cfg.to_dict(), "step": int(step), "elapsed_s": float(elapsed_s),
               "model": model.state_dict(), "optim": optim.state_dict() if optim is not None else {},
               "num_images": int(num_images)}
    with atomic_path(Path(run_dir) / CHECKPOINT) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(run_dir: Path) -> dict[str, Any]:
    import pickle
    import zipfile

    import torch

    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        raise InputError("no field checkpoint here (train first)", path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile, pickle.UnpicklingError) as err:
        raise InputError(f"corrupt or truncated checkpoint ({type(err).__name__})", path) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise InputError("not a damagemap field checkpoint", path)
    cfg_dict = payload.get("config")
    if not isinstance(cfg_dict, dict) or cfg_dict.get("version") != CONFIG_VERSION:
        raise InputError(f"checkpoint from another version (config version {cfg_dict.get('version') if isinstance(cfg_dict, dict) else '?'}, "
                         f"this damagemap reads {CONFIG_VERSION})", path)
    payload["config"] = FieldConfig.from_dict(cfg_dict, source=str(path))
    return payload


def check_compatible(saved: FieldConfig, wanted: FieldConfig, path: Path) -> None:
    """Raise when ``saved`` (from a checkpoint) cannot continue as ``wanted``."""
    diff = [k for k in STRUCTURAL if getattr(saved, k) != getattr(wanted, k)]
    if saved.preset != wanted.preset or diff:
        what = f"preset {saved.preset!r}, asked {wanted.preset!r}" if saved.preset != wanted.preset else ", ".join(diff)
        raise InputError(f"checkpoint was trained with another configuration ({what}); use another --out", path)


def write_frame(run_dir: Path, frame: FieldFrame) -> None:
    write_json(Path(run_dir) / "frame.json", frame.to_json())


def read_frame(run_dir: Path) -> FieldFrame:
    path = Path(run_dir) / "frame.json"
    if not path.exists():
        raise InputError("frame.json missing (not a training run folder)", path)
    return FieldFrame.from_json(read_json(path), source=str(path))
