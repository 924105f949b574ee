"""How tile placement changes STRNet's maps on large images, and an experimental fix (session 16).

    .venv/bin/python benchmarks/bench_segment_tiles.py [--local-se exact|coarse] [--cache DIR]

Renders toy views (cached in ``--cache``): 6 at 2992x2000, 1.2 mm/px (piers 110, 112, wall 111)
and 6 at 1280x720, 1 mm/px (pier 113, wall 114), all with exact masks. It then prints strict F1 and
2-px F1 at x1 over each set, for several tile sizes, with the tile grid at 0 and shifted by 50 px.

``--local-se`` is an experiment and is not shipped. Each squeeze-and-excitation block averages its
input over a window of 160 input pixels (the training crop) around each pixel, not over the whole
window, so the output no longer depends on where the tiles fall. There are two versions:
- ``exact``: a box mean by cumulative sums, O(1) per pixel but 1.7x the network time;
- ``coarse``: average-pooled at a quarter of the window, a 5x5 box on that grid, and the gate
  upsampled bilinearly, at 1.13x the network time.
Windows no larger than the context keep the global average. Results are in
docs/benchmarks/segment.md, "Sixteenth session". Use
``benchmarks/bench_segment.py`` with the same patch for the standard sets.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SE_CONTEXT_PX = 160  # the training crop


def patch_local_se(kind: str = "coarse") -> None:
    """Make every SqueezeExcite average over ``SE_CONTEXT_PX`` input pixels (the experiment)."""
    import torch
    import torch.nn.functional as F

    import damagemap.segment.blocks as blocks
    import damagemap.segment.model as model

    height = {}
    forward = model.STRNet.forward

    def strnet_forward(self, x):
        height["in"] = x.shape[-2]
        return forward(self, x)

    def box_mean(x, k):
        r = k // 2

        def along(t, dim):
            n = t.shape[dim]
            c = torch.cat([torch.zeros_like(t.narrow(dim, 0, 1)), torch.cumsum(t, dim)], dim)
            idx = torch.arange(n, device=t.device)
            lo, hi = (idx - r).clamp(0, n), (idx + r + 1).clamp(0, n)
            shape = [-1 if d == dim else 1 for d in range(t.dim())]
            return (c.index_select(dim, hi) - c.index_select(dim, lo)) / (hi - lo).to(t.dtype).view(shape)

        return along(along(x, 2), 3)

    def se_forward(self, x):
        k = max(1, round(SE_CONTEXT_PX * x.shape[-2] / height["in"]))
        if max(x.shape[-2:]) <= k:
            s = F.adaptive_avg_pool2d(x, 1)
        elif kind == "exact":
            s = box_mean(x, k)
        else:  # coarse: pool at a quarter of the window, a 5x5 box there; the gate is upsampled
            q = max(1, k // 4)
            s = F.avg_pool2d(F.avg_pool2d(x, q, stride=q, ceil_mode=True), 5, stride=1, padding=2,
                             count_include_pad=False)
        g = self.gate(self.fc2(F.relu(self.fc1(s), inplace=True)))
        if g.shape[-2:] != x.shape[-2:] and g.shape[-2:] != (1, 1):
            g = F.interpolate(g, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return x * g

    model.STRNet.forward = strnet_forward
    blocks.SqueezeExcite.forward = se_forward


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
    ap.add_argument("--local-se", choices=("exact", "coarse"), default=None,
                    help="the experiment: SE over 160 input px, not the window")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/damagemap_tiles"))
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    import torch

    if a.local_se:
        patch_local_se(a.local_se)
    from damagemap.segment.infer import fuse_batchnorm, predict_strnet
    from damagemap.segment.metrics import _near, add, counts, scores
    from damagemap.segment.weights import load_model

    torch.set_num_threads(a.threads)
    model = fuse_batchnorm(load_model(None)).to(memory_format=torch.channels_last)
    sets = {"2992x2000": ([("pier", 110, (2992, 2000), 0.0012), ("wall", 111, (2992, 2000), 0.0012),
                           ("pier", 112, (2992, 2000), 0.0012)], (256, 512, 1024)),
            "1280x720": ([("pier", 113, (1280, 720), 0.001), ("wall", 114, (1280, 720), 0.001)], (256, 512, 1280))}
    print(f"SE: {f'local (160 px, {a.local_se})' if a.local_se else 'global (shipped)'}\n| views | tile | grid shift | F1 | F1@2px | per-view F1 |\n|---|---|---|---|---|---|")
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
