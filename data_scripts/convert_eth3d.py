"""Convert ETH3D high-resolution multi-view scenes into the book's pair format (all pairs).

What to download, and where:
  1. From www.eth3d.net/datasets, "High-res multi-view": multi_view_training_dslr_undistorted.7z
     (images + undistorted COLMAP calibration, ~15 GB). Unpack it to ROOT, which then holds
        ROOT/<scene>/dslr_calibration_undistorted/{cameras,images,points3D}.txt
        ROOT/<scene>/images/dslr_images_undistorted/DSC_*.JPG
  2. Run:  .venv/bin/python data_scripts/convert_eth3d.py --root ROOT --out data/eth3d
     then, from the repository's root:
     .venv/bin/papermill book/04_probing.ipynb build/04_eth3d.ipynb --cwd book -p DATA ../data/eth3d

As the study, every pair of a scene's images with angle <= 120 deg is kept (ETH3D scenes have few
images); correspondences are the sparse COLMAP observations shared by both images (COLMAP's
pixel-corner origin converted to the book's pixel centres). The study's split (official training
scenes + part of the validation scenes for training, 1 validation and 3 test scenes) is given by
--scenes per split. Output: OUT/<scene>/<image>__<image>.npz + manifest.json; re-running resumes.

The layout read, field by field (ETH3D's documentation: COLMAP's text format):
  cameras.txt: CAMERA_ID MODEL WIDTH HEIGHT PARAMS[] (undistorted: PINHOLE fx fy cx cy; COLMAP's
    pixel origin is the corner of the top-left pixel);
  images.txt: two lines per image, IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME (camera-from-world,
    Hamilton quaternion; NAME = dslr_images_undistorted/DSC_XXXX.JPG, relative to <scene>/images/),
    then POINTS2D[] as (X, Y, POINT3D_ID), -1 for none;
  points3D.txt: POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX).
Checked here (tests/test_converters.py): a miniature tree written from that description converts,
and the pairs' F, K and correspondences agree with the cameras (3D points projected through the
original cameras land where the converted K, T and F put them; image blobs too).
Not checked against the real files (we have none): that every scene's undistorted model is
PINHOLE (models with distortion are refused), that ETH3D keeps COLMAP's pixel origin, and image
orientation (the rasters are read as stored, EXIF rotation ignored, as COLMAP sizes them).
ETH3D's documentation says its points3D tracks come from COLMAP on the images, not from the laser
scans: these correspondences carry COLMAP's matching and triangulation error (the cameras, and so
F, are the laser-aligned ones). ETH3D's depth maps (a separate download) are not read.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _convert import OUTPUT_HELP, add_output_options, check_output_options, write_scene  # noqa: E402

from helpers.data.real.views import load_colmap  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__ + OUTPUT_HELP,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="unpacked ETH3D high-res folder (see above)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenes", nargs="*", help="scene names (default: every folder with a calibration)")
    add_output_options(ap, max_side=518, min_matches=20)
    a = ap.parse_args(argv)
    check_output_options(ap, a)
    root = Path(a.root)
    scenes = a.scenes or sorted(p.parent.name for p in root.glob("*/dslr_calibration_undistorted"))
    if not scenes:
        print(f"no ETH3D scenes under {root}: see --help for what to download")
        return 1
    done = 0
    for scene in scenes:
        views = load_colmap(root / scene / "dslr_calibration_undistorted", root / scene / "images", name="eth3d")
        views.meta["scene"] = scene
        pairs = [(i, j) for i, j in views.sample_pairs()
                 if len(set(views.observations[i]) & set(views.observations[j])) >= a.min_matches]
        done += write_scene(views, pairs, Path(a.out) / scene, a) is not None
    return 0 if done else 1


if __name__ == "__main__":
    sys.exit(main())
