"""What convert_dtu.py, convert_eth3d.py and convert_mipnerf360.py share: the output options (square
pairs at a model's input size by default, as the chapters take them) and writing one scene's pairs.
convert_middlebury.py shares the size options (--size, --patch-size) and their check."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers.data.real.folders import write_pairs  # noqa: E402

OUTPUT_HELP = """
Output pairs: by default each view's centred square (side min(H, W)) resized to --size px, the
square input the chapters and the models take (chapters 4-7 refuse other sizes, naming --size):
the crop shifts the principal point, the resize scales fx, fy and cx + 1/2, cy + 1/2 (pixel
centres at integers, CONTRIBUTING.md); correspondences outside either square are dropped.
--full-frame keeps the whole frame instead (longer side at most --max-side), for other uses.
"""


def add_size_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--size", type=int, default=96, help="square size in px (organism 96, VGGT 518; a multiple "
                                                          "of the model's patch size)")
    ap.add_argument("--patch-size", type=int, default=8, help="the model's patch size, to check --size "
                                                              "(organism 8, VGGT 14)")


def check_size(ap: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    if a.size % a.patch_size:
        ap.error(f"--size {a.size} is not a multiple of the patch size {a.patch_size}: the models' size check "
                 f"would refuse it (try {a.size // a.patch_size * a.patch_size})")


def add_output_options(ap: argparse.ArgumentParser, max_side: int | None, min_matches: int) -> None:
    add_size_options(ap)
    ap.add_argument("--full-frame", action="store_true", help="keep the whole frame (not square: the chapters "
                                                              "refuse such pairs)")
    ap.add_argument("--max-side", type=int, default=max_side, help="with --full-frame: longest side in px")
    ap.add_argument("--min-matches", type=int, default=min_matches,
                    help="drop pairs with fewer ground-truth correspondences (counted in the written pair)")
    ap.add_argument("--allow-distortion", action="store_true",
                    help="convert COLMAP cameras with non-zero distortion (it is ignored: F is then approximate)")


def check_output_options(ap: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    if not a.full_frame:
        check_size(ap, a)


def write_scene(views, pairs, out_dir, a: argparse.Namespace, **header) -> dict | None:
    """Write ``views.pair(i, j)`` for ``pairs`` to ``out_dir`` (folders.write_pairs: atomic, resumable,
    manifest with sha256). Returns the manifest, or None where the scene is refused."""
    scene = views.meta.get("scene")
    if views.meta.get("distorted_views") and not a.allow_distortion:
        print(f"{scene}: skipped, {views.meta['distorted_views']} views have cameras with distortion "
              f"({', '.join(views.meta['camera_models'])}), which the conversion ignores: use the undistorted "
              "model (or --allow-distortion)")
        return None
    if views.image_paths is None or not any(Path(p).is_file() for p in views.image_paths):
        print(f"{scene}: warning, no images found (e.g. {views.image_paths[0] if views.image_paths else None}): "
              "pairs are written without images, which the chapters cannot use")
    size = None if a.full_frame else a.size
    max_side = a.max_side if a.full_frame else None

    def samples():
        for i, j in pairs:
            s = views.pair(i, j, max_side=max_side, size=size)
            if len(s.pts1) >= a.min_matches:
                yield s

    head = dict(header, dataset=views.meta.get("dataset"), scene=scene, size=size, max_side=max_side,
                min_matches=a.min_matches, correspondences=views.meta.get("correspondences"))
    m = write_pairs(samples(), out_dir, head)
    print(f"{scene}: {m['num_pairs']} of {len(pairs)} pairs -> {out_dir}")
    return m
