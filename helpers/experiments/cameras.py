"""Chapter 3's whole evaluation in one call: a model's cameras beside every baseline, and its heads.

* :func:`evaluate`: :mod:`helpers.scoring`'s per-pair rows of the model, its point map by PnP (both from
  one forward pass per batch), the image-blind baselines and SIFT, summarized; and the correspondence
  accuracy of its cross-view heads
  (:func:`helpers.experiments.attention.attention_accuracy`, the study's QK-argmax test).
* :func:`head_summary`, :func:`format_heads`: the headline numbers of that accuracy (best head overall
  and on the displaced subset, as multiples of chance; the same-position guess).
"""

from __future__ import annotations

import torch

from helpers import scoring
from helpers.data.pairs import batch_slices, views_from_samples
from helpers.experiments.attention import attention_accuracy
from helpers.scoring.baselines import pnp_prediction_rows


def head_summary(acc, direction: str = "12") -> dict:
    """The headline numbers of a :class:`helpers.experiments.attention.HeadAccuracy`: best head overall and
    on the displaced subset (:meth:`~helpers.experiments.attention_results.HeadAccuracy.best`), as multiples
    of chance, and the same-position guess."""
    k = acc.directions.index(direction)
    (al, ah, _), (dl, dh, _) = acc.best("all", direction), acc.best("displaced", direction)
    a = acc.acc[acc.layers.index(al), acc.heads.index(ah), k]
    d = acc.disp_acc[acc.layers.index(dl), acc.heads.index(dh), k]
    return {"best_head": (al, ah), "best_acc": float(a), "chance": float(acc.chance[k]),
            "best_over_chance": float(a / acc.chance[k]), "best_disp_head": (dl, dh), "best_disp_acc": float(d),
            "disp_chance": float(acc.disp_chance[k]), "best_disp_over_chance": float(d / acc.disp_chance[k]),
            "same_position": float(acc.same_position[k]), "n": int(acc.counts[k]),
            "n_displaced": int(acc.disp_counts[k])}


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
    rows, pnp_rows = [], []
    for sl in batch_slices(len(test), batch_size):  # one forward pass per batch: its cameras and its point map
        with torch.no_grad():
            pred = model(views_from_samples(test[sl], device))
        rows += scoring.score_prediction(pred, test[sl]).rows("organism")
        if pnp:
            pnp_rows += pnp_prediction_rows(pred, test[sl])
    rows += pnp_rows
    rows += scoring.identity_rows(test)
    base = scoring.FixedPoseBaseline.fit(train)
    rows += scoring.fixed_pose_rows(base, test)
    rows += scoring.fixed_pose_per_config_rows(train, test)
    if sift:
        srows = []
        for u in sift_upsample:
            srows.append(scoring.sift_rows(test, upsample=u))
            rows += srows[-1]
        solved = [any(r[k]["valid"] for r in srows) for k in range(len(test))]
        rows += [dict(r, method="organism, SIFT-solved pairs") for r, ok in
                 zip([r for r in rows if r["method"] == "organism"], solved) if ok]
        rows += [dict(r, method="fixed pose, SIFT-solved pairs") for r, ok in
                 zip([r for r in rows if r["method"] == "fixed pose"], solved) if ok]
    summary = scoring.summarize(rows)
    out = {"rows": rows, "summary": summary, "table": scoring.format_table(summary), "fixed": base}
    if heads:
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
