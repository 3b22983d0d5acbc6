"""Evaluate the model organism on held-out pairs, as chapter 3 does.

On a test split (``--data scenes``: helpers.data.synthetic_split, rendered at the organism's
resolution; ``--data own``: organism_data's primitive scenes, unseen seeds), per camera
configuration, medians with 95% bootstrap intervals: rotation and translation-direction error (deg)
of the predicted relative pose; Sampson error (px) of the F from the predicted cameras against the
ground-truth correspondences; the same for the pose recovered from the point map by PnP; beside it
the identity, the best single fixed relative pose and the best fixed pose per configuration (fitted
on the train split), SIFT + RANSAC on the images and 4x upsampled; and the QK-argmax correspondence
accuracy of every global attention head vs chance, vs the untrained model, vs the same-position
guess, on all and on displaced matches.

    python data_scripts/eval_organism.py                      # shipped final checkpoint, ci scale
    python data_scripts/eval_organism.py --checkpoint step-500 --scale full --json out.json

ci scale: 40 test pairs, about a minute on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers.experiments import cameras  # noqa: E402
from helpers.models import load  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="shipped snapshot name or path (default: final)")
    ap.add_argument("--scale", default="ci", choices=["ci", "full"])
    ap.add_argument("--resolution", type=int, default=None, help="default: the organism's training size")
    ap.add_argument("--split", default="test")
    ap.add_argument("--data", default="scenes", choices=["scenes", "own"],
                    help="scenes: helpers.data.synthetic.scenes splits; own: organism_data's primitive scenes")
    ap.add_argument("--own-per-config", type=int, default=10)
    ap.add_argument("--own-focal-mm", type=float, default=50.0,
                    help="--data own: both views at this focal length (the organism's training set); 0 = random")
    ap.add_argument("--no-sift", action="store_true")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    t0 = time.time()
    model = load("organism", a.checkpoint)
    from helpers.models import untrained_twin
    control = untrained_twin(model, "organism", seed=0)[0]
    res = a.resolution or model.cfg.image_size
    if a.data == "scenes":
        from helpers.data import synthetic_split
        test = synthetic_split(a.split, a.scale, resolution=res)
        train = synthetic_split("train", a.scale, resolution=res)
    else:
        from helpers.data.synthetic import stream as od
        f = a.own_focal_mm or None
        test = [p.to_sample() for p in od.split("test", a.own_per_config, size=res, focal_mm=f)]
        train = [p.to_sample() for p in od.split("train", a.own_per_config, size=res, focal_mm=f)]
    out = cameras.evaluate(model, test, train, control=control, sift=not a.no_sift)
    step = getattr(model, "checkpoint_meta", {}).get("step")
    print(f"organism checkpoint {a.checkpoint or 'final'} (step {step}), {a.data} {a.split} split, "
          f"scale {a.scale}, {res} px, {len(test)} pairs; fixed pose fitted on {len(train)} train pairs "
          f"(train median {out['fixed'].train_median_px:.3g} px)")
    print(out["table"])
    print(cameras.format_heads(out))
    print(f"({time.time() - t0:.0f} s)")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        keep = {"summary": out["summary"], "heads": out.get("heads_summary"),
                "control_heads": out.get("control_summary"), "checkpoint": a.checkpoint, "step": step,
                "scale": a.scale, "resolution": res, "data": a.data, "n_test": len(test)}
        a.json.write_text(json.dumps(keep, indent=1, default=lambda x: x if not isinstance(x, np.generic) else x.item()))
    return out


if __name__ == "__main__":
    main()
