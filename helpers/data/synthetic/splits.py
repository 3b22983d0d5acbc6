"""The synthetic splits, rendered on demand (deterministic) and cached on disk when asked.

``synthetic_split("test", scale="ci")`` renders the split's pairs (a few seconds at ci scale);
with ``root`` it reads what ``data_scripts/make_synthetic.py`` wrote there, rendering and adding
whatever is missing. Layout under ``root``:

    root/<split>/<pair_id>.npz       one PairSample each (deterministic bytes)
    root/<split>/manifest.json       {"files": {name: sha256}, "scale": ..., "seed": ..., ...}
    root/<split>_triplets/...        the same for triplets (``synthetic_triplets``)

Different scales/resolutions/seeds are different datasets: the manifest records them and a
mismatch raises instead of silently mixing data.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from helpers.data.pairs import PairSample, sha256, write_json_atomic
from helpers.data.synthetic import scenes

__all__ = ["synthetic_split", "synthetic_triplets", "render_spec", "render_triplet_spec", "write_split"]

_MEMO: dict = {}


def render_spec(spec: dict) -> PairSample:
    return scenes.render_pair(**spec)


def render_triplet_spec(spec: dict) -> scenes.TripletSample:
    return scenes.render_triplet(**spec)


def _kind(kind):
    """(specs function, id key, renderer, folder suffix, loader) of ``"pairs"`` or ``"triplets"``."""
    if kind == "pairs":
        return scenes.split_specs, "pair_id", render_spec, "", PairSample.from_npz
    if kind == "triplets":
        return scenes.triplet_specs, "triplet_id", render_triplet_spec, "_triplets", scenes.TripletSample.from_npz
    raise ValueError(f"kind must be 'pairs' or 'triplets', got {kind!r}")


def _manifest_header(split, scale, seed, resolution):
    res = scenes.SCALES[scale]["resolution"] if resolution is None else resolution
    return {"format": "helpers.data.PairSample npz v1", "split": split, "scale": scale,
            "seed": int(seed), "resolution": res}


def write_split(root, split: str, scale: str = "ci", seed: int = 0, resolution=None,
                workers: int = 1, progress: bool = True, verify: bool = False, kind: str = "pairs",
                supersample: int | None = 1) -> dict:
    """Render ``split`` into ``root/<split>/`` (``root/<split>_triplets/`` for triplets): atomic
    files, resumable, sha256 manifest.

    A sample whose file is listed in the manifest (and, with ``verify``, matches its checksum) is
    skipped, so an interrupted run picks up where it stopped. ``supersample=None`` takes the
    folder's (readers do not need to know it). Returns the manifest.
    """
    specs_fn, id_key, render_fn, suffix, _ = _kind(kind)
    out = Path(root) / (split + suffix)
    out.mkdir(parents=True, exist_ok=True)
    mpath = out / "manifest.json"
    header = _manifest_header(split, scale, seed, resolution)
    header["kind"] = kind
    if supersample is None:  # whatever the folder was written with
        supersample = json.loads(mpath.read_text()).get("supersample", 1) if mpath.is_file() else 1
    if supersample != 1:
        header["supersample"] = int(supersample)
    manifest = json.loads(mpath.read_text()) if mpath.is_file() else dict(header, files={})
    defaults = {"kind": "pairs", "supersample": 1}
    for k in sorted(set(header) | {"supersample"}):
        v, got = header.get(k, defaults.get(k)), manifest.get(k, defaults.get(k))
        if got != v:
            raise ValueError(f"{mpath} was written with {k}={got!r}, asked for {v!r}: "
                             "use another --out folder")
    specs = specs_fn(split, scale, seed=seed, resolution=resolution)
    if supersample != 1:
        specs = [dict(sp, supersample=int(supersample)) for sp in specs]
    todo = []
    for spec in specs:
        name = spec[id_key] + ".npz"
        f = out / name
        done = name in manifest["files"] and f.is_file()
        if done and verify:
            done = sha256(f) == manifest["files"][name]
        if not done:
            todo.append(spec)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=f"{split + suffix} ({scale})",
                   unit=kind[:-1])
    for i, (spec, sample) in enumerate(_render_many(todo, workers, render_fn)):
        name = spec[id_key] + ".npz"
        sample.to_npz(out / name)
        manifest["files"][name] = sha256(out / name)
        if i % 20 == 19 or i == len(todo) - 1:
            write_json_atomic(mpath, manifest)  # checkpoint: a kill loses at most 20 entries
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    manifest["files"] = dict(sorted(manifest["files"].items()))
    manifest["num_" + kind] = len(specs)
    write_json_atomic(mpath, manifest)
    return manifest


def _render_many(specs, workers, render_fn=render_spec):
    if workers <= 1 or len(specs) < 4:
        for s in specs:
            yield s, render_fn(s)
        return
    import multiprocessing as mp
    ctx = mp.get_context("fork") if hasattr(os, "fork") else mp.get_context()
    with ctx.Pool(workers) as pool:
        for s, sample in zip(specs, pool.imap(render_fn, specs, chunksize=2)):
            yield s, sample


def synthetic_split(split: str, scale: str = "ci", root=None, resolution=None, seed: int = 0,
                    workers: int = 1, progress: bool = False) -> list[PairSample]:
    """The pairs of ``split`` (``helpers.data.synthetic.scenes.SPLITS``) as PairSamples.

    scale: ``"ci"`` (one instance per category and split, one pair per configuration, 112 px:
    seconds on a CPU) or ``"full"`` (the study's counts, 5 pairs per configuration, 224 px).
    root: a folder to read from / cache to (``data_scripts/make_synthetic.py --out``); None
    renders in memory (memoised for the session). resolution overrides the scale's default.
    """
    key = (split, scale, None if root is None else str(root), str(resolution), seed)
    if root is None:
        if key not in _MEMO:
            while len(_MEMO) >= 4:  # keep a few splits in memory
                _MEMO.pop(next(iter(_MEMO)))
            _MEMO[key] = [render_spec(s) for s in scenes.split_specs(split, scale, seed=seed, resolution=resolution)]
        return list(_MEMO[key])
    write_split(root, split, scale, seed, resolution, workers=workers, progress=progress, supersample=None)
    out = Path(root) / split
    return [PairSample.from_npz(out / (s["pair_id"] + ".npz"))
            for s in scenes.split_specs(split, scale, seed=seed, resolution=resolution)]


def synthetic_triplets(split: str, scale: str = "ci", root=None, resolution=None, seed: int = 0,
                       workers: int = 1, progress: bool = False) -> list:
    """The triplets of ``split`` (``helpers.data.synthetic.scenes.triplet_specs``) as TripletSamples; ``root``
    as :func:`synthetic_split` (files under ``root/<split>_triplets/``)."""
    specs = scenes.triplet_specs(split, scale, seed=seed, resolution=resolution)
    if root is None:
        return [render_triplet_spec(s) for s in specs]
    write_split(root, split, scale, seed, resolution, workers=workers, progress=progress, kind="triplets",
                supersample=None)
    folder = Path(root) / (split + "_triplets")
    return [scenes.TripletSample.from_npz(folder / (s["triplet_id"] + ".npz")) for s in specs]
