"""helpers: the thin package behind the book (each chapter imports what it needs).

    geometry       cameras, E and F, errors, 8-/7-point, RANSAC, E -> (R, t), triangulation,
                   homographies, rectification, bundle adjustment (a package)         (chapter 1)
    matching       SIFT matches and OpenCV's F estimators: the classical baselines   (chapters 1, 3, 7)
    exercises      the checker behind the chapters' exercises
    render, assets, scenes   the ray-cast synthetic scenes and their cameras          (chapter 2)
    datasets       the pair format, synthetic splits, real-data loaders              (chapter 2)
    models         one hookable interface: organism, VGGT, DUSt3R, DA3; planted (a test model
                   with known matching heads)                                    (chapters 3, 8)
    evaluation     scoring predicted cameras and heads against ground truth          (chapter 3)
    probing        feature caches and batched F probes with controls                 (chapter 4)
    correspondence attention and features as correspondences                         (chapter 5)
    knockout       knockout localities, head sets, activation patching               (chapter 6)
    priors         occlusion and the baselines under perturbation                    (chapter 7)
    stats          bootstrap over pairs or scenes, paired differences, binomial intervals, Holm
    claims, verdicts  claims with rules fixed in advance; the study's claims per chapter (chapters 4-7)
    tables, explorers HTML tables that fold; click-to-explore widgets without a kernel
    emergence      the snapshots of training measured, onsets, the order of events      (chapter 9)
    ladder         ablations, patching, path patching, global-to-frame conversion  (chapter 10)
    head_matching  pre- vs post-softmax hits, reciprocity, a head cost volume as a matcher (chapter 11)
    trifocal       probes for the trifocal tensor (geometry.trifocal)              (chapter 12)
"""
