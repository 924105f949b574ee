"""Decision thresholds (cuts) of STRNet weight files, fitted on *training* images and stored in them.

``calibrate_threshold(weights, data, ...)`` fits the x1 cut: ``meta["logit_bias"]`` = logit(t),
which inference subtracts from the logits, so the shipped probabilities are 0.5 at t.
``calibrate_upscale_threshold(weights, data, upscale=S, ...)`` fits the cut of ``--upscale S``
relative to it: ``meta["upscale_bias"]["S"]``. Either fits for F1 (strict + 2-px, on ``data``) or
for width (the toy training pairs' predicted crack area = their true area, ``for_width``), with
the SE context the network runs under (``meta["se_context"]``). The commands that made the
shipped cuts are in docs/segment.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable


def calibrate_threshold(weights: str | Path, data: str | Path, *, stems: str | None = None,
                        toy_pairs: str | None = None, thresholds=None, for_width: bool = False,
                        se_context: int | None = None, log: Callable[[str], None] | None = print) -> float:
    """Fit the decision threshold on *training* images and store it in the weights file.

    Focal-Tversky with alpha > beta biases probabilities upwards (misses cost more), so 0.5 is not
    the best cut. The threshold t maximising (strict F1 + 2-px F1) over ``data``/``stems`` (plus,
    with equal weight, the same sum over the toy training pairs of the seeds ``toy_pairs``, see
    :func:`damagemap.segment.train.render_toy_pairs`) is found and ``meta["logit_bias"] = logit(t)``
    is written; inference subtracts it from the logits, so the shipped probabilities are 0.5 at t.
    Returns t.

    ``for_width`` (needs ``toy_pairs``): t is instead the cut at which the toy pairs' predicted
    crack area equals their true area. Their masks are exact (hand labels are wider than the
    cracks), so masks cut there measure widths without bias, which is what ``extract`` reports;
    the F1 figures are logged at that cut too.

    ``se_context`` (input px; default: the file's own ``meta["se_context"]``): run the network with
    its SE blocks averaging over that many pixels, and store it with the cut.
    """
    import numpy as np

    from damagemap.segment import data as D
    from damagemap.segment import train
    from damagemap.segment.infer import as_rgb, predict_strnet
    from damagemap.segment.metrics import _near, add, counts, scores
    from damagemap.segment.weights import save_weights, weights_meta

    if for_width and not toy_pairs:
        raise ValueError("for_width needs toy_pairs (their exact masks define the true width)")
    model, fast = _calibration_models(weights, se_context)
    fast.logit_bias = 0.0
    thresholds = thresholds or [round(float(t), 2) for t in np.arange(0.1, 0.981, 0.02)]
    sets = {"data": D.load_pairs(data, stems=D.parse_stems(stems))}
    if toy_pairs:
        sets["toy"] = train.render_toy_pairs(sorted(int(v) for v in D.parse_stems(toy_pairs)))
    totals = {name: {t: {} for t in thresholds} for name in sets}
    for name, pairs in sets.items():
        for img, true in pairs:
            prob, near = predict_strnet(fast, as_rgb(img)), _near(true, 2.0)
            for t in thresholds:
                totals[name][t] = add(totals[name][t], counts(prob >= t, true, near_true=near))
    if for_width:
        ratio = {t: area_ratio(totals["toy"][t]) for t in thresholds}
        best = float(min(ratio, key=lambda t: abs(ratio[t] - 1.0)))
    else:
        score = {t: sum(scores(tot[t]).f1 + scores(tot[t]).f1_tol for tot in totals.values()) for t in thresholds}
        best = float(max(score, key=score.get))
    meta = weights_meta(weights)
    meta.update(logit_bias=float(np.log(best / (1 - best))), calibrated_threshold=best, se_context=fast.se_context,
                calibrated_for="toy crack area = true area" if for_width else "strict F1 + 2-px F1",
                calibrated_on=f"{data} {stems or 'all'}" + (f" + toy pairs {toy_pairs}" if toy_pairs else ""))
    save_weights(model, weights, meta=meta)
    if log:
        for name, tot in totals.items():
            sc = scores(tot[best])
            log(f"threshold {best:.2f}: {name} F1 {sc.f1:.3f}, F1@2px {sc.f1_tol:.3f}, predicted / true area "
                f"{area_ratio(tot[best]):.3f} (training images)")
        log(f"-> {weights}")
    return best


def _calibration_models(weights, se_context: int | None):
    """(model to save, BatchNorm-folded copy to predict with) of a weights file, both with SE over
    ``se_context`` input px when it is given (else the file's own)."""
    import torch

    from damagemap.segment.infer import fuse_batchnorm
    from damagemap.segment.weights import load_model

    model = load_model(weights)
    fast = fuse_batchnorm(load_model(weights)).to(memory_format=torch.channels_last)
    if se_context is not None:
        model.set_se_context(se_context)
        fast.set_se_context(se_context)
    return model, fast


def area_ratio(c: dict[str, int]) -> float:
    """Predicted over true crack pixels of :func:`damagemap.segment.metrics.counts` totals."""
    return (c["tp"] + c["fp"]) / max(c["tp"] + c["fn"], 1)


def calibrate_upscale_threshold(weights: str | Path, data: str | Path, *, upscale: float, stems: str | None = None,
                                toy_pairs: str | None = None, for_width: bool = False, thresholds=None,
                                se_context: int | None = None, log: Callable[[str], None] | None = print) -> float:
    """Fit the cut of ``predict_strnet(..., upscale=upscale)`` on *training* images.

    The upscaled maps (calibrated probabilities of :func:`calibrate_threshold`, area-averaged back)
    are thresholded at each t and ``meta["upscale_bias"]["<upscale>"] = logit(t)`` is stored, so
    that 0.5 is the cut at that upscale too. By default t maximises strict F1 + 2-px F1 over
    ``data``/``stems`` (the option is for images like it: cracks a few pixels wide). ``for_width``
    (needs ``toy_pairs``): t is where the toy pairs' predicted crack area equals their true area,
    as :func:`calibrate_threshold` does for x1 (``segment --upscale fine`` takes thin cracks from
    the x2 pass for their widths). ``se_context``: as for :func:`calibrate_threshold`. Returns t.
    """
    import numpy as np

    from damagemap.segment import data as D
    from damagemap.segment import train
    from damagemap.segment.infer import _predict_upscaled, as_rgb
    from damagemap.segment.metrics import _near, add, counts, scores
    from damagemap.segment.weights import save_weights, weights_meta

    if for_width and not toy_pairs:
        raise ValueError("for_width needs toy_pairs (their exact masks define the true width)")
    model, fast = _calibration_models(weights, se_context)
    thresholds = thresholds or [round(float(t), 2) for t in np.arange(0.02, 0.901, 0.02)]
    if for_width:
        pairs, source = train.render_toy_pairs(sorted(int(v) for v in D.parse_stems(toy_pairs))), f"toy pairs {toy_pairs}"
    else:
        pairs = D.load_pairs(data, stems=D.parse_stems(stems))
        source = f"{data} {stems or 'all'}"
    totals = {t: {} for t in thresholds}
    for image, true in pairs:
        prob, near = _predict_upscaled(fast, as_rgb(image), upscale, bias=0.0), _near(true, 2.0)
        for t in thresholds:
            totals[t] = add(totals[t], counts(prob >= t, true, near_true=near))
    if for_width:
        best = float(min(thresholds, key=lambda t: abs(area_ratio(totals[t]) - 1.0)))
    else:
        best = float(max(thresholds, key=lambda t: scores(totals[t]).f1 + scores(totals[t]).f1_tol))
    meta = weights_meta(weights)
    key = f"{float(upscale):g}"
    meta.setdefault("upscale_bias", {})[key] = float(np.log(best / (1 - best)))
    meta.setdefault("upscale_calibrated_on", {})[key] = source + (" (area = true area)" if for_width else "")
    meta["se_context"] = fast.se_context
    save_weights(model, weights, meta=meta)
    if log:
        sc = scores(totals[best])
        log(f"upscale {upscale:g}: threshold {best:.2f}: F1 {sc.f1:.3f}, F1@2px {sc.f1_tol:.3f}, predicted / true "
            f"area {area_ratio(totals[best]):.3f} ({source}) -> {weights}")
    return best
