"""Run the study's experiments (chapters 4-7) for one model and checkpoint, and keep the verdicts with
their provenance.

Each chapter is executed with papermill (``scripts/run_book.py``'s runner) at ``--scale`` with
``RESULTS`` pointing at ``--out``; the chapter writes
``OUT/<model>/<checkpoint sha256[:12]>/<dataset>/claims-NN.json`` (helpers.claims.record), and this
script adds the provenance: the git commit, the scale, the seed, the wall time and when it ran. A
chapter whose claims file already holds this commit's results at this scale is skipped, so an
interrupted run resumes where it stopped. The executed notebooks go to ``OUT/.../notebooks/`` (not
committed; the JSON files are).

    python data_scripts/run_study.py --out results                     # the shipped organism, full scale
    python data_scripts/run_study.py --out results --model vggt --checkpoint ~/weights/vggt/model.pt \\
        --device cuda
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

CHAPTERS = ("04", "05", "06", "07")


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def checkpoint_file(model: str, checkpoint: str | None) -> Path | None:
    """The weights file a chapter loads for ``model``/``checkpoint`` (the organism's shipped final by default)."""
    if checkpoint is not None:
        return Path(checkpoint).expanduser()
    if model == "organism":
        from helpers.models.organism import WEIGHTS_DIR

        return WEIGHTS_DIR / "organism_final.safetensors"
    return None


def add_provenance(path: Path, **fields) -> None:
    data = json.loads(path.read_text())
    data["provenance"] = fields
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".claims-", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "results")
    ap.add_argument("--model", default="organism")
    ap.add_argument("--checkpoint", default=None, help="local weights (default: the organism's shipped final)")
    ap.add_argument("--scale", default="full", choices=("ci", "full"))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chapters", nargs="*", default=list(CHAPTERS))
    ap.add_argument("--force", action="store_true", help="rerun chapters that already have results")
    a = ap.parse_args(argv)
    import run_book
    from helpers import claims

    weights = checkpoint_file(a.model, a.checkpoint)
    if weights is not None and not weights.is_file():
        raise SystemExit(f"checkpoint not found: {weights}")
    tag = claims.checkpoint_tag(weights)
    folder = claims.results_folder(a.out.resolve(), a.model, tag, "synthetic")
    commit = git_commit()
    params = [("MODEL", a.model), ("SCALE", a.scale), ("DEVICE", a.device), ("SEED", str(a.seed)),
              ("RESULTS", str(a.out.resolve()))]
    if a.checkpoint is not None:
        params.append(("CHECKPOINT", str(weights)))
    for ch in a.chapters:
        target = folder / f"claims-{ch}.json"
        if target.exists() and not a.force:
            prov = json.loads(target.read_text()).get("provenance", {})
            if prov.get("commit") == commit and prov.get("scale") == a.scale:
                print(f"[study] chapter {ch}: results of this commit exist ({target}); skipped")
                continue
        t0 = time.time()
        print(f"[study] chapter {ch}: {a.model} ({tag}) at SCALE={a.scale} on {a.device}", flush=True)
        run_book.execute(folder / "notebooks", None, [ch], params)
        if not target.exists():
            raise SystemExit(f"chapter {ch} ran but wrote no {target}")
        add_provenance(target, commit=commit, scale=a.scale, seed=a.seed, device=a.device,
                       wall_s=round(time.time() - t0, 1), checkpoint_file=weights.name if weights else None,
                       created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        print(f"[study] chapter {ch}: {time.time() - t0:.0f} s -> {target}", flush=True)
    records = claims.collect(a.out.resolve(), a.model, tag, "synthetic")
    print(claims.format_table(claims.book_verdicts(records)))


if __name__ == "__main__":
    main()
