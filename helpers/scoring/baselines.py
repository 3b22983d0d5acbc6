"""The baselines of the scoring table, as the same kind of rows as a model's (``method``, ``config``,
``valid``, ``sampson`` px, ...): a fixed pose learnt from training pairs (:class:`FixedPoseBaseline`),
the identity pose, PnP on a model's point map, and F fitted to matches (:func:`match_scores`):
SIFT + RANSAC / MAGSAC (:func:`sift_rows`) or any matcher such as LoFTR (:func:`matcher_rows`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch

from helpers import geometry
from helpers.data.pairs import batch_slices, subsample_matches, views_from_samples
from helpers.geometry.matching import estimate_fundamental, sift_matches
from helpers.scoring.core import (_f64, fundamental_or_nan, pair_config, pose_errors, relative_pose,
                                  rotation_error_deg, sampson_rms)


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
        corr = [subsample_matches(*_correspondences(p), points, rng) for p in pairs]
        cams = [(_f64(p.K[0]), _f64(p.K[1]), _relative_T(p.extrinsics)) for p in pairs]
        cand_idx = rng.choice(len(pairs), size=min(candidates, len(pairs)), replace=False)
        best = None
        for i in cand_idx:
            K1, K2, T2 = cams[i]
            F = fundamental_or_nan(K1, np.eye(4)[:3], K2, T2)
            med = float(np.median([sampson_rms(a, b, F) for a, b in corr if len(a)]))
            if best is None or med < best[0]:
                best = (med, K1, K2, T2)
        return cls(K1=best[1], K2=best[2], T2=best[3], train_median_px=best[0])

    def fundamental(self) -> np.ndarray:
        return fundamental_or_nan(self.K1, np.eye(4)[:3], self.K2, self.T2)


def _relative_T(ext) -> np.ndarray:
    R, t = relative_pose(_f64(ext)[0], _f64(ext)[1])
    return np.concatenate([R, t[:, None]], 1)


def _correspondences(p) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(p, "correspondences"):
        return p.correspondences()
    return np.asarray(p.pts1), np.asarray(p.pts2)


def fixed_pose_rows(baseline: FixedPoseBaseline, samples, label: str = "fixed pose") -> list[dict]:
    F = baseline.fundamental()
    rows = []
    for s in samples:
        e = pose_errors(np.stack([np.eye(4)[:3], baseline.T2])[None], np.asarray(s.extrinsics)[None])
        rows.append({"method": label, "config": pair_config(s), "rot_err": float(e["rot_err"][0]),
                     "trans_err": float(e["trans_err"][0]), "valid": True,
                     "sampson": sampson_rms(s.pts1, s.pts2, F)})
    return rows


def fixed_pose_per_config_rows(train, test, **fit_kwargs) -> list[dict]:
    """The best fixed pose fitted separately on each configuration's train pairs and applied to the
    test pairs of that configuration: the image-blind prior that knows the configuration."""
    rows = []
    for c in dict.fromkeys(pair_config(s) for s in test):
        tr = [s for s in train if pair_config(s) == c]
        if tr:
            rows += fixed_pose_rows(FixedPoseBaseline.fit(tr, **fit_kwargs), [s for s in test if pair_config(s) == c],
                                    label="fixed pose per configuration")
    return rows


def identity_rows(samples) -> list[dict]:
    """The identity rotation (no image information): its rotation error is each pair's own rotation.
    It has no translation direction and no F, so those are NaN."""
    rows = []
    for s in samples:
        R, _ = relative_pose(_f64(s.extrinsics)[0], _f64(s.extrinsics)[1])
        rows.append({"method": "identity", "config": pair_config(s),
                     "rot_err": float(rotation_error_deg(np.eye(3)[None], R[None])[0]),
                     "trans_err": float("nan"), "valid": False, "sampson": float("nan")})
    return rows


# ----------------------------------------------------------------------------------------------
# Baselines from the images: the model's point map by PnP, matches + a robust F


@torch.no_grad()
def pnp_rows(model, samples, batch_size: int = 8, device="cpu", threshold_px: float = 2.0,
             label: str = "organism, PnP from points") -> list[dict]:
    """Relative pose recovered from the model's point map, DUSt3R's way (:func:`pnp_prediction_rows` of
    each batch's prediction)."""
    rows = []
    for sl in batch_slices(len(samples), batch_size):
        chunk = samples[sl]
        rows += pnp_prediction_rows(model(views_from_samples(chunk, device)), chunk, threshold_px, label)
    return rows


def pnp_prediction_rows(pred, samples, threshold_px: float = 2.0,
                        label: str = "organism, PnP from points") -> list[dict]:
    """Relative pose recovered from a prediction's point map on ``samples``, DUSt3R's way: view 2's
    predicted points (in view 1's frame) against their pixels, by OpenCV's PnP + RANSAC with the
    predicted K of view 2.

    Needs a ``Prediction.extras["world_points"]`` ``(B, S, h, w, 3)`` on a regular grid of the image
    (the organism's: pixel ``(s*j + s//2, s*i + s//2)`` for stride ``s = H / h``).
    """
    import cv2

    rows = []
    pts = _f64(pred.extras["world_points"])[:, 1]                      # (B, h, w, 3)
    K = _f64(pred.intrinsics)[:, 1]
    h, w = pts.shape[1:3]
    st = pred.image_hw[0] // h
    ys, xs = np.mgrid[0:h, 0:w]
    pix = np.stack([st * xs + st // 2, st * ys + st // 2], -1).reshape(-1, 2).astype(np.float64)
    for k, s in enumerate(samples):
        obj = pts[k].reshape(-1, 3).astype(np.float64)
        keep = np.linalg.norm(obj, axis=1) > 1e-6          # a point at the origin is a non-answer
        ok, rvec, tvec, inl = cv2.solvePnPRansac(obj[keep], pix[keep], K[k].astype(np.float64), None,
                                                 reprojectionError=threshold_px, iterationsCount=200)
        row = {"method": label, "config": pair_config(s), "valid": bool(ok), "rot_err": float("nan"),
               "trans_err": float("nan"), "sampson": float("nan")}
        if ok:
            R = cv2.Rodrigues(rvec)[0]
            T2 = np.concatenate([R, tvec.reshape(3, 1)], 1)
            e = pose_errors(np.stack([np.eye(4)[:3], T2])[None], np.asarray(s.extrinsics)[None])
            F = fundamental_or_nan(_f64(pred.intrinsics)[k, 0], np.eye(4)[:3], K[k], T2)
            row.update(rot_err=float(e["rot_err"][0]), trans_err=float(e["trans_err"][0]),
                       sampson=sampson_rms(s.pts1, s.pts2, F) if np.isfinite(F).all() else float("nan"))
        rows.append(row)
    return rows


def match_scores(sample, pts1, pts2, method: str = "ransac", threshold: float = 1.0, seed: int = 0,
                 pose: bool = False) -> dict:
    """An F fitted to matches ``(N, 2)`` (:func:`helpers.geometry.matching.estimate_fundamental`), scored
    against the pair's truth.

    Returns ``{"matches", "inliers", "valid", "sampson"}`` (px, mean root Sampson over the dense
    ground-truth correspondences) and with ``pose`` ``"rot_err"`` (deg, of the pose from
    ``E = K2^T F K1`` with the true intrinsics and the inliers); NaN where no F (or no pose) is found.
    """
    F, inl = estimate_fundamental(pts1, pts2, method=method, threshold=threshold, seed=seed)
    row = {"matches": int(len(pts1)), "inliers": 0 if inl is None else int(inl.sum()), "valid": F is not None,
           "sampson": float("nan"), **({"rot_err": float("nan")} if pose else {})}
    if F is None:
        return row
    row["sampson"] = sampson_rms(sample.pts1, sample.pts2, F)
    if pose:
        K1, K2 = _f64(sample.K[0]), _f64(sample.K[1])
        try:
            R, _, _ = geometry.pose_from_essential(K2.T @ F @ K1, pts1[inl], pts2[inl], K1, K2)
            R_gt, _ = relative_pose(_f64(sample.extrinsics[0]), _f64(sample.extrinsics[1]))
            row["rot_err"] = float(rotation_error_deg(np.asarray(R)[None], R_gt[None])[0])
        except ValueError:  # E of rank < 2 or no pose puts the matches in front: no pose from this F
            pass
    return row


def sift_rows(samples, method: str = "ransac", threshold: float = 1.0, upsample: int = 1, ratio: float = 0.8,
              seed: int = 0, hires: Sequence | None = None, label: str | None = None, pose: bool = False,
              keypoint_dtype=np.float32) -> list[dict]:
    """SIFT + Lowe's ratio test + a robust F (``method``: ``"ransac"``, ``"magsac"``) per pair, scored by
    :func:`match_scores`; ``sampson`` NaN where no F is found.

    upsample: SIFT runs on images enlarged this many times (small renders give it few keypoints); the
        keypoints are mapped back to the original pixels (``x = (x_big + 0.5) / u - 0.5``).
    hires: the same pairs rendered at a higher resolution (same cameras, K scaled with the image): SIFT
        runs on those images instead, its keypoints mapped back the same way, scored on ``samples``.
    label: the method's name (default ``"SIFT+RANSAC"`` etc.), followed by the upsampling or renders.
    keypoint_dtype: the dtype the keypoints are mapped back in: float32 as SIFT returns them (chapters
        3 and 7) or float64 (chapter 11). The two differ in the last bits, and MAGSAC's F can follow them
        (by 10 % on a small pair), so each chapter keeps the rule its numbers were computed with.
    """
    import cv2

    if hires is not None and len(hires) != len(samples):
        raise ValueError(f"hires has {len(hires)} pairs for {len(samples)} samples: render the same pairs")
    name = f"SIFT+{method.upper()}" if label is None else label
    rows = []
    for k, s in enumerate(samples):
        im1, im2 = np.asarray(s.images[0]), np.asarray(s.images[1])
        u = upsample
        if hires is not None:
            im1, im2 = np.asarray(hires[k].images[0]), np.asarray(hires[k].images[1])
            u = im1.shape[1] / s.images[0].shape[1]
        elif upsample > 1:
            im1, im2 = (cv2.resize(im, None, fx=upsample, fy=upsample, interpolation=cv2.INTER_CUBIC)
                        for im in (im1, im2))
        p1, p2 = (p.astype(keypoint_dtype) for p in sift_matches(im1, im2, ratio=ratio))
        if u != 1:  # pixel centres: x_small = (x_big + 0.5) / u - 0.5
            p1, p2 = ((p + 0.5) / u - 0.5 for p in (p1, p2))
        method_name = name + ((f" ({upsample}x upsampled)" if upsample > 1 else "") if hires is None
                              else f" ({u:g}x renders)")
        rows.append({"method": method_name, "config": pair_config(s),
                     **match_scores(s, p1, p2, method, threshold, seed, pose)})
    return rows


def matcher_rows(samples, match: Callable, method: str = "magsac", threshold: float = 1.0,
                 label: str = "matcher") -> list[dict]:
    """Any matcher ``match(img1, img2) -> (pts1, pts2)`` (e.g. LoFTR) + a robust F, scored as :func:`sift_rows`."""
    return [{"method": label, "config": pair_config(s), **match_scores(s, *match(s.images[0], s.images[1]),
                                                                       method, threshold)} for s in samples]


# ----------------------------------------------------------------------------------------------
# Failures, summaries and the table
