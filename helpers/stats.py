"""The statistics behind the book's verdicts: bootstrap intervals, binomial intervals, Holm's correction.

Every verdict of the book compares a statistic computed on a sample of test pairs with a control, a
baseline or chance, so each needs to know how far the statistic could move on another sample of the
same size. These are the few tools for that, in numpy float64, seeded:

* :func:`bootstrap` resamples the units of a sample (pairs; or *clusters* of pairs, e.g. all pairs of
  one scene, when pairs share a scene and so are not independent) and returns the replicates of any
  statistic; :func:`paired_difference` is the common case ``stat(a) - stat(b)`` on the same pairs.
* :func:`one_sided_p` turns replicates into a bootstrap p-value for "the statistic exceeds a margin".
* :func:`binomial_interval` is the Clopper-Pearson (exact) interval of a proportion (failure rates,
  hit rates), with :func:`binomial_p` its exact one-sided test against a fixed rate.
* :func:`holm` adjusts a family of p-values for the number of claims tested (Holm 1979).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

__all__ = ["bootstrap", "location_replicates", "paired_difference", "one_sided_p", "percentile_interval", "binomial_interval",
           "binomial_p", "holm"]


def _clusters(n: int, groups: Sequence | None) -> list[np.ndarray]:
    if groups is None:
        return [np.array([i]) for i in range(n)]
    groups = np.asarray(groups)
    if len(groups) != n:
        raise ValueError(f"groups has {len(groups)} labels for {n} units: give one label per unit")
    return [np.flatnonzero(groups == g) for g in dict.fromkeys(groups.tolist())]


def bootstrap(statistic: Callable[[np.ndarray], np.ndarray], n_units: int, n_boot: int = 2000, seed: int = 0,
              groups: Sequence | None = None) -> np.ndarray:
    """Replicates of ``statistic(idx)`` over bootstrap resamples of ``n_units`` units.

    ``statistic`` receives index arrays into the units (with repeats), ``(B, n)`` with one resample per
    row, and returns ``(B,)``: any set of arrays indexed by unit (paired errors, per-pair hits) is
    resampled together, all replicates at once. With ``groups`` (one label per unit) whole clusters
    are resampled (the cluster bootstrap), which keeps the dependence between pairs of one scene;
    resamples then differ in length, so ``statistic`` is called once per resample with ``(1, n_b)``.

    Returns:
        ``(n_boot,)`` float64.
    """
    if n_units < 2:
        raise ValueError(f"a bootstrap needs at least 2 units, got {n_units}: add test pairs")
    rng = np.random.default_rng(seed)
    if groups is None:
        return np.asarray(statistic(rng.integers(0, n_units, (n_boot, n_units))), dtype=float)
    clusters = _clusters(n_units, groups)
    if len({len(c) for c in clusters}) == 1:  # equal clusters (k pairs per scene): all resamples at once
        table = np.stack(clusters)  # (n_clusters, k)
        pick = rng.integers(0, len(clusters), (n_boot, len(clusters)))
        return np.asarray(statistic(table[pick].reshape(n_boot, -1)), dtype=float)
    out = np.empty(n_boot)
    for b in range(n_boot):
        pick = rng.integers(0, len(clusters), len(clusters))
        out[b] = float(np.asarray(statistic(np.concatenate([clusters[k] for k in pick])[None]))[0])
    return out


def location_replicates(per_unit, locate: Callable[[np.ndarray], np.ndarray], n_boot: int = 2000, seed: int = 0,
                        groups: Sequence | None = None) -> tuple[int, np.ndarray]:
    """Where a per-layer curve of medians has its feature (drop, minimum), on the sample and on
    bootstrap resamples of its units.

    Args:
        per_unit: ``(L, N)`` a value per layer and unit (per-pair probe errors).
        locate: ``(B, L)`` curves -> ``(B,)`` integer locations (e.g. ``lambda c: c.argmin(1)``).
    Returns:
        the location on the full sample and ``(n_boot,)`` replicate locations.
    """
    v = np.asarray(per_unit, dtype=float)
    if v.ndim != 2:
        raise ValueError(f"per_unit must be (layers, units), got shape {v.shape}")
    full = int(np.asarray(locate(np.median(v, axis=1)[None]))[0])
    reps = bootstrap(lambda i: np.asarray(locate(np.median(v[:, i], axis=2).T)), v.shape[1], n_boot, seed, groups)
    return full, reps.astype(int)


def percentile_interval(replicates: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The percentile interval of bootstrap replicates (NaN replicates are dropped)."""
    r = np.asarray(replicates, dtype=float)
    r = r[np.isfinite(r)]
    if not len(r):
        return float("nan"), float("nan")
    a = (1 - level) / 2
    return float(np.quantile(r, a)), float(np.quantile(r, 1 - a))


def paired_difference(a, b, stat: str = "median", n_boot: int = 2000, seed: int = 0, groups=None,
                      level: float = 0.95) -> tuple[float, float, float, np.ndarray]:
    """``stat(a) - stat(b)`` on the same units, its interval and replicates (units resampled jointly).

    Args:
        a, b: ``(N,)`` per-unit values of two methods on the same pairs (NaN where one has none:
            those units are dropped from both, so the difference is over the same set).
        stat: ``"median"`` or ``"mean"``.
    Returns:
        ``(difference, lo, hi, replicates)``.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"a paired difference needs two (N,) arrays on the same pairs, got {a.shape} and {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    g = None if groups is None else np.asarray(groups)[keep]
    f = np.median if stat == "median" else np.mean if stat == "mean" else None
    if f is None:
        raise ValueError(f"stat must be 'median' or 'mean', got {stat!r}")
    reps = bootstrap(lambda i: f(a[i], axis=1) - f(b[i], axis=1), len(a), n_boot, seed, g)
    lo, hi = percentile_interval(reps, level)
    return float(f(a) - f(b)), lo, hi, reps


def one_sided_p(replicates: np.ndarray, margin: float = 0.0, greater: bool = True) -> float:
    """Bootstrap p-value of "the statistic is above ``margin``" (``greater``) or below it:
    ``(1 + #replicates on the wrong side) / (1 + B)``."""
    r = np.asarray(replicates, dtype=float)
    r = r[np.isfinite(r)]
    wrong = np.sum(r <= margin) if greater else np.sum(r >= margin)
    return float((1 + wrong) / (1 + len(r)))


def binomial_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of a proportion ``k / n`` (exact; conservative)."""
    from scipy.stats import beta

    if n <= 0 or not 0 <= k <= n:
        raise ValueError(f"a proportion needs 0 <= k <= n and n > 0, got k={k}, n={n}")
    a = (1 - level) / 2
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a, k + 1, n - k))
    return lo, hi


def binomial_p(k: int, n: int, rate: float, greater: bool = True) -> float:
    """Exact one-sided p-value of "the true proportion is above ``rate``" (``greater``) or below it."""
    from scipy.stats import binom

    return float(binom.sf(k - 1, n, rate)) if greater else float(binom.cdf(k, n, rate))


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values (controls the family-wise error rate; NaN stays NaN).

    Sort the m p-values, multiply the i-th smallest by ``m - i`` (i from 0), take the running maximum
    and clip at 1 (Holm 1979).
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full_like(p, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = len(ok)
    if not m:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    running = 0.0
    for i, j in enumerate(order):
        running = max(running, min(1.0, (m - i) * p[j]))
        out[j] = running
    return out
