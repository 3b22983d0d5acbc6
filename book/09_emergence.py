# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: tags,-all
#     formats: ipynb,py:percent
#     notebook_metadata_filter: kernelspec,jupytext
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.7
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 9. Geometry emerging over training
#
# Chapters 4 to 6 asked *where* in a trained model two-view geometry lives: from which layer the
# fundamental matrix $F$ can be read off the camera token, which attention heads match patches
# across the views, and what breaks when those heads are knocked out. This chapter asks **when**.
# The real models' training runs are not public, so nobody can watch VGGT or DUSt3R acquire their
# geometry; the organism's run is shipped with the book, with snapshots of its weights from the
# untrained initialisation to the last step. Chapter 3 took a first look at them (the rotation
# error and the best head per snapshot); here every snapshot gets the same measurements as the
# earlier chapters, with the same code:
#
# 1. chapter 4's **probe** for $F$ on the camera token of every layer;
# 2. chapter 5's **matching heads**: the best head's argmax hit rate on displaced matches, and the
#    hit rate of the heads the *final* model uses for matching, followed back through training;
# 3. chapter 3's **cameras**: the rotation error and the Sampson error of the $F$ implied by the
#    predicted cameras, beside the best image-blind pose;
# 4. chapter 6's **knockout** of each snapshot's own matching heads against random heads.
#
# Then we put the events in order. "When does a quantity appear" needs a rule, and a rule chosen
# after looking at the curves can say anything, so it is written down in `helpers.experiments.emergence` before
# any run and applied to every quantity alike:
#
# > The **onset** of a quantity is the first snapshot from which its statistic stays beyond its
# > threshold at every later snapshot, provided that at the last snapshot the whole 95 % bootstrap
# > interval lies beyond the threshold (otherwise the quantity has no onset). Its uncertainty is the
# > same rule applied to bootstrap resamples of the test scenes.
#
# The thresholds are the bars of the chapters the quantities come from (printed below). With them we
# can ask two questions about the order of events as claims that can fail: do matching heads
# appear **before** $F$ becomes decodable, and does decodable $F$ come **before** good cameras?

# %% tags=["parameters"]
MODEL = "organism"      # "organism" | "vggt" | "dust3r" | "da3"
CHECKPOINTS = None      # None: every shipped organism snapshot; or a list of local snapshot files ("...step-N...")
SCALE = "ci"            # "ci": small splits, shorter probe training (about a minute); "full": the study's splits
DEVICE = "cpu"
SEED = 0
DATA = None             # a folder written by data_scripts/make_synthetic.py; None renders the pairs here

# %%
import numpy as np
import torch
import matplotlib.pyplot as plt
from IPython.display import display

from helpers.experiments import emergence as E
from helpers.viz.emergence import plot_clears, plot_onsets, plot_probe_heatmap, plot_series
from helpers import scoring as ev
from helpers.viz.scoring import read_log
from helpers.claims import format_table
from helpers.data.synthetic.study import study_pairs
from helpers.data import synthetic_split
from helpers.models import load, model_resolution
from helpers.models.organism import WEIGHTS_DIR
from helpers.tables import Table

torch.manual_seed(SEED)
np.random.seed(SEED)
torch.set_num_threads(1 if DEVICE == "cpu" else torch.get_num_threads())

try:
    snapshots = E.snapshot_list(MODEL, CHECKPOINTS)
except E.NoSnapshots as why:
    snapshots = []
    print(f"Nothing to watch: {why}. This chapter needs the snapshots of one training run; "
          "the rest of it is skipped.")
RUN = len(snapshots) >= 2
if RUN:
    print(f"{len(snapshots)} snapshots of {MODEL}:", ", ".join(f"{s.name} ({s.step})" for s in snapshots))

# %% [markdown]
# ## The training run
#
# The organism was trained in three phases (`helpers/weights/README.md` has the commands): steps
# 1-2,100 on 10,000 pairs with a curriculum that widens the camera angles from 30 degrees to all
# angles, steps 2,101-8,000 on the same pairs with a fresh optimiser, and steps 8,001-14,000 on
# three times the data with a second, lower learning-rate cycle. The snapshots are log-spaced in
# steps, so the early changes are seen in as much detail as the late ones. Every loss is trained from
# step 1, among them a *track* loss that asks each patch's descriptor to be most similar to the
# patch of the other view showing the same surface point: matching is taught directly, the cameras
# only through the camera head.

# %%
log_path_ok = (WEIGHTS_DIR / "organism_log.jsonl").exists()
if RUN and MODEL == "organism" and log_path_ok:
    log = read_log(WEIGHTS_DIR / "organism_log.jsonl")
    train_rows = [r for r in log if "loss" in r]
    val_rows = [r for r in log if "val_rot_med" in r]

    def at(step, rows, key):
        return min(rows, key=lambda r: abs(r["step"] - step)).get(key, float("nan"))

    print(f"{'snapshot':>10} {'step':>6} {'phase':>5} {'lr':>8} {'track loss':>10} {'val. rotation (deg)':>19}")
    for s in snapshots:
        rot = at(s.step, val_rows, "val_rot_med") if s.step >= val_rows[0]["step"] else float("nan")
        print(f"{s.name:>10} {s.step:>6} {at(max(s.step, 20), train_rows, 'phase'):>5} "
              f"{at(max(s.step, 20), train_rows, 'lr'):>8.1e} {at(max(s.step, 20), train_rows, 'track'):>10.2f} "
              f"{rot:>19.1f}")
    print("(the nearest logged step; validation every 250 steps)")

# %% [markdown]
# ## The pairs, and what does not change between snapshots
#
# The probes use chapter 4's splits (train, validation, test; at `SCALE="ci"` every other
# validation pair, to keep the chapter short), and the test split is also where the cameras are
# scored, as in chapter 3. Attention and knockouts use the pairs of chapters 5 and 6 (the study's
# small test split at 50 mm). Several things are the same for every snapshot and are computed once:
# the ground truth, the best constant $F$ (the probe's floor) and the best image-blind pose per
# camera configuration (the cameras' floor).

# %%
if RUN:
    first = load(MODEL, snapshots[0].path).to(DEVICE)
    RES = model_resolution(first)
    splits = {s: synthetic_split(s, SCALE, root=DATA, resolution=RES, seed=SEED) for s in ("train", "val", "test")}
    if SCALE == "ci":
        splits["val"] = splits["val"][::2]
    pairs = study_pairs(SCALE, resolution=RES, root=DATA, seed=SEED)
    data = E.EmergenceData.build(first, splits["train"], splits["val"], splits["test"], pairs, seed=SEED,
                                 device=DEVICE)
    EPOCHS = 20 if SCALE == "ci" else 30
    ko_idx = sorted(set(np.linspace(0, len(snapshots) - 1, 3).round().astype(int))) if SCALE == "ci" \
        else range(len(snapshots))
    KNOCKOUT_AT = [snapshots[i].name for i in ko_idx]
    print(f"probe splits {', '.join(f'{k} {len(v)}' for k, v in splits.items())} pairs; "
          f"{len(pairs)} attention / knockout pairs from {len(set(data.pair_groups))} scenes; "
          f"test split from {len(set(data.test_groups))} scenes")
    print(f"best constant F: median {np.median(data.constant_err):.2f} px on the test split; "
          f"probes trained {EPOCHS} epochs; knockouts on {', '.join(KNOCKOUT_AT)}")

# %% [markdown]
# ## Measuring every snapshot
#
# `E.measure_all` loads each snapshot and runs chapter 3's camera scoring
# (`helpers.scoring`), chapter 5's `attention_accuracy` and, on the snapshots chosen for it,
# chapter 6's whole-head knockout of the snapshot's own one-layer matching set and of two random
# sets (early and late layers); it reads the camera token of every layer once per snapshot. Then
# all the probes are trained together: one MLP probe per layer *and* snapshot, stacked as chapter
# 4 stacks its layers (each probe is trained exactly as if alone). Each snapshot's result is a
# `SnapshotRecord` of plain arrays (`E.save_records` writes them as JSON).

# %%
if RUN:
    records = E.measure_all(snapshots, data, MODEL, knockout_at=KNOCKOUT_AT, epochs=EPOCHS, seed=SEED, device=DEVICE)
    S = E.series(records, data, seed=SEED)
    steps = [r.step for r in records]
    moving = np.array([ev.pair_config(s) != "stereo" for s in data.test])

# %% tags=["nbval-check-output"]
if RUN:
    rows = []
    for k, r in enumerate(records):
        ok = r.valid & moving
        rows.append([r.name, r.step, r.best_layer(), f"{np.median(r.probe_err[r.best_layer()]):.2f}",
                     f"{S['matching'].value[k]:.1f}", f"{S['eventual'].value[k]:.1f}",
                     f"{np.median(r.rot_err[moving]):.1f}", f"{np.median(r.sampson[ok]):.2f}" if ok.any() else "-"])
    print(f"constant F {np.median(data.constant_err):.2f} px; blind pose: rotation "
          f"{np.median(data.blind_rot[moving]):.1f} deg, Sampson {np.nanmedian(data.blind_sampson[moving]):.2f} px "
          "(rotation and Sampson: medians over the test pairs that are not stereo)")
    display(Table(rows, ["snapshot", "step", "probe layer", "F probe (px)", "best head (x chance)",
                         "final's heads (x chance)", "rotation (deg)", "Sampson (px)"], max_rows=12))

# %% [markdown]
# ## Where and when $F$ becomes readable
#
# Each row of the map is one snapshot (in step order; the snapshots are log-spaced in steps), each
# column one layer; the colour is the probe's median error on the test pairs. A probe that learned
# nothing from its input scores the best constant $F$, which is white; blue is better than that, red
# worse. Only a clear blue says the camera token carries the epipolar geometry.

# %%
if RUN:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_probe_heatmap(ax, records, float(np.median(data.constant_err)))
    plt.tight_layout()
    plt.show()
    best = [int(np.argmin(np.median(r.probe_err, 1))) for r in records]
    print("layer with the lowest median test error per snapshot:",
          ", ".join(f"{r.name} {b}" for r, b in zip(records, best)))

# %% [markdown]
# ## Matching heads over training
#
# Left: the best head of each snapshot on displaced matches (patches whose match is at least two
# patches away, where the same-position guess cannot score), as a multiple of chance, and the mean
# of the heads that the **final** snapshot selects as its one-layer matching set (chapter 6's
# choice), followed back to the untrained weights. Right: each of those heads on its own. Bands are
# 95 % bootstrap intervals over the scenes; dotted lines are the thresholds of the onset rule.

# %%
if RUN:
    eventual = records[-1].head_sets["matching (one layer)"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    plot_series(axes[0], S["matching"], color="C0", label="each snapshot's best head")
    plot_series(axes[0], S["eventual"], color="C1", label=f"the final model's heads {eventual}")
    axes[0].axhline(1, color="gray", lw=0.8)
    axes[0].set(ylabel="displaced hit rate / chance", title="matching heads")
    axes[0].legend(fontsize=9)
    for l, h in eventual:
        ratio = [r.disp_hits[:, r.layers.index(l), h].sum() / r.disp_expected.sum() for r in records]
        axes[1].plot(np.maximum(steps, 1), ratio, "o-", ms=4, label=f"layer {l}, head {h}")
    axes[1].set(xscale="log", xlabel="training step (init at 1)", ylabel="displaced hit rate / chance",
                title="the final model's matching heads, one by one")
    axes[1].legend(fontsize=9)
    plt.tight_layout()
    plt.show()
    print("the final model's matching set:", eventual, "; each snapshot's own:",
          ", ".join(f"{r.name} {r.head_sets['matching (one layer)']}" for r in records))

# %% [markdown]
# ## The cameras over training
#
# The median rotation error of the relative pose and the median Sampson error of the $F$ implied by
# the predicted cameras, on the test pairs that are not stereo pairs (for those the blind answer,
# no rotation, is exact), beside the best image-blind pose per camera configuration (dashed) and
# half of it (dotted: the bar of the cameras' onset below, on the rotation error).

# %%
if RUN:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    rot = [np.median(r.rot_err[moving]) for r in records]
    samp = [np.nanmedian(np.where(r.valid & moving, r.sampson, np.nan)) for r in records]
    for ax, v, blind, unit, name in ((axes[0], rot, np.median(data.blind_rot[moving]), "deg", "rotation error"),
                                     (axes[1], samp, np.nanmedian(data.blind_sampson[moving]), "px", "Sampson error")):
        ax.plot(np.maximum(steps, 1), v, "o-", label="organism")
        ax.axhline(blind, color="k", ls="--", lw=1, label="best blind pose")
        ax.axhline(blind * (1 - E.THRESHOLDS["cameras"]), color="k", ls=":", lw=1, label="the cameras' onset bar")
        ax.set(xscale="log", yscale="log", xlabel="training step (init at 1)", ylabel=f"median {name} ({unit})",
               title=f"{name}, non-stereo test pairs")
    axes[0].legend(fontsize=9)
    plt.tight_layout()
    plt.show()

# %% [markdown]
# ## Knocking out each snapshot's own matching heads
#
# A head that matches patches matters only if the cameras use it. On the chosen snapshots we knock
# out (chapter 6, whole heads) that snapshot's own one-layer matching set and, as the control, as
# many random heads of the early and of the late layers, and compare the median Sampson error of the
# cameras on chapter 6's pairs.

# %% tags=["nbval-check-output"]
if RUN:
    rows = []
    for r in records:
        if r.knockout is None:
            continue
        k = r.knockout
        rows.append([r.name, r.step, str(r.head_sets["matching (one layer)"]), f"{np.nanmedian(k['clean']):.2f}",
                     *(f"{np.nanmedian(k[n]):.2f}" for n in E.KNOCKOUT_SETS)])
    print(Table(rows, ["snapshot", "step", "matching set", "clean", "matching out", "random early out",
                       "random late out"]))
    if "knockout" in S:
        print("(median Sampson error, px; matching minus random, as a share of the clean error: "
              + ", ".join(f"{st} {v:+.2f}" for st, v in zip(S["knockout"].steps, S["knockout"].value)) + ")")

# %% [markdown]
# ## The order of events
#
# Four quantities are put on one scale each, "how far past its floor", and given the threshold of
# its chapter:
#
# * **F**: the share of the best constant $F$'s median error that the probe removes (the probe at
#   the layer chosen on the validation split, as chapter 4 chooses it), threshold 10 %;
# * **matching**: the best head's displaced hit rate over chance, threshold chapter 5's bar of 2x
#   chance, or the untrained snapshot's value where that is higher;
#   **eventual** is the same for the final model's matching heads;
# * **cameras**: the share of the blind pose's median rotation error the model removes, threshold
#   one half (chapter 3's bar: at most half the blind pose's error);
# * **knockout**: how much more the matching heads' knockout raises the median error than random
#   heads' knockout, as a share of the clean error; threshold chapter 6's 5 %.
#
# Each statistic is recomputed on bootstrap resamples of the scenes (for matching, the best head
# is chosen again on each resample) and the onset rule of the introduction is applied to each.
# Left: at which snapshots each quantity is beyond its threshold (on the full sample, or with its
# whole interval). Right: the onsets (dots) and the spread of the resamples' onsets (bars).

# %%
if RUN:
    onsets = {k: E.onset(s) for k, s in S.items()}
    names = [k for k in ("matching", "eventual", "F", "cameras", "knockout") if k in S]
    fig, axes = plt.subplots(1, 2, figsize=(13, 3.8), gridspec_kw={"width_ratios": [1.2, 1]})
    plot_clears(axes[0], [S[k] for k in names], steps)
    plot_onsets(axes[1], [onsets[k] for k in names], steps)
    plt.tight_layout()
    plt.show()

# %% tags=["nbval-check-output"]
if RUN:
    fmt = lambda v: "after the last" if not np.isfinite(v) else f"{int(v)}"  # noqa: E731
    rows = []
    for k in names:
        s, o = S[k], onsets[k]
        rows.append([k, s.label, f"{s.threshold:.3g}", "none" if o.step is None else o.step,
                     f"{fmt(o.lo_step)} - {fmt(o.hi_step)}",
                     "none" if o.first_clear is None else s.steps[o.first_clear], o.units])
    display(Table(rows, ["quantity", "statistic", "threshold", "onset step", "95% of resamples",
                         "every interval clears from", "scenes"]))

# %% [markdown]
# The two claims about the order, decided by the rule of `helpers.claims` (the statistic is the
# difference of the two onsets in snapshots; reproduced when the 95 % interval of the resampled
# differences lies above zero and Holm's correction over the two claims allows it; a claim whose
# later event has no onset at all is inconclusive: an order needs both events):

# %% tags=["nbval-check-output"]
if RUN:
    order = E.order_claims(onsets)
    display(format_table([{"chapter": "09", **e.as_dict()} for e in order]))

# %% [markdown]
# ## What the snapshots say
#
# The sentences below are generated from the measurements above.

# %% tags=["nbval-check-output"]
if RUN:
    for k in names:
        print("-", onsets[k].describe(steps))
    for e in order:
        print(f"- {e.text}: {e.verdict} ({e.number}{'; ' + e.note if e.note else ''})")
    m, f, c = onsets["matching"], onsets["F"], onsets["cameras"]
    if m.step is not None and c.step is not None:
        print(f"- Matching heads clear their bar at step {m.step}, the cameras at step {c.step} "
              f"({'later' if c.step > m.step else 'not later'}).")
    if MODEL == "organism" and log_path_ok:
        for k in names:
            if onsets[k].step is not None:
                print(f"- {k}: onset in training phase {at(max(onsets[k].step, 20), train_rows, 'phase')}")
    if f.step is None:
        iv = S["F"].interval()[-1]
        print(f"- F never clearly clears its bar at this scale: at the last snapshot the probe removes "
              f"{S['F'].value[-1]:.0%} of the constant F's error (95% interval {iv[0]:.0%} to {iv[1]:.0%}, "
              f"{S['F'].units} scenes); the probe's onset, and with it the order, is left open.")
    if "knockout" in S:
        kv = S["knockout"]
        print(f"- Knocking out a snapshot's own matching heads hurt its cameras more than random heads "
              f"({kv.threshold:.0%} of the clean error) at {int(kv.beyond(kv.value).sum())} of {len(kv.value)} "
              "knocked-out snapshots.")

# %% [markdown]
# How to read this:
#
# * The onsets are **snapshot resolution**: an onset at a snapshot means somewhere after the
#   previous snapshot and by that one (the sentences above say which two). No rule can place it
#   more finely than the snapshots do; the resampling interval says how sure the placement on that
#   grid is, not where between two snapshots the change happened.
# * Matching is taught from step 1 by the track loss; the cameras only by the camera loss through
#   the camera token. If the heads come first, that alone may explain it for this run; it is also the
#   order one would expect of a model that matches first and solves for the pose afterwards, and
#   this run cannot tell the two explanations apart (a run without the track loss could).
# * The probe of $F$ is the noisiest of the four: at `SCALE="ci"` it is trained on a few dozen
#   pairs and scored on a few scenes. `SCALE="full"` uses the study's splits and is the run that
#   can place its onset.
# * Chapter 3's last figure follows the same test split's rotation error over the same snapshots;
#   the rotation column of the first table is the same measurement, pooled over the moving
#   configurations.
# * The knockout control is measured on a handful of snapshots and scenes at `SCALE="ci"`; chapter
#   6 discusses why the organism's cameras may not depend on the heads that match best.
#
# To run the same measurements on another training run, give `CHECKPOINTS` as a list of its
# snapshot files (named `...step-N...`); a real model without snapshots stops at the first cell.
