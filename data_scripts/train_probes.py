#!/usr/bin/env python
"""Train the chapter-4 probes on cached features (data_scripts/cache_features.py) and write a report.

Reads ROOT/{train,val,test} (and ROOT/random/{...}, ROOT/triplets/{...} when present), trains per
layer, all layers in one batched pass: the MLP (hidden 512) and linear probes, the 1-epoch MLP,
the shuffled-label and random-weights controls, the best constant F and the pose-constrained
probe, with the study's recipe (Adam, lr 1e-4, StepLR 10 / 0.5, 30 epochs, early stopping on val)
unless told otherwise. Writes ``--out`` (JSON): per probe and layer the median / mean root Sampson
error (px) on the test split, the median sigma3/sigma1, the kept epoch, and for the pose probe the
median rotation / translation-direction errors (deg); plus the transition layer.

Example::

    python data_scripts/train_probes.py --features features/organism --out features/organism/report.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def report(results: dict) -> dict:
    from helpers.experiments import probing

    out = {}
    for name, res in results.items():
        row = {"median_px": res["median"].tolist(), "mean_px": res["mean"].tolist(),
               "sv_ratio": res["sv_ratio"].median(1).values.tolist(),
               "sv_ratio_px": res["sv_ratio_px"].median(1).values.tolist()}
        if "best_epoch" in res:
            row["best_epoch"] = res["best_epoch"].tolist()
        if "rot_err" in res:
            row["rot_err_deg"] = res["rot_err"].median(1).values.tolist()
            row["trans_err_deg"] = res["trans_err"].median(1).values.tolist()
        if len(row["median_px"]) > 1:
            row["transition_layer"] = probing.transition_layer(row["median_px"])
        out[name] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--features", required=True, help="ROOT with train/ val/ test/ caches")
    ap.add_argument("--out", required=True, help="report JSON")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--hidden", type=int, default=512)
    ap.add_argument("--no-init-constant", action="store_true",
                    help="start probes from nn.Linear's init instead of the best constant F")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    import torch

    from helpers.experiments import probing

    torch.set_num_threads(args.threads)
    root = Path(args.features)
    splits = [probing.load_features(root / s) for s in ("train", "val", "test")]
    rand = None
    if (root / "random" / "train").is_dir():
        rand = tuple(probing.load_features(root / "random" / s) for s in ("train", "val", "test"))
    kw = dict(epochs=args.epochs, lr=args.lr, batch_size=args.batch_size, hidden=args.hidden,
              init_constant=not args.no_init_constant, seed=args.seed, device=args.device, progress=True)
    t0 = time.time()
    results = probing.run_probes(*splits, random_weights=rand, **kw)
    rep = {"settings": vars(args), "meta": splits[0].info, "num_pairs": [len(s) for s in splits],
           "pairs": report(results)}
    if (root / "triplets" / "train").is_dir():
        tri = [probing.load_features(root / "triplets" / s) for s in ("train", "val", "test")]
        rep["triplets"] = {}
        for q, (i, j) in enumerate(tri[0].pairs):
            res = probing.run_probes(*tri, pair=q, variants=("mlp",), **kw)
            rep["triplets"][f"{i}-{j}"] = report(res)
    rep["seconds"] = time.time() - t0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(rep, indent=1))
    mlp = rep["pairs"]["mlp"]
    print("layer  mlp median px  linear  constant")
    for layer, v in enumerate(mlp["median_px"]):
        print(f"{layer:5d}  {v:12.3f}  {rep['pairs']['linear']['median_px'][layer]:7.3f}  "
              f"{rep['pairs']['constant']['median_px'][0]:7.3f}")
    print(f"transition layer {mlp.get('transition_layer')}; wrote {args.out} in {rep['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
