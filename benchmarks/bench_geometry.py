"""Batched torch geometry vs a per-pair OpenCV loop, measured in the same run.

    .venv/bin/python benchmarks/bench_geometry.py [--pairs 10000] [--points 64] [--repeat 5]

Sampson distance: ``helpers.geometry.sampson_distance`` on a (pairs, points) batch vs
``cv2.sampsonDistance`` called once per correspondence. 8-point: ``helpers.geometry.eight_point``
on the batch vs ``cv2.findFundamentalMat(FM_8POINT)`` once per pair; for reference also the batched
LAPACK path that ``eight_point`` takes for small batches and for inputs that need gradients (before
the batch-last path, it was the only one). The OpenCV loop runs on one thread (``cv2.setNumThreads(1)``,
and the per-pair call is serial anyway); torch is timed both on one thread (the fair comparison) and
on its default number of threads. The timings alternate between the contenders, round by round, and
the best round of each counts (not a timed test; numbers depend on the machine). Both sides get the
same float64 inputs; the results are checked to agree before anything is timed.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch

from helpers import geometry as g
from helpers.geometry import solvers


def scenes(pairs: int, points: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    K = g.intrinsics_from_focal(rng.uniform(24, 100, (pairs, 2)), 640, 480)
    d = rng.normal(size=(pairs, 2, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    T = g.look_at(d * 4.0, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    X = rng.uniform(-0.5, 0.5, (pairs, points, 3))
    p1 = g.project(K[:, 0], T[:, 0], X) + rng.normal(0, 0.5, (pairs, points, 2))
    p2 = g.project(K[:, 1], T[:, 1], X) + rng.normal(0, 0.5, (pairs, points, 2))
    F = g.fundamental_from_cameras(K[:, 0], T[:, 0], K[:, 1], T[:, 1])
    return p1, p2, F


def best_of(contenders: dict, rounds: int) -> dict:
    """Best time (s) of each ``name: (fn, torch_threads)``, timed in alternation round by round."""
    times = {name: [] for name in contenders}
    for _ in range(rounds):
        for name, (fn, threads) in contenders.items():
            torch.set_num_threads(threads)
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: min(t) for name, t in times.items()}


def up_to_sign(A, B):
    return np.minimum(np.abs(A - B).max((1, 2)), np.abs(A + B).max((1, 2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=10_000)
    ap.add_argument("--points", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=5, help="rounds (the best of each contender counts)")
    args = ap.parse_args()
    default_threads = torch.get_num_threads()
    cv2.setNumThreads(1)
    P, N = args.pairs, args.points
    print(f"torch {torch.__version__} (1 and {default_threads} threads), OpenCV {cv2.__version__} (1 thread); "
          f"{P} pairs x {N} correspondences, float64, best of {args.repeat} rounds")
    p1, p2, F = scenes(P, N)
    t1, t2, tF = (torch.from_numpy(a) for a in (p1, p2, F))
    h1 = np.concatenate([p1, np.ones((P, N, 1))], -1)[..., None]  # (P, N, 3, 1) for OpenCV
    h2 = np.concatenate([p2, np.ones((P, N, 1))], -1)[..., None]

    # ---- Sampson: one batched call vs one cv2 call per correspondence
    def cv_sampson():
        return np.array([[cv2.sampsonDistance(h1[i, j], h2[i, j], F[i]) for j in range(N)] for i in range(P)])

    ours = g.sampson_distance(t1, t2, tF).numpy()
    assert np.allclose(ours, cv_sampson(), rtol=1e-8), "Sampson distances disagree"

    # ---- 8-point: one batched call vs one cv2.findFundamentalMat per pair
    def cv_8point():
        return np.stack([cv2.findFundamentalMat(p1[i], p2[i], cv2.FM_8POINT)[0] for i in range(P)])

    def lapack_8point():
        return solvers._eight_point_lapack(t1, t2, None, True)

    Fc = g.normalize_fundamental(cv_8point())
    Fo = g.eight_point(t1, t2).numpy()
    assert solvers._use_batch_last(t1, t2, None), "eight_point would not take the batch-last path"
    diff = up_to_sign(Fo, Fc)
    # OpenCV rounds the points to float32 and solves the 9 x 9 normal equations: the two differ where
    # the null space is ill-conditioned
    assert np.median(diff) < 1e-8 and np.quantile(diff, 0.99) < 1e-4, f"8-point results disagree: {diff.max():.2e}"
    dl = up_to_sign(Fo, lapack_8point().numpy())

    sampson = best_of({"cv": (cv_sampson, 1),
                       "torch 1": (lambda: g.sampson_distance(t1, t2, tF), 1),
                       "torch n": (lambda: g.sampson_distance(t1, t2, tF), default_threads)},
                      max(args.repeat // 2, 1))  # the OpenCV loop takes ~1.5 s a round
    eight = best_of({"cv": (cv_8point, 1),
                     "torch 1": (lambda: g.eight_point(t1, t2), 1),
                     "torch n": (lambda: g.eight_point(t1, t2), default_threads),
                     "lapack 1": (lapack_8point, 1)}, args.repeat)
    torch.set_num_threads(default_threads)

    print(f"{'':38s}{'OpenCV loop':>12s}{'batched torch':>15s}{'speed-up':>10s}")
    for name, t in (("Sampson distance", sampson), ("8-point", eight)):
        for key, threads in (("torch 1", 1), ("torch n", default_threads)):
            label = f"{name}, torch on {threads} thread{'s' if threads > 1 else ''}"
            print(f"{label:38s}{t['cv']:11.3f}s{t[key]:14.4f}s{t['cv'] / t[key]:9.1f}x")
    print(f"{'8-point, LAPACK path (1 thread)':38s}{eight['cv']:11.3f}s{eight['lapack 1']:14.4f}s"
          f"{eight['cv'] / eight['lapack 1']:9.1f}x")
    print(f"8-point agreement with OpenCV (unit-norm F, up to sign): median {np.median(diff):.1e}, "
          f"99% {np.quantile(diff, 0.99):.1e}, max {diff.max():.1e}; with the LAPACK path: median "
          f"{np.median(dl):.1e}, max {dl.max():.1e}")
    print(f"per pair: OpenCV 8-point {eight['cv'] / P * 1e6:.1f} us, batched {eight['torch 1'] / P * 1e6:.2f} us "
          f"(1 thread); Sampson per point: OpenCV {sampson['cv'] / (P * N) * 1e9:.0f} ns, batched "
          f"{sampson['torch 1'] / (P * N) * 1e9:.1f} ns (1 thread)")


if __name__ == "__main__":
    main()
