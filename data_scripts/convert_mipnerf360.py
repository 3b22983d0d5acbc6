"""Convert MipNeRF360 scenes into the book's pair format, pairs binned by angle.

What to download, and where:
  1. 360_v2.zip (and 360_extra_scenes.zip for flowers/treehill) from
     jonbarron.info/mipnerf360 (Barron et al., CVPR 2022). Unpack to ROOT, which then holds
        ROOT/<scene>/sparse/0/{cameras,images,points3D}.bin   (COLMAP model, full-size images)
        ROOT/<scene>/images/*.JPG                              (full size)
        ROOT/<scene>/images_4/*.JPG                            (downsampled 4x; also images_2, images_8)
  2. Run:  .venv/bin/python data_scripts/convert_mipnerf360.py --root ROOT --out data/mipnerf360
     then, from the repository's root:
     .venv/bin/papermill book/04_probing.ipynb build/04_mip.ipynb --cwd book -p DATA ../data/mipnerf360/test

Per scene, 100 pairs per angle bin (15, 30, ..., 120 deg), as the study; correspondences are the
sparse COLMAP observations both images share. The study uses 7 scenes for training, 1 for
validation and 1 for testing without naming them; SPLITS below is our choice.
Output: OUT/<split>/<scene>/<image>__<image>.npz + manifest.json; re-running resumes.

The layout read, field by field (COLMAP's binary format, little-endian, as pycolmap reads it):
  cameras.bin: uint64 count; per camera int32 CAMERA_ID, int32 MODEL_ID, uint64 WIDTH, uint64
    HEIGHT, float64 PARAMS[] (the model's count: PINHOLE fx fy cx cy; pixel origin at the corner
    of the top-left pixel);
  images.bin: uint64 count; per image int32 IMAGE_ID, float64 QW QX QY QZ TX TY TZ (camera-from-
    world), int32 CAMERA_ID, NAME (NUL-terminated), uint64 N, N x (float64 X, Y, int64 POINT3D_ID);
  points3D.bin: uint64 count; per point uint64 POINT3D_ID, float64 X Y Z, uint8 R G B, float64
    ERROR, uint64 L, L x (int32 IMAGE_ID, int32 POINT2D_IDX).
  images_N/: the images downsampled N times, covering the same frame (so K scales by the files'
    own size over the camera's); named as in images.bin, else matched to images/ by sorted order
    (as MipNeRF360's loader does).
Checked here (tests/test_converters.py): a miniature tree written byte by byte from that layout
(an odd-sized camera, so that images_4's sizes are rounded) converts, and the pairs' F, K and
correspondences agree with the cameras (3D points projected through the original cameras land
where the converted K, T and F put them; image blobs too).
Not checked against the real files (we have none): that 360_v2's models are undistorted PINHOLE
(models with distortion are refused), and how images_N were made (we assume a resize of the whole
frame to the rounded size; a crop to a multiple of N would shift K by up to N/2 px of the full
image). The points3D tracks are COLMAP's SIFT tracks, not independent ground truth.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _convert import OUTPUT_HELP, add_output_options, check_output_options, write_scene  # noqa: E402

from helpers.data.real.views import ANGLE_BINS, PAIRS_PER_BIN, load_colmap  # noqa: E402

SPLITS = {"train": ["bicycle", "bonsai", "counter", "garden", "kitchen", "room", "stump"],
          "val": ["flowers"], "test": ["treehill"]}


def image_paths(scene_dir: Path, images: str, names: list) -> list[str]:
    """Paths of ``names`` (the model's image names) in ``scene_dir/images``: the same names, else
    the downsampled folder's files in sorted order against ``scene_dir/images/`` (their names may
    differ from the full-size images' the model was made from)."""
    folder = scene_dir / images
    direct = [folder / n for n in names]
    full = scene_dir / "images"
    if all(p.is_file() for p in direct) or not folder.is_dir() or not full.is_dir():
        return [str(p) for p in direct]
    small = sorted(p for p in folder.iterdir() if p.is_file())
    big = sorted(p.name for p in full.iterdir() if p.is_file())
    if len(small) != len(big):
        return [str(p) for p in direct]
    by_name = dict(zip(big, small))
    return [str(by_name.get(n, folder / n)) for n in names]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__ + OUTPUT_HELP,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="unpacked 360_v2 folder (see above)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--split", default="test", choices=list(SPLITS))
    ap.add_argument("--scenes", nargs="*", help="override the split's scenes")
    ap.add_argument("--images", default="images_4", help="image folder inside a scene")
    ap.add_argument("--per-bin", type=int, default=PAIRS_PER_BIN["mipnerf360"])
    ap.add_argument("--seed", type=int, default=0)
    add_output_options(ap, max_side=518, min_matches=20)
    a = ap.parse_args(argv)
    check_output_options(ap, a)
    root = Path(a.root)
    done = 0
    for k, scene in enumerate(a.scenes or SPLITS[a.split]):
        model = root / scene / "sparse" / "0"
        if not model.is_dir():
            print(f"{scene}: skipped, no COLMAP model at {model} (see --help)")
            continue
        views = load_colmap(model, None, name="mipnerf360")
        views.image_paths = image_paths(root / scene, a.images, views.names)
        views.meta.update(scene=scene, images=a.images)
        pairs = views.sample_pairs(a.per_bin, ANGLE_BINS, seed=a.seed + k)
        done += write_scene(views, pairs, Path(a.out) / a.split / scene, a, per_bin=a.per_bin,
                            seed=a.seed + k, images=a.images) is not None
    if not done:
        print(f"no MipNeRF360 scene converted from {root}: see --help for what to download")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
