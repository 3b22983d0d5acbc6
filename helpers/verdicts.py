"""The study's claims, chapter by chapter: each chapter's sample in, its decided claims out.

A chapter computes its measurements (per-pair probe errors, per-pair attention hits, per-pair
knockout errors, per-pair failures) and hands them to one function here, which builds the
:class:`helpers.claims.Claim` s (text, the study's number, statistic, comparison, rule: fixed here,
before any run) and decides them as one family (Holm). Keeping the rules out of the chapters means
they are written once and can be tested on null and planted inputs (``tests/test_verdicts.py``):
a null sample must never come out "reproduced", a planted one must.

All per-pair arrays are ``(N,)`` over the same N test pairs, or ``(L, N)`` per layer; ``groups`` is
one scene label per pair (pairs of one scene are resampled together).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np

from helpers import stats
from helpers.claims import (N_BOOT, AboveChance, Claim, Evidence, Exceeds, LocatedIn, Near, Rate, Replicated,
                            decide)

__all__ = ["drop_at", "probing_claims", "attention_claims", "knockout_claims", "priors_claims", "scene_groups"]


def scene_groups(metas: Sequence[dict]) -> list[str] | None:
    """One label per pair, ``category-instance``: the unit a bootstrap resamples (None without metadata)."""
    if not metas:
        return None
    return [f"{m.get('category')}-{m.get('instance')}" for m in metas]


def drop_at(curves: np.ndarray) -> np.ndarray:
    """``(B, L)`` median-error curves -> ``(B,)`` layer of the largest drop from the previous layer
    (chapter 4's transition rule, :func:`helpers.experiments.probing.transition_layer`; chapter 12's too)."""
    c = np.asarray(curves, float)
    return np.argmax(c[:, :-1] - c[:, 1:], axis=1) + 1


# ------------------------------------------------------------------------------------------ chapter 4
PROBING = {
    "readable": Claim("ch4.readable", "F is readable from the layers: the best probe beats the best constant F",
                      "VGGT ~1-2 px after layer 12", "median root Sampson error, MLP probe at its best layer on "
                      "validation", "the best constant F (fitted on train)", Exceeds(lower_is_better=True, unit=" px")),
    "learned": Claim("ch4.learned", "... and beats the same probe on the random-weights twin (same layer)",
                     "not reported", "median root Sampson error, same layer", "random-weights twin",
                     Exceeds(lower_is_better=True, unit=" px")),
    "middle": Claim("ch4.middle", "F emerges in the middle layers (largest drop of the error)", "VGGT, DA3: 12-14 of 24",
                    "layer of the largest drop of the median error", "relative depth 0.25-0.75", LocatedIn(),
                    requires=("ch4.readable", "ch4.learned")),
    "mlp_vs_linear": Claim("ch4.mlp_vs_linear", "the MLP probe is lower than the linear probe", "yes, same trend",
                           "median error, each probe at its best layer on validation", "linear probe",
                           Exceeds(lower_is_better=True, unit=" px")),
    "one_epoch": Claim("ch4.one_epoch", "a 1-epoch probe has a higher error", "yes, same trend",
                       "median error, each at its best layer on validation", "1-epoch MLP probe",
                       Exceeds(lower_is_better=True, unit=" px")),
    "rank2": Claim("ch4.rank2", "σ3/σ1 of the predicted F is smallest where the error drops", "≈2.5e-4 at the drop",
                   "layer of the minimum median σ3/σ1 (normalised coordinates)", "layer of the largest drop, ±1",
                   Near(1), requires=("ch4.readable", "ch4.learned")),
    "dust3r": Claim("ch4.dust3r", "DUSt3R: F readable already in the early decoder blocks", "early blocks",
                    "layer of the largest drop", "relative depth 0-0.34", LocatedIn((0.0, 0.34))),
}


def _per_seed(x) -> np.ndarray:
    """``(L, N)`` or ``(S, L, N)`` per-seed probe errors -> ``(S, L, N)``."""
    x = np.asarray(x, float)
    if x.ndim == 2:
        return x[None]
    if x.ndim != 3:
        raise ValueError(f"probe errors must be (layers, pairs) or (seeds, layers, pairs); got shape {x.shape}")
    return x


def _seed_layers(best, n_seeds: int) -> list[int]:
    """One layer per seed from an int (the same for every seed) or a sequence of ``n_seeds`` ints."""
    layers = [int(best)] * n_seeds if np.isscalar(best) else [int(b) for b in best]
    if len(layers) != n_seeds:
        raise ValueError(f"best layers {layers} must give one layer per probe seed ({n_seeds})")
    return layers


def probing_claims(mlp, constant, linear, one_epoch, sv_ratio, best: Mapping[str, int | Sequence[int]],
                   random_weights=None, groups=None, model: str = "organism", seed: int = 0) -> list[Evidence]:
    """Chapter 4. ``mlp``, ``linear``, ``one_epoch``, ``random_weights``: ``(L, N)`` per-pair root Sampson
    errors (px) of each probe per layer; ``constant``: ``(N,)`` of the best constant F; ``sv_ratio``:
    ``(L, N)`` σ3/σ1 of the MLP probe's F; ``best``: the layer each probe chose on *validation*
    (``{"mlp": i, "linear": j, "one_epoch": k}``).

    Probe seeds: every per-layer array may instead be ``(S, L, N)``, one row per probe seed (the same
    pairs), and each ``best`` value a list of S layers (one per seed). Then a probe's per-pair error is
    the mean over seeds of each seed's error at its own best layer, the location replicates of the
    drop and of the σ3/σ1 minimum are pooled over the seeds' bootstraps (so they vary with the seed
    as well as the pairs), and a difference claim is supported only if every seed's median difference
    lies on the claimed side (the spread over seeds may not straddle it).
    """
    mlp, lin, one, sv = (_per_seed(x) for x in (mlp, linear, one_epoch, sv_ratio))
    S, L, n = mlp.shape
    if any(x.shape[0] != S for x in (lin, one, sv)):
        raise ValueError(f"every probe needs the same number of seeds: {[x.shape for x in (mlp, lin, one, sv)]}")
    rnd = None if random_weights is None else _per_seed(random_weights)
    bm, bl, bo = (_seed_layers(best[k], S) for k in ("mlp", "linear", "one_epoch"))
    at = lambda x, layers: x[np.arange(S), layers]  # noqa: E731  (S, N): each seed at its layer
    kw = dict(groups=groups, seed=seed)
    c = PROBING

    def located(values, locate):
        full = int(np.asarray(locate(np.median(values.mean(0), axis=1)[None]))[0])
        reps = np.concatenate([stats.location_replicates(v, locate, seed=seed + k, groups=groups)[1]
                               for k, v in enumerate(values)])
        return full, reps

    t_full, t_reps = located(mlp, drop_at)
    s_full, s_reps = located(sv, lambda cv: cv.argmin(1))

    def paired(claim, a, b, **labels):
        """``a``, ``b``: ``(S, N)`` per seed; the test on the seed means, gated on every seed's sign."""
        ev = claim.test(a.mean(0), b.mean(0), **labels, **kw)
        if S > 1:
            both = [np.isfinite(ai) & np.isfinite(bi) for ai, bi in zip(a, b)]  # the rule's statistic, per seed
            diffs = [float(np.median(bi[k]) - np.median(ai[k])) for ai, bi, k in zip(a, b, both)]  # b - a > 0
            ev = replace(ev, number=ev.number + f"; per seed {min(diffs):+.3g} to {max(diffs):+.3g}, {S} seeds")
            if min(diffs) <= 0:
                ev = replace(ev, supports=False, caveat=f"the {S} probe seeds disagree (a seed's difference "
                             f"{min(diffs):+.3g} is on the other side)")
        return ev

    const = np.broadcast_to(np.asarray(constant, float), (S, n))
    ev = [
        paired(c["readable"], at(mlp, bm), const, label_a=f"layer {bm[0]}", label_b="constant F"),
        paired(c["learned"], at(mlp, bm), at(rnd, bm), label_a="trained", label_b="random weights")
        if rnd is not None else c["learned"].not_testable("no random-weights features"),
        c["middle"].test(t_full, t_reps, L, n, label="largest drop at"),
        paired(c["mlp_vs_linear"], at(mlp, bm), at(lin, bl), label_a="MLP", label_b="linear"),
        paired(c["one_epoch"], at(mlp, bm), at(one, bo), label_a="30 epochs", label_b="1 epoch"),
        c["rank2"].test(s_full, t_full, s_reps, t_reps, n, label="σ3/σ1 minimum vs drop:"),
        c["dust3r"].test(t_full, t_reps, L, n, label="largest drop at") if model == "dust3r"
        else c["dust3r"].not_testable("needs MODEL='dust3r' and a checkpoint"),
    ]
    return decide(ev)


# ------------------------------------------------------------------------------------------ chapter 5
ATTENTION = {
    "exist": Claim("ch5.exist", "matching heads exist: the best head hits displaced matches far above chance",
                   "VGGT: up to ~0.5 (fig. 4)", "held-out hit rate of the best head (chosen on other scenes), "
                   "displaced sources, 1→2", "2x chance (uniform target)", AboveChance(2.0)),
    "learned": Claim("ch5.learned", "... and above the random-weights twin's best head", "not reported",
                     "held-out per-pair hit rate, displaced, 1→2", "random twin's best head (chosen the same way)",
                     Exceeds(0.0)),
    "same": Claim("ch5.same_position", "the best head beats the same-position guess", "not reported",
                  "held-out per-pair hit rate, all sources, 1→2", "target = the source's own patch", Exceeds(0.0)),
    "middle": Claim("ch5.middle", "matching heads sit in the middle layers (VGGT, DA3)", "VGGT ~10-16 of 24",
                    "layer of the best displaced head (bootstrap over pairs)", "relative depth 0.25-0.75",
                    LocatedIn(), requires=("ch5.exist", "ch5.learned")),
    "symmetric": Claim("ch5.symmetric", "forward and reverse matching are symmetric (global attention)",
                       "VGGT, DA3: symmetric", "correlation of 1→2 and 2→1 accuracy over heads, minus the twin's",
                       "the random-weights twin", Replicated(0.0), requires=("ch5.exist",)),
    "dust3r": Claim("ch5.dust3r", "DUSt3R: matching from the first decoder block", "first block",
                    "layer of the best displaced head", "relative depth 0-0.34", LocatedIn((0.0, 0.34))),
}


def attention_claims(acc, acc_rnd, groups: Sequence[str], num_layers: int, model: str = "organism",
                     seed: int = 0, n_boot: int | None = None) -> list[Evidence]:
    """Chapter 5, from two :class:`helpers.experiments.attention_results.HeadAccuracy` with per-pair tallies (the model and
    its random-weights twin, on the same pairs) and one scene label per pair.

    The best head is the maximum of many noisy rates, so it is chosen on half of each scene's pairs
    and scored on the other half (alternating which half from scene to scene, so every camera
    configuration is in both); intervals resample scenes, and so do the replicates that locate the
    best head's layer.
    """
    n_boot = N_BOOT if n_boot is None else n_boot
    order = list(dict.fromkeys(groups))
    sel, held = [], []
    for k, g in enumerate(order):
        members = [i for i, x in enumerate(groups) if x == g]
        sel += members[k % 2::2]
        held += members[1 - k % 2::2]
    if not sel or not held:
        raise ValueError(f"choosing heads on some pairs and scoring them on others needs >= 2 pairs, got {len(groups)}")
    held_groups = [groups[i] for i in held]

    def held_out_best(a, subset):
        (layer, head), = a.subset_pairs(sel).top(1, "12", subset)
        hits, trials = a.subset_pairs(held).pair_hits(layer, head, "12", subset)
        return (layer, head), hits.numpy().astype(float), trials.numpy().astype(float)

    def rate(h, t):
        return np.where(t > 0, h / np.maximum(t, 1), np.nan)

    (dl, dh), d_hits, d_trials = held_out_best(acc, "displaced")
    _, r_hits, r_trials = held_out_best(acc_rnd, "displaced")
    (al, ah), a_hits, a_trials = held_out_best(acc, "all")
    held_acc = acc.subset_pairs(held)
    same_rate = (held_acc.per_pair["same"][:, 0] / held_acc.per_pair["counts"][:, 0].clamp(min=1)).numpy()
    rng = np.random.default_rng(seed)
    members = [np.flatnonzero(np.asarray(groups) == g) for g in order]
    boot = [np.concatenate([members[j] for j in rng.integers(0, len(order), len(order))]) for _ in range(n_boot)]
    best_layer = acc.top(1, "12", "displaced")[0][0]
    resampled = [(acc.subset_pairs(i), acc_rnd.subset_pairs(i)) for i in boot]
    layer_reps = [a.top(1, "12", "displaced")[0][0] for a, _ in resampled]
    sym_reps = np.array([a.symmetry() - r.symmetry() for a, r in resampled])
    c = ATTENTION
    ev = [
        c["exist"].test(d_hits, d_trials, float(held_acc.disp_chance[0]), groups=held_groups, seed=seed,
                        label=f"L{dl}H{dh}"),
        c["learned"].test(rate(d_hits, d_trials), rate(r_hits, r_trials), groups=held_groups, seed=seed,
                          label_a=f"L{dl}H{dh}", label_b="random twin"),
        c["same"].test(rate(a_hits, a_trials), same_rate, groups=held_groups, seed=seed, label_a=f"L{al}H{ah}",
                       label_b="same position"),
        c["middle"].test(best_layer, layer_reps, num_layers, len(order), label="best head in"),
        c["symmetric"].test(acc.symmetry() - acc_rnd.symmetry(), sym_reps, len(order),
                            label=f"r {acc.symmetry():.2f} vs twin {acc_rnd.symmetry():.2f}; difference"),
        c["dust3r"].test(best_layer, layer_reps, num_layers, len(order), label="best head in") if model == "dust3r"
        else c["dust3r"].not_testable("needs MODEL='dust3r' and a checkpoint"),
    ]
    return decide(ev)


# ------------------------------------------------------------------------------------------ chapter 6
LOCALITY_TITLES = {"whole_head": "Whole heads", "image_map": "Image map", "block": "Block", "patch": "Patch"}


def _knockout_claims(scale: float) -> dict[str, Claim]:
    floor = 0.05 * scale  # the smallest effect the claims mean: 5% of the clean median error
    gate = ("ch6.view2", "ch6.all_heads")
    return {
        "view2": Claim("ch6.view2", "control: the cameras depend on what view 2 shows", "-", "median error with view 2 "
                       "replaced by an unrelated view", "the clean run, + 10%", Exceeds(0.1 * scale, unit=" px")),
        "all_heads": Claim("ch6.all_heads", "control: knocking out every head's image maps (2->1) hurts", "-",
                           "median error, all heads knocked out", "the clean run, + 5%", Exceeds(floor, unit=" px")),
        **{loc: Claim(f"ch6.{loc}", f"{t}: knocking out the matching heads (one layer) hurts more than random heads",
                      "VGGT: large increase at every locality (fig. 5)", "median error, one-layer matching set",
                      "as many random early/late heads, + 5% of the clean error", Exceeds(floor, unit=" px"),
                      requires=gate) for loc, t in LOCALITY_TITLES.items()},
        "spread": Claim("ch6.spread", "whole heads: knocking out the spread matching set hurts more than random heads",
                        "VGGT: yes", "median error, spread set", "random early/late heads, + 5%",
                        Exceeds(floor, unit=" px"), requires=gate),
        "coarse": Claim("ch6.coarse_vs_fine", "whole heads and image maps hurt more than block and patch knockouts",
                        "VGGT: yes", "median error, one-layer set, whole head + image map", "block + patch",
                        Exceeds(0.0, unit=" px"), requires=gate),
        "random": Claim("ch6.random_small", "random early / late knockouts barely matter (< 10% of the clean error)",
                        "VGGT: small", "median error, random sets, all localities", "the clean run, + 10%",
                        Exceeds(-0.1 * scale, lower_is_better=True, unit=" px"), requires=gate),
        "dust3r": Claim("ch6.dust3r", "DUSt3R: whole-head / image-map knockouts mostly give invalid cameras", "72%",
                        "share of invalid cameras", "one half", Rate(0.5)),
    }


def knockout_claims(errors: Mapping[tuple[str, str], np.ndarray], clean, corrupted, all_heads, groups=None,
                    failures: tuple[int, int] | None = None, model: str = "organism", seed: int = 0,
                    random_draws: Mapping[str, np.ndarray] | None = None) -> list[Evidence]:
    """Chapter 6. ``errors[(head_set, locality)]``: ``(N,)`` per-pair Sampson error after the knockout
    (NaN where invalid; a pair's two directions averaged), with head sets ``"matching (one layer)"``,
    ``"matching (spread)"`` (optional) and ``"random"`` (the random sets averaged); ``clean``,
    ``corrupted`` (view 2 replaced by an unrelated view) and ``all_heads`` (every head's image map
    knocked out): ``(N,)``. ``failures``: (invalid, total) of the matching whole-head / image-map
    knockouts, for DUSt3R's claim.

    ``random_draws[locality]``: ``(D, N)`` per-pair errors of D independent random head sets (each
    averaged over its directions), D >= 10 recommended. The random baseline is then their per-pair
    mean, and a matching set's claim is supported only if its median error also exceeds the
    *largest* of the D draws' median errors by the claim's margin: one lucky draw of random heads
    may not decide it, and a random draw that hurts as much as the matching set refutes the
    specificity. Without it, ``errors[("random", locality)]`` (one baseline) is used alone."""
    clean = np.asarray(clean, float)
    scale = float(np.nanmedian(clean))
    c = _knockout_claims(scale)
    kw = dict(groups=groups, seed=seed)

    def mean_of(names, locs):
        rows = [np.asarray(errors[(n, loc)], float) for n in names for loc in locs if (n, loc) in errors]
        return np.nanmean(np.stack(rows), 0) if rows else np.full(len(clean), np.nan)

    one, spread, rnd = "matching (one layer)", "matching (spread)", "random"
    coarse, fine = ("whole_head", "image_map"), ("block", "patch")
    ev = [c["view2"].test(corrupted, clean, label_a="unrelated view 2", label_b="clean", **kw),
          c["all_heads"].test(all_heads, clean, label_a="all heads", label_b="clean", **kw)]
    draws = {loc: np.atleast_2d(np.asarray(v, float)) for loc, v in (random_draws or {}).items()}
    baseline = {loc: np.nanmean(draws[loc], 0) if loc in draws else np.asarray(errors[(rnd, loc)], float)
                for loc in LOCALITY_TITLES}

    def against_draws(claim, a, loc, label_a):
        ev = claim.test(a, baseline[loc], label_a=label_a, label_b="random" if loc not in draws
                        else f"random (mean of {len(draws[loc])} draws)", **kw)
        if loc not in draws:
            return ev
        ok = np.isfinite(np.asarray(a, float))
        meds = np.array([np.nanmedian(np.where(ok, d, np.nan)) for d in draws[loc]])
        worst, m = float(np.nanmax(meds)), float(np.nanmedian(np.asarray(a, float)))
        ev = replace(ev, number=ev.number + f"; {len(meds)} random draws: medians {np.nanmin(meds):.3g} to "
                     f"{worst:.3g} px")
        if not m - worst > claim.rule.margin:
            ev = replace(ev, supports=False, caveat=f"a random draw hurts about as much (median {worst:.3g} vs "
                         f"{m:.3g} px)")
        return ev

    ev += [against_draws(c[loc], errors[(one, loc)], loc, "matching") for loc in LOCALITY_TITLES]
    ev.append(against_draws(c["spread"], errors[(spread, "whole_head")], "whole_head", "spread")
              if (spread, "whole_head") in errors else c["spread"].not_testable("no spread set"))
    ev.append(c["coarse"].test(mean_of([one], coarse), mean_of([one], fine), label_a="whole/image map",
                               label_b="block/patch", **kw))
    rnd_all = np.nanmean(np.stack([baseline[loc] for loc in LOCALITY_TITLES]), 0)
    ev.append(c["random"].test(rnd_all, clean, label_a="random", label_b="clean", **kw))
    ev.append(c["dust3r"].test(*failures, label="invalid") if model == "dust3r" and failures
              else c["dust3r"].not_testable("needs MODEL='dust3r' and a checkpoint"))
    return decide(ev)


# ------------------------------------------------------------------------------------------ chapter 7
def _priors_claims(threshold_px: float) -> dict[str, Claim]:
    gate = ("ch7.model_works",)
    return {
        "works": Claim("ch7.model_works", "control: the model solves most clean pairs", "VGGT: most",
                       f"failure rate on clean pairs (Sampson > {threshold_px:.2g} px or invalid)", "one half",
                       Rate(0.5, above=False)),
        "occ": Claim("ch7.occlusion", "occlusion: the model degrades less than SIFT + RANSAC", "VGGT: yes",
                     "per-pair change of the Sampson error, occluded - clean", "the same for SIFT + RANSAC",
                     Exceeds(0.0, lower_is_better=True, unit=" px"), requires=gate),
        "heads": Claim("ch7.heads_occluded", "occlusion: matching heads stay above chance on occluded patches",
                       "~50% of the clean count kept", "matching heads per occluded patch (mean per pair)",
                       "the chance count", Exceeds(0.0, stat="mean"), requires=gate),
        "light_asym": Claim("ch7.lighting_asym", "lighting: the model fails more when only one view is relit",
                            "VGGT: yes", "per-pair failure, one view relit", "both views relit",
                            Exceeds(0.0, stat="mean"), requires=gate),
        "light_sift": Claim("ch7.lighting_vs_sift", "lighting: the model fails less often than SIFT + RANSAC",
                            "VGGT: yes", "per-pair failure, all relit pairs", "SIFT + RANSAC on the same pairs",
                            Exceeds(0.0, stat="mean", lower_is_better=True), requires=gate),
        "shadow": Claim("ch7.shadow", "repetition: with shadows the model fails less than SIFT + RANSAC",
                        "VGGT: shadows help", "per-pair failure, repeated objects with shadows", "SIFT + RANSAC",
                        Exceeds(0.0, stat="mean", lower_is_better=True), requires=gate),
        "ambiguous": Claim("ch7.ambiguous", "repetition: every method fails on the fully ambiguous scenes",
                           "VGGT and SIFT fail", "failure rate of the method that fails least", "one half",
                           Rate(0.5, above=True), requires=gate),
        "focal": Claim("ch7.focal", "focal length: the model fails less often than SIFT + RANSAC", "VGGT: yes",
                       "per-pair failure over focal lengths and configurations", "SIFT + RANSAC",
                       Exceeds(0.0, stat="mean", lower_is_better=True), requires=gate),
    }


def priors_claims(threshold_px: float, clean_failed, occlusion_change: Mapping[str, np.ndarray],
                  heads_occluded, heads_chance, lighting_failed: Mapping[str, Mapping[str, np.ndarray]],
                  shadow_failed: Mapping[str, np.ndarray], ambiguous_failed: Mapping[str, np.ndarray],
                  focal_failed: Mapping[str, np.ndarray], seed: int = 0) -> list[Evidence]:
    """Chapter 7, from per-pair arrays. ``*_failed``: bool ``(N,)`` per method (``"model"``,
    ``"sift_ransac"``, ...), ``lighting_failed[mode][method]`` with modes ``"asym"``/``"sym"`` (the same
    scenes and variants in both); ``occlusion_change[method]``: occluded - clean error per pair
    (NaN unless valid in both); ``heads_occluded`` / ``heads_chance``: per pair, mean matching heads per
    occluded patch and its chance count."""
    c = _priors_claims(threshold_px)
    f = {k: np.asarray(v, float) for k, v in ambiguous_failed.items()}
    least = min(f, key=lambda m: f[m].mean())
    works = np.asarray(clean_failed, bool)
    light_all = {m: np.concatenate([lighting_failed["asym"][m], lighting_failed["sym"][m]]).astype(float)
                 for m in ("model", "sift_ransac")}
    ev = [
        c["works"].test(int(works.sum()), len(works), label="model fails"),
        c["occ"].test(occlusion_change["model"], occlusion_change["sift_ransac"], seed=seed, label_a="model",
                      label_b="SIFT"),
        c["heads"].test(heads_occluded, heads_chance, seed=seed, label_a="occluded", label_b="chance"),
        c["light_asym"].test(np.asarray(lighting_failed["asym"]["model"], float),
                             np.asarray(lighting_failed["sym"]["model"], float), seed=seed, label_a="one view",
                             label_b="both"),
        c["light_sift"].test(light_all["model"], light_all["sift_ransac"], seed=seed, label_a="model", label_b="SIFT"),
        c["shadow"].test(np.asarray(shadow_failed["model"], float), np.asarray(shadow_failed["sift_ransac"], float),
                         seed=seed, label_a="model", label_b="SIFT"),
        c["ambiguous"].test(int(f[least].sum()), len(f[least]), label=least),
        c["focal"].test(np.asarray(focal_failed["model"], float), np.asarray(focal_failed["sift_ransac"], float),
                        seed=seed, label_a="model", label_b="SIFT"),
    ]
    return decide(ev)
