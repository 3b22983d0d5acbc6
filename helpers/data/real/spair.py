"""SPair-71k (Min et al. 2019): semantic keypoint pairs between different instances of a category.

The study scores semantic matching on SPair-71k's test split (appendix C). Nothing is downloaded
here: get ``SPair-71k.tar.gz`` from https://cvlab.postech.ac.kr/research/SPair-71k/ , extract it,
and pass the folder that contains ``PairAnnotation/`` as ``root``. The layout read::

    root/
      JPEGImages/<category>/<imname>.jpg
      PairAnnotation/{trn,val,test}/<pair id>-<src>-<trg>:<category>.json
      Layout/large/{trn,val,test}.txt        (optional: the pair list, one annotation name a line)

Each pair annotation is JSON with (the fields used) ``src_imname``, ``trg_imname``, ``category``,
``src_kps`` / ``trg_kps`` (lists of ``[x, y]``, row k of each is the same keypoint),
``src_bndbox`` / ``trg_bndbox`` (``[x1, y1, x2, y2]``) and optionally ``kps_ids``,
``viewpoint_variation``, ``scale_variation``, ``truncation``, ``occlusion`` (kept in ``meta``).

Keypoints are taken as pixel-centre coordinates (OpenCV: the top-left pixel's centre is (0, 0)).
Images are (optionally) cropped to the union of the object's box and a margin, then resized to
the model's input size; keypoints follow: ``x' = (x - x0 + 0.5) * W' / w - 0.5``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from helpers.data.real.views import inside, to_window
from helpers.data.semantic import SemanticPair

DOWNLOAD_HINT = ("download SPair-71k.tar.gz from https://cvlab.postech.ac.kr/research/SPair-71k/ , "
                 "extract it and pass the folder containing PairAnnotation/ as root")
SPLITS = {"test": "test", "val": "val", "trn": "trn", "train": "trn"}


def spair_annotations(root: str | Path, split: str = "test", category: str | None = None,
                      layout: str = "large") -> list[Path]:
    """The annotation files of ``split`` (in ``Layout/<layout>/<split>.txt`` order when present)."""
    root = Path(root)
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}; got {split!r}")
    ann_dir = root / "PairAnnotation" / SPLITS[split]
    if not ann_dir.is_dir():
        raise FileNotFoundError(f"SPair-71k: {ann_dir} is missing; {DOWNLOAD_HINT}")
    listing = root / "Layout" / layout / f"{SPLITS[split]}.txt"
    if listing.is_file():
        names = [ln.strip() for ln in listing.read_text().splitlines() if ln.strip()]
        files = [ann_dir / (n if n.endswith(".json") else n + ".json") for n in names]
    else:
        files = sorted(ann_dir.glob("*.json"))
    if category is not None:
        files = [f for f in files if f.stem.split(":")[-1] == category]
    return files


def _crop_box(box, size_wh, margin: float) -> tuple[int, int, int, int]:
    x1, y1, x2, y2 = [float(v) for v in box]
    w, h = x2 - x1, y2 - y1
    side = max(w, h) * (1 + 2 * margin)  # square crop, so resizing keeps the aspect ratio
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    x0, y0 = int(round(cx - side / 2)), int(round(cy - side / 2))
    s = int(round(side))
    return x0, y0, x0 + s, y0 + s


def _load_view(path: Path, kps: np.ndarray, box, size_hw, crop: bool, margin: float):
    img = Image.open(path).convert("RGB")
    if crop and box is not None:
        x0, y0, x1, y1 = _crop_box(box, img.size, margin)
    else:
        x0, y0, x1, y1 = 0, 0, img.size[0], img.size[1]
    img = img.crop((x0, y0, x1, y1))  # PIL pads outside the image with black
    w, h = x1 - x0, y1 - y0
    H, W = size_hw
    img = img.resize((W, H), Image.BILINEAR)
    return np.asarray(img, np.uint8), to_window(kps, (x0, y0, w, h), (H, W)).astype(np.float32)


def load_spair(root: str | Path, split: str = "test", size: int | tuple[int, int] = 128,
               category: str | None = None, limit: int | None = None, crop: bool = True,
               margin: float = 0.1, layout: str = "large") -> list[SemanticPair]:
    """SPair-71k pairs as :class:`helpers.data.semantic.SemanticPair` at ``size`` (H, W) pixels.

    Args:
        root: the extracted SPair-71k folder (with ``PairAnnotation/``, ``JPEGImages/``).
        split: "test" (the study's), "val" or "trn".
        size: output image size, an int for square images (the model's input size).
        category: one SPair category ("chair", "car", ...) or None for all.
        limit: at most this many pairs (in the layout's order).
        crop: crop each image to a square around its object box (plus ``margin``) before resizing.

    Keypoints that leave the image after cropping are dropped from both views.
    """
    size_hw = (size, size) if isinstance(size, int) else tuple(size)
    root = Path(root)
    files = spair_annotations(root, split, category, layout)
    if limit is not None:
        files = files[:limit]
    pairs = []
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f"SPair-71k: {f} is listed but missing; {DOWNLOAD_HINT}")
        a = json.loads(f.read_text())
        cat = a.get("category") or f.stem.split(":")[-1]
        src_kps = np.asarray(a["src_kps"], np.float64).reshape(-1, 2)
        trg_kps = np.asarray(a["trg_kps"], np.float64).reshape(-1, 2)
        if len(src_kps) != len(trg_kps):
            raise ValueError(f"{f}: {len(src_kps)} source but {len(trg_kps)} target keypoints")
        im1, k1 = _load_view(root / "JPEGImages" / cat / a["src_imname"], src_kps,
                             a.get("src_bndbox"), size_hw, crop, margin)
        im2, k2 = _load_view(root / "JPEGImages" / cat / a["trg_imname"], trg_kps,
                             a.get("trg_bndbox"), size_hw, crop, margin)
        ok = inside(k1, size_hw) & inside(k2, size_hw)
        meta = {"dataset": "spair71k", "split": split, "category": cat, "annotation": f.name,
                "src_imname": a["src_imname"], "trg_imname": a["trg_imname"]}
        for key in ("kps_ids", "viewpoint_variation", "scale_variation", "truncation", "occlusion"):
            if key in a:
                meta[key] = a[key]
        pairs.append(SemanticPair(np.stack([im1, im2]), k1[ok], k2[ok], meta))
    return pairs
