"""How tile size and placement change STRNet's maps on large images (sessions 16-17).

    .venv/bin/python benchmarks/bench_segment_tiles.py [--se-context PX] [--cache DIR]

Renders toy views (cached in ``--cache``): 6 at 2992x2000, 1.2 mm/px (piers 110, 112, wall 111)
and 6 at 1280x720, 1 mm/px (pier 113, wall 114), all with exact masks. It then prints strict F1 and
2-px F1 at x1 over each set, for several tile sizes, with the tile grid at 0 and shifted by 50 px.

``--se-context`` sets how many input pixels each squeeze-and-excitation block averages over
(:meth:`damagemap.segment.model.STRNet.set_se_context`): the shipped 160 (the training crop), or
0 for the whole window, as the paper and every release before session 17 did; with 0 the output
depends on where the tiles fall. Results are in docs/benchmarks/segment.md, "Sixteenth session"
and "Seventeenth session".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

def views(cache: Path, specs) -> list:
    from damagemap.scene import read_image, read_probability_png
    from damagemap.segment.infer import as_rgb
    from damagemap.synth import make_scene

    out = []
    for kind, seed, size, gsd in specs:
        d = cache / f"{kind}{seed}_{size[0]}"
        if not (d / "transforms.json").exists():
            make_scene(d, kind=kind, seed=seed, views=2 if size[0] > 2000 else 3, size=size, test_views=0, gsd_m=gsd)
        for f in sorted((d / "images").glob("*.png")):
            out.append((as_rgb(read_image(f)), read_probability_png(d / "masks" / f.name) >= 0.5))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--se-context", type=int, default=None,
                    help="input px each SE block averages over (0: the whole window) [default: the model's]")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/damagemap_tiles"))
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    import torch

    from damagemap.segment.infer import fuse_batchnorm, predict_strnet
    from damagemap.segment.metrics import _near, add, counts, scores
    from damagemap.segment.weights import load_model

    torch.set_num_threads(a.threads)
    model = fuse_batchnorm(load_model(None)).to(memory_format=torch.channels_last)
    if a.se_context is not None:
        model.set_se_context(a.se_context)
    sets = {"2992x2000": ([("pier", 110, (2992, 2000), 0.0012), ("wall", 111, (2992, 2000), 0.0012),
                           ("pier", 112, (2992, 2000), 0.0012)], (256, 512, 1024)),
            "1280x720": ([("pier", 113, (1280, 720), 0.001), ("wall", 114, (1280, 720), 0.001)], (256, 512, 1280))}
    print(f"SE context: {model.se_context} input px (0: the whole window)\n| views | tile | grid shift | F1 | F1@2px | per-view F1 |\n|---|---|---|---|---|---|")
    for name, (specs, tiles) in sets.items():
        data = views(a.cache, specs)
        for tile in tiles:
            for shift in (0, 50):
                total, per = {}, []
                for rgb, true in data:
                    x, t = rgb[shift:, shift:], true[shift:, shift:]
                    c = counts(predict_strnet(model, x, tile=tile) >= 0.5, t, near_true=_near(t, 2.0))
                    total, per = add(total, c), per + [scores(c).f1]
                s = scores(total)
                print(f"| {len(data)} at {name} | {tile} | {shift} | {s.f1:.3f} | {s.f1_tol:.3f} | "
                      f"{min(per):.2f}-{max(per):.2f} |", flush=True)


if __name__ == "__main__":
    main()
