"""Semantic keypoint pairs: two images of *different instances* of one category, matched part to part.

The format of chapter 5's semantic test (the study's appendix C). Two sources produce it:
SPair-71k (:func:`helpers.data.real.spair.load_spair`) and synthetic instance pairs built by
construction (:func:`helpers.data.synthetic.semantic.synthetic_semantic_pairs`).
:func:`keypoint_patch_map` turns one into the patch-level ground truth the hit rule scores
(the counterpart of :func:`helpers.data.patch_correspondences` for dense pairs).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from helpers.data.pairs import pixel_to_patch

__all__ = ["SemanticPair", "keypoint_patch_map"]


@dataclass
class SemanticPair:
    """Two images of *different instances* of one category with matching keypoints.

    images: ``(2, H, W, 3)`` uint8; kps1, kps2: ``(N, 2)`` float32 pixel ``(x, y)`` (OpenCV:
    the centre of the top-left pixel is (0, 0)), row ``k`` of each is the same semantic part.
    """

    images: np.ndarray
    kps1: np.ndarray
    kps2: np.ndarray
    meta: dict = field(default_factory=dict)


def keypoint_patch_map(kps_src: np.ndarray, kps_dst: np.ndarray, patch_size: int,
                       grid: tuple[int, int]) -> Tensor:
    """Bool ``(P, P)``: the patch of each source keypoint -> the patch of its partner.

    Keypoints outside the patch grid (in either view) are dropped. A pixel centre ``x`` lies in
    patch column ``floor((x + 0.5) / patch_size)`` (:func:`helpers.data.pairs.pixel_to_patch`,
    computed in float64).
    """
    rows, cols = grid
    out = torch.zeros(rows * cols, rows * cols, dtype=torch.bool)
    i = pixel_to_patch(np.asarray(kps_src, np.float64).reshape(-1, 2), patch_size, grid)
    j = pixel_to_patch(np.asarray(kps_dst, np.float64).reshape(-1, 2), patch_size, grid)
    ok = (i >= 0) & (j >= 0)
    out[torch.from_numpy(i[ok]), torch.from_numpy(j[ok])] = True
    return out
