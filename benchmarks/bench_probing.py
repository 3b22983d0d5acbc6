#!/usr/bin/env python
"""Batched probes: all layers in one pass (stacked weights) vs one layer at a time.

Same data, same seed, same recipe, in the same run: :func:`helpers.experiments.probing.train_probes`
on the whole stack, and on each layer alone (its fastest one-probe path: the direct Sampson loss and
plain matrix products). Prints, per thread count, the wall times (the best of ``--repeat`` runs of
each path, run alternately), the speed-up and the largest difference between the two results (float
rounding: the stack computes its loss and narrow layers as products over the stack; see
tests/test_probing.py::test_batched_training_equals_per_layer).

    .venv/bin/python benchmarks/bench_probing.py                    # 24 layers (VGGT's count), CPU, 1 and 2 threads
    .venv/bin/python benchmarks/bench_probing.py --layers 12 --dim 1024 --device cuda --threads 8
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--layers", type=int, default=24)
    ap.add_argument("--pairs", type=int, default=256, help="training pairs")
    ap.add_argument("--points", type=int, default=256, help="correspondences per pair")
    ap.add_argument("--dim", type=int, default=128, help="feature width (organism 128, VGGT 2048)")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--kind", default="mlp", choices=("mlp", "linear"))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=5, help="runs of each path; the fastest is reported")
    args = ap.parse_args(argv)

    import torch

    from helpers.experiments import probing as pr

    g = torch.Generator().manual_seed(0)
    n, m, L = args.pairs, args.points, args.layers
    hw = torch.full((n, 2), 224, dtype=torch.long)
    K = torch.tensor([[200.0, 0, 111.5], [0, 200.0, 111.5], [0, 0, 1]], dtype=torch.float64).expand(n, 2, 3, 3)
    T = torch.zeros(n, 2, 3, 4, dtype=torch.float64)
    T[:, :, :, :3] = torch.eye(3, dtype=torch.float64)
    T[:, 1, 0, 3] = 1.0
    fs = pr.FeatureSet(torch.randn(n, L, 2, args.dim, generator=g), torch.rand(n, 1, 2, m, 2, generator=g) * 223,
                       torch.ones(n, 1, m, dtype=torch.bool), torch.eye(3, dtype=torch.float64).expand(n, 1, 3, 3),
                       K.clone(), T, hw, [(0, 1)])
    X, tg = pr.probe_inputs(fs), pr.make_targets(fs)
    Xv, tv = X[:, : n // 4], tg.index(torch.arange(n // 4))
    pr.train_probes(X[:1, :64], tg.index(torch.arange(64)), Xv[:1], tv, kind=args.kind, epochs=1)  # warm-up

    def sync():
        if str(args.device).startswith("cuda"):
            torch.cuda.synchronize()

    def timed(fn):
        sync()
        t0 = time.perf_counter()
        out = fn()
        sync()
        return out, time.perf_counter() - t0

    print(f"{L} layers x {args.kind} probes, {n} pairs x {m} points, dim {args.dim}, {args.epochs} epochs, "
          f"batch {args.batch_size}, {args.device}, best of {args.repeat}")
    kw = dict(kind=args.kind, epochs=args.epochs, batch_size=args.batch_size, device=args.device, seed=0)
    for threads in args.threads:
        torch.set_num_threads(threads)
        t_batched = t_loop = float("inf")
        for _ in range(args.repeat):      # alternately, so that a slow spell of a shared machine hits both
            batched, t = timed(lambda: pr.train_probes(X, tg, Xv, tv, **kw))
            t_batched = min(t_batched, t)
            singles, t = timed(lambda: [pr.train_probes(X[i:i + 1], tg, Xv[i:i + 1], tv, **kw) for i in range(L)])
            t_loop = min(t_loop, t)
        eb = pr.evaluate_probes(batched, Xv, tv)["mean"]
        el = torch.cat([pr.evaluate_probes(s, Xv[i:i + 1], tv)["mean"] for i, s in enumerate(singles)])
        print(f"{threads} thread(s): batched (one pass) {t_batched:6.2f} s, one layer at a time {t_loop:6.2f} s, "
              f"speed-up {t_loop / t_batched:4.1f}x; max |difference| of the per-layer mean error "
              f"{(eb - el).abs().max().item():.1e} px")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
