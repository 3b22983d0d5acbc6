"""Scoring predicted cameras and attention against ground truth (chapters 3-7 reuse these).

* :func:`rotation_error_deg`, :func:`translation_direction_error_deg`: relative pose of view 2 with
  respect to view 1, predicted vs ground truth.
* :func:`sampson_rms` and :func:`pose_fundamental`: the F implied by predicted cameras, scored as
  the study does (the root of the Sampson distance, in pixels, against ground-truth correspondences).
* :class:`FixedPoseBaseline`: the best single relative pose (and intrinsics) fitted on the train
  split, no image information; what any image-based method has to beat.
* :func:`head_correspondence_accuracy`: the study's QK-argmax correspondence accuracy for every
  head of every cross-view attention site, with the chance level, the "same patch position" guess
  and the displaced subset.

Numpy or torch in, numpy out; shapes in the docstrings. F maps view-1 points to view-2 lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


def _np(x) -> np.ndarray:
    return x.detach().cpu().double().numpy() if torch.is_tensor(x) else np.asarray(x, dtype=np.float64)


def relative_pose(T1, T2) -> tuple[np.ndarray, np.ndarray]:
    """Pose of camera 2 w.r.t. camera 1 from camera-from-world ``(*, 3, 4)``: ``x2 = R x1 + t``."""
    T1, T2 = _np(T1), _np(T2)
    R = T2[..., :3] @ np.swapaxes(T1[..., :3], -1, -2)
    t = T2[..., 3] - (R @ T1[..., 3:])[..., 0]
    return R, t


def rotation_error_deg(R_pred, R_gt) -> np.ndarray:
    """Geodesic angle (deg) between rotations ``(*, 3, 3)``."""
    R = _np(R_pred) @ np.swapaxes(_np(R_gt), -1, -2)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def translation_direction_error_deg(t_pred, t_gt) -> np.ndarray:
    """Angle (deg) between translation directions ``(*, 3)`` (scale-free; 90 when one is zero)."""
    a, b = _np(t_pred), _np(t_gt)
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    cos = (a * b).sum(-1) / np.maximum(na * nb, 1e-12)
    return np.where((na < 1e-12) | (nb < 1e-12), 90.0, np.degrees(np.arccos(np.clip(cos, -1, 1))))


def skew(v: np.ndarray) -> np.ndarray:
    v = _np(v)
    z = np.zeros_like(v[..., 0])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def pose_fundamental(K1, T1, K2, T2) -> np.ndarray:
    """F ``(*, 3, 3)`` (unit Frobenius norm) with ``x2^T F x1 = 0`` from two cameras."""
    R, t = relative_pose(T1, T2)
    F = np.swapaxes(np.linalg.inv(_np(K2)), -1, -2) @ skew(t) @ R @ np.linalg.inv(_np(K1))
    return F / np.linalg.norm(F, axis=(-2, -1), keepdims=True).clip(1e-300)


def sampson_distance(pts1, pts2, F) -> np.ndarray:
    """Root Sampson distance (px) ``(N,)`` of correspondences ``(N, 2)`` under F (Hartley & Zisserman 11.9)."""
    p1, p2, F = _np(pts1), _np(pts2), _np(F)
    x1 = np.concatenate([p1, np.ones_like(p1[:, :1])], 1)
    x2 = np.concatenate([p2, np.ones_like(p2[:, :1])], 1)
    Fx1, Ftx2 = x1 @ F.T, x2 @ F
    num = (x2 * Fx1).sum(1) ** 2
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-300))


def sampson_rms(pts1, pts2, F) -> float:
    """One pair's score: the mean root Sampson distance (px) of its correspondences."""
    return float(sampson_distance(pts1, pts2, F).mean()) if len(pts1) else float("nan")


def pose_errors(ext_pred, ext_gt) -> dict[str, np.ndarray]:
    """Rotation and translation-direction errors (deg) of view 1 w.r.t. view 0; ``ext (B, S, 3, 4)``."""
    Rp, tp = relative_pose(_np(ext_pred)[:, 0], _np(ext_pred)[:, 1])
    Rg, tg = relative_pose(_np(ext_gt)[:, 0], _np(ext_gt)[:, 1])
    return {"rot_err": rotation_error_deg(Rp, Rg), "trans_err": translation_direction_error_deg(tp, tg)}


# ----------------------------------------------------------------------------------------------
# The best single fixed relative pose


@dataclass
class FixedPoseBaseline:
    """One relative pose and one pair of intrinsics for every input, chosen to minimise the median
    Sampson error on the train split (no image information).

    ``fit`` searches the train pairs' own ground-truth poses (each as a candidate for all pairs) and
    keeps the best; that is the best single pose *within the training distribution*.
    """

    K1: np.ndarray
    K2: np.ndarray
    T2: np.ndarray            # (3, 4), view 1 is the identity
    train_median_px: float

    @classmethod
    def fit(cls, pairs, candidates: int = 64, points: int = 200, seed: int = 0) -> "FixedPoseBaseline":
        """pairs: objects with ``K (2, 3, 3)``, ``extrinsics (2, 3, 4)``, ``pts1``/``pts2`` or ``correspondences()``."""
        rng = np.random.default_rng(seed)
        corr = [_subsample(_corr(p), points, rng) for p in pairs]
        cams = [(_np(p.K[0]), _np(p.K[1]), _relative_T(p.extrinsics)) for p in pairs]
        cand_idx = rng.choice(len(pairs), size=min(candidates, len(pairs)), replace=False)
        # also candidates with the median focal length of the split
        best = None
        for i in cand_idx:
            K1, K2, T2 = cams[i]
            F = pose_fundamental(K1, np.eye(4)[:3], K2, T2)
            med = float(np.median([sampson_rms(a, b, F) for a, b in corr if len(a)]))
            if best is None or med < best[0]:
                best = (med, K1, K2, T2)
        return cls(K1=best[1], K2=best[2], T2=best[3], train_median_px=best[0])

    def fundamental(self) -> np.ndarray:
        return pose_fundamental(self.K1, np.eye(4)[:3], self.K2, self.T2)


def _relative_T(ext) -> np.ndarray:
    R, t = relative_pose(_np(ext)[0], _np(ext)[1])
    return np.concatenate([R, t[:, None]], 1)


def _corr(p) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(p, "correspondences"):
        return p.correspondences()
    return np.asarray(p.pts1), np.asarray(p.pts2)


def _subsample(c, n: int, rng: np.random.Generator):
    a, b = c
    if len(a) > n:
        i = rng.choice(len(a), n, replace=False)
        return a[i], b[i]
    return a, b


# ----------------------------------------------------------------------------------------------
# Correspondence accuracy of attention heads (the study's QK-argmax test)


def patch_targets(pts_src, pts_dst, patch: int, grid: tuple[int, int]) -> np.ndarray:
    """Bool ``(P, P)``: source patch i holds a point whose match falls in target patch j."""
    gh, gw = grid
    a, b = _np(pts_src), _np(pts_dst)
    si = np.clip(np.floor((a[:, 1] + 0.5) / patch), 0, gh - 1).astype(int) * gw + \
        np.clip(np.floor((a[:, 0] + 0.5) / patch), 0, gw - 1).astype(int)
    dj = np.clip(np.floor((b[:, 1] + 0.5) / patch), 0, gh - 1).astype(int) * gw + \
        np.clip(np.floor((b[:, 0] + 0.5) / patch), 0, gw - 1).astype(int)
    out = np.zeros((gh * gw, gh * gw), dtype=bool)
    out[si, dj] = True
    return out


def displaced_rows(targets: np.ndarray, grid: tuple[int, int], min_patches: int = 2) -> np.ndarray:
    """Bool ``(P,)``: source patches all of whose matches are at least ``min_patches`` (Chebyshev) from
    the source's own grid position, i.e. where the "same position" guess cannot hit."""
    gh, gw = grid
    r, c = np.divmod(np.arange(gh * gw), gw)
    dist = np.maximum(np.abs(r[:, None] - r[None]), np.abs(c[:, None] - c[None]))
    has = targets.any(1)
    near = (targets & (dist < min_patches)).any(1)
    return has & ~near


def head_correspondence_accuracy(pattern_block, targets: np.ndarray, grid: tuple[int, int],
                                 min_patches: int = 2) -> dict[str, np.ndarray]:
    """Exact-hit accuracy of each head: is the argmax key patch one of the query patch's matches?

    Args:
        pattern_block: ``(heads, P_src, P_dst)`` post-softmax attention of source patches to target
            patches (``AttentionSite.patch_block``), one pair.
        targets: bool ``(P_src, P_dst)`` from :func:`patch_targets`.
    Returns: ``acc (heads,)``, ``acc_displaced (heads,)``, ``n``, ``n_displaced``, ``chance``
        (mean fraction of target patches that are hits, over the rows scored), ``chance_displaced``,
        ``same_position`` (accuracy of guessing the query's own grid position).
    """
    att = _np(pattern_block)
    rows = targets.any(1)
    disp = displaced_rows(targets, grid, min_patches)
    arg = att.argmax(-1)                                           # (heads, P)
    hit = targets[np.arange(targets.shape[0])[None], arg]          # (heads, P)
    same = targets[np.arange(targets.shape[0]), np.arange(targets.shape[0])]
    frac = targets.sum(1) / targets.shape[1]

    def mean(x, m):
        return x[..., m].mean(-1) if m.any() else np.full(x.shape[:-1], np.nan)

    return {"acc": mean(hit, rows), "acc_displaced": mean(hit, disp), "n": int(rows.sum()),
            "n_displaced": int(disp.sum()), "chance": float(frac[rows].mean()) if rows.any() else np.nan,
            "chance_displaced": float(frac[disp].mean()) if disp.any() else np.nan,
            "same_position": float(same[rows].mean()) if rows.any() else np.nan}
