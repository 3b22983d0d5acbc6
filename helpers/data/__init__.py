"""Datasets in one pair format (see CONTRIBUTING.md, "Pair format"): synthetic scenes and real loaders.

    PairSample, patch_correspondences, dense_correspondences   the format and its ground truth
    views_from_samples                                          pairs -> model input (B, 2, 3, H, W)
    DIRECTIONS, direction_views, pixel_to_patch, depth_visible,  the conventions every pair consumer shares
    subsample_matches, batch_slices
    synthetic_split, synthetic_triplets                         the study's synthetic splits
    real.views: load_colmap, load_middlebury, load_dtu, sample_pairs_by_angle, ANGLE_BINS
    real.folders: data_kind, load_pairs, angle_bin_label (any pair folder for the chapters' DATA);
                  motorcycle_pairs, temple_ring_pairs, write_pairs (data_scripts/convert_middlebury.py)
"""

from helpers.data.pairs import (DIRECTION_LABELS, DIRECTIONS, PairSample, batch_slices,  # noqa: F401
                                dense_correspondences, depth_visible, direction_views, patch_correspondences,
                                pixel_to_patch, subsample_matches, views_from_samples)
from helpers.data.real.views import (ANGLE_BINS, PAIRS_PER_BIN, Views, bin_pairs_by_angle, load_colmap,  # noqa: F401
                   load_dtu, load_middlebury, pair_angle_histogram, sample_pairs_by_angle)
from helpers.data.real.folders import angle_bin_label, data_kind, load_pairs  # noqa: F401
from helpers.data.synthetic.splits import synthetic_split, synthetic_triplets  # noqa: F401
