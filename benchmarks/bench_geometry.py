"""Batched torch geometry vs a per-pair OpenCV loop, measured in the same run.

    .venv/bin/python benchmarks/bench_geometry.py [--pairs 10000] [--points 64]

Sampson distance: ``helpers.geometry.sampson_distance`` on a (pairs, points) batch vs
``cv2.sampsonDistance`` called once per correspondence. 8-point: ``helpers.geometry.eight_point``
on the batch vs ``cv2.findFundamentalMat(FM_8POINT)`` once per pair. Prints times and ratios (not a
timed test; numbers depend on the machine). Both sides get the same float64 inputs; the results
are checked to agree before anything is timed.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch

from helpers import geometry as g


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


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=10_000)
    ap.add_argument("--points", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: the OpenCV loop runs on one core too)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(1)
    P, N = args.pairs, args.points
    print(f"torch {torch.__version__} ({torch.get_num_threads()} threads), OpenCV {cv2.__version__}; "
          f"{P} pairs x {N} correspondences, float64, best of {args.repeat}")
    p1, p2, F = scenes(P, N)
    t1, t2, tF = (torch.from_numpy(a) for a in (p1, p2, F))
    h1 = np.concatenate([p1, np.ones((P, N, 1))], -1)[..., None]  # (P, N, 3, 1) for OpenCV
    h2 = np.concatenate([p2, np.ones((P, N, 1))], -1)[..., None]

    # ---- Sampson: one batched call vs one cv2 call per correspondence
    def cv_sampson():
        return np.array([[cv2.sampsonDistance(h1[i, j], h2[i, j], F[i]) for j in range(N)] for i in range(P)])

    ref = cv_sampson()
    ours = g.sampson_distance(t1, t2, tF).numpy()
    assert np.allclose(ours, ref, rtol=1e-8), "Sampson distances disagree"
    ts_cv = best_of(cv_sampson, 1)
    ts_t = best_of(lambda: g.sampson_distance(t1, t2, tF), args.repeat)

    # ---- 8-point: one batched call vs one cv2.findFundamentalMat per pair
    def cv_8point():
        return np.stack([cv2.findFundamentalMat(p1[i], p2[i], cv2.FM_8POINT)[0] for i in range(P)])

    Fc = g.normalize_fundamental(cv_8point())
    Fo = g.eight_point(t1, t2).numpy()
    diff = np.minimum(np.abs(Fo - Fc).max((1, 2)), np.abs(Fo + Fc).max((1, 2)))  # up to sign
    # OpenCV solves the 9x9 normal equations (eigen of A^T A), we the SVD of A: they differ where
    # the null space is ill-conditioned
    assert np.median(diff) < 1e-8 and np.quantile(diff, 0.99) < 1e-4, f"8-point results disagree: {diff.max():.2e}"
    t8_cv = best_of(cv_8point, args.repeat)
    t8_t = best_of(lambda: g.eight_point(t1, t2), args.repeat)

    print(f"{'':24s}{'OpenCV loop':>14s}{'batched torch':>16s}{'speed-up':>11s}")
    print(f"{'Sampson distance':24s}{ts_cv:13.3f}s{ts_t:15.4f}s{ts_cv / ts_t:10.0f}x")
    print(f"{'8-point':24s}{t8_cv:13.3f}s{t8_t:15.4f}s{t8_cv / t8_t:10.1f}x")
    print(f"8-point agreement with OpenCV (unit-norm F, up to sign): median {np.median(diff):.1e}, "
          f"max {diff.max():.1e}")
    print(f"per pair: OpenCV 8-point {t8_cv / P * 1e6:.1f} us, batched {t8_t / P * 1e6:.1f} us; "
          f"Sampson per point: OpenCV {ts_cv / (P * N) * 1e9:.0f} ns, batched {ts_t / (P * N) * 1e9:.1f} ns")


if __name__ == "__main__":
    main()
