#!/usr/bin/env python
"""Cache per-layer features of a dataset split for probing (chapter 4; format in helpers/experiments/probing/cache.py).

For camera-token models (organism, VGGT, DA3) it stores every view's camera token after each layer;
for DUSt3R the patch-averaged features after each decoder block; plus the probing targets (GT
correspondences subsampled to --num-points per pair, GT F, K, extrinsics, image size).

Resumable (finished chunks are skipped; re-run the same command after an interruption) and
sharded: ``--shard i/n`` computes every n-th chunk starting at i, so n processes (GPUs, machines,
a SLURM array with ``--shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT``) together fill one
directory. The layout chapter 4 reads (its FEATURES parameter is ROOT)::

    ROOT/{train,val,test}/            the model's features
    ROOT/random/{train,val,test}/     the same architecture with random weights (--random-weights)
    ROOT/triplets/{train,val,test}/   triplets (--triplets)

Examples::

    # the organism at the study's synthetic scale (one shard of four)
    python data_scripts/cache_features.py --model organism --split train --scale full \\
        --data-root data/synthetic --out features/organism/train --shard 0/4
    # VGGT from a local checkpoint, on a GPU, stored as float16
    python data_scripts/cache_features.py --model vggt --checkpoint ~/weights/vggt.pt \\
        --split test --scale full --resolution 518 --device cuda --fp16 --out features/vggt/test
    # real pairs (data_scripts/convert_*.py --size 518) as the test split of VGGT
    python data_scripts/cache_features.py --model vggt --checkpoint ~/weights/vggt.pt \\
        --data-root data/real/dtu --resolution 518 --device cuda --out features/vggt/dtu/test

``--data-root`` is either make_synthetic.py's folder (its ``--split``) or a folder of real pairs
(converted by data_scripts/convert_*.py: every pair in it, ``--per-bin`` at most per scene and
angle bin; real pairs are test pairs, the probes train on the synthetic train split).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="organism", help="organism | vggt | dust3r | da3")
    ap.add_argument("--checkpoint", default=None, help="local weights (None: the model's default)")
    ap.add_argument("--split", default="test", help="a helpers.data.synthetic.scenes split: train, val, test, ...")
    ap.add_argument("--scale", default="ci", choices=("ci", "full"))
    ap.add_argument("--data-root", default=None,
                    help="make_synthetic.py's folder (--split of it) or a folder of real pairs "
                         "(data_scripts/convert_*.py); None renders the synthetic split in memory")
    ap.add_argument("--per-bin", type=int, default=None,
                    help="real pairs: at most this many per scene and angle bin (seeded); default all")
    ap.add_argument("--triplets", action="store_true", help="cache triplets (all three pairs) instead of pairs")
    ap.add_argument("--resolution", type=int, default=None,
                    help="render (synthetic) at this size; e.g. 518 for VGGT, 224/512 for DUSt3R")
    ap.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("H", "W"),
                    help="resize images (and K, points, F) to H W before the model")
    ap.add_argument("--out", required=True, help="cache directory for this split")
    ap.add_argument("--shard", default="0/1", help="i/n: this process computes chunks c with c %% n == i")
    ap.add_argument("--chunk-size", type=int, default=32)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--num-points", type=int, default=256, help="GT correspondences kept per pair")
    ap.add_argument("--hook", default="auto", choices=("auto", "camera_token", "features"))
    ap.add_argument("--random-weights", action="store_true",
                    help="control: the same architecture with random weights")
    ap.add_argument("--fp16", action="store_true", help="store features as float16")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    import torch

    from helpers.experiments import probing
    from helpers.data import synthetic_split, synthetic_triplets
    from helpers.data.real.folders import correspondence_kinds, data_kind, load_pairs
    from helpers.models import load

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    if args.random_weights and args.model == "organism":
        try:   # the organism's own untrained snapshot (its training init), else a seeded fresh one
            model, label = load("organism", "init"), "init"
        except FileNotFoundError:
            model, label = load("organism", None, pretrained=False), f"random-init-seed{args.seed}"
    else:
        model = load(args.model, args.checkpoint)
        label = str(args.checkpoint or "default")
        if args.random_weights:
            model, label = probing.reinitialize(model, args.seed), f"random-init-seed{args.seed}"
    t0 = time.time()
    kind = data_kind(args.data_root)
    if args.triplets and kind == "pairs":
        raise SystemExit(f"{args.data_root} holds real pairs: triplets come from the synthetic scenes only")
    if args.triplets:
        samples = synthetic_triplets(args.split, args.scale, resolution=args.resolution, seed=args.seed)
    elif kind == "pairs":
        samples = load_pairs(args.data_root, per_bin=args.per_bin, seed=args.seed, size=args.resolution)
        args.split = "real"
        print(f"real pairs from {args.data_root}; correspondences: {'; '.join(correspondence_kinds(samples))}")
    else:
        samples = synthetic_split(args.split, args.scale, root=args.data_root, resolution=args.resolution,
                                  seed=args.seed, progress=True)
    print(f"{len(samples)} samples of {args.split}/{args.scale} ready in {time.time() - t0:.1f} s", flush=True)
    out = probing.cache_features(
        model, samples, args.hook, args.out, shard=args.shard, chunk_size=args.chunk_size,
        batch_size=args.batch_size, num_points=args.num_points, seed=args.seed,
        image_hw=tuple(args.image_size) if args.image_size else None,
        dtype="float16" if args.fp16 else "float32", device=args.device, model_name=args.model,
        checkpoint=label, extra={"split": args.split, "scale": args.scale, "triplets": args.triplets,
                                 "resolution": args.resolution})
    print(f"wrote {out} (shard {args.shard}) in {time.time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
