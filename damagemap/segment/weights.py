"""STRNet weight files: ``{"format": "damagemap-strnet/1", "state_dict": {name: fp16 tensor},
"meta": {...}}`` written with ``torch.save`` and read with ``torch.load(weights_only=True)`` (no
pickled code runs). ``meta["logit_bias"]`` (set by calibration on training images) is attached
to the loaded model as ``model.logit_bias`` and subtracted from its logits at inference. ``meta["fullres"]`` (absent = 0) builds ``STRNet(fullres=C)``, the optional full-resolution
refiner. ``meta["se_context"]`` (input px each SE block averages over, set when the file is trained
or calibrated; absent = 0, the whole window, as every file made before session 17 was calibrated)
builds ``STRNet(se_context=PX)``, and ``meta["width"]`` (absent = 1) ``STRNet(width=W)``. ``DEFAULT_WEIGHTS`` is the file shipped with the package (trained by the
command in docs/segment.md); nothing is downloaded. ``PACKAGED`` names the shipped files, so a
``weights`` argument may be a path or one of these names (:func:`resolve_weights`):

* ``default``: ``strnet.pt``, concrete *and* asphalt, toy-scene widths (what ``extract`` uses);
* ``crackforest``: ``strnet_crackforest.pt``, trained on CrackForest images alone, for pavement
  imagery like CrackForest's (better strict F1 there; it has never seen a toy scene).
"""

from __future__ import annotations

from pathlib import Path

from damagemap.errors import InputError

FORMAT = "damagemap-strnet/2"          # the octave-shifted STRNet (damagemap.segment.model)
LEGACY_FORMAT = "damagemap-strnet/1"   # the first session's STRNet (damagemap.segment.legacy)
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "strnet.pt"
PACKAGED = {"default": DEFAULT_WEIGHTS, "crackforest": DEFAULT_WEIGHTS.with_name("strnet_crackforest.pt")}


def resolve_weights(path: str | Path | None) -> Path:
    """The weight file meant by ``path``: None -> the default file; a name of ``PACKAGED`` that is
    not an existing file -> that shipped file; anything else -> itself."""
    if path is None:
        return DEFAULT_WEIGHTS
    path = Path(path)
    return PACKAGED[str(path)] if str(path) in PACKAGED and not path.exists() else path


def save_weights(model, path: str | Path, *, meta: dict | None = None, half: bool = True) -> None:
    """Write the model's state_dict (fp16 floats when ``half``) atomically."""
    import torch

    from damagemap.atomic import atomic_path

    sd = {k: (v.detach().half() if half and v.is_floating_point() else v.detach()).cpu().clone()
          for k, v in model.state_dict().items()}
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, "state_dict": sd, "meta": dict(meta or {})}, tmp)


def load_model(path: str | Path | None = None, *, device: str = "cpu"):
    """An eval-mode :class:`STRNet` on ``device`` from a weight file (default: the shipped one).

    A missing, truncated, foreign or mismatched file raises InputError naming it.
    """
    import torch

    path = resolve_weights(path)
    if not path.is_file():
        raise InputError("weights file not found", path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated zip, random bytes, pickled code: all unusable
        raise InputError(f"not a readable weights file ({err.__class__.__name__})", path) from None
    if not isinstance(blob, dict) or blob.get("format") not in (FORMAT, LEGACY_FORMAT) \
            or not isinstance(blob.get("state_dict"), dict):
        raise InputError(f"not a damagemap STRNet weights file (expected format {FORMAT})", path)
    meta = blob.get("meta", {})
    if blob["format"] == LEGACY_FORMAT:
        from damagemap.segment.legacy import STRNetV1

        model = STRNetV1()
    else:
        from damagemap.segment.model import STRNet

        # a file without the key predates session 17: its cut was fitted with SE over the whole window
        model = STRNet(fullres=int(meta.get("fullres", 0)), se_context=int(meta.get("se_context", 0)),
                       width=float(meta.get("width", 1.0)))
    sd = {k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as err:
        first = str(err).splitlines()[0]
        raise InputError(f"weights do not fit this STRNet ({first})", path) from None
    model.logit_bias = float(meta.get("logit_bias", 0.0))  # see calibrate.calibrate_threshold
    model.upscale_bias = {str(k): float(v) for k, v in meta.get("upscale_bias", {}).items()}
    # trained on zoomed (wide) windows: upscale="auto" may shrink images of wide cracks (segment/scale.py)
    model.trained_wide = float(meta.get("config", {}).get("wide_fraction", 0.0) or 0.0) > 0
    return model.eval().to(device)


def weights_meta(path: str | Path | None = None) -> dict:
    import torch

    path = resolve_weights(path)
    return dict(torch.load(path, map_location="cpu", weights_only=True).get("meta", {}))
