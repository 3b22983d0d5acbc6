"""helpers: the thin package behind the book, in layers; a module imports only from the layers
below it (checked by import-linter: ``[tool.importlinter]`` in pyproject.toml, tests/test_layers.py).

    exercises        the checker behind the chapters' exercises                          (top)
    viz/             every matplotlib / widget function: attention, head_matching, knockout, ladder,
                     emergence, scoring (cameras, epipolar lines, training logs), explorers + widgets
                     (click-to-explore HTML that works without a kernel)
    experiments/     the study's experiments, results as data:
                       cameras (ch3), probing/ (cache, probes, controls, study; ch4), attention +
                       attention_results (ch5), knockout + patching (ch6), priors (ch7), emergence
                       (ch9), ladder + ladder_paths (ch10), head_matching (ch11), trifocal (ch12)
    verdicts         the study's claims, chapter by chapter (rules written once)
    claims           a claim = statistic + comparison + rule fixed in advance; results files
    scoring/         the one scorer: a model on pairs (with or without edits) -> per-pair table;
                     the failure rule; fixed-pose, identity, PnP, SIFT / MAGSAC / LoFTR baselines
    models/          hooks (THE interface), checkpoints (the one reader), organism, vggt, dust3r, da3,
                     planted; shared parts: rope, dpt, pose_encoding, pointmap_cameras, dust3r_heads
    data/            pairs (the pair format, directions, correspondences, the one visibility test),
                     semantic (keypoint pairs), synthetic/ (render, assets, scenes, splits, study,
                     semantic, stream: the organism's training stream), real/ (views: COLMAP, DTU and
                     angle bins; middlebury, motorcycle, folders: any converted pair folder; spair)
    geometry/        cameras, E and F, errors, 8-/7-point, RANSAC, E -> (R, t), triangulation,
                     homographies, rectification, bundle adjustment, trifocal; matching (OpenCV SIFT)
    stats, tables    bootstrap over pairs or scenes, binomial intervals, Holm; foldable HTML tables
"""
