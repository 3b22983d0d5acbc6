"""Scoring against ground truth: one per-pair table for a model's run and for every baseline.

    core        PairScores, score_cameras / score_prediction (the failure rule), score_run(s) (a model
                on pairs, with or without edits), camera_rows, the failure threshold, summarize
    baselines   fixed pose, identity, PnP, F from matches: SIFT + RANSAC / MAGSAC, any matcher (LoFTR)

``from helpers import scoring`` gives both (the names below); F maps view-1 points to view-2 lines.
"""

from helpers.scoring.core import (CONFIGS, FAILURE_PX, STUDY_WIDTH_PX, PairScores, camera_rows,  # noqa: F401
                                  failure_summary, failure_threshold_px, format_table, fundamental_or_nan,
                                  median_interval, pair_config, pose_errors, predict_cameras,
                                  prediction_cameras, relative_pose, rotation_error_deg, sampson_rms,
                                  score_cameras, score_prediction, score_run, score_runs, summarize,
                                  translation_direction_error_deg)
from helpers.scoring.baselines import (FixedPoseBaseline, fixed_pose_per_config_rows, fixed_pose_rows,  # noqa: F401
                                       identity_rows, match_scores, matcher_rows, pnp_rows, sift_rows)
