"""The study's claims as objects that can fail: a statistic, what it is tested against, a rule fixed in
advance, and the sample it was computed on.

A :class:`Claim` holds the study's sentence and number, the statistic the book computes, the
comparison (a control, a baseline, chance) and a :class:`Rule`. ``claim.test(...)`` applies the rule
to a sample and returns :class:`Evidence`: the statistic, its 95 % interval, ``n``, a one-sided
p-value and a three-valued verdict:

* **reproduced**: the interval lies on the claimed side of the rule's margin, and the p-value,
  Holm-adjusted over the family of claims tested together (:func:`decide`), is below ``ALPHA``;
* **not reproduced**: the interval lies on the other side (the data contradict the claim);
* **inconclusive**: the interval straddles the margin (this sample does not decide it), or a claim
  this one presupposes (``requires``) was not reproduced;
* **not testable here**: the claim needs a model or data this run does not have.

The rules are tested on null samples (must not pass) and planted ones (must pass) in
``tests/test_claims.py``. Results are written per model, checkpoint and dataset
(``results/<model>/<checkpoint>/<dataset>/claims-NN.json``) so runs never overwrite each other.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from helpers import stats
from helpers.data.pairs import sha256
from helpers.tables import Table

REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE, NOT_TESTABLE = ("reproduced", "not reproduced", "inconclusive",
                                                          "not testable here")
VERDICTS = (REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE, NOT_TESTABLE)
ALPHA = 0.05  # family-wise error rate of the book's "reproduced" verdicts (Holm)
LEVEL = 0.95  # interval level
N_BOOT = 2000
# Fewer independent units (scenes, when pairs are grouped by scene) than this and a bootstrap cannot
# see how much the statistic varies between them: such a claim is inconclusive whatever its interval.
MIN_UNITS = 5

# "Middle layers", defined once for every chapter: relative depth i / (L - 1) in [0.25, 0.75].
MIDDLE = (0.25, 0.75)


def middle_layers(n_layers: int, region: tuple[float, float] = MIDDLE) -> list[int]:
    """The layers whose relative depth ``i / (n_layers - 1)`` lies in ``region`` (default :data:`MIDDLE`)."""
    if n_layers < 3:
        raise ValueError(f"'middle layers' needs a model with at least 3 layers, got {n_layers}")
    return [i for i in range(n_layers) if region[0] <= i / (n_layers - 1) <= region[1]]


# ----------------------------------------------------------------------------------------------- evidence
@dataclass
class Evidence:
    """What a rule found on a sample. ``supports`` / ``contradicts``: the interval alone decides it;
    ``verdict`` is final once :func:`decide` has Holm-adjusted ``p`` over the family."""

    key: str
    text: str
    study: str
    statistic: float
    lo: float
    hi: float
    n: int
    p: float
    supports: bool
    contradicts: bool
    number: str
    verdict: str = INCONCLUSIVE
    p_adjusted: float = float("nan")
    note: str = ""  # why the verdict is what it is, when the interval alone does not say (set by decide)
    requires: tuple[str, ...] = ()
    caveat: str = ""  # a property of the sample that forbids a decision (too few scenes)

    def as_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in self.__dict__.items()}


# ----------------------------------------------------------------------------------------------- rules
@dataclass(frozen=True)
class Exceeds:
    """``stat(a) - stat(b) > margin`` on the same pairs (paired bootstrap; clusters when ``groups``).

    ``lower_is_better``: the claim is that ``a`` is *lower* (an error), i.e. ``stat(b) - stat(a) > margin``.
    ``margin``: the smallest effect the claim means (0: any effect); the data contradict the claim when
    the whole interval lies below it.
    """

    margin: float = 0.0
    stat: str = "median"
    lower_is_better: bool = False
    unit: str = ""

    def describe(self) -> str:
        side = "lower" if self.lower_is_better else "higher"
        return (f"paired {self.stat} difference, {side} by more than {self.margin:g}{self.unit}: 95% bootstrap "
                f"interval entirely above the margin")

    def test(self, a, b, groups=None, seed: int = 0, label_a: str = "", label_b: str = ""):
        a, b = np.asarray(a, float), np.asarray(b, float)
        x, y = (b, a) if self.lower_is_better else (a, b)
        d, lo, hi, reps = stats.paired_difference(x, y, self.stat, N_BOOT, seed, groups, LEVEL)
        both = np.isfinite(a) & np.isfinite(b)  # the difference is over the pairs where both have a value
        f = np.median if self.stat == "median" else np.mean
        n, va, vb = int(both.sum()), f(a[both]), f(b[both])
        number = (f"{label_a or 'a'} {va:.3g} vs {label_b or 'b'} {vb:.3g}{self.unit}: difference {d:+.3g} "
                  f"[{lo:+.3g}, {hi:+.3g}], n={n}")
        return d, lo, hi, n, stats.one_sided_p(reps, self.margin), lo > self.margin, hi < self.margin, number


@dataclass(frozen=True)
class AboveChance:
    """A hit rate at least ``factor`` times ``chance``: ``sum(hits) / sum(trials) / chance > factor``.

    Hits are counted per unit (pair) and resampled by unit, since the trials of one pair (its patches)
    are not independent; with one unit the exact binomial interval is used.
    """

    factor: float = 1.0

    def describe(self) -> str:
        return f"hit rate over chance > {self.factor:g}x: 95% interval (bootstrap over pairs) entirely above"

    def test(self, hits, trials, chance: float, groups=None, seed: int = 0, label: str = ""):
        h, t = np.atleast_1d(np.asarray(hits, float)), np.atleast_1d(np.asarray(trials, float))
        if h.shape != t.shape or t.sum() <= 0:
            raise ValueError(f"hits {h.shape} and trials {t.shape} must be per-unit arrays with some trials")
        if not 0 < chance < 1:
            raise ValueError(f"chance must be a rate in (0, 1), got {chance}")
        ratio = float(h.sum() / t.sum() / chance)
        if len(h) == 1:
            lo, hi = (v / chance for v in stats.binomial_interval(int(h[0]), int(t[0]), LEVEL))
            p = stats.binomial_p(int(h[0]), int(t[0]), min(1.0, self.factor * chance))
        else:
            reps = stats.bootstrap(lambda i: h[i].sum(1) / np.maximum(t[i].sum(1), 1e-12) / chance, len(h), N_BOOT,
                                   seed, groups)
            lo, hi = stats.percentile_interval(reps, LEVEL)
            p = stats.one_sided_p(reps, self.factor)
        n = len(h) if len(h) > 1 else int(t[0])  # one unit: its trials are the independent draws
        number = (f"{label + ' ' if label else ''}{h.sum() / t.sum():.3g} vs chance {chance:.3g}: {ratio:.3g}x "
                  f"[{lo:.3g}, {hi:.3g}], n={n} {'pairs' if len(h) > 1 else 'trials'}")
        return ratio, lo, hi, n, p, lo > self.factor, hi < self.factor, number


@dataclass(frozen=True)
class Rate:
    """A proportion (a failure rate) above (``above=True``) or below ``threshold``: Clopper-Pearson interval."""

    threshold: float
    above: bool = True

    def describe(self) -> str:
        return f"proportion {'above' if self.above else 'below'} {self.threshold:g}: exact 95% interval entirely on that side"

    def test(self, k: int, n: int, label: str = ""):
        lo, hi = stats.binomial_interval(int(k), int(n), LEVEL)
        p = stats.binomial_p(int(k), int(n), self.threshold, greater=self.above)
        sup, con = (lo > self.threshold, hi < self.threshold) if self.above else (hi < self.threshold, lo > self.threshold)
        number = f"{label + ' ' if label else ''}{k}/{n} = {k / n:.3g} [{lo:.3g}, {hi:.3g}]"
        return k / n, lo, hi, int(n), p, sup, con, number


@dataclass(frozen=True)
class LocatedIn:
    """A location (a layer) in a region of relative depth: the share of replicates inside it.

    The sample is the location on the full data and its replicates (bootstrap over pairs, or one per
    probe seed). Supported when at least ``1 - ALPHA`` of the replicates fall inside the region,
    contradicted when at most ``ALPHA`` do; otherwise the data do not place it.
    """

    region: tuple[float, float] = MIDDLE

    def describe(self) -> str:
        return (f"location at relative depth {self.region[0]:g}-{self.region[1]:g} in >= {1 - ALPHA:.0%} of "
                f"the replicates")

    def test(self, location: int, replicates: Sequence[int], n_layers: int, n: int, label: str = ""):
        reps = np.asarray(replicates, dtype=float)
        inside = set(middle_layers(n_layers, self.region))
        share = float(np.mean([int(r) in inside for r in reps])) if len(reps) else float("nan")
        p = float((1 + np.sum([int(r) not in inside for r in reps])) / (1 + len(reps)))
        lo, hi = stats.percentile_interval(reps, LEVEL)
        number = (f"{label + ' ' if label else ''}layer {location} of 0..{n_layers - 1} (replicates {lo:.0f}-{hi:.0f}; "
                  f"{share:.0%} in layers {min(inside)}-{max(inside)}), n={n}")
        return float(location), lo, hi, int(n), p, share >= 1 - ALPHA, share <= ALPHA, number


@dataclass(frozen=True)
class Near:
    """Two locations (layers) within ``tolerance`` of each other in at least ``1 - ALPHA`` of the
    replicates (computed on the same resamples); contradicted when at most ``ALPHA`` are."""

    tolerance: int = 1

    def describe(self) -> str:
        return f"two locations within {self.tolerance} layer(s) in >= {1 - ALPHA:.0%} of the replicates"

    def test(self, a: int, b: int, reps_a: Sequence[int], reps_b: Sequence[int], n: int, label: str = ""):
        ra, rb = np.asarray(reps_a, int), np.asarray(reps_b, int)
        if ra.shape != rb.shape:
            raise ValueError(f"the replicates must come from the same resamples: {ra.shape} vs {rb.shape}")
        close = np.abs(ra - rb) <= self.tolerance
        share = float(close.mean())
        p = float((1 + np.sum(~close)) / (1 + len(close)))
        lo, hi = stats.percentile_interval(ra - rb, LEVEL)
        number = (f"{label + ' ' if label else ''}layers {a} and {b} (difference {a - b:+d}, replicates "
                  f"{lo:+.0f} to {hi:+.0f}; within {self.tolerance} in {share:.0%}), n={n}")
        return float(a - b), lo, hi, int(n), p, share >= 1 - ALPHA, share <= ALPHA, number


@dataclass(frozen=True)
class Replicated:
    """A statistic above ``margin`` with its interval from bootstrap replicates computed by the caller
    (for statistics that are not a median or mean of per-pair values: a correlation, or the difference
    of two correlations on the same resamples)."""

    margin: float = 0.0

    def describe(self) -> str:
        return f"statistic above {self.margin:g}: 95% bootstrap interval entirely above"

    def test(self, value: float, replicates, n: int, label: str = ""):
        lo, hi = stats.percentile_interval(replicates, LEVEL)
        number = f"{label + ' ' if label else ''}{value:.3g} [{lo:.3g}, {hi:.3g}], n={n}"
        return float(value), lo, hi, int(n), stats.one_sided_p(replicates, self.margin), lo > self.margin, \
            hi < self.margin, number


Rule = Exceeds | AboveChance | Rate | LocatedIn | Near | Replicated


@dataclass(frozen=True)
class Claim:
    """One claim of the study: its words and number, what the book computes, against what, and the rule.

    ``requires``: keys of claims this one presupposes (a location of matching heads means nothing
    without matching heads); if one of them is not reproduced, this claim is inconclusive.
    """

    key: str
    text: str
    study: str
    statistic: str
    against: str
    rule: Rule
    requires: tuple[str, ...] = ()

    def test(self, *args, **kwargs) -> Evidence:
        """Apply the rule to a sample (arguments as the rule's ``test``); the verdict is provisional
        until :func:`decide` corrects for the family."""
        s, lo, hi, n, p, sup, con, number = self.rule.test(*args, **kwargs)
        groups = kwargs.get("groups")
        units = len(set(groups)) if groups is not None else int(n)
        caveat = ""
        if units < MIN_UNITS:
            sup = con = False
            caveat = f"{units} independent {'scenes' if groups is not None else 'units'}: too few to decide"
        ev = Evidence(self.key, self.text, self.study, float(s), float(lo), float(hi), int(n), float(p), bool(sup),
                      bool(con), number, requires=self.requires, caveat=caveat)
        return decide([ev])[0]

    def not_testable(self, why: str) -> Evidence:
        return Evidence(self.key, self.text, self.study, float("nan"), float("nan"), float("nan"), 0, float("nan"),
                        False, False, why, verdict=NOT_TESTABLE)

    def describe(self) -> str:
        return f"{self.text} | statistic: {self.statistic} | against: {self.against} | rule: {self.rule.describe()}"


def decide(evidence: Sequence[Evidence], alpha: float = ALPHA) -> list[Evidence]:
    """Final verdicts for a family of claims tested together: Holm-adjust the p-values of the testable
    ones; reproduced = interval supports and adjusted p < ``alpha``; not reproduced = interval
    contradicts; else inconclusive; then claims whose ``requires`` are not reproduced become inconclusive."""
    testable = [i for i, e in enumerate(evidence) if e.verdict != NOT_TESTABLE]
    adj = stats.holm([evidence[i].p for i in testable])
    out = list(evidence)
    for i, pa in zip(testable, adj):
        e = evidence[i]
        v = REPRODUCED if e.supports and pa < alpha else NOT_REPRODUCED if e.contradicts else INCONCLUSIVE
        holm_note = f"interval supports it, but Holm-adjusted p = {pa:.3g}" if v == INCONCLUSIVE and e.supports else ""
        out[i] = replace(e, verdict=v, p_adjusted=float(pa), note=e.caveat or holm_note)
    verdicts = {e.key: e.verdict for e in out}
    for i, e in enumerate(out):
        missing = [r for r in e.requires if verdicts.get(r) != REPRODUCED]
        if missing and e.verdict in (REPRODUCED, NOT_REPRODUCED):
            which = ", ".join(f"{r} ({verdicts.get(r, 'not recorded')})" for r in missing)
            out[i] = replace(e, verdict=INCONCLUSIVE, note=f"presupposes {which}, which is not reproduced here")
    return out


# ----------------------------------------------------------------------------------------------- records
def checkpoint_tag(path: str | Path | None) -> str:
    """A short name for the weights a result was computed on: the first 12 hex digits of the file's
    SHA-256 (``"random"`` when no file: the reproducible random weights of a tiny model)."""
    return "random" if path is None else sha256(path)[:12]


def results_folder(results_dir: str | Path, model: str, checkpoint: str, dataset: str) -> Path:
    """``results_dir/<model>/<checkpoint>/<dataset>``: where one run's claims are written."""
    return Path(results_dir) / model / checkpoint / dataset


def record(chapter: str, evidence: Sequence[Evidence], results_dir: str | Path, model: str, checkpoint: str,
           dataset: str, scale: str, extra: dict | None = None) -> Path:
    """Write a chapter's evidence to ``results_folder(...)/claims-<chapter>.json`` (atomically)."""
    folder = results_folder(results_dir, model, checkpoint, dataset)
    folder.mkdir(parents=True, exist_ok=True)
    payload = {"chapter": chapter, "model": model, "checkpoint": checkpoint, "dataset": dataset, "scale": scale,
               "alpha": ALPHA, "correction": "Holm within the chapter", **(extra or {}),
               "claims": [e.as_dict() for e in evidence]}
    target = folder / f"claims-{chapter}.json"
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".claims-", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(payload, f, indent=1)
    os.replace(tmp, target)
    return target


def collect(results_dir: str | Path, model: str, checkpoint: str, dataset: str) -> list[dict]:
    """Every chapter recorded for this model, checkpoint and dataset, in chapter order ([] when none)."""
    folder = results_folder(results_dir, model, checkpoint, dataset)
    if not folder.is_dir():
        return []
    return [json.loads(p.read_text()) for p in sorted(folder.glob("claims-*.json"))]


def book_verdicts(records: list[dict], alpha: float = ALPHA) -> list[dict]:
    """The claims of every recorded chapter, re-decided as one family (Holm over the book's claims)."""
    numbers = ("statistic", "lo", "hi", "p", "p_adjusted")  # NaN is written as null
    evidence, chapters = [], []
    for rec in records:
        for c in rec["claims"]:
            kw = {k: v for k, v in c.items() if k in Evidence.__dataclass_fields__}
            kw.update({k: float("nan") if kw.get(k) is None else kw[k] for k in numbers})
            kw["requires"] = tuple(kw.get("requires") or ())
            evidence.append(Evidence(**kw))
            chapters.append(rec["chapter"])
    decided = decide(evidence, alpha)
    return [{"chapter": ch, **e.as_dict()} for ch, e in zip(chapters, decided)]


def format_table(rows: list[dict], max_rows: int = 12) -> Table:
    """The claims as a table (chapter, verdict, claim, number; plain text as a ``str``, HTML in a
    notebook with the rows after ``max_rows`` folded). ``rows``: :func:`book_verdicts` or
    ``Evidence.as_dict()`` dicts with a ``chapter``."""
    body = [[r.get("chapter", ""), r["verdict"], r["text"], r["number"] + (f" ({r['note']})" if r.get("note") else "")]
            for r in rows]
    text = "\n".join(f"[{b[1]}] ch{b[0]} {b[2]}: {b[3]}" for b in body)
    classes = ["verdict-" + r["verdict"].replace(" ", "-") for r in rows]  # coloured by _static/book.css
    return Table(body, ["chapter", "verdict", "claim", "number"], max_rows=max_rows, text=text, row_classes=classes)
