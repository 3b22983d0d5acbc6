"""Full-size VGGT (aggregator + camera head, 1.13 B parameters) on the CPU: time and peak memory of a
traced forward pass that scores correspondences in all 24 global layers x 16 heads.

    .venv/bin/python benchmarks/bench_vggt_full.py [--size 518] [--views 2] [--threads 2] [--untraced]

Random weights (N(0, 0.02^2), LayerNorm weights 1), float32, two 518 x 518 views. The trace uses a
reducer inside the hook (``run_with_trace(..., reduce=fn)``): for every global block, head and
view-0 patch it keeps the argmax over view 1's patches and the attention mass on view 1, so at most
one layer's pattern (16 x 2748 x 2748 floats, 483 MB) exists at a time. Prints wall time, the
process's peak RSS (``resource.getrusage``: it includes Python, torch and the weights), the weights'
size, and their ratio (goal: peak <= 1.5 x weights). Needs ~7 GB of RAM; run it on a quiet machine.

Measured on the 2-core build machine (shared, load ~5; torch 2.13 CPU, 2 threads), --untraced:
build 19.9 s; untraced forward 117.5 s wall; traced forward 151.9 s wall (user+sys of the whole run
3.1 min over 4.9 min wall: the cores were shared); largest pattern held 0.483 GB; trace kept
1.05 MB; peak RSS 6.04 GB = 1.34 x the 4.50 GB of weights.
"""

from __future__ import annotations

import argparse
import resource
import time

import torch


def rss_gb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 1e9


def peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9  # ru_maxrss is in KiB on Linux


def build_random_vggt():
    """VGGT-1B (aggregator + camera head) built on the meta device, then materialised once with random weights."""
    from helpers.models.vggt import PRESETS, VGGT

    with torch.device("meta"):
        model = VGGT(PRESETS["1b"])
    model = model.to_empty(device="cpu")
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith(".weight") and p.dim() == 1 and "norm" in name.rsplit(".", 2)[-2]:
                p.fill_(1.0)
            else:
                p.normal_(0.0, 0.02, generator=g)
        agg = model.aggregator
        agg._resnet_mean.copy_(torch.tensor([0.485, 0.456, 0.406]).view(1, 1, 3, 1, 1))
        agg._resnet_std.copy_(torch.tensor([0.229, 0.224, 0.225]).view(1, 1, 3, 1, 1))
    return model.eval()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=518)
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--untraced", action="store_true", help="also time a forward pass without hooks")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    t0 = time.perf_counter()
    model = build_random_vggt()
    n_params = sum(p.numel() for p in model.parameters())
    weights_gb = sum(p.numel() * p.element_size() for p in model.parameters()) / 1e9
    print(f"built VGGT aggregator + camera head: {n_params:,} parameters, {weights_gb:.2f} GB float32, "
          f"in {time.perf_counter() - t0:.1f} s; RSS now {rss_gb():.2f} GB")

    views = torch.rand(1, args.views, 3, args.size, args.size, generator=torch.Generator().manual_seed(1))
    sites = {s.name: s for s in model.attention_sites(args.views, (args.size, args.size))}
    largest = {"bytes": 0}

    def score(pattern: torch.Tensor, name: str) -> dict[str, torch.Tensor]:
        largest["bytes"] = max(largest["bytes"], pattern.numel() * pattern.element_size())
        block = sites[name].patch_block(pattern, 0, 1)  # (B, heads, P0, P1): view-0 patches -> view-1 patches
        return {"argmax": block.argmax(-1).to(torch.int16), "mass": block.sum(-1).mean(-1)}

    if args.untraced:
        t0, c0 = time.perf_counter(), time.process_time()
        with torch.no_grad():
            model(views)
        print(f"untraced forward: {time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU; "
              f"peak RSS so far {peak_gb():.2f} GB")

    t0, c0 = time.perf_counter(), time.process_time()
    pred, trace = model.run_with_trace(views, list(sites), reduce=score)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    kept = sum(v.numel() * v.element_size() for r in trace.values() for v in r.values())
    peak = peak_gb()
    print(f"traced forward ({len(trace)} global layers x {model.config.num_heads} heads scored, "
          f"{args.views} views of {args.size}x{args.size}): {wall:.1f} s wall, {cpu:.1f} s CPU, "
          f"{args.threads} threads (wall > CPU / threads when the cores are shared)")
    print(f"largest attention pattern held: {largest['bytes'] / 1e9:.3f} GB (one layer); "
          f"trace kept: {kept / 1e6:.2f} MB")
    print(f"peak RSS {peak:.2f} GB = {peak / weights_gb:.2f} x the weights ({weights_gb:.2f} GB); goal <= 1.5 x")
    mass = torch.stack([trace[n]["mass"][0] for n in sites])  # (layers, heads)
    print(f"prediction valid: {bool(pred.valid.item())}; mean attention mass on the other view per layer: "
          + " ".join(f"{m:.3f}" for m in mass.mean(1).tolist()))


if __name__ == "__main__":
    main()
