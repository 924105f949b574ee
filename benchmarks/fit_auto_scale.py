"""Fit the cuts of ``upscale="auto"`` (damagemap/segment/scale.py) for a weights file.

    .venv/bin/python benchmarks/fit_auto_scale.py [--weights W.pt] [--stems 061-080]
        [--zooms 1,2,3,4,6,8,10] [--toy-cache DIR] [--cache sweep.json] [--threads 2]

For every image of CrackForest ``--stems`` enlarged by each zoom (image bicubic, label bilinear
>= 0.5, as bench_segment_scale.py) and of the close toy views (bench_segment_scale.toy_wide), it
predicts at each candidate input scale (1, 0.5, 0.35) and keeps the pixel counts, and measures
the probe width (:func:`crack_width_px` of the ``PROBE`` prediction). Then every rule "x1 up to
THIN_PX, x0.5 up to WIDE_PX, x0.35 above" on a grid is scored exactly from the kept counts (2-px
F1 per set), and the rules are ranked by the mean over the sets, among those that cost the
unenlarged images (x1) at most 0.002. The shipped cuts were chosen on the validation stems
061-080 (the default file trained on them at x1 only; the enlarged versions beyond x5 it never
saw) and then checked on the test split with bench_segment_scale.py. ``--cache`` keeps the counts,
so a second run only re-ranks. About 9 min for 20 stems on 2 threads.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_segment_scale import toy_wide, zoomed  # noqa: E402
from bench_segment_strict import load_split  # noqa: E402

SCALES = (1.0, 0.5, 0.35)


def measure(model, sets, cache: Path | None) -> dict:
    """{"set|zoom|i": {"probe": width, "<scale>": counts}} for every image (resumed from ``cache``)."""
    from damagemap.segment.infer import as_rgb, predict_strnet
    from damagemap.segment.metrics import counts
    from damagemap.segment.scale import PROBE, crack_width_px

    done = json.loads(cache.read_text()) if cache and cache.exists() else {}
    for name, load in sets:
        if done.get(name + "|complete"):
            continue
        imgs, labs = load()
        for i, (rgb, lab) in enumerate(zip(imgs, labs)):
            rgb = as_rgb(rgb)
            rec = {"probe": crack_width_px(predict_strnet(model, rgb, tile=1024, upscale=PROBE) >= 0.5)}
            for s in SCALES:
                rec[f"{s:g}"] = counts(predict_strnet(model, rgb, tile=1024, upscale=s) >= 0.5, lab)
            done[f"{name}|{i}"] = rec
        done[name + "|complete"] = True
        print(f"{name}: {len(imgs)} images measured", flush=True)
        if cache:
            cache.write_text(json.dumps(done))
    return done


def rank(done: dict, thin=(7, 8, 9, 10, 11, 12, 13), wide=(12, 14, 15, 16, 18, 20, 99)) -> list:
    from damagemap.segment.metrics import add, scores

    images = {k: v for k, v in done.items() if not k.endswith("|complete")}
    sets = sorted({k.rsplit("|", 1)[0] for k in images})

    def score(t1, t2):
        tot = {s: {} for s in sets}
        for k, rec in images.items():
            w = rec["probe"]
            s = 1.0 if w <= t1 else (0.5 if w <= t2 else 0.35)
            tot[k.rsplit("|", 1)[0]] = add(tot[k.rsplit("|", 1)[0]], rec[f"{s:g}"])
        return {s: scores(c).f1_tol for s, c in tot.items()}

    plain = score(np.inf, np.inf)
    rows = []
    for t1 in thin:
        for t2 in (w for w in wide if w > t1):
            f = score(t1, t2)
            unscaled = [s for s in sets if s.endswith("x1")]
            if all(f[s] >= plain[s] - 0.002 for s in unscaled):
                rows.append((float(np.mean(list(f.values()))), t1, t2, f))
    rows.sort(key=lambda r: -r[0])
    return [(float(np.mean(list(plain.values()))), "x1 always", "-", plain)] + rows


def main() -> None:
    import torch

    from damagemap.segment.api import _model

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=None)
    ap.add_argument("--stems", default="061-080")
    ap.add_argument("--zooms", default="1,2,3,4,6,8,10")
    ap.add_argument("--toy-cache", default=None, help="close-up toy views are rendered (and kept) here")
    ap.add_argument("--cache", default=None, help="JSON of the per-image counts (resumed, then only re-ranked)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--top", type=int, default=8)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model = _model(a.weights, "cpu")
    pairs = load_split(a.stems)
    sets = [(f"crackforest {a.stems} x{float(z):g}", lambda z=float(z): zoomed(pairs, z)) for z in a.zooms.split(",")]
    if a.toy_cache:
        sets.append(("toy close-up", lambda: toy_wide(Path(a.toy_cache))))
    done = measure(model, sets, Path(a.cache) if a.cache else None)
    from damagemap.segment.scale import THIN_PX, WIDE_PX

    rows = rank(done)
    zoom = lambda n: float(n.rsplit("x", 1)[1]) if n.startswith("crackforest") else np.inf  # noqa: E731
    names = sorted(rows[0][3], key=zoom)
    shipped = [r for r in rows if (r[1], r[2]) == (THIN_PX, WIDE_PX)]
    print("| THIN_PX | WIDE_PX | mean F1@2px | " + " | ".join(names) + " |\n|---|---|---|" + "---|" * len(names))
    for mean, t1, t2, f in rows[:a.top + 1] + [(m, f"{t1:g} (shipped)", t2, f) for m, t1, t2, f in shipped]:
        print(f"| {t1} | {t2:g} | {mean:.4f} | " + " | ".join(f"{f[n]:.3f}" for n in names) + " |"
              if t2 != "-" else f"| {t1} | - | {mean:.4f} | " + " | ".join(f"{f[n]:.3f}" for n in names) + " |")


if __name__ == "__main__":
    main()
