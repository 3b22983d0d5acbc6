"""Debug the organism's training before a long run: overfit a few pairs, check gradients, print the bars.

Three checks, each a function the tests call at tiny scale:

* :func:`gradient_report`: one backward pass per loss term; the gradient norm each term sends to
  every head and to the trunk. Every head must get gradient from its own loss, and the camera loss
  must reach the trunk (else the camera token cannot learn to read the images).
* :func:`overfit`: train on a few fixed pairs with a constant learning rate. Every loss must fall
  and the median rotation error on those pairs must reach ~0 (< 1 deg): if the model cannot
  memorise 64 poses, more data and steps will not teach it 10,000.
* the image-blind bars (identity, best constant rotation per configuration) on the validation
  pairs, which a model must beat to have read the images (see ``train_organism.baseline_rows``).

    python data_scripts/diagnose_organism.py --data data/organism_train_96 --overfit 64 --steps 1500
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from helpers import scoring as ev

_spec = importlib.util.spec_from_file_location("train_organism", ROOT / "data_scripts" / "train_organism.py")
T = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(T)

HEADS = ("camera_head", "point_head", "track_head", "match_head", "aggregator")


def gradient_report(model, batch: dict, w: dict) -> dict[str, dict[str, float]]:
    """``{loss term: {module: gradient norm}}`` for the camera, point and track losses separately."""
    groups = {"camera": ("quat", "trans", "fov"), "points": ("points0", "points1"), "track": ("track",),
              "match": ("match",)}
    out = {}
    for name, terms in groups.items():
        model.zero_grad(set_to_none=True)
        ls = T.losses(model, model(batch["views"]), batch, w)
        sum(ls[t] for t in terms).backward()
        norms = {}
        for head in HEADS:
            g = [p.grad.norm() ** 2 for n, p in model.named_parameters() if n.startswith(head) and p.grad is not None]
            norms[head] = float(torch.stack(g).sum().sqrt()) if g else 0.0
        out[name] = norms
    model.zero_grad(set_to_none=True)
    return out


@torch.no_grad()
def rotation_errors(model, batch: dict, chunk: int = 16) -> np.ndarray:
    model.eval()
    err = []
    for i in range(0, len(batch["views"]), chunk):
        pred = model(batch["views"][i:i + chunk])
        err.append(ev.pose_errors(pred.extrinsics, batch["ext"][i:i + chunk])["rot_err"])
    model.train()
    return np.concatenate(err)


def overfit(model, pairs: dict, steps: int, lr: float = 1e-3, batch: int = 8, w: dict | None = None,
            every: int = 50, seed: int = 0, log=print) -> list[dict]:
    """Train ``model`` on the fixed ``pairs`` (a dict of stacked tensors, :func:`fixed_pairs`), the
    learning rate ``lr`` decaying by a cosine to 5% over ``steps``.

    Returns rows ``{step, <each loss>, rot_med}`` every ``every`` steps (losses averaged since the
    last row; ``rot_med``: median rotation error on all the pairs, eval mode).
    """
    w = w or {"camera": 4.0, "points": 1.0, "track": 0.5, "match": 1.0}
    opt = torch.optim.AdamW(model.parameters(), lr=lr, betas=(0.9, 0.95), weight_decay=0.0)
    rng = np.random.default_rng(seed)
    n = len(pairs["views"])
    rows, acc = [], {}
    model.train()
    for step in range(1, steps + 1):
        for g in opt.param_groups:
            g["lr"] = lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * (step - 1) / steps)))
        idx = torch.as_tensor(rng.choice(n, size=min(batch, n), replace=False))
        b = {k: v[idx] for k, v in pairs.items()}
        ls = T.losses(model, model(b["views"]), b, w)
        opt.zero_grad(set_to_none=True)
        ls["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        for k, v in ls.items():
            acc[k] = acc.get(k, 0.0) + float(v.detach())
        if step % every == 0 or step == steps:
            k = every if step % every == 0 else step % every
            row = {"step": step, **{name: v / k for name, v in acc.items()},
                   "rot_med": float(np.median(rotation_errors(model, pairs)))}
            rows.append(row)
            log(json.dumps({k2: round(v, 4) if isinstance(v, float) else v for k2, v in row.items()}))
            acc = {}
    return rows


def fixed_pairs(train: dict, n: int, seed: int = 0) -> dict:
    """``n`` pairs of a training set (``train_organism.load_train_set``) as float tensors, all angles."""
    idx = np.sort(np.random.default_rng(seed).choice(len(train["views"]), size=n, replace=False))
    return T.batch_of(train, idx)


def check_overfit(rows: list[dict], max_rot_deg: float = 1.0, fall: float = 0.5) -> list[str]:
    """What failed in an overfit run: a loss that did not fall below ``fall`` x its first value, or a
    final median rotation error above ``max_rot_deg``. Empty when it passed."""
    bad = []
    for k in ("quat", "trans", "points0", "points1", "track", "match"):
        if rows[-1][k] > fall * rows[0][k]:
            bad.append(f"{k} loss fell only from {rows[0][k]:.4g} to {rows[-1][k]:.4g}")
    if rows[-1]["rot_med"] > max_rot_deg:
        bad.append(f"median rotation error on the fixed pairs is {rows[-1]['rot_med']:.2f} deg (> {max_rot_deg})")
    return bad


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--overfit", type=int, default=64, help="number of fixed pairs")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--patch", type=int, default=8)
    ap.add_argument("--depth", type=int, default=8)
    ap.add_argument("--dim", type=int, default=96)
    ap.add_argument("--heads", type=int, default=4)
    ap.add_argument("--layerscale", type=float, default=1.0)
    ap.add_argument("--reference-identity", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    a.tiny, a.device, a.w_match, a.match_head = False, "cpu", 1.0, 1
    model = T.build_model(a)
    train = T.load_train_set(a.data, model.cfg.patch_size)
    pairs = fixed_pairs(train, a.overfit, a.seed)
    w = {"camera": 4.0, "points": 1.0, "track": 0.5, "match": 1.0}
    grads = gradient_report(model, {k: v[:8] for k, v in pairs.items()}, w)
    print("gradient norm per loss term and module:", json.dumps(grads))
    t0 = time.time()
    rows = overfit(model, pairs, a.steps, a.lr, w=w)
    bad = check_overfit(rows)
    print(f"overfit {a.overfit} pairs, {a.steps} steps, {time.time() - t0:.0f} s: " + ("PASSED" if not bad else
          "FAILED: " + "; ".join(bad)))
    if a.json:
        a.json.write_text(json.dumps({"grads": grads, "rows": rows, "failed": bad}, indent=1))


if __name__ == "__main__":
    main()
