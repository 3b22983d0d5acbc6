"""Notebook conventions: every chapter is a synced py:percent/ipynb pair, committed without
outputs, with a papermill `parameters` cell, and listed in the Jupyter Book table of contents (with
the book's markdown pages, book/*.md)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jupytext
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted((ROOT / "book").glob("[0-9][0-9]_*.py"))


def _cells(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


def test_there_are_chapters():
    assert SOURCES, "book/ has no chapters"


@pytest.mark.parametrize("source", SOURCES, ids=[p.stem for p in SOURCES])
def test_pair_in_sync(source: Path):
    paired = source.with_suffix(".ipynb")
    assert paired.exists(), f"{paired.name} is missing: run `jupytext --sync {source.relative_to(ROOT)}`"
    from_py = jupytext.read(source)
    from_ipynb = jupytext.read(paired)
    assert _cells(from_py) == _cells(from_ipynb), (
        f"{source.name} and {paired.name} differ: edit the .py, then `jupytext --sync {source.relative_to(ROOT)}`")


@pytest.mark.parametrize("source", SOURCES, ids=[p.stem for p in SOURCES])
def test_ipynb_has_no_outputs(source: Path):
    nb = json.loads(source.with_suffix(".ipynb").read_text())
    dirty = [i for i, c in enumerate(nb["cells"]) if c["cell_type"] == "code"
             and (c.get("outputs") or c.get("execution_count"))]
    assert not dirty, (f"{source.with_suffix('.ipynb').name} is committed with outputs in cells {dirty}; "
                       "executed copies belong in build/ (re-create it with `jupytext --to ipynb`)")


@pytest.mark.parametrize("source", SOURCES, ids=[p.stem for p in SOURCES])
def test_title_then_parameters_cell(source: Path):
    nb = jupytext.read(source)
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.lstrip().startswith("# "), \
        f"{source.name} must open with a markdown title cell"
    tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, f"{source.name} needs exactly one code cell tagged `parameters` (papermill)"
    assert "SCALE" in tagged[0].source, f"{source.name}: the parameters cell must define SCALE"
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3", \
        f"{source.name}: kernelspec must be python3 so papermill and nbval find the venv's kernel"


def test_toc_lists_every_chapter():
    toc = yaml.safe_load((ROOT / "_toc.yml").read_text())
    listed = [toc["root"]] + [entry["file"] for part in toc.get("parts", [{"chapters": toc.get("chapters", [])}])
                              for entry in part["chapters"]]
    expected = [f"book/{p.stem}" for p in SOURCES]
    chapters = [f for f in listed if re.fullmatch(r"book/[0-9][0-9]_\w+", f)]
    assert chapters == expected, f"_toc.yml lists the chapters {chapters}; the chapters are {expected}"
    pages = [f for f in listed if f not in chapters]
    missing = [f for f in pages if not (ROOT / f"{f}.md").is_file()]
    assert not missing, f"_toc.yml lists {missing}: neither a chapter book/NN_name.py nor a page book/NAME.md"
    assert len(set(listed)) == len(listed), f"_toc.yml lists an entry twice: {listed}"
    unlisted = [f"book/{p.stem}" for p in sorted((ROOT / "book").glob("*.md")) if f"book/{p.stem}" not in pages]
    assert not unlisted, f"{unlisted} are not in _toc.yml (only_build_toc_files: the book would leave them out)"
