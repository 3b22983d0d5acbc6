"""Render the synthetic dataset (the study's splits, sec. 3.3 and appendix A) to disk.

    .venv/bin/python data_scripts/make_synthetic.py --out data/synthetic --scale ci
    .venv/bin/python data_scripts/make_synthetic.py --out data/synthetic --scale full --split train --workers 2

Writes ``OUT/<split>/<pair_id>.npz`` (one helpers.data.PairSample each: images, K, extrinsics,
depth, F, dense visibility-checked correspondences, normals, ids, meta) and
``OUT/<split>/manifest.json`` with the sha256 of every file. Files are written atomically
(temporary file + os.replace); re-running resumes where an interrupted run stopped; the same
--seed gives byte-identical files. Read them back with helpers.data.synthetic_split(split,
scale, root=OUT).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers.data.synthetic.splits import write_split  # noqa: E402
from helpers.data.synthetic.scenes import SCALES, SPLITS, split_specs, triplet_specs  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output folder (created)")
    ap.add_argument("--scale", default="ci", choices=list(SCALES), help="ci: a handful of pairs per split at "
                    "112 px; full: the study's counts at 224 px")
    ap.add_argument("--split", default="all", choices=["all", *SPLITS], help="which split (default: all)")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (scene yaw, lights, cameras)")
    ap.add_argument("--resolution", type=int, default=None, help="image side in px (default: the scale's)")
    ap.add_argument("--workers", type=int, default=1, help="rendering processes")
    ap.add_argument("--supersample", type=int, default=1, help="odd s > 1: anti-aliased images (s^2 x the cost)")
    ap.add_argument("--verify", action="store_true", help="re-check the checksums of existing files")
    ap.add_argument("--triplets", action="store_true", help="also write the split's triplets (OUT/<split>_triplets/)")
    ap.add_argument("--dry-run", action="store_true", help="print the number of pairs per split and exit")
    args = ap.parse_args(argv)
    splits = SPLITS if args.split == "all" else (args.split,)
    if args.dry_run:
        for sp in splits:
            print(f"{sp}: {len(split_specs(sp, args.scale, args.seed, args.resolution))} pairs, "
                  f"{len(triplet_specs(sp, args.scale, args.seed, args.resolution))} triplets")
        return 0
    t0 = time.perf_counter()
    n = 0
    for sp in splits:
        m = write_split(args.out, sp, args.scale, args.seed, args.resolution, workers=args.workers,
                        verify=args.verify, supersample=args.supersample)
        n += m["num_pairs"]
        if args.triplets:
            write_split(args.out, sp, args.scale, args.seed, args.resolution, workers=args.workers,
                        verify=args.verify, kind="triplets", supersample=args.supersample)
    size = sum(f.stat().st_size for f in Path(args.out).rglob("*.npz"))
    print(f"{n} pairs in {', '.join(splits)} under {args.out}: {size / 2**20:.1f} MiB, "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
