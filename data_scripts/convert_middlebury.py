"""Convert the Middlebury temple ring and the motorcycle stereo pair into the book's pair format,
at a model's input size (square, a multiple of its patch size: the organism 96, VGGT 518).

What to get, and where:
  * temple ring: templeSparseRing.zip from vision.middlebury.edu/mview/data/ (16 PNGs, 640x480,
    and templeSR_par.txt with K, R, t per view); unzip it to a folder and pass it to --temple.
    The project's copy is ../shared/data/middlebury_temple_sparse_ring.
  * motorcycle: nothing to download, scikit-image ships it (skimage.data.stereo_motorcycle, a
    rectified Middlebury 2014 pair with its ground-truth disparity map); pass --motorcycle.

Ground-truth correspondences: the motorcycle's are dense, from the disparity map (occlusion-checked),
three square windows of the pair (left, centre, right); the temple ring has no depth, so its are
SIFT matches verified by the ground-truth F (root Sampson distance < 1 px at 640x480). Ring pairs
are chosen by the study's angle bins (upper edges 15, 30, ..., 120 deg; --per-bin per bin).
Output: OUT/<scene>/<pair_id>.npz + manifest.json (sha256); files are written atomically and a
re-run skips what is there (resumable). Then, from the repository's root:
  .venv/bin/papermill book/05_attention_correspondence.ipynb build/05_motorcycle.ipynb --cwd book \\
      -p DATA ../build/data/real/motorcycle
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _convert import add_size_options, check_size  # noqa: E402
from helpers.data.real.folders import motorcycle_pairs, temple_ring_pairs, write_pairs  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output folder (one subfolder per scene)")
    ap.add_argument("--temple", help="the unzipped templeSparseRing folder (see above)")
    ap.add_argument("--motorcycle", action="store_true", help="convert scikit-image's motorcycle pair")
    add_size_options(ap)
    ap.add_argument("--per-bin", type=int, default=None, help="ring pairs per angle bin (default: all)")
    ap.add_argument("--windows", type=int, default=3, help="square windows of the motorcycle pair")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    check_size(ap, a)
    if not a.temple and not a.motorcycle:
        ap.error("nothing to convert: give --temple FOLDER and/or --motorcycle")
    out = Path(a.out)
    if a.motorcycle:
        m = write_pairs(motorcycle_pairs(a.size, a.windows), out / "motorcycle",
                        {"scene": "motorcycle", "size": a.size, "windows": a.windows})
        print(f"motorcycle: {m['num_pairs']} pairs -> {out / 'motorcycle'}")
    if a.temple:
        root = Path(a.temple)
        if not root.is_dir():
            ap.error(f"--temple {root} is not a folder: unzip templeSparseRing.zip there (see --help)")
        m = write_pairs(temple_ring_pairs(root, a.size, a.per_bin, a.seed), out / "temple_ring",
                        {"scene": root.name, "size": a.size, "per_bin": a.per_bin, "seed": a.seed})
        print(f"temple ring: {m['num_pairs']} pairs -> {out / 'temple_ring'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
