"""Convert ETH3D high-resolution multi-view scenes into the book's pair format (all pairs).

What to download, and where:
  1. From www.eth3d.net/datasets, "High-res multi-view": multi_view_training_dslr_undistorted.7z
     (images + undistorted COLMAP calibration, ~15 GB). Unpack it to ROOT, which then holds
        ROOT/<scene>/dslr_calibration_undistorted/{cameras,images,points3D}.txt
        ROOT/<scene>/images/dslr_images_undistorted/DSC_*.JPG
  2. Run:  .venv/bin/python data_scripts/convert_eth3d.py --root ROOT --out data/eth3d --max-side 518

As the study, every pair of a scene's images with angle <= 120 deg is kept (ETH3D scenes have few
images); correspondences are the sparse COLMAP observations shared by both images (COLMAP's
pixel-corner origin converted to the book's pixel centres). The study's split (official training
scenes + part of the validation scenes for training, 1 validation and 3 test scenes) is given by
--scenes per split. Output: OUT/<scene>/<image>__<image>.npz + manifest.json; re-running resumes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers.data.real.views import export_pairs, load_colmap  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="unpacked ETH3D high-res folder (see above)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenes", nargs="*", help="scene names (default: every folder with a calibration)")
    ap.add_argument("--max-side", type=int, default=518, help="resize the images (K and points follow)")
    ap.add_argument("--min-matches", type=int, default=20, help="drop pairs with fewer shared points")
    a = ap.parse_args(argv)
    root = Path(a.root)
    scenes = a.scenes or sorted(p.parent.name for p in root.glob("*/dslr_calibration_undistorted"))
    if not scenes:
        print(f"no ETH3D scenes under {root}: see --help for what to download")
        return 1
    for scene in scenes:
        views = load_colmap(root / scene / "dslr_calibration_undistorted", root / scene / "images", name="eth3d")
        views.meta["scene"] = scene
        pairs = [(i, j) for i, j in views.sample_pairs()
                 if len(set(views.observations[i]) & set(views.observations[j])) >= a.min_matches]
        export_pairs(views, pairs, Path(a.out) / scene, a.max_side)
    return 0


if __name__ == "__main__":
    sys.exit(main())
