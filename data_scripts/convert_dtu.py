"""Convert DTU (MVSNet preprocessing) into the book's pair format, pairs binned by angle.

What to download (about 20 GB unpacked), and where:
  1. dtu_training.rar from the MVSNet repository (github.com/YoYo000/MVSNet, "DTU training data",
     a Google Drive / Baidu link in its README). Unpack it to a folder ROOT holding
        ROOT/Cameras/train/00000000_cam.txt ...        (MVSNet cameras, one per view 0..48)
        ROOT/Depths/scan1_train/depth_map_0000.pfm ... (MVSNet depth, the study's dense GT)
        ROOT/Rectified/scan1_train/rect_001_3_r5000.png ... (view v+1, light 0..6)
  2. Run:  .venv/bin/python data_scripts/convert_dtu.py --root ROOT --out data/dtu --split test
     then, from the repository's root:
     .venv/bin/papermill book/04_probing.ipynb build/04_dtu.ipynb --cwd book -p DATA ../data/dtu

Per scan, pairs are sampled from the angle bins 15, 30, ..., 120 deg (75 per bin, as the study);
correspondences are dense, from the depth maps (at the output resolution, nearest depth pixel),
with the visibility test of the synthetic data. Output: OUT/<split>/scan<N>/<view>__<view>.npz +
manifest.json (sha256); re-running resumes.

The layout read, field by field (MVSNet's loaders, e.g. MVSNet_pytorch datasets/dtu_yao.py):
  *_cam.txt: line "extrinsic", 4 lines of the 4x4 camera-from-world matrix (mm), a blank line,
    "intrinsic", 3 lines of K, a blank line, "DEPTH_MIN DEPTH_INTERVAL [DEPTH_NUM DEPTH_MAX]";
    Cameras/train/'s K refers to 160x128 (the 640x512 images downsampled 4x), Cameras/'s to 1600x1200
    (the original images, not the cropped ones: refused against the 160x128 depth maps).
  depth_map_XXXX.pfm: PFM ("Pf", "W H", negative scale = little-endian, bottom row first), depth in
    mm along the optical axis, 0 where there is no surface; 160x128.
  rect_XXX_L_r5000.png: 640x512 RGB, XXX = view + 1 (001..049), L = light 0..6 (--light).
Checked here (tests/test_converters.py): a miniature tree written from that description converts,
and the pairs' F, K and dense correspondences agree with the cameras (3D points projected through
the original cameras land where the converted K, T and F put them; image blobs too).
Not checked against the real files (we have none): their values (that Cameras/train's K refers to
160x128, guessed from its principal point, which --cam-size overrides; that the depth is z-depth
in the cameras' units; that K's pixel origin is a pixel centre, as the book's: a corner origin
would move every point by 0.5 px at 160x128, 0.375 px at 96), the depth maps' alignment with the
images (MVSNet renders them from the reconstructed mesh), and the depth_visual_XXXX.png masks,
which are not read (depth 0 is taken as "no surface").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _convert import OUTPUT_HELP, add_output_options, check_output_options, write_scene  # noqa: E402

from helpers.data.real.views import ANGLE_BINS, DTU_TEST, DTU_VAL, PAIRS_PER_BIN, load_dtu  # noqa: E402


def scans_of(split):
    if split == "val":
        return list(DTU_VAL)
    if split == "test":
        return list(DTU_TEST)
    return [s for s in range(1, 129) if s not in DTU_VAL + DTU_TEST]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__ + OUTPUT_HELP,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="unpacked dtu_training folder (see above)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--split", default="test", choices=["train", "val", "test"], help="MVSNet split")
    ap.add_argument("--scans", type=int, nargs="*", help="scan numbers (default: the split's)")
    ap.add_argument("--per-bin", type=int, default=PAIRS_PER_BIN["dtu"])
    ap.add_argument("--light", type=int, default=3, help="DTU lighting index of the images (0-6)")
    ap.add_argument("--cam-size", type=int, nargs=2, metavar=("H", "W"), default=None,
                    help="image size the cameras' intrinsics refer to (default: guessed from the "
                         "principal point among 128x160, 512x640, 600x800, 1200x1600)")
    ap.add_argument("--seed", type=int, default=0)
    add_output_options(ap, max_side=None, min_matches=8)
    a = ap.parse_args(argv)
    check_output_options(ap, a)
    root = Path(a.root)
    done = 0
    for scan in a.scans or scans_of(a.split):
        try:
            views = load_dtu(root, scan, light=a.light, cam_image_size=tuple(a.cam_size) if a.cam_size else "auto")
        except FileNotFoundError as e:
            print(f"scan{scan}: skipped ({e})")
            continue
        pairs = views.sample_pairs(a.per_bin, ANGLE_BINS, seed=a.seed + scan)
        done += write_scene(views, pairs, Path(a.out) / a.split / f"scan{scan}", a, per_bin=a.per_bin,
                            seed=a.seed + scan, light=a.light) is not None
    if not done:
        print(f"no DTU scan converted from {root}: see --help for what to download")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
