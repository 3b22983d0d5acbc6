"""The committed full-scale results (``results/``, written by ``data_scripts/run_study.py``) belong to
the shipped weights: a result computed on other weights than the ones the book loads must not sit
beside them as if it were theirs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from helpers import claims
from helpers.models.organism import WEIGHTS_DIR

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted((ROOT / "results" / "organism").glob("*/*/claims-*.json"))


@pytest.mark.skipif(not FILES, reason="no committed organism results (data_scripts/run_study.py writes them)")
def test_committed_organism_results_are_of_the_shipped_weights():
    shipped = claims.checkpoint_tag(WEIGHTS_DIR / "organism_final.safetensors")
    for f in FILES:
        rec = json.loads(f.read_text())
        assert rec["checkpoint"] == shipped == f.parent.parent.name, (
            f"{f} was computed on weights {rec['checkpoint']}, but the shipped organism is {shipped}: rerun "
            "`python data_scripts/run_study.py --out results` (or remove the stale folder)")
        prov = rec.get("provenance", {})
        assert prov.get("commit") and prov.get("scale") == rec["scale"], f"{f} has no provenance"
        assert all(c["verdict"] in claims.VERDICTS for c in rec["claims"])
