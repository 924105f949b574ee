"""CPU-s per 1280x720 image of STRNet with and without the full-resolution refiner (fullres 0, 4, 8).

    .venv/bin/python benchmarks/bench_segment_fullres_speed.py [THREADS]

Random weights (the cost does not depend on them), BatchNorm folded, min of 5 interleaved rounds.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np
import torch

from damagemap.segment.infer import _forward, fuse_batchnorm
from damagemap.segment.model import STRNet


def main() -> None:
    if {"-h", "--help"} & set(sys.argv) or (len(sys.argv) > 1 and not sys.argv[1].isdigit()):
        sys.exit("usage: bench_segment_fullres_speed.py [THREADS]\n" + __doc__)
    torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
    torch.manual_seed(0)
    variants = {c: fuse_batchnorm(STRNet(fullres=c).eval()).to(memory_format=torch.channels_last) for c in (0, 4, 8)}
    for m in variants.values():
        for p in m.parameters():
            p.data.normal_(0, 0.02)
    img = np.random.default_rng(0).random((720, 1280, 3), dtype=np.float32)
    best = {c: (1e9, 1e9) for c in variants}
    for r in range(5):
        for c, m in variants.items():
            t0, c0 = time.perf_counter(), time.process_time()
            _forward(m, [img], tta=False, device="cpu")
            w, cp = time.perf_counter() - t0, time.process_time() - c0
            best[c] = (min(best[c][0], w), min(best[c][1], cp))
    print(f"{torch.get_num_threads()} thread(s), load average {os.getloadavg()[0]:.1f}")
    for c, (w, cp) in best.items():
        print(f"fullres={c}: min wall {w:.3f} s, min CPU {cp:.3f} s per 1280x720 image; ratio CPU {cp / best[0][1]:.3f}")


if __name__ == "__main__":
    main()
