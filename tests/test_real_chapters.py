"""Chapters 4, 5 and 6 on real data, end to end: the Middlebury temple ring (no depth: SIFT matches
verified by the ground-truth F) and scikit-image's motorcycle pair (dense correspondences from its
disparity map) are converted into the pair format and run through the chapters at SCALE="ci".

The motorcycle run of chapter 5 is the README's own commands, executed exactly as written from the
repository's root (papermill ``--cwd book``). About three minutes in all (five chapter runs).
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT / "data_scripts"))

import convert_middlebury  # noqa: E402
import run_book  # noqa: E402

TEMPLE = "data/middlebury_temple_sparse_ring"


def outputs(nb_path: Path) -> str:
    """Every printed / plain-text output of an executed notebook, joined."""
    nb = json.loads(Path(nb_path).read_text())
    text = []
    for cell in nb["cells"]:
        for o in cell.get("outputs", []):
            t = o.get("text") or o.get("data", {}).get("text/plain") or ""
            text.append("".join(t) if isinstance(t, list) else t)
    return "\n".join(text)


@pytest.fixture(scope="module")
def converted(shared_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("real")
    assert convert_middlebury.main(["--out", str(out), "--motorcycle", "--temple", str(shared_dir / TEMPLE),
                                    "--per-bin", "3"]) == 0
    return out


def run_chapter(chapter: str, data: Path, tmp: Path) -> str:
    out = tmp / f"{chapter}_{data.name}"
    run_book.execute(out, "ci", [chapter], [("DATA", str(data)), ("RESULTS", str(tmp / "results"))])
    (nb,) = out.glob(f"{chapter}_*.ipynb")
    return outputs(nb)


def probe_table(text: str) -> dict[str, list[float]]:
    """Chapter 4's per-layer table of median test errors: ``{probe: [px per layer]}``."""
    header = re.search(r"^layer((?:\s+\w+)+)\s+\(median root Sampson", text, re.M)
    names = header.group(1).split()
    rows = re.findall(r"^\s*(\d+)((?:\s+[\d.]+){%d})\s*$" % len(names), text[header.end():], re.M)
    cols = list(zip(*[[float(v) for v in r[1].split()] for r in rows]))
    return dict(zip(names, map(list, cols)))


def test_probing_on_real_pairs(converted, tmp_path):
    for scene, kind in (("temple_ring", "SIFT matches verified by the ground-truth F"),
                        ("motorcycle", "from the ground-truth disparity map")):
        text = run_chapter("04", converted / scene, tmp_path)
        n = int(re.search(r"test: (\d+) real pairs; ground-truth F from the calibration; correspondences: (.*)",
                          text).group(1))
        assert kind in text and n >= 3
        assert "train: synthetic (rendered)" in text and "triplets skipped" in text
        gt = re.search(r"real test pairs; ground-truth F on their correspondences: median ([\d.]+) px, max ([\d.]+) px", text)
        # real matches sit on the calibration's epipolar lines: < 1 px at 640 px is < 0.2 px at 96 px
        assert float(gt.group(2)) < 0.25, gt.group(0)
        table = probe_table(text)
        assert {"mlp", "linear", "shuffled", "random_weights"} <= set(table) and len(table["mlp"]) == 8
        assert all(0 < v < 100 for col in table.values() for v in col)
        assert re.search(r"angle bin\s+pairs", text)
        assert ("0 (parallel)" in text) == (scene == "motorcycle")
        assert f"claims decided on {n} real test pairs of 1 scene(s) from {scene}" in text


def test_attention_on_temple_ring(converted, tmp_path):
    text = run_chapter("05", converted / "temple_ring", tmp_path)
    assert "ground-truth correspondences: SIFT matches verified by the ground-truth F (< 1 px Sampson)" in text
    m = re.search(r"organism: (\d+) pairs, scored sources F (\d+) / R (\d+) \(displaced F (\d+)", text)
    assert int(m.group(1)) >= 3 and int(m.group(4)) > 0
    chance = float(re.search(r"organism: .*\nchance F ([\d.]+)", text).group(1))
    top = re.search(r"layer head\s+acc F.*\n\s+\d+\s+\d+\s+([\d.]+)", text)
    assert float(top.group(1)) > 3 * chance   # the shipped organism matches real patches far above chance
    assert re.search(r"^\s+angle pairs", text, re.M) and "(15, 30]" in text
    assert "ch05 matching heads exist" in text


def test_knockout_on_temple_ring(converted, tmp_path):
    """Chapter 6 on real pairs: heads chosen on the real correspondences, knocked out, scored against
    the calibration; one scene is too few independent scenes to decide a claim."""
    text = run_chapter("06", converted / "temple_ring", tmp_path)
    assert "ground-truth correspondences: SIFT matches verified by the ground-truth F (< 1 px Sampson)" in text
    m = re.search(r"organism: (\d+) test pairs \((.*)\) from 1 scenes", text)
    assert int(m.group(1)) >= 3 and "(15, 30]" in m.group(2)   # angle bins; no 50 mm lens on real data
    clean = float(re.search(r"clean median Sampson error ([\d.]+) px over (\d+) valid", text).group(1))
    assert 0 < clean < 100
    assert re.search(r"whole_head\s+12\s+matching \(one layer\)", text)
    assert "1 independent scenes: too few to decide" in text and "[reproduced]" not in text


def test_readme_commands_run_from_the_root():
    """The README's real-data commands, exactly as written, from the repository's root."""
    readme = (ROOT / "README.md").read_text()
    convert = next(line for line in readme.splitlines()
                   if line.startswith(".venv/bin/python data_scripts/convert_middlebury.py") and "--motorcycle" in line)
    chapter = next(line for line in readme.splitlines()
                   if line.startswith(".venv/bin/papermill book/05_") and "motorcycle" in line)
    assert "--cwd book" in chapter
    if not (ROOT / ".venv/bin/papermill").is_file():
        pytest.skip("the README's commands use the project's .venv (scripts/setup_env.sh makes it)")
    for cmd in (convert, chapter):
        r = subprocess.run(shlex.split(cmd), cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{cmd}\n{r.stderr[-3000:]}"
    out = ROOT / shlex.split(chapter)[2]   # papermill INPUT OUTPUT: OUTPUT relative to the root
    text = outputs(out)
    assert "ground-truth correspondences: dense, from the ground-truth disparity map" in text
    m = re.search(r"organism: 3 pairs, scored sources F (\d+)", text)
    assert m and int(m.group(1)) > 100
    chance = float(re.search(r"organism: .*\nchance F ([\d.]+)", text).group(1))
    top = float(re.search(r"layer head\s+acc F.*\n\s+\d+\s+\d+\s+([\d.]+)", text).group(1))
    assert top > 10 * chance
    assert "0 (parallel)" in text and "claims skipped on motorcycle" in text
