"""Train the model organism (a tiny VGGT, helpers/models/organism.py) on synthetic pairs rendered on the fly.

How long it takes: the shipped checkpoint is the defaults below, 1,500 steps of batch 8 at 112/128 px
(~0.5 s of one CPU core a step for the model plus ~0.3 s for rendering in a second process): about
25 minutes on 2 free cores, 45-75 minutes on 2 busy shared ones; a GPU makes the model part
negligible (--device cuda), rendering then dominates. The book never retrains: it loads
helpers/weights/organism_final.safetensors.

    python data_scripts/train_organism.py --out /tmp/organism_run                  # train (defaults = shipped run)
    python data_scripts/train_organism.py --out /tmp/organism_run --resume         # continue after an interruption
    python data_scripts/train_organism.py --out /tmp/organism_run --export helpers/weights  # ship

Every ``--ckpt-every`` steps ``state.pt`` (model, optimiser, RNG, step) is written atomically, so an
interrupted run continues where it stopped with ``--resume`` (data are a function of (seed, step),
so a resumed run sees the same pairs). ``log.jsonl`` holds the training losses and the validation
metrics; ``snapshots/organism_step-N.safetensors`` (fp16) are written at ``--snapshots``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, IterableDataset

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from helpers import evaluation as ev  # noqa: E402
from helpers.models import organism_data as od  # noqa: E402
from helpers.models.organism import (Organism, OrganismConfig, extri_intri_to_pose_encoding,  # noqa: E402
                                     save_checkpoint)


# ----------------------------------------------------------------------------------------------
# Data: batch `step` is a deterministic function of (seed, step)


def curriculum(step: int, steps: int) -> tuple[dict, float]:
    """Camera-configuration probabilities and the largest angle allowed at ``step``.

    Start on stereo / small pairs, widen the angle range over the first half of training, then
    sample all four configurations equally.
    """
    f = min(1.0, step / max(1, 0.5 * steps))
    probs = {"stereo": 0.3 - 0.05 * f, "small": 0.5 - 0.25 * f, "medium": 0.2 + 0.05 * f, "large": 0.25 * f}
    return probs, 40.0 + 80.0 * f


def batch_seeds(seed: int, step: int, batch: int) -> list[int]:
    ss = np.random.SeedSequence([seed, step])
    return [int(s) for s in ss.generate_state(batch, dtype=np.uint32)]


class PairStream(IterableDataset):
    """Batches for steps ``start..steps-1``, from a replay pool refreshed with ``fresh`` new pairs a step.

    Rendering costs more CPU than a training step, so each rendered pair enters a FIFO pool of
    ``pool`` pairs in both view orders and batches are drawn from the pool. Everything is a function
    of (seed, step): a resumed run re-renders the pairs of the preceding steps to refill the pool.
    """

    def __init__(self, seed: int, start: int, steps: int, batch: int, sizes: list[int], patch: int,
                 curriculum_steps: int, fresh: int = 4, pool: int = 1200, scenes_frac: float = 0.5) -> None:
        self.seed, self.start, self.steps, self.batch, self.sizes, self.patch = seed, start, steps, batch, sizes, patch
        self.curriculum_steps, self.fresh, self.pool, self.scenes_frac = curriculum_steps, fresh, pool, scenes_frac

    def _render(self, step: int) -> list[dict]:
        probs, max_angle = curriculum(step, self.curriculum_steps)
        size = self.sizes[step % len(self.sizes)]
        n = max(self.batch, self.fresh) if step < len(self.sizes) else self.fresh
        out = []
        for j, s in enumerate(batch_seeds(self.seed, step, n)):
            if (s % 1000) / 1000 < self.scenes_frac:   # the book's scenes (helpers.scenes), train instances
                p = od.scenes_pair(s, size=size, config_probs=probs)
            else:                                      # the organism's own textured primitives
                p = od.pair(s, size=size, max_angle=max_angle, config_probs=probs)
            for order in ((0, 1), (1, 0)):
                q = od.Pair(p.images[list(order)], p.K[list(order)], p.extrinsics[list(order)],
                            p.depth[list(order)], p.meta)
                t = od.targets(q, self.patch)
                t["views"] = q.images
                out.append(t)
        return out

    def __iter__(self):
        from collections import deque

        torch.set_num_threads(1)
        pools = {s: deque(maxlen=2 * self.pool // len(self.sizes)) for s in self.sizes}
        first = max(0, self.start - self.pool // self.fresh)
        for step in range(first, self.steps):
            pool = pools[self.sizes[step % len(self.sizes)]]
            pool.extend(self._render(step))
            if step < self.start:
                continue
            rng = np.random.default_rng([self.seed, step, 1])
            items = [pool[i] for i in rng.integers(0, len(pool), self.batch)]
            b = {k: torch.as_tensor(np.stack([t[k] for t in items]))
                 for k in ("ext", "K", "points", "point_mask", "track")}
            b["scale"] = torch.tensor([t["scale"] for t in items])
            b["views"] = torch.as_tensor(np.stack([t["views"] for t in items])).permute(0, 1, 4, 2, 3).float() / 255
            b["step"] = step
            yield b


# ----------------------------------------------------------------------------------------------
# Losses


def losses(model: Organism, pred, batch: dict, w: dict) -> dict[str, torch.Tensor]:
    h, wd = pred.image_hw
    gt_enc = extri_intri_to_pose_encoding(batch["ext"], batch["K"], (h, wd))           # (B, S, 9)
    enc = pred.extras["pose_enc"]
    q = enc[..., 3:7]  # as VGGT: L1 on the raw quaternion (keeps its norm near 1; the conversion normalises)
    qg = gt_enc[..., 3:7]
    l_q = torch.minimum((q - qg).abs().sum(-1), (q + qg).abs().sum(-1)).mean()
    l_t = F.huber_loss(enc[..., :3], gt_enc[..., :3], delta=0.5, reduction="none").sum(-1).mean()
    l_f = (enc[..., 7:] - gt_enc[..., 7:]).abs().sum(-1).mean()
    pts, m = pred.extras["world_points"], batch["point_mask"]
    err = (pts - batch["points"]).abs().sum(-1)
    l_p0 = (err[:, 0] * m[:, 0]).sum() / m[:, 0].sum().clamp_min(1)
    l_p1 = (err[:, 1] * m[:, 1]).sum() / m[:, 1].sum().clamp_min(1)
    tr = batch["track"]
    l_tr = 0.5 * (F.cross_entropy(model.track_logits(pred, 0, 1).flatten(0, 1), tr[:, 0].flatten(), ignore_index=-1)
                  + F.cross_entropy(model.track_logits(pred, 1, 0).flatten(0, 1), tr[:, 1].flatten(), ignore_index=-1))
    out = {"quat": l_q, "trans": l_t, "fov": l_f, "points0": l_p0, "points1": l_p1, "track": l_tr}
    out["loss"] = (w["camera"] * (l_q + l_t + l_f) + w["points"] * (l_p0 + l_p1) + w["track"] * l_tr)
    return out


# ----------------------------------------------------------------------------------------------
# Validation


@torch.no_grad()
def validate(model: Organism, val: dict, w: dict, chunk: int = 16) -> dict:
    model.eval()
    rot, tra, acc, loss_sum, n = [], [], [], {}, 0
    for i in range(0, len(val["views"]), chunk):
        b = {k: v[i:i + chunk] for k, v in val.items()}
        pred = model(b["views"])
        ls = losses(model, pred, b, w)
        for k, v in ls.items():
            loss_sum[k] = loss_sum.get(k, 0.0) + float(v) * len(b["views"])
        n += len(b["views"])
        e = ev.pose_errors(pred.extrinsics, b["ext"])
        rot.append(e["rot_err"])
        tra.append(e["trans_err"])
        tgt = b["track"][:, 0]
        hit = (model.track_logits(pred, 0, 1).argmax(-1) == tgt)[tgt >= 0]
        acc.append(hit.float().numpy())
    model.train()
    rot, tra = np.concatenate(rot), np.concatenate(tra)
    out = {f"val_{k}": v / n for k, v in loss_sum.items()}
    out.update({"val_rot_med": float(np.median(rot)), "val_trans_med": float(np.median(tra)),
                "val_track_acc": float(np.concatenate(acc).mean())})
    cfgs = val["configs"]
    for c in od.CONFIGS:
        sel = np.array([x == c for x in cfgs])
        if sel.any():
            out[f"val_rot_med_{c}"] = float(np.median(rot[sel]))
    return out


def load_val(n_per_config: int, size: int, patch: int, cache: Path, source: str = "own") -> dict:
    """Validation pairs: ``own`` = organism_data's val split; ``scenes`` = the book's val split (ci, 112 px)."""
    if cache.exists():
        return torch.load(cache, weights_only=False)
    if source == "own":
        pairs = od.split("val", n_per_config, size=size)
    else:
        from helpers.datasets import synthetic_split
        pairs = [od.from_sample(s) for s in synthetic_split("val", "ci")]
    b = od.collate(pairs, patch=patch)
    b["configs"] = [p.meta["config"] for p in pairs]
    torch.save(b, cache)
    return b


# ----------------------------------------------------------------------------------------------


def atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def lr_at(step: int, steps: int, lr: float, warmup: int) -> float:
    if step < warmup:
        return lr * (step + 1) / warmup
    p = min(1.0, (step - warmup) / max(1, steps - warmup))
    return lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * p)))


def export(run: Path, dest: Path, snapshots: list[str], earlier: list[Path] = ()) -> None:
    """Copy the final weights, the chosen snapshots and a compact loss log into ``dest``.

    ``snapshots``: names (``init``, ``step-1500``) looked up in ``run`` and then in the ``earlier``
    phases' run folders (a run started with --init-from). The log joins the phases: each earlier
    phase contributes its steps up to where the next phase started, with cumulative time.
    """
    import shutil

    from helpers.evaluation import read_log

    dest.mkdir(parents=True, exist_ok=True)
    final = run / "snapshots" / "organism_final.safetensors"
    if not final.exists():
        raise FileNotFoundError(f"{final} does not exist: train to the end first (or --finalize)")
    shutil.copy(final, dest / "organism_final.safetensors")
    for name in snapshots:
        for r in [run, *earlier]:
            src = r / "snapshots" / f"organism_{name}.safetensors"
            if src.exists():
                shutil.copy(src, dest / f"organism_{name}.safetensors")
                break
        else:
            raise FileNotFoundError(f"no snapshot organism_{name} in {[run, *earlier]}")
    phases = [read_log(r / "log.jsonl") for r in [*earlier, run]]
    rows, t0 = [], 0.0
    for k, ph in enumerate(phases):
        stop = phases[k + 1][0]["step"] - 1 if k + 1 < len(phases) else float("inf")
        ph = [dict(r, time=r["time"] + t0, phase=k + 1) for r in ph if r["step"] <= stop]
        t0 = ph[-1]["time"] if ph else t0
        rows += ph
    keep = [{k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items()} for r in rows
            if "val_rot_med" in r or r.get("step", 0) % 20 == 0]
    with open(dest / "organism_log.jsonl", "w") as f:
        for r in keep:
            f.write(json.dumps(r) + "\n")
    print(f"exported to {dest}: final + {snapshots}, {len(keep)} log rows from {len(phases)} phase(s)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="run directory (state, log, snapshots)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--size", type=int, default=128, help="nominal size (validation)")
    ap.add_argument("--sizes", type=str, default="112,128", help="training sizes, alternating by step")
    ap.add_argument("--scenes-frac", type=float, default=0.5,
                    help="fraction of fresh pairs from helpers.scenes (the rest: organism_data primitives)")
    ap.add_argument("--lr", type=float, default=6e-4)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--init-from", type=Path, default=None,
                    help="start from these weights (a state.pt or an organism .safetensors; new parameters "
                         "keep their init) with a fresh optimiser: a second training phase")
    ap.add_argument("--camera-from-tracks", type=int, default=1,
                    help="1: the camera head also reads the track head's matches (TrackFlow); 0: camera token only, as VGGT")
    ap.add_argument("--reference-identity", type=int, default=1,
                    help="1: view 0's pose is the identity by construction (only its FoV is predicted), so the "
                         "shared camera head is not pulled towards the identity by every reference view")
    ap.add_argument("--reset-camera-quat", action="store_true",
                    help="with --init-from: reset the camera head's quaternion outputs to the identity (norm 1). "
                         "Phase 1 trained with a loss on the *normalised* quaternion, and the head grew its norm "
                         "to ~8, which shrinks every rotation it can express; the later phases use VGGT's L1 on the raw one")
    ap.add_argument("--train-only", type=str, default="",
                    help="comma-separated parameter-name prefixes to train (others frozen), e.g. camera_head,track_flow")
    ap.add_argument("--step-offset", type=int, default=0,
                    help="steps of an earlier phase (--init-from): added to the logged steps and snapshot names")
    ap.add_argument("--curriculum-steps", type=int, default=None,
                    help="steps the angle curriculum spans (default --steps; 1 = all configurations from the start)")
    ap.add_argument("--tiny", action="store_true", help="tiny config (tests)")
    ap.add_argument("--val-per-config", type=int, default=8)
    ap.add_argument("--val-every", type=int, default=100)
    ap.add_argument("--ckpt-every", type=int, default=50)
    ap.add_argument("--snapshots", type=str, default="150,500,1000", help="steps at which to keep fp16 snapshots")
    ap.add_argument("--stop-after", type=int, default=None, help="stop (resumably) after this many steps in this call")
    ap.add_argument("--finalize", action="store_true", help="write organism_final from the current state and exit")
    ap.add_argument("--export", type=Path, default=None, help="copy final + snapshots + log to this folder and exit")
    ap.add_argument("--export-snapshots", type=str, default="init,step-500,step-1000")
    ap.add_argument("--earlier-runs", type=Path, nargs="*", default=[],
                    help="with --export: run folders of earlier phases, oldest first (snapshots, log)")
    ap.add_argument("--fresh", type=int, default=2, help="newly rendered pairs per step (into the replay pool)")
    ap.add_argument("--pool", type=int, default=800, help="replay pool size (pairs)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1, help="data-rendering processes")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--w-camera", type=float, default=4.0, help="camera-loss weight from --w-camera-from on")
    ap.add_argument("--w-camera-from", type=int, default=200, help="steps before it use camera weight 1")
    ap.add_argument("--w-points", type=float, default=1.0)
    ap.add_argument("--w-track", type=float, default=0.5)
    a = ap.parse_args(argv)

    if a.export is not None:
        export(a.out, a.export, [s for s in a.export_snapshots.split(",") if s], a.earlier_runs)
        return
    torch.set_num_threads(a.threads)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "snapshots").mkdir(exist_ok=True)
    cfg = OrganismConfig.tiny() if a.tiny else OrganismConfig(image_size=a.size)
    cfg.camera_from_tracks = bool(a.camera_from_tracks)
    cfg.reference_identity = bool(a.reference_identity)
    torch.manual_seed(a.seed)
    model = Organism(cfg).to(a.device)
    init_path = a.out / "snapshots" / "organism_init.safetensors"
    if not init_path.exists():
        save_checkpoint(model, init_path, meta={"step": 0, "seed": a.seed})
    if a.train_only:
        prefixes = tuple(a.train_only.split(","))
        for n, p in model.named_parameters():
            p.requires_grad_(n.startswith(prefixes))
        print("training only", sorted({n.split(".")[0] for n, p in model.named_parameters() if p.requires_grad}))
    decay = [p for n, p in model.named_parameters() if p.dim() >= 2 and "token" not in n and p.requires_grad]
    no_decay = [p for n, p in model.named_parameters() if not (p.dim() >= 2 and "token" not in n) and p.requires_grad]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": 0.05}, {"params": no_decay, "weight_decay": 0.0}],
                            lr=a.lr, betas=(0.9, 0.95))
    if a.init_from is not None and not (a.resume and (a.out / "state.pt").exists()):
        if a.init_from.suffix == ".pt":
            src = torch.load(a.init_from, weights_only=False, map_location=a.device)["model"]
        else:
            from helpers.models.organism import read_checkpoint
            src = read_checkpoint(a.init_from)[0]
        missing, unexpected = model.load_state_dict(src, strict=False)
        if unexpected:
            raise SystemExit(f"{a.init_from} has parameters the organism does not: {unexpected[:5]}")
        print(f"initialised from {a.init_from}; new parameters: {missing}")
        if a.reset_camera_quat:  # back to the identity quaternion of norm 1 (see --help)
            with torch.no_grad():
                last = model.camera_head[-1]
                last.weight[3:7].zero_()
                last.bias[3:7].copy_(torch.tensor([0.0, 0.0, 0.0, 1.0]))
    step = 0
    state_path = a.out / "state.pt"
    if a.resume and state_path.exists():
        st = torch.load(state_path, weights_only=False, map_location=a.device)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        torch.set_rng_state(st["torch_rng"])
        step = st["step"]
        print(f"resumed from {state_path} at step {step}")
    elif state_path.exists() and not a.finalize:
        raise SystemExit(f"{state_path} exists: pass --resume to continue, or choose another --out")

    meta = {"seed": a.seed, "batch": a.batch, "size": a.size, "lr": a.lr, "steps_planned": a.steps,
            "init_from": None if a.init_from is None else a.init_from.name}
    if a.finalize:
        save_checkpoint(model, a.out / "snapshots" / "organism_final.safetensors", meta={**meta, "step": step})
        print(f"wrote organism_final at step {step}")
        return

    w = {"camera": a.w_camera, "points": a.w_points, "track": a.w_track}
    val = load_val(a.val_per_config, cfg.image_size, cfg.patch_size, a.out / f"val_{cfg.image_size}.pt")
    val_scenes = None if a.tiny else load_val(0, 0, cfg.patch_size, a.out / "val_scenes_ci.pt", "scenes")
    snaps = {int(s) for s in a.snapshots.split(",") if s}
    end = a.steps if a.stop_after is None else min(a.steps, step + a.stop_after)
    sizes = [cfg.image_size] if a.tiny else [int(x) for x in a.sizes.split(",")]
    stream = PairStream(a.seed, step, end, a.batch, sizes, cfg.patch_size, a.curriculum_steps or a.steps,
                        a.fresh, a.pool, a.scenes_frac)
    loader = DataLoader(stream, batch_size=None, num_workers=a.workers,
                        prefetch_factor=4 if a.workers else None)
    from tqdm import tqdm

    log = open(a.out / "log.jsonl", "a")
    model.train()
    t0 = time.time()
    bar = tqdm(total=end, initial=step, desc="organism", dynamic_ncols=True, mininterval=5)
    for batch in loader:
        assert batch["step"] == step, (batch["step"], step)
        for g in opt.param_groups:
            g["lr"] = lr_at(step, a.steps, a.lr, a.warmup)
        batch = {k: (v.to(a.device) if torch.is_tensor(v) else v) for k, v in batch.items()}
        w["camera"] = a.w_camera if step >= a.w_camera_from else 1.0
        pred = model(batch["views"])
        ls = losses(model, pred, batch, w)
        opt.zero_grad(set_to_none=True)
        ls["loss"].backward()
        gn = torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        row = {"step": step + a.step_offset, "time": round(time.time() - t0, 1), "lr": opt.param_groups[0]["lr"],
               "grad_norm": gn.item(), **{k: v.item() for k, v in ls.items()}}
        if step % a.val_every == 0 or step == end:
            row.update(validate(model, val, w))
            if val_scenes is not None:
                row.update({k.replace("val_", "sval_"): v for k, v in validate(model, val_scenes, w).items()})
        log.write(json.dumps(row) + "\n")
        log.flush()
        bar.update(1)
        bar.set_postfix(loss=f"{row['loss']:.3f}", track=f"{row['track']:.2f}",
                        rot=f"{row.get('val_rot_med', float('nan')):.1f}")
        if step in snaps:
            save_checkpoint(model, a.out / "snapshots" / f"organism_step-{step + a.step_offset}.safetensors",
                            meta={**meta, "step": step + a.step_offset})
        if step % a.ckpt_every == 0 or step == end:
            atomic_save({"model": model.state_dict(), "opt": opt.state_dict(), "torch_rng": torch.get_rng_state(),
                         "step": step, "args": vars(a)}, state_path)
    bar.close()
    if step >= a.steps:
        save_checkpoint(model, a.out / "snapshots" / "organism_final.safetensors",
                        meta={**meta, "step": step + a.step_offset})
        print(f"done: {step} steps; final weights in {a.out / 'snapshots'}")


if __name__ == "__main__":
    main()
