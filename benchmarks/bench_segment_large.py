"""STRNet on large photos as the pipeline segments them: `--upscale auto` and `fine` (session 17).

    .venv/bin/python benchmarks/bench_segment_large.py [--se-context PX ...] [--cache DIR]

The 6 toy views at 2992x2000, 1.2 mm/px of ``bench_segment_tiles.py`` (same cache, rendered on
first use), at the default tile. For each SE context (input px each squeeze-and-excitation block
averages over; 0 = the whole window, as before session 17; default: the shipped 160) it prints
strict F1, 2-px F1, the range of per-view strict F1, predicted / true crack area and the time per
view. Results: docs/benchmarks/segment.md, "Seventeenth session".
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--se-context", type=int, nargs="+", default=[160])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/damagemap_tiles"))
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    import torch
    from bench_segment_tiles import views

    from damagemap.segment.infer import fuse_batchnorm
    from damagemap.segment.metrics import _near, add, counts, scores
    from damagemap.segment.scale import predict_auto
    from damagemap.segment.weights import load_model

    torch.set_num_threads(a.threads)
    big = views(a.cache, [("pier", 110, (2992, 2000), 0.0012), ("wall", 111, (2992, 2000), 0.0012),
                          ("pier", 112, (2992, 2000), 0.0012)])
    model = fuse_batchnorm(load_model(None)).to(memory_format=torch.channels_last)
    print("| SE context (px) | upscale | F1 | F1@2px | per-view F1 | area / true | s per view |\n"
          "|---|---|---|---|---|---|---|")
    for ctx in a.se_context:
        model.set_se_context(ctx)
        for mode in ("auto", "fine"):
            total, per, t0 = {}, [], time.perf_counter()
            for rgb, true in big:
                c = counts(predict_auto(model, rgb, fine=mode == "fine")[0] >= 0.5, true, near_true=_near(true, 2.0))
                total, per = add(total, c), per + [scores(c).f1]
            s = scores(total)
            area = (total["tp"] + total["fp"]) / max(total["tp"] + total["fn"], 1)
            print(f"| {ctx} | {mode} | {s.f1:.3f} | {s.f1_tol:.3f} | {min(per):.2f}-{max(per):.2f} | {area:.2f} | "
                  f"{(time.perf_counter() - t0) / len(big):.1f} |", flush=True)


if __name__ == "__main__":
    main()
