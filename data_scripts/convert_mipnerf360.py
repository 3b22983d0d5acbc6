"""Convert MipNeRF360 scenes into the book's pair format, pairs binned by angle.

What to download, and where:
  1. 360_v2.zip (and 360_extra_scenes.zip for flowers/treehill) from
     jonbarron.info/mipnerf360 (Barron et al., CVPR 2022). Unpack to ROOT, which then holds
        ROOT/<scene>/sparse/0/{cameras,images,points3D}.bin   (COLMAP model)
        ROOT/<scene>/images_4/*.JPG                           (images downsampled 4x)
  2. Run:  .venv/bin/python data_scripts/convert_mipnerf360.py --root ROOT --out data/mipnerf360

Per scene, 100 pairs per angle bin (15, 30, ..., 120 deg), as the study; correspondences are the
sparse COLMAP observations both images share. The study uses 7 scenes for training, 1 for
validation and 1 for testing without naming them; SPLITS below is our choice.
Output: OUT/<split>/<scene>/<image>__<image>.npz + manifest.json; re-running resumes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers.data.real.views import ANGLE_BINS, PAIRS_PER_BIN, export_pairs, load_colmap  # noqa: E402

SPLITS = {"train": ["bicycle", "bonsai", "counter", "garden", "kitchen", "room", "stump"],
          "val": ["flowers"], "test": ["treehill"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="unpacked 360_v2 folder (see above)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--split", default="test", choices=list(SPLITS))
    ap.add_argument("--scenes", nargs="*", help="override the split's scenes")
    ap.add_argument("--images", default="images_4", help="image folder inside a scene")
    ap.add_argument("--per-bin", type=int, default=PAIRS_PER_BIN["mipnerf360"])
    ap.add_argument("--max-side", type=int, default=518)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    root = Path(a.root)
    for k, scene in enumerate(a.scenes or SPLITS[a.split]):
        model = root / scene / "sparse" / "0"
        if not model.is_dir():
            print(f"{scene}: skipped, no COLMAP model at {model} (see --help)")
            continue
        views = load_colmap(model, root / scene / a.images, name="mipnerf360")
        views.meta["scene"] = scene
        pairs = views.sample_pairs(a.per_bin, ANGLE_BINS, seed=a.seed + k)
        export_pairs(views, pairs, Path(a.out) / a.split / scene, a.max_side)
    return 0


if __name__ == "__main__":
    sys.exit(main())
