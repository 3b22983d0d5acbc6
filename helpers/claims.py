"""The study's claims, checked chapter by chapter, collected for chapter 7's closing table.

Each experiment chapter ends with ``claims.record(chapter, claim, number, verdict, results_dir)``
for every claim of the study it tests; the verdict is computed from the run's numbers (the rule is
part of the claim's wording). Chapter 7 reads them all back with :func:`collect`. The records are
one small JSON file per chapter, written atomically, so re-running one chapter replaces only its
own records.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from .tables import Table

VERDICTS = ("reproduced", "not reproduced", "not testable here")


def verdict(ok: bool | None) -> str:
    """True -> "reproduced", False -> "not reproduced", None -> "not testable here"."""
    return VERDICTS[2] if ok is None else VERDICTS[0] if ok else VERDICTS[1]


def record(chapter: str, rows: list[tuple[str, str, bool | None]], results_dir: str | Path,
           model: str = "", scale: str = "") -> Path:
    """Write ``[(claim, number, ok)]`` of ``chapter`` to ``results_dir/claims-<chapter>.json``."""
    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    payload = {"chapter": chapter, "model": model, "scale": scale,
               "claims": [{"claim": c, "number": n, "verdict": verdict(ok)} for c, n, ok in rows]}
    target = results_dir / f"claims-{chapter}.json"
    fd, tmp = tempfile.mkstemp(dir=results_dir, prefix=".claims-", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(payload, f, indent=1)
    os.replace(tmp, target)
    return target


def collect(results_dir: str | Path) -> list[dict]:
    """Every recorded chapter, in chapter order (an empty list when nothing was recorded)."""
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        return []
    return [json.loads(p.read_text()) for p in sorted(results_dir.glob("claims-*.json"))]


def format_table(records: list[dict], max_rows: int = 12) -> Table:
    """A table: chapter, verdict, claim, the number behind it (plain text as a ``str``, HTML in a
    notebook with the rows after ``max_rows`` folded)."""
    lines, rows = [], []
    for rec in records:
        lines.append(f"chapter {rec['chapter']} ({rec['model']}, SCALE={rec['scale']}):")
        for c in rec["claims"]:
            lines.append(f"  [{c['verdict']}] {c['claim']}: {c['number']}")
            rows.append([rec["chapter"], rec["model"], c["verdict"], c["claim"], c["number"]])
    return Table(rows, ["chapter", "model", "verdict", "claim", "number"], max_rows=max_rows, text="\n".join(lines))
