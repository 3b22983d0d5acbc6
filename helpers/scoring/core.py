"""The scorer every chapter uses (3-10): predicted cameras against ground truth.

A pair's score is the study's (sec. 3.1): the F implied by the predicted cameras of views 1 and 2,
scored by the mean root Sampson distance (px) over the pair's ground-truth correspondences, beside
the relative-pose errors (deg). What is here:

* :class:`PairScores`: the per-pair table of one run (``errors``, ``valid``, ``rot_err``,
  ``trans_err``, ``configs``); :func:`score_cameras` / :func:`score_prediction` fill it, with the
  one failure rule (:func:`score_cameras`).
* :func:`score_run` / :func:`score_runs`: run a model on pairs, batch by batch, with or without
  edits (``helpers.models.hooks`` Knockout / Patch and the experiments' own), and score every run.
* the baselines as the same kind of rows (``method``, ``config``, ``valid``, ``sampson``, ...), in
  :mod:`helpers.scoring.baselines`:
  :class:`FixedPoseBaseline` (:func:`fixed_pose_rows`, :func:`fixed_pose_per_config_rows`),
  :func:`identity_rows`, :func:`pnp_rows`, :func:`sift_rows` (SIFT + RANSAC / MAGSAC) and
  :func:`matcher_rows` (any matcher, e.g. LoFTR, + an F estimator); :func:`match_scores` scores
  one F fitted to matches.
* the study's failure rule for a method: invalid or Sampson error above 10 px at 518 px
  (:func:`failure_threshold_px`, :func:`failure_summary`); :func:`summarize` / :func:`format_table`,
  the per-(method, configuration) table of rows.

Numpy or torch in, numpy out; shapes in the docstrings. F maps view-1 points to view-2 lines.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from helpers import geometry, stats
from helpers.data.pairs import batch_slices, views_from_samples
from helpers.data.synthetic.scenes import CONFIGS as SYNTHETIC_CONFIGS
from helpers.models import model_device
from helpers.tables import Table

CONFIGS = tuple(SYNTHETIC_CONFIGS)  # the camera configurations of the synthetic pairs, in their order
FAILURE_PX = 10.0  # the study's failure threshold on the Sampson error, at its 518 px images
STUDY_WIDTH_PX = 518


def _f64(x) -> np.ndarray:
    """Numpy float64 of an array or tensor (the precision every score is computed in)."""
    return np.asarray(geometry.to_numpy(x), dtype=np.float64)


def pair_config(sample) -> str:
    """The camera configuration of a pair (``meta["config"]``; ``"all"`` where it has none)."""
    return str((getattr(sample, "meta", None) or {}).get("config", "all"))


# ----------------------------------------------------------------------------------------------
# Pose errors, F from cameras, the Sampson score of one pair


def relative_pose(T1, T2) -> tuple[np.ndarray, np.ndarray]:
    """Pose of camera 2 w.r.t. camera 1 from camera-from-world ``(*, 3, 4)``: ``x2 = R x1 + t``."""
    return geometry.relative_pose(_f64(T1), _f64(T2))


def rotation_error_deg(R_pred, R_gt) -> np.ndarray:
    """Geodesic angle (deg) between rotations ``(*, 3, 3)``."""
    return geometry.rotation_angle_deg(_f64(R_pred), _f64(R_gt))


def translation_direction_error_deg(t_pred, t_gt) -> np.ndarray:
    """Angle (deg) between translation directions ``(*, 3)`` (scale-free; 90 when one is zero)."""
    a, b = _f64(t_pred), _f64(t_gt)
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    cos = (a * b).sum(-1) / np.maximum(na * nb, 1e-12)
    return np.where((na < 1e-12) | (nb < 1e-12), 90.0, np.degrees(np.arccos(np.clip(cos, -1, 1))))


def pose_errors(ext_pred, ext_gt) -> dict[str, np.ndarray]:
    """Rotation and translation-direction errors (deg) of view 1 w.r.t. view 0; ``ext (B, S, 3, 4)``."""
    Rp, tp = relative_pose(_f64(ext_pred)[:, 0], _f64(ext_pred)[:, 1])
    Rg, tg = relative_pose(_f64(ext_gt)[:, 0], _f64(ext_gt)[:, 1])
    return {"rot_err": rotation_error_deg(Rp, Rg), "trans_err": translation_direction_error_deg(tp, tg)}


def fundamental_or_nan(K1, T1, K2, T2, eps: float = 1e-9) -> np.ndarray:
    """:func:`helpers.geometry.fundamental_from_cameras` ``(*, 3, 3)``, NaN where the cameras define no F.

    Coincident centres (``|t| <= eps``) and non-finite cameras get a NaN F instead of an error, so that
    a batch of predictions is scored at once and such a prediction counts as a failure, not a zero error.
    """
    K1, T1, K2, T2 = (_f64(x) for x in (K1, T1, K2, T2))
    lead = np.broadcast_shapes(K1.shape[:-2], T1.shape[:-2], K2.shape[:-2], T2.shape[:-2])
    K1, K2 = (np.array(np.broadcast_to(K, (*lead, 3, 3))) for K in (K1, K2))
    T1, T2 = (np.array(np.broadcast_to(T, (*lead, 3, 4))) for T in (T1, T2))
    _, t = geometry.relative_pose(T1, T2)
    finite = [np.isfinite(x).all((-2, -1)) for x in (K1, T1, K2, T2)]
    bad = ~np.logical_and.reduce(finite) | ~(np.linalg.norm(np.nan_to_num(t), axis=-1) > eps)
    stand_in = np.concatenate([np.eye(3), [[1.0], [0.0], [0.0]]], 1)   # any pair with a baseline
    pick = (lambda x, y: np.where(bad[..., None, None], y, x))
    F = geometry.fundamental_from_cameras(pick(K1, np.eye(3)), pick(T1, np.eye(3, 4)), pick(K2, np.eye(3)),
                                          pick(T2, stand_in), eps)
    return np.where((bad | ~np.isfinite(F).all((-2, -1)))[..., None, None], np.nan, F)


def sampson_rms(pts1, pts2, F) -> float:
    """One pair's score: the mean root Sampson distance (px, :func:`helpers.geometry.sampson_distance`)
    of its correspondences ``(N, 2)`` under ``F``; NaN without correspondences."""
    p1, p2 = _f64(pts1), _f64(pts2)
    if len(p1) == 0:
        return float("nan")
    return float(geometry.sampson_distance(p1, p2, _f64(F), squared=False).mean())


# ----------------------------------------------------------------------------------------------
# The per-pair table of a model run


@dataclass
class PairScores:
    """Per-pair scores of one run on ``N`` pairs.

    errors: ``(N,)`` mean root Sampson distance (px) of the F from the predicted cameras; NaN where
        not ``valid``.
    valid: ``(N,)`` bool, the failure rule of :func:`score_cameras`.
    rot_err, trans_err: ``(N,)`` relative-pose errors (deg) as predicted (also where the F failed;
        NaN where the pair has no ground-truth cameras).
    configs: the camera configuration of each pair (:func:`pair_config`).
    """

    errors: np.ndarray
    valid: np.ndarray
    rot_err: np.ndarray
    trans_err: np.ndarray
    configs: list[str]

    def __len__(self) -> int:
        return len(self.errors)

    @property
    def median(self) -> float:
        """Median error (px) over the valid pairs."""
        return float(np.median(self.errors[self.valid])) if self.valid.any() else float("nan")

    def metric(self, name: str) -> np.ndarray:
        """``"sampson"`` (px, :attr:`errors`), ``"rotation"`` or ``"translation"`` (deg)."""
        metrics = {"sampson": self.errors, "rotation": self.rot_err, "translation": self.trans_err}
        if name not in metrics:
            raise ValueError(f"metric must be one of {tuple(metrics)}; got {name!r}")
        return metrics[name]

    def rows(self, label: str = "model") -> list[dict]:
        """One row per pair, as the baselines' (:func:`summarize` input)."""
        return [{"method": label, "config": c, "rot_err": float(r), "trans_err": float(t), "valid": bool(v),
                 "sampson": float(e)} for e, v, r, t, c in
                zip(self.errors, self.valid, self.rot_err, self.trans_err, self.configs)]

    @classmethod
    def from_rows(cls, rows: Sequence[dict]) -> "PairScores":
        """The table of baseline rows: valid where the method found an F with a finite error."""
        e = np.array([r["sampson"] for r in rows], float).reshape(len(rows))
        valid = np.array([bool(r["valid"]) for r in rows], bool).reshape(len(rows)) & np.isfinite(e)
        get = (lambda k: np.array([r.get(k, np.nan) for r in rows], float).reshape(len(rows)))
        return cls(np.where(valid, e, np.nan), valid, get("rot_err"), get("trans_err"),
                   [r["config"] for r in rows])

    @staticmethod
    def concat(parts: Sequence["PairScores"]) -> "PairScores":
        cat = (lambda k: np.concatenate([getattr(p, k) for p in parts]))
        return PairScores(cat("errors"), cat("valid"), cat("rot_err"), cat("trans_err"),
                          [c for p in parts for c in p.configs])


def prediction_cameras(pred) -> dict[str, np.ndarray]:
    """``extrinsics (B, S, 3, 4)``, ``intrinsics (B, S, 3, 3)`` (float64) and ``valid (B,)`` of a Prediction."""
    return {"extrinsics": _f64(pred.extrinsics), "intrinsics": _f64(pred.intrinsics),
            "valid": np.asarray(geometry.to_numpy(pred.valid), bool)}


def score_cameras(cams: Mapping[str, np.ndarray], samples: Sequence) -> PairScores:
    """Score predicted cameras (:func:`prediction_cameras` / :func:`predict_cameras`) on their pairs.

    The failure rule: a pair is invalid where the model flags its cameras invalid (``valid``; DUSt3R's
    failed pose recovery), where the cameras define no F (coincident centres, non-finite output:
    :func:`fundamental_or_nan`), or where the error is not finite (no ground-truth correspondences).
    """
    K, T = _f64(cams["intrinsics"]), _f64(cams["extrinsics"])
    n = len(samples)
    F = fundamental_or_nan(K[:, 0], T[:, 0], K[:, 1], T[:, 1])
    valid = np.asarray(cams["valid"], bool).reshape(n).copy()
    errors = np.full(n, np.nan)
    for b, s in enumerate(samples):
        if valid[b] and np.isfinite(F[b]).all():
            errors[b] = sampson_rms(s.pts1, s.pts2, F[b])
    valid &= np.isfinite(errors)
    rot, trans = np.full(n, np.nan), np.full(n, np.nan)
    has_gt = np.array([getattr(s, "extrinsics", None) is not None for s in samples], bool)
    if has_gt.any():
        e = pose_errors(T[has_gt], np.stack([_f64(s.extrinsics) for s, g in zip(samples, has_gt) if g]))
        rot[has_gt], trans[has_gt] = e["rot_err"], e["trans_err"]
    return PairScores(errors, valid, rot, trans, [pair_config(s) for s in samples])


def score_prediction(pred, samples: Sequence) -> PairScores:
    """:func:`score_cameras` of a model's :class:`~helpers.models.hooks.Prediction` on its batch of pairs."""
    return score_cameras(prediction_cameras(pred), samples)


ViewsFn = Callable[[slice], Tensor]
EditsFn = Callable[[slice, Tensor], list]


@torch.no_grad()
def score_runs(model, samples: Sequence, variants: Callable[[slice, Tensor], Mapping[object, list]],
               views: ViewsFn | None = None, batch_size: int = 8, device=None) -> dict[object, PairScores]:
    """Run ``model`` on ``samples`` batch by batch, once per variant, and score every run.

    Args:
        variants: ``(batch slice, views) -> {key: edits}``; each list of edits (hook edits such as
            :class:`~helpers.models.hooks.Knockout` / :class:`~helpers.models.hooks.Patch`) is applied
            to one forward pass of the batch (an empty list: the unedited model). A caller that needs
            unedited runs of other views (patching) traces them here, once per batch.
        views: ``batch slice -> (B, S, 3, H, W)`` input of the batch (default: the pairs' own views;
            e.g. view 2 replaced by an unrelated one), always scored against ``samples``' ground truth.
        device: default the model's.
    Returns:
        ``{key: PairScores over all samples}`` in the order the keys first appear.
    """
    samples = list(samples)
    device = model_device(model) if device is None else device
    parts: dict[object, list[PairScores]] = {}
    for sl in batch_slices(len(samples), batch_size):
        x = views_from_samples(samples[sl], device) if views is None else views(sl).to(device)
        for key, edits in variants(sl, x).items():
            with model.intervene(*edits):
                pred = model(x)
            parts.setdefault(key, []).append(score_prediction(pred, samples[sl]))
    return {k: PairScores.concat(v) for k, v in parts.items()}


def score_run(model, samples: Sequence, edits: list | EditsFn | None = None, views: ViewsFn | None = None,
              batch_size: int = 8, device=None) -> PairScores:
    """:func:`score_runs` with one variant: ``edits`` a list for every batch or ``(batch slice, views) -> edits``."""
    fn = edits if callable(edits) else (lambda sl, x: list(edits or []))
    return score_runs(model, samples, lambda sl, x: {"": fn(sl, x)}, views, batch_size, device)[""]


@torch.no_grad()
def predict_cameras(model, samples, batch_size: int = 8, device="cpu") -> dict[str, np.ndarray]:
    """``extrinsics (N, 2, 3, 4)``, ``intrinsics (N, 2, 3, 3)``, ``valid (N,)`` of ``model`` on pairs."""
    parts = [prediction_cameras(model(views_from_samples(samples[sl], device)))
             for sl in batch_slices(len(samples), batch_size)]
    return {k: np.concatenate([p[k] for p in parts]) for k in ("extrinsics", "intrinsics", "valid")}


def camera_rows(model, samples, batch_size: int = 8, device="cpu", label: str = "model") -> list[dict]:
    """Per pair: rotation / translation-direction error (deg) and the Sampson error (px) of the F from
    the predicted cameras (:func:`score_run` as rows)."""
    return score_run(model, samples, batch_size=batch_size, device=device).rows(label)


# ----------------------------------------------------------------------------------------------
# Image-blind baselines: the best single fixed relative pose, the identity


def failure_threshold_px(width: int) -> float:
    """The study's 10 px failure threshold scaled to an image ``width`` px wide (the same fraction of
    the image: 10 px at 518 px is ~1.9 px at 96 px)."""
    if width <= 0:
        raise ValueError(f"image width must be positive, got {width}")
    return FAILURE_PX * width / STUDY_WIDTH_PX


def failure_summary(errors: np.ndarray, valid: np.ndarray, threshold_px: float = FAILURE_PX) -> dict:
    """The study's failure rule: a pair fails where the output is invalid or its Sampson error is above
    ``threshold_px``. Returns ``n``, ``failure_rate``, ``median_px`` (over successes),
    ``median_all_valid_px`` and ``failed (N,)`` bool."""
    errors, valid = np.asarray(errors, float), np.asarray(valid, bool)
    success = valid & (errors <= threshold_px)
    return dict(n=int(len(errors)),
                failure_rate=float(1.0 - success.mean()) if len(errors) else float("nan"),
                median_px=float(np.median(errors[success])) if success.any() else float("nan"),
                median_all_valid_px=float(np.median(errors[valid])) if valid.any() else float("nan"),
                failed=~success)


def median_interval(values, level: float = 0.95, n_boot: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of the median of ``values`` (NaN, NaN when empty)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return float("nan"), float("nan")
    if len(v) == 1:  # no spread to resample
        return float(v[0]), float(v[0])
    return stats.percentile_interval(stats.bootstrap(lambda i: np.median(v[i], axis=1), len(v), n_boot, seed), level)


def summarize(rows: list[dict], configs=CONFIGS) -> list[dict]:
    """Median / mean of each metric per (method, configuration) and over all configurations.

    Sampson statistics are over the pairs where the method produced an F (``solved`` says how many);
    a method that fails is not given an error, as the study counts failures separately.
    """
    out = []
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for m in methods:
        for c in list(configs) + ["all"]:
            sel = [r for r in rows if r["method"] == m and (c == "all" or r["config"] == c)]
            if not sel:
                continue
            row = {"method": m, "config": c, "n": len(sel), "solved": sum(r["valid"] for r in sel)}
            for key in ("rot_err", "trans_err", "sampson"):
                v = np.array([r.get(key, np.nan) for r in sel], dtype=float)
                v = v[np.isfinite(v)]
                row[f"{key}_med"] = float(np.median(v)) if len(v) else float("nan")
                row[f"{key}_mean"] = float(v.mean()) if len(v) else float("nan")
                row[f"{key}_med_lo"], row[f"{key}_med_hi"] = median_interval(v)
            out.append(row)
    return out


def format_table(summary: list[dict], digits: int = 3, max_rows: int = 12) -> Table:
    """A table of :func:`summarize` output (rounded to ``digits`` significant digits); medians with their
    95% bootstrap interval where :func:`summarize` computed one. Plain text as a ``str``, HTML in a
    notebook with the rows after ``max_rows`` folded (:class:`helpers.tables.Table`)."""

    def f(x):
        return "-" if not np.isfinite(x) else f"{x:.{digits}g}"

    def med(r, key):
        lo, hi = r.get(f"{key}_med_lo", np.nan), r.get(f"{key}_med_hi", np.nan)
        if not np.isfinite(r[f"{key}_med"]) or not np.isfinite(lo):
            return f(r[f"{key}_med"])
        return f"{f(r[f'{key}_med'])} [{f(lo)}, {f(hi)}]"

    head = ["method", "config", "n", "solved", "rot med [95% CI]", "rot mean", "t-dir med [95% CI]", "t-dir mean",
            "Sampson med [95% CI]", "Sampson mean"]
    body = [[r["method"], r["config"], r["n"], r["solved"], med(r, "rot_err"), f(r["rot_err_mean"]),
             med(r, "trans_err"), f(r["trans_err_mean"]), med(r, "sampson"), f(r["sampson_mean"])]
            for r in summary]
    return Table(body, head, max_rows=max_rows)
