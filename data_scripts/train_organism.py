"""Train the model organism (a tiny VGGT, helpers/models/organism.py) on a fixed pre-rendered set of pairs.

The set comes from ``data_scripts/render_organism_data.py`` (chunks of pairs with depth); this
script turns it into training targets once (cached beside the chunks), then trains with AdamW and a
cosine schedule. Cameras circle both ways and view 0 is always the reference, so no image-blind
answer is good: the identity and the best constant pose per configuration are logged beside the
model on the held-out validation pairs (``baseline_*`` rows of the log) to show where reading the
images starts to pay.

    python data_scripts/render_organism_data.py --out data/organism_train_96 --size 96 --n 20000
    python data_scripts/train_organism.py --data data/organism_train_96 --out runs/organism --steps 12000
    python data_scripts/train_organism.py --data data/organism_train_96 --out runs/organism --resume
    python data_scripts/train_organism.py --out runs/organism --export helpers/weights

Every ``--ckpt-every`` steps ``state.pt`` (model, optimiser, RNG, step) is written atomically; a
batch is a function of (seed, step), so a resumed run sees the same pairs. ``log.jsonl`` holds the
losses (every step) and the validation metrics; fp16 snapshots are kept at log-spaced steps
(``--snapshots``) for watching geometry emerge over training. ``--device cuda`` runs the same
recipe on a GPU.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from helpers import scoring as ev
from helpers.viz.scoring import read_log  # noqa: E402
from helpers.data import synthetic_split  # noqa: E402
from helpers.data.synthetic import stream as od
from helpers.models.organism import Organism, OrganismConfig, read_organism_checkpoint, save_checkpoint  # noqa: E402
from helpers.models.pose_encoding import extri_intri_to_pose_encoding  # noqa: E402

TARGET_KEYS = od.TARGET_KEYS


# ----------------------------------------------------------------------------------------------
# Data


def angle_config(angle: np.ndarray, is_stereo: np.ndarray) -> np.ndarray:
    """The study's configuration bin of each pair by its angle (``""`` between bins)."""
    out = np.full(len(angle), "", dtype=object)
    out[is_stereo] = "stereo"
    for c, (lo, hi) in od.CONFIGS.items():
        if c != "stereo":
            out[~is_stereo & (angle >= lo) & (angle <= hi)] = c
    return out


def load_train_set(folder: Path, patch: int, stride: int = 4) -> dict:
    """Targets of every pair in ``folder`` (``render_organism_data.py`` chunks), cached per patch size.

    Returns ``views (N, 2, H, W, 3)`` uint8, the :func:`organism_data.targets` arrays stacked,
    ``angle (N,)`` and ``config (N,)`` (the rendered label: ``stereo`` or ``orbit``).
    """
    chunks = sorted(folder.glob("chunk_*.npz"))
    if not chunks:
        raise FileNotFoundError(f"no training chunks in {folder}: render them first with "
                                f"`python data_scripts/render_organism_data.py --out {folder}`")
    parts = []
    from tqdm import tqdm
    for c in tqdm(chunks, desc="training targets", unit="chunk", mininterval=5):
        cache = c.with_name(f"{c.stem}.targets_v2_p{patch}_s{stride}.pt")
        if cache.exists():
            parts.append(torch.load(cache, weights_only=False))
            continue
        z = np.load(c)
        tg = []
        for i in range(len(z["images"])):
            depth = z["depth"][i].astype(np.float32)
            p = od.Pair(z["images"][i], z["K"][i].astype(np.float64), z["extrinsics"][i].astype(np.float64), depth)
            tg.append(od.targets(p, patch, stride))
        part = {k: np.stack([t[k] for t in tg]) for k in TARGET_KEYS}
        part["points"] = part["points"].astype(np.float16)
        part.update(views=z["images"], angle=z["angle_deg"], config=z["config"])
        atomic_save(part, cache)
        parts.append(part)
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    out["bin"] = angle_config(out["angle"], out["config"] == "stereo")
    return out


def curriculum_max_angle(step: int, steps: int, start: float, frac: float) -> float:
    """Largest angle allowed at ``step``: ``start`` deg, growing linearly to all angles at ``frac * steps``."""
    if frac <= 0:
        return 180.0
    f = min(1.0, step / max(1.0, frac * steps))
    return start + (od.ORBIT_ANGLES[1] + 1 - start) * f


def make_batch(data: dict, step: int, seed: int, batch: int, max_angle: float, device="cpu") -> dict:
    """Batch ``step``: a deterministic draw of pairs with angle <= ``max_angle`` (stereo pairs always allowed)."""
    rng = np.random.default_rng([seed, step])
    allowed = np.flatnonzero(data["angle"] <= max_angle)
    idx = np.sort(rng.choice(allowed, size=batch, replace=len(allowed) < batch))
    return batch_of(data, idx, device)


def batch_of(data: dict, idx: np.ndarray, device="cpu") -> dict:
    """Pairs ``idx`` of a training set as tensors: ``views (B, 2, 3, H, W)`` in [0, 1] and the targets."""
    b = {k: torch.as_tensor(data[k][idx]) for k in TARGET_KEYS}
    b["points"] = b["points"].float()
    b["views"] = torch.as_tensor(data["views"][idx]).permute(0, 1, 4, 2, 3).float() / 255
    return {k: v.to(device) for k, v in b.items()}


# ----------------------------------------------------------------------------------------------
# Losses


def losses(model: Organism, pred, batch: dict, w: dict) -> dict[str, torch.Tensor]:
    """Camera (VGGT: L1 on the raw quaternion, Huber on translation, L1 on FoV), point maps of both
    views in view 0's frame (L1 on visible pixels), track head (cross-entropy over patches, both ways),
    match head (L1 on where each visible patch lands in the other view, as VGGT's track loss)."""
    h, wd = pred.image_hw
    gt_enc = extri_intri_to_pose_encoding(batch["ext"], batch["K"], (h, wd))           # (B, S, 9)
    enc = pred.extras["pose_enc"]
    q, qg = enc[..., 3:7], gt_enc[..., 3:7]
    l_q = torch.minimum((q - qg).abs().sum(-1), (q + qg).abs().sum(-1)).mean()
    l_t = F.huber_loss(enc[..., :3], gt_enc[..., :3], delta=0.5, reduction="none").sum(-1).mean()
    l_f = (enc[..., 7:] - gt_enc[..., 7:]).abs().sum(-1).mean()
    pts, m = pred.extras["world_points"], batch["point_mask"].float()
    err = (pts - batch["points"]).abs().sum(-1)
    l_p0 = (err[:, 0] * m[:, 0]).sum() / m[:, 0].sum().clamp_min(1)
    l_p1 = (err[:, 1] * m[:, 1]).sum() / m[:, 1].sum().clamp_min(1)
    tr = batch["track"]
    l_tr = 0.5 * (F.cross_entropy(model.track_logits(pred, 0, 1).flatten(0, 1), tr[:, 0].flatten(), ignore_index=-1)
                  + F.cross_entropy(model.track_logits(pred, 1, 0).flatten(0, 1), tr[:, 1].flatten(), ignore_index=-1))
    vis = (tr >= 0).float()                                                             # (B, 2, P)
    if "match_xy" in pred.extras:
        l_m = ((pred.extras["match_xy"][:, :2] - batch["track_xy"]).abs().sum(-1) * vis).sum() / vis.sum().clamp_min(1)
    else:
        l_m = l_tr.new_zeros(())
    out = {"quat": l_q, "trans": l_t, "fov": l_f, "points0": l_p0, "points1": l_p1, "track": l_tr, "match": l_m}
    out["loss"] = (w["camera"] * (l_q + l_t + l_f) + w["points"] * (l_p0 + l_p1) + w["track"] * l_tr
                   + w.get("match", 0.0) * l_m)
    return out


# ----------------------------------------------------------------------------------------------
# Validation: the model and the image-blind baselines, per configuration


def load_val(size: int, patch: int, cache: Path, n_per_config: int = 10, tiny: bool = False) -> dict:
    """Held-out pairs: organism_data's val split (primitives, 50 mm) and the book's val split (ci)."""
    if cache.exists():
        return torch.load(cache, weights_only=False)
    pairs = [od.pair(od.SPLIT_SEEDS["val"] + 1000 * k + i, config=c, size=size, focal_mm=50.0)
             for k, c in enumerate(od.CONFIGS) for i in range(n_per_config)]
    if not tiny:
        pairs += [od.from_sample(s) for s in synthetic_split("val", "ci", resolution=size)]
    b = od.collate(pairs, patch=patch)
    b["configs"] = [p.meta["config"] for p in pairs]
    b["source"] = [p.meta.get("source", "helpers.data.synthetic.scenes") for p in pairs]
    atomic_save(b, cache)
    return b


def constant_rotations(train: dict, max_candidates: int = 200, seed: int = 0) -> dict[str, np.ndarray]:
    """Best constant relative rotation per configuration bin of the training set: among the identity,
    the chordal mean and ``max_candidates`` training rotations, the one of least median error there."""
    rng = np.random.default_rng(seed)
    out = {}
    R_all = train["ext"][:, 1, :, :3].astype(np.float64)           # view 0 is the identity
    for c in od.CONFIGS:
        R = R_all[train["bin"] == c]
        if not len(R):
            continue
        u, _, vt = np.linalg.svd(R.mean(0))
        mean = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
        cands = [np.eye(3), mean] + list(R[rng.choice(len(R), min(max_candidates, len(R)), replace=False)])
        sub = R[rng.choice(len(R), min(2000, len(R)), replace=False)]
        med = [np.median(ev.rotation_error_deg(np.broadcast_to(C, sub.shape), sub)) for C in cands]
        out[c] = cands[int(np.argmin(med))]
    return out


def baseline_rows(val: dict, constants: dict[str, np.ndarray]) -> dict:
    """Median rotation error of the identity and of the best constant per configuration on ``val``."""
    R = val["ext"][:, 1, :, :3].double().numpy()
    cfgs = np.array(val["configs"])
    out = {}
    for c in od.CONFIGS:
        sel = cfgs == c
        if not sel.any():
            continue
        out[f"baseline_identity_{c}"] = float(np.median(ev.rotation_error_deg(np.broadcast_to(np.eye(3), R[sel].shape), R[sel])))
        if c in constants:
            out[f"baseline_constant_{c}"] = float(np.median(
                ev.rotation_error_deg(np.broadcast_to(constants[c], R[sel].shape), R[sel])))
    return out


@torch.no_grad()
def validate(model: Organism, val: dict, w: dict, chunk: int = 16, device="cpu") -> dict:
    """Validation losses, median rotation / translation-direction error per configuration, track accuracy."""
    model.eval()
    rot, tra, acc, loss_sum, n = [], [], [], {}, 0
    keys = [k for k in ("views", *TARGET_KEYS) if k in val]
    for i in range(0, len(val["views"]), chunk):
        b = {k: val[k][i:i + chunk].to(device) for k in keys}
        pred = model(b["views"])
        for k, v in losses(model, pred, b, w).items():
            loss_sum[k] = loss_sum.get(k, 0.0) + float(v) * len(b["views"])
        n += len(b["views"])
        e = ev.pose_errors(pred.extrinsics.cpu(), b["ext"].cpu())
        rot.append(e["rot_err"])
        tra.append(e["trans_err"])
        tgt = b["track"][:, 0]
        acc.append((model.track_logits(pred, 0, 1).argmax(-1) == tgt)[tgt >= 0].float().cpu().numpy())
    model.train()
    rot, tra = np.concatenate(rot), np.concatenate(tra)
    out = {f"val_{k}": v / n for k, v in loss_sum.items()}
    out.update(val_rot_med=float(np.median(rot)), val_trans_med=float(np.median(tra)),
               val_track_acc=float(np.concatenate(acc).mean()))
    cfgs = np.array(val["configs"])
    for c in od.CONFIGS:
        if (cfgs == c).any():
            out[f"val_rot_med_{c}"] = float(np.median(rot[cfgs == c]))
            out[f"val_trans_med_{c}"] = float(np.median(tra[cfgs == c]))
    return out


# ----------------------------------------------------------------------------------------------


def atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def lr_at(step: int, steps: int, lr: float, warmup: int) -> float:
    if step < warmup:
        return lr * (step + 1) / warmup
    p = min(1.0, (step - warmup) / max(1, steps - warmup))
    return lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * p)))


def log_spaced(steps: int, first: int = 50, n: int = 10) -> list[int]:
    """``n`` snapshot steps from ``first`` to ``steps`` spaced evenly in log(step), rounded to 10s."""
    if steps <= first:
        return [steps]
    return sorted({int(round(first * (steps / first) ** (i / (n - 1)) / 10) * 10) or 1 for i in range(n)})


def _copy_checkpoint(src: Path, dst: Path, drop: tuple[str, ...]) -> None:
    """Copy an organism checkpoint, without the parameters whose names start with ``drop`` (heads that
    were built but never trained); their config flags are switched off."""
    import shutil

    if not drop:
        shutil.copy(src, dst)
        return
    from safetensors.torch import save_file

    state, meta = read_organism_checkpoint(src)
    kept = {k: v.half().contiguous() for k, v in state.items() if not k.startswith(drop)}
    cfg = json.loads(meta["config"])
    for prefix in drop:
        cfg[prefix.rstrip(".")] = False
    meta = dict(meta, config=json.dumps(cfg))
    tmp = dst.with_suffix(".tmp")
    save_file(kept, str(tmp), metadata=meta)
    os.replace(tmp, dst)


def export(run: Path, dest: Path, snapshots: list[str], earlier: list[Path] = (), drop: tuple[str, ...] = ()) -> None:
    """Copy the final weights, the chosen snapshots (``init``, ``step-500``, ...) and the log into ``dest``,
    after removing the organism weights already there.

    ``earlier``: run folders of earlier phases (this run started ``--init-from`` their state), oldest
    first; their snapshots are looked up too, and the log joins each phase's rows up to the step
    where the next one started.
    """

    final = run / "snapshots" / "organism_final.safetensors"
    if not final.exists():
        raise FileNotFoundError(f"{final} does not exist: train to the end first (or --finalize)")
    dest.mkdir(parents=True, exist_ok=True)
    for old in dest.glob("organism_*.safetensors"):
        old.unlink()
    _copy_checkpoint(final, dest / "organism_final.safetensors", drop)
    for name in snapshots:
        # oldest phase first: "init" is where the first phase started
        found = [r / "snapshots" / f"organism_{name}.safetensors" for r in [*earlier, run]]
        found = [p for p in found if p.exists()]
        if not found:
            raise FileNotFoundError(f"no snapshot organism_{name} in {[run, *earlier]}")
        _copy_checkpoint(found[0], dest / f"organism_{name}.safetensors", drop)
    phases = [read_log(r / "log.jsonl") for r in [*earlier, run]]
    rows, t0 = [], 0.0
    for k, ph in enumerate(phases):
        later = [r["step"] for r in phases[k + 1] if "loss" in r] if k + 1 < len(phases) else []
        stop = min(later) - 1 if later else float("inf")
        ph = [r for r in ph if r["step"] <= stop]
        resumed, last = 0.0, 0.0   # a resumed process restarts its clock: keep wall time cumulative
        for r in ph:
            if "time" in r and r["time"] + resumed < last:
                resumed = last
            last = r["time"] + resumed if "time" in r else last
            r["time"] = last
        ph = [dict(r, time=r["time"] + t0, phase=k + 1) for r in ph]
        t0 = max((r["time"] for r in ph), default=t0)
        rows += ph
    keep = [{k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items()} for r in rows
            if "val_rot_med" in r or "baseline_identity_small" in r or r.get("step", 0) % 20 == 0]
    tmp = dest / "organism_log.jsonl.tmp"
    tmp.write_text("".join(json.dumps(r) + "\n" for r in keep))
    os.replace(tmp, dest / "organism_log.jsonl")
    print(f"exported to {dest}: final + {snapshots}, {len(keep)} log rows")


def build_model(a) -> Organism:
    if a.tiny:
        cfg = OrganismConfig.tiny()
    else:
        cfg = OrganismConfig(image_size=a.size, patch_size=a.patch, depth=a.depth, dim=a.dim,
                             num_heads=a.heads, init_values=a.layerscale)
    cfg.reference_identity = bool(a.reference_identity)
    cfg.match_head = a.w_match > 0 if a.match_head < 0 else bool(a.match_head)
    torch.manual_seed(a.seed)
    return Organism(cfg).to(a.device)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="run directory (state, log, snapshots)")
    ap.add_argument("--data", type=Path, default=None, help="training set folder (render_organism_data.py --out)")
    ap.add_argument("--steps", type=int, default=12000)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--size", type=int, default=96, help="image size (must match the training set)")
    ap.add_argument("--patch", type=int, default=8)
    ap.add_argument("--depth", type=int, default=8)
    ap.add_argument("--dim", type=int, default=128)
    ap.add_argument("--heads", type=int, default=4)
    ap.add_argument("--layerscale", type=float, default=1.0,
                    help="LayerScale init (VGGT: 0.01; at 0.01 the camera token varies ~2%% between inputs at init "
                         "and the camera loss sits on a plateau far longer, see diagnose_organism.py)")
    ap.add_argument("--reference-identity", type=int, default=1,
                    help="1: view 0's pose is the identity by construction (only its FoV is predicted)")
    ap.add_argument("--lr", type=float, default=6e-4)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--curriculum-start", type=float, default=30.0, help="largest angle (deg) at step 0")
    ap.add_argument("--curriculum-frac", type=float, default=0.2,
                    help="fraction of --steps over which the angle limit grows to all angles (0: no curriculum)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--init-from", type=Path, default=None,
                    help="start from these weights (a state.pt or an organism .safetensors) with a fresh optimiser")
    ap.add_argument("--step-offset", type=int, default=0, help="with --init-from: steps of the earlier phase")
    ap.add_argument("--tiny", action="store_true", help="tiny config and tiny validation (tests)")
    ap.add_argument("--val-per-config", type=int, default=10)
    ap.add_argument("--val-every", type=int, default=250)
    ap.add_argument("--ckpt-every", type=int, default=250)
    ap.add_argument("--snapshots", type=str, default=None,
                    help="comma-separated steps of fp16 snapshots (default: 10 log-spaced from 50)")
    ap.add_argument("--stop-after", type=int, default=None, help="stop (resumably) after this many steps in this call")
    ap.add_argument("--finalize", action="store_true", help="write organism_final from the current state and exit")
    ap.add_argument("--export", type=Path, default=None, help="copy final + snapshots + log to this folder and exit")
    ap.add_argument("--export-snapshots", type=str, default="init")
    ap.add_argument("--drop-heads", type=str, default="",
                    help="with --export: heads built but never trained, left out of the shipped files (e.g. match_head)")
    ap.add_argument("--earlier-runs", type=Path, nargs="*", default=[],
                    help="with --export: run folders of earlier phases, oldest first (snapshots, log)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--w-camera", type=float, default=4.0)
    ap.add_argument("--w-points", type=float, default=1.0)
    ap.add_argument("--w-track", type=float, default=0.5)
    ap.add_argument("--w-match", type=float, default=0.0, help="match-head loss weight (0: off)")
    ap.add_argument("--match-head", type=int, default=-1,
                    help="1/0: build the match head or not (default: when --w-match > 0); a head without loss "
                         "is not trained (the first shipped run carried one from an earlier version of this script)")
    a = ap.parse_args(argv)

    if a.export is not None:
        export(a.out, a.export, [s for s in a.export_snapshots.split(",") if s], a.earlier_runs,
               tuple(f"{d}." for d in a.drop_heads.split(",") if d))
        return
    if a.data is None:
        raise SystemExit("--data is required: the folder written by data_scripts/render_organism_data.py")
    torch.set_num_threads(a.threads)
    (a.out / "snapshots").mkdir(parents=True, exist_ok=True)
    model = build_model(a)
    cfg = model.cfg
    init_path = a.out / "snapshots" / "organism_init.safetensors"
    if not init_path.exists():
        save_checkpoint(model, init_path, meta={"step": 0, "seed": a.seed})
    decay = [p for n, p in model.named_parameters() if p.dim() >= 2 and "token" not in n and "pos_embed" not in n]
    no_decay = [p for n, p in model.named_parameters() if not (p.dim() >= 2 and "token" not in n and "pos_embed" not in n)]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": 0.05}, {"params": no_decay, "weight_decay": 0.0}],
                            lr=a.lr, betas=(0.9, 0.95))
    state_path = a.out / "state.pt"
    step = 0
    if a.resume and state_path.exists():
        st = torch.load(state_path, weights_only=False, map_location=a.device)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        step = st["step"]
        print(f"resumed from {state_path} at step {step}")
    elif state_path.exists() and not a.finalize:
        raise SystemExit(f"{state_path} exists: pass --resume to continue, or choose another --out")
    elif a.init_from is not None:
        if a.init_from.suffix == ".pt":
            src = torch.load(a.init_from, weights_only=False, map_location=a.device)["model"]
        else:
            src = read_organism_checkpoint(a.init_from)[0]
        missing, unexpected = model.load_state_dict(src, strict=False)
        if unexpected:
            raise SystemExit(f"{a.init_from} has parameters the organism does not: {unexpected[:5]}")
        print(f"initialised from {a.init_from}; new parameters: {missing}")
    meta = {"seed": a.seed, "batch": a.batch, "size": cfg.image_size, "lr": a.lr, "steps_planned": a.steps,
            "data": None if a.data is None else a.data.name}
    if a.finalize:
        save_checkpoint(model, a.out / "snapshots" / "organism_final.safetensors",
                        meta={**meta, "step": step + a.step_offset})
        print(f"wrote organism_final at step {step + a.step_offset}")
        return

    train = load_train_set(a.data, cfg.patch_size)
    if train["views"].shape[2] != cfg.image_size:
        raise SystemExit(f"{a.data} holds {train['views'].shape[2]} px pairs but the model trains at "
                         f"{cfg.image_size} px: pass --size {train['views'].shape[2]} or render a matching set")
    val = load_val(cfg.image_size, cfg.patch_size, a.out / f"val_v2_{cfg.image_size}_p{cfg.patch_size}.pt",
                   a.val_per_config, a.tiny)
    w = {"camera": a.w_camera, "points": a.w_points, "track": a.w_track, "match": a.w_match}
    log = open(a.out / "log.jsonl", "a")
    if step == 0 and a.init_from is None:  # the image-blind bars, once per training (not per phase)
        row = {"step": a.step_offset, "n_train": int(len(train["views"])), "n_val": int(len(val["views"])),
               **baseline_rows(val, constant_rotations(train))}
        log.write(json.dumps(row) + "\n")
        print("image-blind baselines on val (median rotation error, deg):",
              {k: round(v, 1) for k, v in row.items() if k.startswith("baseline")})
    snaps = set(log_spaced(a.steps) if a.snapshots is None else [int(s) for s in a.snapshots.split(",") if s])
    end = a.steps if a.stop_after is None else min(a.steps, step + a.stop_after)
    from tqdm import tqdm

    model.train()
    t0 = time.time()
    bar = tqdm(total=a.steps, initial=step, desc="organism", dynamic_ncols=True, mininterval=10)
    while step < end:
        max_angle = curriculum_max_angle(step, a.steps, a.curriculum_start, a.curriculum_frac)
        batch = make_batch(train, step, a.seed, a.batch, max_angle, a.device)
        for g in opt.param_groups:
            g["lr"] = lr_at(step, a.steps, a.lr, a.warmup)
        pred = model(batch["views"])
        ls = losses(model, pred, batch, w)
        opt.zero_grad(set_to_none=True)
        ls["loss"].backward()
        gn = torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        row = {"step": step + a.step_offset, "time": round(time.time() - t0, 1), "lr": opt.param_groups[0]["lr"],
               "max_angle": round(max_angle, 1), "grad_norm": gn.item(), **{k: v.item() for k, v in ls.items()}}
        if step % a.val_every == 0 or step == end:
            row.update(validate(model, val, w, device=a.device))
        log.write(json.dumps(row) + "\n")
        log.flush()
        bar.update(1)
        if "val_rot_med" in row:
            bar.set_postfix({k[12:]: f"{row[k]:.1f}" for k in row if k.startswith("val_rot_med_")})
        if step in snaps:
            save_checkpoint(model, a.out / "snapshots" / f"organism_step-{step + a.step_offset}.safetensors",
                            meta={**meta, "step": step + a.step_offset})
        if step % a.ckpt_every == 0 or step == end:
            atomic_save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step, "args": vars(a)},
                        state_path)
    bar.close()
    if step >= a.steps:
        save_checkpoint(model, a.out / "snapshots" / "organism_final.safetensors",
                        meta={**meta, "step": step + a.step_offset})
        print(f"done: {step} steps; final weights in {a.out / 'snapshots'}")


if __name__ == "__main__":
    main()
