"""Probing per-layer representations for the fundamental matrix (the study's sec. 4.1 and app. B).

A *probe* is a small network trained, with the model frozen, to read a quantity out of one
layer's representation. If a two-layer MLP on the camera token of layer ``i`` predicts an ``F``
with low Sampson error on unseen pairs, the information that determines the epipolar geometry is
present (and, for a linear probe, linearly readable) at that layer. This package has the three
parts of the experiment:

1. **Feature caching** (:func:`cache_features`, :func:`load_features`): run a split through the
   model once and keep, per sample, one vector per layer and view plus the targets the loss needs.
2. **Probes** (:func:`train_probes`, :func:`evaluate_probes`): MLP (hidden 512) or linear probes,
   *all layers trained in one batched pass* (weights stacked on a leading "probe" axis, applied as
   batched matrix products; Adam is element-wise, so this is training each layer alone, to float
   rounding; ``benchmarks/bench_probing.py`` measures the speed-up).
3. **Controls** (:func:`shuffled_inputs`, :func:`fit_constant_F`, :func:`reinitialize`, and the
   pose-constrained head ``head="pose"``).

What is probed (the study's choice, per architecture)
-----------------------------------------------------
* camera-token models (organism, VGGT, DA3): ``layers.{i}.hook_camera_token`` of the *second*
  view (``inputs="target"``); world = view 0's camera, so the second view's token is where the
  relative pose lives. Other views' tokens are cached too (triplets).
* DUSt3R: ``layers.{i}.hook_features`` averaged over patches, both views concatenated
  (``inputs="pair"``).

Modules: :mod:`~helpers.experiments.probing.cache` (sample geometry, feature extraction, the on-disk cache,
:class:`FeatureSet`), :mod:`~helpers.experiments.probing.probes` (targets, the loss, stacked probes, their
training and evaluation), :mod:`~helpers.experiments.probing.controls` (shuffled labels, the best
constant F, random weights) and :mod:`~helpers.experiments.probing.study` (the whole chapter-4
experiment, per-seed runs and summaries). Everything public is re-exported here, so chapters write
``from helpers.experiments import probing as P; P.run_probes(...)``.
"""

from helpers.experiments.probing.cache import (
    FORMAT, FeatureSet, cache_features, correspondences_from_depth, extract_layer_features, hook_kind,
    load_features, parse_shard, resize_sample_geometry, sample_pairs, sample_views, shard_chunks,
    weights_fingerprint,
)
from helpers.experiments.probing.probes import (
    STUDY, BestPerProbe, StackedProbe, Targets, TensorBatch, TrainedProbes, decode_F, evaluate_probes,
    make_targets, probe_inputs, rotation_6d, sampson_px, setup_probes, train_probes,
)
from helpers.experiments.probing.controls import constant_probe, fit_constant_F, reinitialize, shuffled_inputs
from helpers.experiments.probing.study import (
    claim_inputs, paired_bootstrap, run_probe_seeds, run_probes, summarize, transition_layer,
)

__all__ = [
    "FORMAT", "STUDY", "FeatureSet", "Targets", "TensorBatch", "StackedProbe", "TrainedProbes", "BestPerProbe",
    "hook_kind", "sample_views", "sample_pairs", "correspondences_from_depth", "resize_sample_geometry",
    "extract_layer_features", "cache_features", "load_features", "parse_shard", "shard_chunks",
    "probe_inputs", "make_targets", "sampson_px", "decode_F", "rotation_6d",
    "setup_probes", "train_probes", "evaluate_probes", "shuffled_inputs", "fit_constant_F", "reinitialize",
    "transition_layer", "summarize", "run_probes", "constant_probe", "paired_bootstrap", "weights_fingerprint",
    "run_probe_seeds", "claim_inputs",
]
