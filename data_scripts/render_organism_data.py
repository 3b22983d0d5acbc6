"""Render the organism's fixed training set: pairs from ``organism_data.training_pair``, in chunks.

Each chunk ``chunk_NNNN.npz`` holds ``chunk`` pairs (``images (n, 2, H, W, 3)`` uint8, ``K (n, 2, 3, 3)``,
``extrinsics (n, 2, 3, 4)`` camera-from-world, ``depth (n, 2, H, W)`` float16 with inf = no surface,
``config``, ``angle_deg``, ``source``, ``seed``). Pair ``i`` is rendered from seed
``SeedSequence([seed, i])``, so the set is a function of ``(--seed, --size, --n)``; chunks are written
atomically and existing ones are skipped, so an interrupted run resumes where it stopped. Not
committed: regenerate it (about 2 minutes per 10,000 pairs at 96 px on 2 cores).

    python data_scripts/render_organism_data.py --out data/organism_train_96 --size 96 --n 20000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from helpers.data.synthetic import stream as od


def pair_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([seed, i]).generate_state(1, dtype=np.uint32)[0])


def render_chunk(args: tuple) -> str:
    out, k, start, n, seed, size, scenes_frac, focal = args
    path = out / f"chunk_{k:04d}.npz"
    if path.exists():
        return path.name
    import torch

    torch.set_num_threads(1)
    pairs = [od.training_pair(pair_seed(seed, i), size=size, scenes_frac=scenes_frac, focal_mm=focal)
             for i in range(start, start + n)]
    arrays = {
        "images": np.stack([p.images for p in pairs]),
        "K": np.stack([p.K for p in pairs]).astype(np.float32),
        "extrinsics": np.stack([p.extrinsics for p in pairs]).astype(np.float32),
        "depth": np.stack([p.depth for p in pairs]).astype(np.float16),
        "config": np.array([p.meta["config"] for p in pairs]),
        "angle_deg": np.array([p.meta["angle_deg"] for p in pairs], np.float32),
        "source": np.array([p.meta["source"] for p in pairs]),
        "index": np.arange(start, start + n),
    }
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return path.name


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=20000, help="number of pairs")
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunk", type=int, default=500)
    ap.add_argument("--scenes-frac", type=float, default=0.5, help="fraction from helpers.data.synthetic.scenes (rest: primitives)")
    ap.add_argument("--focal-mm", type=float, default=50.0, help="both views' focal length; 0 = random per pair")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    from tqdm import tqdm

    a.out.mkdir(parents=True, exist_ok=True)
    info = {"n": a.n, "size": a.size, "seed": a.seed, "chunk": a.chunk, "scenes_frac": a.scenes_frac,
            "focal_mm": a.focal_mm}
    info_path = a.out / "info.json"
    if info_path.exists() and json.loads(info_path.read_text()) != info:
        raise SystemExit(f"{a.out} holds a different set ({info_path.read_text().strip()}); choose another --out")
    info_path.write_text(json.dumps(info))
    focal = a.focal_mm or None
    jobs = [(a.out, k, s, min(a.chunk, a.n - s), a.seed, a.size, a.scenes_frac, focal)
            for k, s in enumerate(range(0, a.n, a.chunk))]
    todo = [j for j in jobs if not (a.out / f"chunk_{j[1]:04d}.npz").exists()]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc=f"rendering {a.n} pairs at {a.size} px",
               unit="chunk")
    if a.workers <= 1:
        for job in todo:
            render_chunk(job)
            bar.update(1)
    else:
        with Pool(a.workers) as pool:
            for _ in pool.imap_unordered(render_chunk, todo):
                bar.update(1)
    bar.close()


if __name__ == "__main__":
    main()
