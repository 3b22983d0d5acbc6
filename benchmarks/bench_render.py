"""Renderer throughput: ground-truth pairs per second at 224 px (goal: >= 20 pairs/s on 2 cores).

    .venv/bin/python benchmarks/bench_render.py [--resolution 224] [--pairs 40] [--workers 1 2]

A "pair" is what the dataset stores: two views (RGB with shadows, depth, normals, ids) plus F and
dense visibility-checked correspondences. Scenes are the ci test split's (10 categories, 4 camera
configurations), scene by scene. Prints wall-clock pairs/s per worker count, and CPU seconds per pair of the
single-process run (what the machine's load does not change).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers.data.pairs import sha256  # noqa: E402
from helpers.data.synthetic.splits import render_spec  # noqa: E402
from helpers.data.synthetic.scenes import split_specs  # noqa: E402


def _specs(n, resolution):
    """The first camera pair of each configuration of the test split's scenes, in dataset order
    (scene by scene, as make_synthetic renders them: a scene is built once for its pairs)."""
    specs = [s for s in split_specs("test", "full", resolution=resolution) if s["pair_index"] == 0]
    return specs[:n]


def run(n, resolution, workers):
    specs = _specs(n, resolution)
    render_spec(specs[0])  # warm: imports, Embree, torch
    if workers == 1:
        t0, c0 = time.perf_counter(), time.process_time()
        samples = [render_spec(s) for s in specs]
        rate, cpu = len(specs) / (time.perf_counter() - t0), (time.process_time() - c0) / len(specs)
        with tempfile.TemporaryDirectory() as tmp:
            c0 = time.process_time()
            for k, p in enumerate(samples):
                p.to_npz(Path(tmp) / f"{k}.npz")
                sha256(Path(tmp) / f"{k}.npz")
            write = (time.process_time() - c0) / len(specs)
        print(f"  writing one pair (npz + sha256): {write * 1000:.0f} ms CPU")
        return rate, cpu
    import multiprocessing as mp
    with mp.get_context("fork").Pool(workers) as pool:
        pool.map(render_spec, specs[:workers * 2])  # warm the workers
        t0 = time.perf_counter()
        pool.map(render_spec, specs, chunksize=2)
        return len(specs) / (time.perf_counter() - t0), None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=224)
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args(argv)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    for w in a.workers:
        rate, cpu = run(a.pairs, a.resolution, w)
        extra = f", {cpu * 1000:.0f} ms CPU per pair (-> {1 / cpu:.1f} pairs/s per free core)" if cpu else ""
        print(f"{a.resolution} px, {w} worker(s): {rate:.1f} pairs/s wall{extra}")


if __name__ == "__main__":
    main()
