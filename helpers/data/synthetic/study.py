"""The study's evaluation pairs (its sec. 4.2), as chapters 5, 6, 9, 10 and 11 read them."""

from __future__ import annotations

from helpers.data.pairs import PairSample
from helpers.data.synthetic.scenes import render_pair, split_specs
from helpers.data.synthetic.splits import synthetic_split

__all__ = ["study_pairs"]


def study_pairs(scale: str = "ci", resolution: int = 128, root=None, focal_mm: float = 50.0,
                split: str = "test_small", seed: int = 0) -> list[PairSample]:
    """The study's pairs for sec. 4.2: the small test split (5 scenes of 5 categories), every
    camera configuration, at ``focal_mm`` = 50 mm, rendered at the model's ``resolution``.

    ``root``: a folder to read the split from, or to cache it to (``data_scripts/make_synthetic``
    layout, through :func:`helpers.data.synthetic_split`); that split's focal lengths (drawn
    per pair from 24-100 mm) are kept, not replaced by 50 mm.
    """
    if root is not None:
        return list(synthetic_split(split, scale=scale, root=root, resolution=resolution, seed=seed))
    out = []
    for spec in split_specs(split, scale, seed=seed, resolution=resolution):
        spec = {k: v for k, v in spec.items() if k != "pair_id"}
        spec["focal_mm"] = focal_mm
        out.append(render_pair(**spec))
    return out
