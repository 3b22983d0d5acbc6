"""Geometry emerging over training (chapter 9): the measurements of chapters 3-6 on every training
snapshot of one run, as data, and the rule that says when each quantity appears.

Nothing here measures in its own way: each snapshot goes through chapter 4's probes
(:mod:`helpers.experiments.probing`), chapter 5's attention test
(:func:`helpers.experiments.attention.attention_accuracy`), chapter 3's camera scoring
(:func:`helpers.scoring.score_prediction`, on the test split the probes are tested on) and chapter 6's
knockouts (:func:`helpers.experiments.knockout.knockout_effect`). What this module adds is the loop
over snapshots, one record per snapshot (:class:`SnapshotRecord`, plain arrays, JSON round trip), the
series derived from the records with their bootstrap replicates (:class:`Series`), and the **onset
rule**, fixed here before any run:

    A quantity's onset is the first snapshot from which its statistic stays beyond its threshold
    (baseline + margin) at every later snapshot, provided that at the last snapshot the whole 95 %
    bootstrap interval lies beyond the threshold; otherwise it has no onset (None). Its uncertainty
    is the same rule applied to each bootstrap replicate (the same resample of pairs, or of scenes,
    at every snapshot); a replicate that never stays beyond counts as "after the last snapshot".

Public API
----------
``Snapshot``, ``snapshot_list(model_name, checkpoints)``, ``NoSnapshots``
``EmergenceData.build(model, train, val, test, pairs)``; ``measure_snapshot(model, snap, data, ...)``
-> ``(SnapshotRecord, features)``; ``probe_snapshots(records, features, data, ...)`` (all snapshots'
probes trained in one stack); ``measure_all(...)``; ``save_records`` / ``load_records``
``THRESHOLDS``; ``series(records, data)`` -> ``dict[name, Series]``; ``onset(series)`` -> :class:`Onset`
``order_claims(onsets)`` -> ``list[Evidence]``. The plots: :mod:`helpers.viz.emergence`.
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from helpers import scoring as ev
from helpers.experiments import knockout as ko
from helpers.experiments import probing as P
from helpers import stats
from helpers.claims import INCONCLUSIVE, LEVEL, Claim, Evidence, Replicated, decide
from helpers.experiments.attention import attention_accuracy
from helpers.data.pairs import batch_slices, views_from_samples
from helpers.models import load, model_device
from helpers.models.organism import available_checkpoints, read_organism_metadata, resolve_checkpoint
from helpers.verdicts import ATTENTION, scene_groups

N_BOOT = 1000


# ============================================================================ snapshots
class NoSnapshots(ValueError):
    """The model has no training snapshots to watch (raised with the reason and how to give some)."""


@dataclass(frozen=True)
class Snapshot:
    name: str
    step: int
    path: str


_STEP = re.compile(r"step[-_]?(\d+)")


def _step_of(path: Path, meta_step: Any = None) -> int:
    if meta_step is not None:
        return int(meta_step)
    if "init" in path.stem:
        return 0
    m = _STEP.search(path.stem)
    if not m:
        raise NoSnapshots(f"cannot tell the training step of {path}: name it '...step-N...' (N = the step)")
    return int(m.group(1))


def snapshot_list(model_name: str, checkpoints: Sequence[str | Path] | None = None) -> list[Snapshot]:
    """The snapshots to measure, sorted by training step.

    ``checkpoints=None``: every shipped organism snapshot (``helpers.models.organism.available_checkpoints``);
    a real model has none, which raises :class:`NoSnapshots`. A list: local files (a real model's
    step is read from a ``step-N`` in the file name; an organism file carries it in its metadata) or
    shipped organism names (``"step-480"``).
    """
    if checkpoints is None:
        if model_name != "organism":
            raise NoSnapshots(f"{model_name} ships no training snapshots (its training run is not public): "
                              "give CHECKPOINTS as a list of local snapshot files named '...step-N...'")
        checkpoints = list(available_checkpoints())
        if not checkpoints:
            raise NoSnapshots("no organism snapshots in helpers/weights/: a fresh clone has them")
    out = []
    for c in checkpoints:
        path = resolve_checkpoint(c) if model_name == "organism" else Path(c)
        if not path.is_file():
            raise FileNotFoundError(f"snapshot {c} does not exist: give local checkpoint files")
        meta_step = (json.loads(read_organism_metadata(path).get("step", "null")) if model_name == "organism"
                     else None)
        name = str(c) if model_name == "organism" and not Path(str(c)).suffix else path.stem
        out.append(Snapshot(name, _step_of(path, meta_step), str(path)))
    if len(out) < 2:
        raise NoSnapshots(f"{len(out)} snapshot(s): watching training needs at least two")
    return sorted(out, key=lambda s: s.step)


# ============================================================================ data shared by all snapshots
@dataclass
class EmergenceData:
    """Pairs and everything about them that no snapshot changes.

    ``probe``: chapter 4's FeatureSets of the train / val / test splits (their ``feats`` are those
    of the model the data were built with; :func:`measure_snapshot` swaps in each snapshot's).
    ``test``: the test split's PairSamples (scored for cameras, as chapter 3). ``pairs``: chapter
    5/6's pairs (attention and knockout). ``blind_rot``: ``(N_test,)`` rotation error of chapter 3's
    best fixed pose per configuration; ``constant_err``: ``(N_test,)`` the best constant F's error.
    """

    probe: dict[str, P.FeatureSet]
    views: dict[str, torch.Tensor]
    test: list
    pairs: list
    blind_rot: np.ndarray
    blind_sampson: np.ndarray
    constant_F: torch.Tensor
    constant_err: np.ndarray

    @classmethod
    def build(cls, model, train: Sequence, val: Sequence, test: Sequence, pairs: Sequence, *,
              num_points: int = 256, seed: int = 0, device="cpu") -> "EmergenceData":
        splits = {"train": list(train), "val": list(val), "test": list(test)}
        probe = {k: P.FeatureSet.from_samples(model, v, num_points=num_points, seed=seed, device=device)
                 for k, v in splits.items()}
        views = {k: views_from_samples(v) for k, v in splits.items()}
        blind = _in_test_order(ev.fixed_pose_per_config_rows(splits["train"], splits["test"]), splits["test"])
        T = [P.make_targets(probe[k]) for k in ("train", "val", "test")]
        Fc, _ = P.fit_constant_F(T[0], T[1], seed=seed)
        const = P.evaluate_probes(P.constant_probe(Fc), torch.zeros(1, len(T[2]), 1), T[2])["error"][0].numpy()
        return cls(probe, views, splits["test"], list(pairs), np.array([r["rot_err"] for r in blind]),
                   np.array([r["sampson"] for r in blind]), Fc, const)

    @property
    def test_groups(self) -> list[str]:
        return scene_groups([s.meta for s in self.test])

    @property
    def pair_groups(self) -> list[str]:
        return scene_groups([s.meta for s in self.pairs])


def _in_test_order(rows: list[dict], test: Sequence) -> list[dict]:
    """``fixed_pose_per_config_rows`` lists the test pairs configuration by configuration: undo that."""
    configs = [ev.pair_config(s) for s in test]
    order = [i for c in dict.fromkeys(configs) for i, x in enumerate(configs) if x == c]
    if len(order) != len(rows):
        raise ValueError(f"{len(rows)} blind rows for {len(test)} test pairs: a configuration has no train pairs")
    out: list[dict] = [{}] * len(rows)
    for i, r in zip(order, rows):
        out[i] = r
    return out


# ============================================================================ one snapshot
@dataclass
class SnapshotRecord:
    """Everything measured on one snapshot, as arrays (``L`` layers, ``H`` heads; ``N_pairs`` chapter 5/6
    pairs, ``N_test`` test-split pairs). Chapter 5's attention fields are direction 1->2."""

    name: str
    step: int
    layers: list[int]                  # the L layers of the attention fields
    hits: np.ndarray                   # (N_pairs, L, H) chapter 5's per-pair argmax hits on all sources
    disp_hits: np.ndarray              # (N_pairs, L, H) the same on displaced sources
    counts: np.ndarray                 # (N_pairs,) scored sources
    disp_counts: np.ndarray            # (N_pairs,) scored displaced sources
    expected: np.ndarray               # (N_pairs,) hits expected of a random target
    disp_expected: np.ndarray          # (N_pairs,) the same on displaced sources
    same: np.ndarray                   # (N_pairs,) same-position hits
    rot_err: np.ndarray                # (N_test,) chapter 3's relative-rotation error (deg) of the cameras
    sampson: np.ndarray                # (N_test,) chapter 3's Sampson error (px); NaN where not valid
    valid: np.ndarray                  # (N_test,) bool, chapter 3's failure rule
    # chapter 6's head sets of this snapshot, {set name: [(layer, head)]}
    head_sets: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    probe_err: np.ndarray | None = None   # (L, N_test) test error (px) of chapter 4's MLP probe of each layer
    probe_val: np.ndarray | None = None   # (L,) its lowest validation loss (both filled by probe_snapshots)
    # chapter 6's whole-head knockout of KNOCKOUT_SETS, {"clean", set name...: (N_pairs,) Sampson errors,
    # NaN where invalid}, or None (not measured on this snapshot)
    knockout: dict[str, np.ndarray] | None = None

    def best_layer(self) -> int:
        """Chapter 4's choice: the layer whose probe has the lowest validation loss."""
        return int(np.argmin(self.probe_val))

    def to_dict(self) -> dict:
        def enc(v):
            if isinstance(v, np.ndarray):
                return {"__array__": np.where(np.isfinite(v), v, None).tolist() if v.dtype.kind == "f"
                        else v.tolist(), "dtype": str(v.dtype)}
            if isinstance(v, dict):
                return {k: enc(x) for k, x in v.items()}
            return v
        return {f.name: enc(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "SnapshotRecord":
        def dec(v):
            if isinstance(v, dict) and "__array__" in v:
                return np.array(v["__array__"], dtype=v["dtype"])      # None -> NaN for float arrays
            if isinstance(v, dict):
                return {k: dec(x) for k, x in v.items()}
            return v
        rec = cls(**{k: dec(v) for k, v in d.items()})
        rec.head_sets = {k: [tuple(h) for h in v] for k, v in rec.head_sets.items()}
        return rec


def save_records(records: Sequence[SnapshotRecord], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([r.to_dict() for r in records]))
    return path


def load_records(path: str | Path) -> list[SnapshotRecord]:
    return [SnapshotRecord.from_dict(d) for d in json.loads(Path(path).read_text())]


KNOCKOUT_SETS = ("matching (one layer)", "random early", "random late")


def matching_heads(acc, num_layers: int, n_heads: int | None = None, seed: int = 0) -> dict[str, list]:
    """Chapter 6's head sets of a snapshot from its chapter-5 accuracy (the last layer left out of the
    matching sets, as chapter 6 does for camera-token models)."""
    n_heads = n_heads or max(2, min(4, len(acc.heads) - 1))
    return ko.select_head_sets(acc, n_heads=n_heads, seed=seed, exclude_layers=(num_layers - 1,))


@torch.no_grad()
def measure_snapshot(model, snap: Snapshot, data: EmergenceData, *, knockout: bool = False, seed: int = 0,
                     batch_size: int = 8) -> tuple[SnapshotRecord, dict[str, torch.Tensor]]:
    """Chapters 3, 5 (and 6 with ``knockout``) on one snapshot, and its probe features.

    Returns the record (probe fields empty) and ``{split: (N, L, S, C)}`` camera-token features
    (chapter 4's :func:`helpers.experiments.probing.extract_layer_features`, read once per snapshot; the
    test split's cameras are scored, :func:`helpers.scoring.score_prediction`, on the same forward pass).
    """
    device = model_device(model)
    feats, cams = {}, []
    for k, v in data.views.items():
        parts = []
        for sl in batch_slices(len(v), batch_size):
            f, pred = P.extract_layer_features(model, v[sl].to(device), data.probe[k].hook, return_prediction=True)
            parts.append(f)
            if k == "test":
                cams.append(ev.score_prediction(pred, data.test[sl]))
        feats[k] = torch.cat(parts)
    cams = ev.PairScores.concat(cams)
    acc = attention_accuracy(model, data.pairs, batch_size=batch_size)
    pp = acc.per_pair
    rec = SnapshotRecord(snap.name, snap.step, list(acc.layers), pp["hits"][..., 0].numpy(),
                         pp["disp_hits"][..., 0].numpy(), pp["counts"][:, 0].numpy(), pp["disp_counts"][:, 0].numpy(),
                         pp["expected"][:, 0].numpy(), pp["disp_expected"][:, 0].numpy(), pp["same"][:, 0].numpy(),
                         cams.rot_err, cams.errors, cams.valid, matching_heads(acc, model.num_layers, seed=seed))
    if knockout:
        clean = ko.clean_run(model, data.pairs, batch_size)
        rec.knockout = {"clean": np.where(clean.valid, clean.errors, np.nan)}
        for k in KNOCKOUT_SETS:
            t = ko.knockout_effect(model, data.pairs, rec.head_sets[k], "whole_head", clean=clean, name=k,
                                   batch_size=batch_size)
            rec.knockout[k] = np.where(t.valid_intervened, t.intervened, np.nan)
    return rec, feats


def probe_snapshots(records: Sequence[SnapshotRecord], features: Sequence[dict[str, torch.Tensor]],
                    data: EmergenceData, *, epochs: int = 30, batch_size: int = 8, seed: int = 0,
                    device="cpu") -> None:
    """Chapter 4's MLP probe on every layer of every snapshot, trained as one stack of
    ``snapshots x layers`` probes (each its own, as :func:`helpers.experiments.probing.train_probes` guarantees),
    started at the best constant F; fills ``probe_err`` and ``probe_val`` of each record."""
    T = {k: P.make_targets(data.probe[k]) for k in ("train", "val", "test")}
    X = {k: torch.cat([P.probe_inputs(dataclasses.replace(data.probe[k], feats=f[k])) for f in features])
         for k in T}
    tr = P.train_probes(X["train"], T["train"], X["val"], T["val"], kind="mlp", epochs=epochs, batch_size=batch_size,
                        init_F=data.constant_F, seed=seed, device=device)
    err = P.evaluate_probes(tr, X["test"], T["test"])["error"].numpy()
    val = tr.history["val"].min(0).values.numpy()
    L = err.shape[0] // len(records)
    for k, r in enumerate(records):
        r.probe_err, r.probe_val = err[k * L:(k + 1) * L], val[k * L:(k + 1) * L]


def measure_all(snapshots: Sequence[Snapshot], data: EmergenceData, model_name: str = "organism", *,
                knockout_at: Sequence[str] = (), epochs: int = 30, seed: int = 0, device="cpu",
                loader: Callable[[str], Any] | None = None, progress: bool = False) -> list[SnapshotRecord]:
    """Every snapshot in step order (knockouts on the snapshots named in ``knockout_at``), then the probes."""
    loader = loader or (lambda path: load(model_name, path))
    records, features = [], []
    for snap in snapshots:
        model = loader(snap.path).to(device)
        rec, f = measure_snapshot(model, snap, data, knockout=snap.name in set(knockout_at), seed=seed)
        records.append(rec)
        features.append(f)
        if progress:
            print(f"measured {snap.name} (step {snap.step})")
    probe_snapshots(records, features, data, epochs=epochs, seed=seed, device=device)
    return records


# ============================================================================ series and the onset rule
@dataclass
class Series:
    """One quantity over snapshots: ``value (S,)`` on the full sample, ``replicates (S, B)`` on B bootstrap
    resamples (the same resample at every snapshot), the ``threshold`` it must pass (``higher`` is
    better, else lower), the ``units`` resampled (pairs or scenes) and what it means."""

    name: str
    steps: np.ndarray
    value: np.ndarray
    replicates: np.ndarray
    threshold: float
    higher: bool
    units: int
    label: str = ""
    baseline: str = ""

    def interval(self, level: float = LEVEL) -> np.ndarray:
        """``(S, 2)`` percentile interval per snapshot."""
        return np.array([stats.percentile_interval(r, level) for r in self.replicates])

    def beyond(self, x: np.ndarray) -> np.ndarray:
        return x > self.threshold if self.higher else x < self.threshold

    def clears(self, level: float = LEVEL) -> np.ndarray:
        """``(S,)`` bool: the whole interval is beyond the threshold."""
        iv = self.interval(level)
        return self.beyond(iv[:, 0]) if self.higher else self.beyond(iv[:, 1])


def _sustained_start(beyond: np.ndarray) -> np.ndarray:
    """``(S, ...)`` bool -> index of the first snapshot from which every later one is True; S if none."""
    S = beyond.shape[0]
    tail = np.flip(np.cumprod(np.flip(beyond, 0), 0), 0).astype(bool)   # True where all later are True
    return np.where(tail.any(0), S - tail.sum(0), S)


@dataclass
class Onset:
    """The onset of a :class:`Series`: ``index``/``step`` (None: no onset), the interval of replicate
    onsets as snapshot indices and steps (``inf``: after the last snapshot), the replicate indices."""

    name: str
    index: int | None
    step: int | None
    lo_step: float
    hi_step: float
    replicate_index: np.ndarray
    units: int
    first_clear: int | None  # the first snapshot from which every interval clears (the stricter reading)
    n_snapshots: int = 0

    def describe(self, steps: Sequence[int]) -> str:
        if self.index is None:
            return f"{self.name}: no onset within training"
        prev = f"after step {steps[self.index - 1]}, " if self.index > 0 else "already at the first snapshot, "
        fmt = lambda s: "after the last snapshot" if not np.isfinite(s) else f"{int(s)}"  # noqa: E731
        return (f"{self.name}: onset at step {self.step} ({prev}by step {self.step}); 95% of resamples "
                f"between {fmt(self.lo_step)} and {fmt(self.hi_step)} (n={self.units})")


def onset(s: Series, level: float = LEVEL) -> Onset:
    """The module's onset rule (see the module docstring) applied to ``s``."""
    S = len(s.steps)
    steps = np.append(np.asarray(s.steps, float), np.inf)
    idx = int(_sustained_start(s.beyond(s.value))) if s.clears(level)[-1] else S
    reps = _sustained_start(s.beyond(s.replicates))
    lo, hi = np.quantile(reps, [(1 - level) / 2, 1 - (1 - level) / 2], method="inverted_cdf")
    fc = int(_sustained_start(s.clears(level)))
    return Onset(s.name, None if idx == S else idx, None if idx == S else int(s.steps[idx]), float(steps[int(lo)]),
                 float(steps[int(hi)]), reps, s.units, None if fc == S else fc, S)


# The thresholds, fixed before any run (each the bar of the chapter the quantity comes from):
THRESHOLDS = {
    # ch4: the probe must remove at least 10% of the best constant F's median error
    "F": 0.10,
    # ch5: the best head's hit rate on displaced matches >= 2x chance (ch5.exist), and above the untrained
    "matching": ATTENTION["exist"].rule.factor,
    # ch3: the median rotation error at most half the best blind pose's (non-stereo pairs)
    "cameras": 0.5,
    # ch6: matching heads knocked out raise the median error 5% of the clean median more than random heads
    "knockout": 0.05,
}


def series(records: Sequence[SnapshotRecord], data: EmergenceData, *, eventual: Sequence[tuple[int, int]] | None = None,
           n_boot: int = N_BOOT, seed: int = 0) -> dict[str, Series]:
    """The quantities of the chapter over snapshots, each with bootstrap replicates over scenes:

    ``"F"``: fraction of the best constant F's median error the snapshot's probe removes (its layer
    chosen on validation), on the test split; ``"matching"``: the snapshot's best head on displaced
    matches, as a multiple of chance (the head re-chosen on every resample); ``"eventual"``: the
    mean over ``eventual`` heads (default: the last snapshot's one-layer matching set) of the same;
    ``"cameras"``: 1 - median rotation error / the blind pose's, non-stereo test pairs; ``"knockout"``
    (snapshots with knockouts only): (median error, matching heads out - mean of the random sets
    out) / clean median. Test-split series share their resamples (seed ``seed``), the attention-pair
    series theirs (``seed + 1``, independent of the former).
    """
    steps = np.array([r.step for r in records])
    tg, pg = data.test_groups, data.pair_groups
    nt, npairs = len(data.test), len(data.pairs)
    out = {}

    const = data.constant_err
    def f_gain(err):
        return lambda i: 1 - np.median(err[i], 1) / np.median(const[i], 1)
    errs = [r.probe_err[r.best_layer()] for r in records]
    out["F"] = Series("F", steps, np.array([f_gain(e)(np.arange(nt)[None])[0] for e in errs]),
                      np.stack([stats.bootstrap(f_gain(e), nt, n_boot, seed, tg) for e in errs]), THRESHOLDS["F"], True,
                      len(set(tg)), "F probe: share of the constant F's error removed", "best constant F")

    def best_ratio(r, heads=None):
        def stat(i):
            h = r.disp_hits[i].sum(1)                                        # (B, L, H)
            e = r.disp_expected[i].sum(1)[:, None, None]
            ratio = h / np.maximum(e, 1e-12)
            if heads is None:
                return ratio.reshape(len(i), -1).max(1)
            return np.mean([ratio[:, r.layers.index(l), hh] for l, hh in heads], 0)
        return stat

    untrained = [k for k, r in enumerate(records) if r.step == 0]
    eventual = list(eventual) if eventual is not None else records[-1].head_sets["matching (one layer)"]
    for key, heads, label in (("matching", None, "best head, displaced matches (x chance)"),
                              ("eventual", eventual, "the last snapshot's matching heads (x chance)")):
        fns = [best_ratio(r, heads) for r in records]
        value = np.array([f(np.arange(npairs)[None])[0] for f in fns])
        thr = max(THRESHOLDS["matching"], *(value[k] for k in untrained))
        out[key] = Series(key, steps, value, np.stack([stats.bootstrap(f, npairs, n_boot, seed + 1, pg) for f in fns]),
                          thr, True, len(set(pg)), label, f"{THRESHOLDS['matching']:g}x chance and the untrained snapshot")

    moving = np.array([ev.pair_config(s) != "stereo" for s in data.test])
    blind = data.blind_rot
    def cam_gain(rot):
        return lambda i: 1 - _med(rot, i, moving) / _med(blind, i, moving)
    fns = [cam_gain(r.rot_err) for r in records]
    out["cameras"] = Series("cameras", steps, np.array([f(np.arange(nt)[None])[0] for f in fns]),
                            np.stack([stats.bootstrap(f, nt, n_boot, seed, tg) for f in fns]), THRESHOLDS["cameras"],
                            True, len(set(tg)), "cameras: share of the blind pose's rotation error removed",
                            "best fixed pose per configuration")

    kos = [r for r in records if r.knockout is not None]
    if len(kos) >= 2:
        def ko_gain(k):
            rnd = np.nanmean(np.stack([k["random early"], k["random late"]]), 0)
            return lambda i: (np.nanmedian(k["matching (one layer)"][i], 1) - np.nanmedian(rnd[i], 1)) / \
                np.nanmedian(k["clean"][i], 1)
        fns = [ko_gain(r.knockout) for r in kos]
        out["knockout"] = Series("knockout", np.array([r.step for r in kos]),
                                 np.array([f(np.arange(npairs)[None])[0] for f in fns]),
                                 np.stack([stats.bootstrap(f, npairs, n_boot, seed + 1, pg) for f in fns]),
                                 THRESHOLDS["knockout"], True, len(set(pg)),
                                 "knockout: matching minus random heads (x clean error)", "random early / late heads")
    return out


def _med(v: np.ndarray, i: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Median of ``v`` over the resampled units ``i (B, n)`` where ``keep``: ``(B,)``."""
    return np.nanmedian(np.where(keep[i], v[i], np.nan), 1)


# ============================================================================ the order of events
ORDER = {
    "match_before_F": Claim("ch9.match_before_F", "matching heads appear before F is decodable from the camera token",
                            "not in the study (the real models' training runs are not public)",
                            "onset snapshot of F minus onset of matching (snapshot index)",
                            "0 (the same snapshot)", Replicated(0.0)),
    "F_before_cameras": Claim("ch9.F_before_cameras", "F is decodable before the cameras are good",
                              "not in the study", "onset snapshot of cameras minus onset of F (snapshot index)",
                              "0 (the same snapshot)", Replicated(0.0)),
}


def order_claims(onsets: dict[str, Onset]) -> list[Evidence]:
    """The two claims on the order of events, from the onsets' bootstrap replicates: F and cameras are
    measured on the same test pairs and resampled together (replicate b of both is the same resample);
    matching is measured on other pairs and resampled independently (:func:`series` seeds it apart),
    so its replicate b pairs with F's at random. A replicate that never turns on counts as "after the
    last snapshot"; a claim whose point onsets are not both there is inconclusive."""
    def test(claim, early, late):
        a, b = onsets[early], onsets[late]
        if len(a.replicate_index) != len(b.replicate_index):
            raise ValueError(f"{early} and {late} onsets have different numbers of replicates")
        ia, ib = (o.index if o.index is not None else o.n_snapshots for o in (a, b))
        diff = b.replicate_index.astype(float) - a.replicate_index.astype(float)
        return claim.test(float(ib - ia), diff, min(a.units, b.units), label=f"{late} minus {early} onset")

    out = decide([test(ORDER["match_before_F"], "matching", "F"), test(ORDER["F_before_cameras"], "F", "cameras")])
    pairs = (("matching", "F"), ("F", "cameras"))
    for k, names in enumerate(pairs):
        missing = [n for n in names if onsets[n].index is None]
        if missing:  # an order needs both events: "after the last snapshot" is not an onset
            out[k] = dataclasses.replace(out[k], verdict=INCONCLUSIVE,
                                         note=f"{' and '.join(missing)}: no onset within training at this scale")
    return out
