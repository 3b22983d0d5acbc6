"""The study's experiments, one module per question (results as data; plots in :mod:`helpers.viz`).

    cameras           a model's cameras and heads against ground truth in one table   (chapter 3)
    probing/          feature caches, stacked F probes with controls, the probe study  (chapter 4)
    attention         the hit rule, chance, attention / feature accuracy                (chapter 5)
    attention_results HeadAccuracy, FeatureAccuracy: the per-head tallies as data       (chapter 5)
    knockout          localities, head sets, knockout effects                           (chapter 6)
    patching          corrupted runs and activation patching of heads                   (chapter 6)
    priors            occlusion and the baselines under perturbation                    (chapter 7)
    emergence         every training snapshot measured, onsets, the order of events     (chapter 9)
    ladder            zero / mean / resample ablation, patching, layer patching         (chapter 10)
    ladder_paths      path patching, the global-to-frame conversion sweep               (chapter 10)
    head_matching     pre- vs post-softmax hits, reciprocity, a head cost volume         (chapter 11)
    trifocal          probes for the trifocal tensor                                    (chapter 12)
"""
