"""Does STRNet mark the black border an undistortion leaves? ``segment`` applies the validity mask
after the network, so the network sees the black. Every fifth view of a toy pier (default: the
bench_valid pier, seed 0, 35 views at 480x360) is cut by an elliptical border. It is segmented
three ways: as rendered, with the border black, and with the border filled by the nearest valid
pixel. The script counts the pixels above 0.5 within 4 px inside the border that lie more than
3 px from a true crack.

    nice -n 5 .venv/bin/python benchmarks/check_valid_border.py [SCENE]
"""
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage

from damagemap.scene import load_scene, read_image, read_probability_png
from damagemap.segment.api import segment_images


def main(scene_dir: Path) -> dict[str, int]:
    scene = load_scene(scene_dir)
    tot = {"border px": 0, "as rendered": 0, "black": 0, "nearest": 0}
    for f in scene.frames[::5]:
        img = read_image(f.image_path)
        h, w = img.shape[:2]
        yy, xx = np.mgrid[:h, :w]
        valid = ((xx - w / 2) / (0.55 * w)) ** 2 + ((yy - h / 2) / (0.6 * h)) ** 2 < 1  # an undistortion's border
        near_edge = valid & (ndimage.distance_transform_edt(valid) <= 4)
        black = img.copy()
        black[~valid] = 0
        idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
        far_true = ~ndimage.binary_dilation(read_probability_png(scene.mask_path(f)) > 0.5, iterations=3)
        for tag, p in zip(("as rendered", "black", "nearest"), segment_images([img, black, img[idx[0], idx[1]]])):
            tot[tag] += int(((p > 0.5) & near_edge & far_true).sum())
        tot["border px"] += int(near_edge.sum())
    return tot


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/damagemap_valid/pier_0")))
