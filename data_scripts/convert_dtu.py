"""Convert DTU (MVSNet preprocessing) into the book's pair format, pairs binned by angle.

What to download (about 20 GB unpacked), and where:
  1. dtu_training.rar from the MVSNet repository (github.com/YoYo000/MVSNet, "DTU training data",
     a Google Drive / Baidu link in its README). Unpack it to a folder ROOT holding
        ROOT/Cameras/train/00000000_cam.txt ...        (MVSNet camera files)
        ROOT/Depths/scan1_train/depth_map_0000.pfm ... (MVSNet depth, the study's dense GT)
        ROOT/Rectified/scan1_train/rect_001_3_r5000.png ...
  2. Run:  .venv/bin/python data_scripts/convert_dtu.py --root ROOT --out data/dtu --split test

Per scan, pairs are sampled from the angle bins 15, 30, ..., 120 deg (75 per bin, as the study);
correspondences are dense, from the depth maps, with the visibility test of the synthetic data.
Output: OUT/<split>/<scan>/<view>__<view>.npz + manifest.json (sha256); re-running resumes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers.data.real.views import (ANGLE_BINS, DTU_TEST, DTU_VAL, PAIRS_PER_BIN, export_pairs,  # noqa: E402
                                   load_dtu)


def scans_of(split):
    if split == "val":
        return list(DTU_VAL)
    if split == "test":
        return list(DTU_TEST)
    return [s for s in range(1, 129) if s not in DTU_VAL + DTU_TEST]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="unpacked dtu_training folder (see above)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--split", default="test", choices=["train", "val", "test"], help="MVSNet split")
    ap.add_argument("--scans", type=int, nargs="*", help="scan numbers (default: the split's)")
    ap.add_argument("--per-bin", type=int, default=PAIRS_PER_BIN["dtu"])
    ap.add_argument("--light", type=int, default=3, help="DTU lighting index of the images (0-6)")
    ap.add_argument("--max-side", type=int, default=None, help="resize (default: the depth maps' size)")
    ap.add_argument("--cam-size", type=int, nargs=2, metavar=("H", "W"), default=None,
                    help="image size the cameras' intrinsics refer to (default: guessed from the "
                         "principal point among 128x160, 512x640, 600x800, 1200x1600)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    root = Path(a.root)
    for scan in a.scans or scans_of(a.split):
        try:
            views = load_dtu(root, scan, light=a.light, cam_image_size=tuple(a.cam_size) if a.cam_size else "auto")
        except FileNotFoundError as e:
            print(f"scan{scan}: skipped ({e})")
            continue
        pairs = views.sample_pairs(a.per_bin, ANGLE_BINS, seed=a.seed + scan)
        export_pairs(views, pairs, Path(a.out) / a.split / f"scan{scan}", a.max_side)
    return 0


if __name__ == "__main__":
    sys.exit(main())
