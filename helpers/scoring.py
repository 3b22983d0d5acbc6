"""Scoring predicted cameras and attention against ground truth (chapters 3-7 reuse these).

* :func:`rotation_error_deg`, :func:`translation_direction_error_deg`: relative pose of view 2 with
  respect to view 1, predicted vs ground truth.
* :func:`sampson_rms` and :func:`pose_fundamental`: the F implied by predicted cameras, scored as
  the study does (the root of the Sampson distance, in pixels, against ground-truth correspondences).
* :class:`FixedPoseBaseline`: the best single relative pose (and intrinsics) fitted on the train
  split, no image information; what any image-based method has to beat.
* :func:`camera_rows`, :func:`sift_rows`, :func:`fixed_pose_rows`, :func:`summarize`,
  :func:`format_table`: the chapter-3 table (per camera configuration) for any hooked model.
* :func:`head_summary`: headline numbers of :func:`helpers.experiments.attention.attention_accuracy`
  (the study's QK-argmax test; chance, same-position guess, displaced subset).

Numpy or torch in, numpy out; shapes in the docstrings. F maps view-1 points to view-2 lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from helpers import geometry
from helpers.data.pairs import views_from_samples
from helpers.tables import Table


def _np(x) -> np.ndarray:
    return x.detach().cpu().double().numpy() if torch.is_tensor(x) else np.asarray(x, dtype=np.float64)


def relative_pose(T1, T2) -> tuple[np.ndarray, np.ndarray]:
    """Pose of camera 2 w.r.t. camera 1 from camera-from-world ``(*, 3, 4)``: ``x2 = R x1 + t``."""
    return geometry.relative_pose(_np(T1), _np(T2))


def rotation_error_deg(R_pred, R_gt) -> np.ndarray:
    """Geodesic angle (deg) between rotations ``(*, 3, 3)``."""
    return geometry.rotation_angle_deg(_np(R_pred), _np(R_gt))


def translation_direction_error_deg(t_pred, t_gt) -> np.ndarray:
    """Angle (deg) between translation directions ``(*, 3)`` (scale-free; 90 when one is zero)."""
    a, b = _np(t_pred), _np(t_gt)
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    cos = (a * b).sum(-1) / np.maximum(na * nb, 1e-12)
    return np.where((na < 1e-12) | (nb < 1e-12), 90.0, np.degrees(np.arccos(np.clip(cos, -1, 1))))


def pose_fundamental(K1, T1, K2, T2, eps: float = 1e-9) -> np.ndarray:
    """F ``(*, 3, 3)`` (unit Frobenius norm) with ``x2^T F x1 = 0`` from two cameras.

    Unlike :func:`helpers.geometry.fundamental_from_cameras`, which raises, this is NaN where the
    cameras define no F (no baseline: ``|t| <= eps``, or non-finite input), so that a batch of
    predictions can be scored and such a prediction counted as a failure, not a zero error.
    """
    R, t = relative_pose(T1, T2)
    F = geometry.fundamental_from_essential(geometry.skew(t) @ R, _np(K1), _np(K2))
    n = np.linalg.norm(F, axis=(-2, -1), keepdims=True)
    bad = (np.linalg.norm(t, axis=-1) <= eps)[..., None, None] | ~np.isfinite(n)
    return np.where(bad, np.nan, F / np.where(bad, 1.0, n))


def sampson_distance(pts1, pts2, F) -> np.ndarray:
    """Root Sampson distance (px) ``(N,)`` of correspondences ``(N, 2)`` under F (Hartley & Zisserman 11.9)."""
    p1, p2 = _np(pts1), _np(pts2)
    if len(p1) == 0:
        return np.zeros(0)
    return geometry.sampson_distance(p1, p2, _np(F), squared=False)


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
# Scoring a model's cameras on PairSamples, beside SIFT + RANSAC and the fixed pose


@torch.no_grad()
def predict_cameras(model, samples, batch_size: int = 8, device="cpu") -> dict[str, np.ndarray]:
    """``extrinsics (N, 2, 3, 4)``, ``intrinsics (N, 2, 3, 3)``, ``valid (N,)`` of ``model`` on pairs."""
    ext, K, valid = [], [], []
    for i in range(0, len(samples), batch_size):
        pred = model(views_from_samples(samples[i:i + batch_size], device))
        ext.append(_np(pred.extrinsics))
        K.append(_np(pred.intrinsics))
        valid.append(pred.valid.cpu().numpy())
    return {"extrinsics": np.concatenate(ext), "intrinsics": np.concatenate(K), "valid": np.concatenate(valid)}


def _config(s) -> str:
    return str(s.meta.get("config", "all"))


def camera_rows(model, samples, batch_size: int = 8, device="cpu", label: str = "model") -> list[dict]:
    """Per pair: rotation / translation-direction error (deg) and the Sampson error (px, mean root
    Sampson over the pair's ground-truth correspondences) of the F from the predicted cameras."""
    cams = predict_cameras(model, samples, batch_size, device)
    rows = []
    for k, s in enumerate(samples):
        e = pose_errors(cams["extrinsics"][k:k + 1], np.asarray(s.extrinsics)[None])
        F = pose_fundamental(cams["intrinsics"][k, 0], cams["extrinsics"][k, 0],
                             cams["intrinsics"][k, 1], cams["extrinsics"][k, 1])
        ok = bool(cams["valid"][k]) and bool(np.isfinite(F).all())
        rows.append({"method": label, "config": _config(s), "rot_err": float(e["rot_err"][0]),
                     "trans_err": float(e["trans_err"][0]), "valid": ok,
                     "sampson": sampson_rms(s.pts1, s.pts2, F) if ok else float("nan")})
    return rows


def sift_rows(samples, method: str = "ransac", threshold: float = 1.0, upsample: int = 1) -> list[dict]:
    """SIFT + RANSAC (``helpers.geometry.matching``) on each pair; ``sampson`` NaN where it finds no F."""
    import cv2

    from helpers.geometry.matching import estimate_fundamental, sift_matches

    rows = []
    for s in samples:
        im1, im2 = np.asarray(s.images[0]), np.asarray(s.images[1])
        if upsample > 1:
            im1, im2 = (cv2.resize(im, None, fx=upsample, fy=upsample, interpolation=cv2.INTER_CUBIC)
                        for im in (im1, im2))
        p1, p2 = sift_matches(im1, im2)
        if upsample > 1:  # pixel centres: x_small = (x_big + 0.5) / u - 0.5
            p1, p2 = (p1 + 0.5) / upsample - 0.5, (p2 + 0.5) / upsample - 0.5
        F, _ = estimate_fundamental(p1, p2, method=method, threshold=threshold)
        label = f"SIFT+{method.upper()}" + (f" ({upsample}x upsampled)" if upsample > 1 else "")
        rows.append({"method": label, "config": _config(s), "matches": int(len(p1)),
                     "valid": F is not None, "sampson": sampson_rms(s.pts1, s.pts2, F) if F is not None else float("nan")})
    return rows


def fixed_pose_rows(baseline: "FixedPoseBaseline", samples, label: str = "fixed pose") -> list[dict]:
    F = baseline.fundamental()
    rows = []
    for s in samples:
        e = pose_errors(np.stack([np.eye(4)[:3], baseline.T2])[None], np.asarray(s.extrinsics)[None])
        rows.append({"method": label, "config": _config(s), "rot_err": float(e["rot_err"][0]),
                     "trans_err": float(e["trans_err"][0]), "valid": True,
                     "sampson": sampson_rms(s.pts1, s.pts2, F)})
    return rows


def fixed_pose_per_config_rows(train, test, **fit_kwargs) -> list[dict]:
    """The best fixed pose fitted separately on each configuration's train pairs and applied to the
    test pairs of that configuration: the image-blind prior that knows the configuration."""
    rows = []
    for c in dict.fromkeys(_config(s) for s in test):
        tr = [s for s in train if _config(s) == c]
        if tr:
            rows += fixed_pose_rows(FixedPoseBaseline.fit(tr, **fit_kwargs), [s for s in test if _config(s) == c],
                                    label="fixed pose per configuration")
    return rows


def identity_rows(samples) -> list[dict]:
    """The identity rotation (no image information): its rotation error is each pair's own rotation.
    It has no translation direction and no F, so those are NaN."""
    rows = []
    for s in samples:
        R, _ = relative_pose(_np(s.extrinsics)[0], _np(s.extrinsics)[1])
        rows.append({"method": "identity", "config": _config(s),
                     "rot_err": float(rotation_error_deg(np.eye(3)[None], R[None])[0]),
                     "trans_err": float("nan"), "valid": False, "sampson": float("nan")})
    return rows


@torch.no_grad()
def pnp_rows(model, samples, batch_size: int = 8, device="cpu", threshold_px: float = 2.0,
             label: str = "organism, PnP from points") -> list[dict]:
    """Relative pose recovered from the model's point map, DUSt3R's way: view 2's predicted points
    (in view 1's frame) against their pixels, by OpenCV's PnP + RANSAC with the predicted K of view 2.

    Needs a model whose ``Prediction.extras["world_points"]`` is ``(B, S, h, w, 3)`` on a regular grid
    of the image (the organism's: pixel ``(s*j + s//2, s*i + s//2)`` for stride ``s = H / h``).
    """
    import cv2

    rows = []
    for i in range(0, len(samples), batch_size):
        chunk = samples[i:i + batch_size]
        pred = model(views_from_samples(chunk, device))
        pts = _np(pred.extras["world_points"])[:, 1]                      # (B, h, w, 3)
        K = _np(pred.intrinsics)[:, 1]
        h, w = pts.shape[1:3]
        st = pred.image_hw[0] // h
        ys, xs = np.mgrid[0:h, 0:w]
        pix = np.stack([st * xs + st // 2, st * ys + st // 2], -1).reshape(-1, 2).astype(np.float64)
        for k, s in enumerate(chunk):
            obj = pts[k].reshape(-1, 3).astype(np.float64)
            keep = np.linalg.norm(obj, axis=1) > 1e-6          # a point at the origin is a non-answer
            ok, rvec, tvec, inl = cv2.solvePnPRansac(obj[keep], pix[keep], K[k].astype(np.float64), None,
                                                     reprojectionError=threshold_px, iterationsCount=200)
            row = {"method": label, "config": _config(s), "valid": bool(ok), "rot_err": float("nan"),
                   "trans_err": float("nan"), "sampson": float("nan")}
            if ok:
                R = cv2.Rodrigues(rvec)[0]
                T2 = np.concatenate([R, tvec.reshape(3, 1)], 1)
                e = pose_errors(np.stack([np.eye(4)[:3], T2])[None], np.asarray(s.extrinsics)[None])
                F = pose_fundamental(_np(pred.intrinsics)[k, 0], np.eye(4)[:3], K[k], T2)
                row.update(rot_err=float(e["rot_err"][0]), trans_err=float(e["trans_err"][0]),
                           sampson=sampson_rms(s.pts1, s.pts2, F) if np.isfinite(F).all() else float("nan"))
            rows.append(row)
    return rows


def median_interval(values, level: float = 0.95, n_boot: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of the median of ``values`` (NaN, NaN when empty)."""
    from helpers import stats

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return float("nan"), float("nan")
    if len(v) == 1:  # no spread to resample
        return float(v[0]), float(v[0])
    return stats.percentile_interval(stats.bootstrap(lambda i: np.median(v[i], axis=1), len(v), n_boot, seed), level)


def summarize(rows: list[dict], configs=("stereo", "small", "medium", "large")) -> list[dict]:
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


# ----------------------------------------------------------------------------------------------
# Correspondence accuracy of attention heads (the study's QK-argmax test, via helpers.experiments.attention)


def head_summary(acc, direction: str = "12") -> dict:
    """The headline numbers of a :class:`helpers.experiments.attention.HeadAccuracy`: best head overall and
    on the displaced subset, as multiples of chance, and the same-position guess."""
    k = acc.directions.index(direction)
    a, d = acc.acc[..., k], acc.disp_acc[..., k]
    ia, id_ = int(torch.nan_to_num(a, -1).argmax()), int(torch.nan_to_num(d, -1).argmax())
    nh = a.shape[1]
    return {"best_head": (acc.layers[ia // nh], ia % nh), "best_acc": float(a.flatten()[ia]),
            "chance": float(acc.chance[k]), "best_over_chance": float(a.flatten()[ia] / acc.chance[k]),
            "best_disp_head": (acc.layers[id_ // nh], id_ % nh), "best_disp_acc": float(d.flatten()[id_]),
            "disp_chance": float(acc.disp_chance[k]),
            "best_disp_over_chance": float(d.flatten()[id_] / acc.disp_chance[k]),
            "same_position": float(acc.same_position[k]), "n": int(acc.counts[k]),
            "n_displaced": int(acc.disp_counts[k])}


# ----------------------------------------------------------------------------------------------
# The whole of chapter 3's evaluation (issue item 3) in one call


def evaluate(model, test, train, control=None, sift: bool = True, batch_size: int = 8, device="cpu",
             heads: bool = True, sift_upsample: tuple[int, ...] = (1, 4), pnp: bool = True) -> dict:
    """Cameras of ``model`` on ``test`` pairs beside SIFT + RANSAC (on the images and on ``sift_upsample``
    times upsampled copies), the image-blind baselines (the identity; the best fixed pose fitted on
    ``train``, over all configurations and per configuration), the pose recovered from the model's
    point map by PnP (``pnp``, models with a ``world_points`` output), and the correspondence
    accuracy of its cross-view heads (and of ``control``, e.g. the untrained model).

    Returns ``{"rows": per-pair rows, "summary": summarize(...), "table": str, "fixed": FixedPoseBaseline,
    "heads": HeadAccuracy | None, "heads_summary": dict, "control_heads": ..., "control_summary": ...}``.
    """
    test, train = list(test), list(train)
    rows = camera_rows(model, test, batch_size, device, label="organism")
    if pnp:
        rows += pnp_rows(model, test, batch_size, device)
    rows += identity_rows(test)
    base = FixedPoseBaseline.fit(train)
    rows += fixed_pose_rows(base, test)
    rows += fixed_pose_per_config_rows(train, test)
    if sift:
        srows = []
        for u in sift_upsample:
            srows.append(sift_rows(test, upsample=u))
            rows += srows[-1]
        solved = [any(r[k]["valid"] for r in srows) for k in range(len(test))]
        rows += [dict(r, method="organism, SIFT-solved pairs") for r, ok in
                 zip([r for r in rows if r["method"] == "organism"], solved) if ok]
        rows += [dict(r, method="fixed pose, SIFT-solved pairs") for r, ok in
                 zip([r for r in rows if r["method"] == "fixed pose"], solved) if ok]
    summary = summarize(rows)
    out = {"rows": rows, "summary": summary, "table": format_table(summary), "fixed": base}
    if heads:
        from helpers.experiments.attention import attention_accuracy

        acc = attention_accuracy(model, test, batch_size=batch_size, label="trained")
        out.update(heads=acc, heads_summary=head_summary(acc))
        if control is not None:
            cacc = attention_accuracy(control, test, batch_size=batch_size, label="untrained")
            out.update(control_heads=cacc, control_summary=head_summary(cacc))
    return out


def format_heads(res: dict, digits: int = 3) -> str:
    """The head-accuracy lines of :func:`evaluate` (trained vs untrained, all vs displaced)."""
    lines = []
    for key, label in (("heads_summary", "trained"), ("control_summary", "untrained")):
        h = res.get(key)
        if h is None:
            continue
        lines.append(
            f"{label:9s} best head L{h['best_head'][0]}H{h['best_head'][1]}: {h['best_acc']:.{digits}g} "
            f"({h['best_over_chance']:.{digits}g}x chance {h['chance']:.{digits}g}); displaced subset "
            f"L{h['best_disp_head'][0]}H{h['best_disp_head'][1]}: {h['best_disp_acc']:.{digits}g} "
            f"({h['best_disp_over_chance']:.{digits}g}x chance {h['disp_chance']:.{digits}g}); "
            f"same-position guess {h['same_position']:.{digits}g}; {h['n']} source patches, "
            f"{h['n_displaced']} displaced")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Chapter 3's descriptive pieces: the model zoo, training logs, cameras and epipolar lines


def model_summaries(organism=None) -> list[dict]:
    """Sizes and layer layouts of VGGT-1B, DUSt3R (512 DPT), DA3 (small, large) and the organism.

    Parameters are counted on models built on the ``meta`` device (no memory, no weights): the
    parts implemented in ``helpers.models`` (VGGT: aggregator + camera head; the official
    checkpoint's dense and track heads add ~0.13 B). A model whose code is unavailable is skipped.
    """
    rows = []
    try:
        from helpers.models import vggt
        with torch.device("meta"):
            m = vggt.VGGT(vggt.PRESETS["1b"])
        c = vggt.PRESETS["1b"]
        rows.append({"model": "VGGT-1B", "params_M": sum(p.numel() for p in m.parameters()) / 1e6,
                     "layers": c.depth, "width": c.embed_dim, "heads": c.num_heads, "patch": c.patch_size,
                     "input": c.img_size, "layout": f"DINOv2 ViT-L encoder, then {c.depth} x (frame block + "
                     "global block); camera token + 4 registers per view; camera head (4-block trunk, 4 iterations)"})
    except Exception as err:  # pragma: no cover - optional
        rows.append({"model": "VGGT-1B", "layout": f"unavailable ({err})"})
    try:
        from helpers.models import dust3r
        cfg = dust3r.CONFIGS["DUSt3R_ViTLarge_BaseDecoder_512_dpt"]
        with torch.device("meta"):
            m = dust3r.DUSt3R(cfg)
        rows.append({"model": "DUSt3R 512 DPT", "params_M": sum(p.numel() for p in m.parameters()) / 1e6,
                     "layers": cfg.dec_depth, "width": cfg.dec_embed_dim, "heads": cfg.dec_num_heads,
                     "patch": cfg.patch_size, "input": cfg.img_size[0],
                     "layout": f"shared ViT-L encoder ({cfg.enc_depth} blocks), two decoders of {cfg.dec_depth} "
                     "blocks (self-attention + cross-attention to the other view); point maps, no camera token"})
    except Exception as err:  # pragma: no cover
        rows.append({"model": "DUSt3R 512 DPT", "layout": f"unavailable ({err})"})
    for preset in ("da3-small", "da3-large"):
        try:
            from helpers.models import da3
            net = da3.build_da3_net(preset, device="meta")
            vit = net.backbone.pretrained
            n = len(vit.blocks)
            rows.append({"model": preset.upper(), "params_M": sum(p.numel() for p in net.parameters()) / 1e6,
                         "layers": n, "width": vit.embed_dim, "heads": vit.blocks[0].attn.num_heads,
                         "patch": 14, "input": 504,
                         "layout": f"one DINOv2 ViT; from block {vit.alt_start} on, odd blocks attend across "
                         "views (global), even ones within a view; camera decoder on the camera token"})
        except Exception as err:  # pragma: no cover
            rows.append({"model": preset.upper(), "layout": f"unavailable ({type(err).__name__})"})
    if organism is not None:
        c = organism.cfg
        rows.append({"model": "organism", "params_M": organism.num_parameters() / 1e6, "layers": c.depth,
                     "width": c.dim, "heads": c.num_heads, "patch": c.patch_size, "input": c.image_size,
                     "layout": f"conv stem, then {c.depth} x (frame block + global block) (VGGT's blocks); "
                     f"camera token + {c.num_register_tokens} registers per view; MLP camera head, "
                     "point and track heads"})
    return rows


def format_models(rows: list[dict]) -> Table:
    body = [[r["model"], f"{r['params_M']:.4g}" if "params_M" in r else "-", r.get("layers", "-"),
             r.get("width", "-"), r.get("heads", "-"), r.get("patch", "-"), r.get("input", "-")] for r in rows]
    return Table(body, ["model", "params (M)", "layers", "width", "heads", "patch", "input px"])


def read_log(path) -> list[dict]:
    """Rows of a training log written by ``data_scripts/train_organism.py`` (jsonl), one per step.

    A resumed run re-logs the steps after its last checkpoint; the later row of a step wins.
    """
    import json
    from pathlib import Path

    rows = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            rows[r["step"]] = r
    return [rows[k] for k in sorted(rows)]


def plot_training(rows: list[dict], axes=None):
    """Training losses (smoothed) and validation metrics against the step."""
    import matplotlib.pyplot as plt

    if axes is None:  # losses across the top, the two validation curves below: legible in one column
        fig = plt.figure(figsize=(10, 7.5))
        grid = fig.add_gridspec(2, 2)
        axes = [fig.add_subplot(grid[0, :]), fig.add_subplot(grid[1, 0]), fig.add_subplot(grid[1, 1])]
    train = [r for r in rows if "loss" in r]
    steps = np.array([r["step"] for r in train])

    def smooth(v, k=5):
        v = np.asarray(v, float)
        return np.convolve(v, np.ones(k) / k, mode="valid") if len(v) > k else v

    for key, label in (("quat", "rotation (quaternion L1)"), ("trans", "translation (Huber)"),
                       ("points0", "point map, view 1"), ("points1", "point map, view 2"),
                       ("track", "track (cross-entropy)")):
        v = smooth([r[key] for r in train])
        axes[0].plot(steps[len(steps) - len(v):], v, label=label)
    axes[0].set(xlabel="step", ylabel="training loss", yscale="log", title="training losses")
    axes[0].legend(fontsize=9)
    val = [r for r in rows if "val_rot_med" in r]
    vs = [r["step"] for r in val]
    bars = next((r for r in rows if any(k.startswith("baseline_") for k in r)), {})
    for k, c in enumerate(("stereo", "small", "medium", "large")):
        key = f"val_rot_med_{c}"
        if val and key in val[0]:
            line, = axes[1].plot(vs, [r.get(key, np.nan) for r in val], "o-", ms=3, label=f"{c}")
            if f"baseline_constant_{c}" in bars and c != "stereo":
                axes[1].axhline(bars[f"baseline_constant_{c}"], ls="--", lw=1, color=line.get_color())
    axes[1].set(xlabel="step", ylabel="median rotation error (deg)", yscale="log",
                title="validation rotation error\n(dashed: best constant per configuration)")
    axes[1].legend(fontsize=9)
    if val:
        axes[2].plot(vs, [r["val_track_acc"] for r in val], "o-", ms=3)
    axes[2].set(xlabel="step", ylabel="exact patch hit rate", title="validation track-head accuracy")
    if len(steps) and steps.max() > 20 * max(1, steps.min()):
        from matplotlib.ticker import NullFormatter

        for ax in axes:
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())   # decade labels only
    return axes


def _centres_and_axes(ext: np.ndarray):
    R, t = ext[..., :3], ext[..., 3]
    C = -(np.swapaxes(R, -1, -2) @ t[..., None])[..., 0]
    return C, R[..., 2, :]


def plot_cameras(ax, ext_gt, ext_pred, title: str = "", scale_to_gt: bool = True):
    """Top view (x-z plane of view 1's camera) of both cameras, ground truth vs predicted.

    Both in view 1's frame; the prediction's baseline is rescaled to the ground truth's (the
    organism's translation has its own scale), which leaves its direction and the rotation as predicted.
    """
    gt = np.stack([_rel(ext_gt, i) for i in range(2)])
    pr = np.stack([_rel(ext_pred, i) for i in range(2)])
    cg, zg = _centres_and_axes(gt)
    cp, zp = _centres_and_axes(pr)
    if scale_to_gt and np.linalg.norm(cp[1]) > 1e-9:
        cp = cp * np.linalg.norm(cg[1]) / np.linalg.norm(cp[1])
    L = 0.4 * max(np.linalg.norm(cg[1]), 1e-3)
    for c, z, col, lab in ((cg, zg, "k", "ground truth"), (cp, zp, "tab:red", "predicted")):
        ax.plot(c[:, 0], c[:, 2], "o", color=col, label=lab)
        for i in range(2):
            ax.annotate("", xy=(c[i, 0] + L * z[i, 0], c[i, 2] + L * z[i, 2]), xytext=(c[i, 0], c[i, 2]),
                        arrowprops=dict(arrowstyle="->", color=col))
            ax.text(c[i, 0], c[i, 2], f" {i + 1}", color=col, fontsize=9)
    pts = np.concatenate([cg, cp, cg + L * zg, cp + L * zp])[:, [0, 2]]
    mid, half = (pts.max(0) + pts.min(0)) / 2, (pts.max(0) - pts.min(0)).max() / 2 * 1.15 + 1e-3
    ax.set(xlim=(mid[0] - half, mid[0] + half), ylim=(mid[1] - half, mid[1] + half), aspect="equal",
           xlabel="x (view-1 camera)", ylabel="z (forward)", title=title)


def _rel(ext, i):
    ext = _np(ext)
    R, t = relative_pose(ext[0], ext[i])
    return np.concatenate([R, t[:, None]], 1)


def plot_epipolar(axes, sample, F_pred, n: int = 8, seed: int = 0):
    """View 1 with ``n`` ground-truth points; view 2 with their true matches, the epipolar lines of
    the true F (dashed) and of the predicted F (solid)."""
    rng = np.random.default_rng(seed)
    pts1, pts2 = np.asarray(sample.pts1), np.asarray(sample.pts2)
    idx = rng.choice(len(pts1), size=min(n, len(pts1)), replace=False)
    F_gt = pose_fundamental(sample.K[0], sample.extrinsics[0], sample.K[1], sample.extrinsics[1])
    h, w = sample.images.shape[1:3]
    axes[0].imshow(sample.images[0])
    axes[1].imshow(sample.images[1])
    colors = [f"C{i % 10}" for i in range(len(idx))]
    xs = np.array([-0.5, w - 0.5])
    for c, i in zip(colors, idx):
        axes[0].plot(*pts1[i], "o", color=c, ms=5)
        axes[1].plot(*pts2[i], "o", color=c, ms=5)
        x1 = np.array([*pts1[i], 1.0])
        for F, style in ((F_gt, "--"), (F_pred, "-")):
            if F is None or not np.isfinite(F).all():
                continue
            a, b, cc = F @ x1
            if abs(b) > 1e-12:
                axes[1].plot(xs, -(a * xs + cc) / b, style, color=c, lw=1)
    for ax in axes:
        ax.set(xlim=(-0.5, w - 0.5), ylim=(h - 0.5, -0.5), xticks=[], yticks=[])
