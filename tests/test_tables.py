"""helpers.tables.Table: a str for print and tests, folded HTML for the book."""

from __future__ import annotations

import pytest

from helpers.tables import Table


def test_table_is_its_text_and_folds_long_html():
    rows = [[f"m{i}", i, f"{i / 3:.2f}"] for i in range(20)]
    t = Table(rows, ["method", "n", "err <px>"], max_rows=12)
    assert isinstance(t, str) and "m19" in t and repr(t) == str(t)  # text view keeps every row
    page = t._repr_html_()
    shown, folded = page.split("<details>")
    assert shown.count("<tr>") == 1 + 12 and "m11" in shown and "m12" not in shown
    assert "show the other 8 rows" in folded and folded.count("<tr>") == 1 + 8 and "m19" in folded
    assert "err &lt;px&gt;" in page  # escaped, not markup


def test_short_table_has_no_fold_and_custom_text():
    t = Table([["a", 1]], ["x", "y"], text="x=a y=1")
    assert t == "x=a y=1" and "<details>" not in t._repr_html_()


def test_row_length_mismatch_is_an_error():
    with pytest.raises(ValueError, match="2 cells but the header has 3"):
        Table([["a", 1]], ["x", "y", "z"])


def test_row_classes_reach_the_html_and_must_match_the_rows():
    t = Table([["a", 1], ["b", 2]], ["x", "y"], row_classes=["good", ""])
    assert '<tr class="good"><td>a</td>' in t._repr_html_() and "<tr><td>b</td>" in t._repr_html_()
    with pytest.raises(ValueError, match="1 row classes for 2 rows"):
        Table([["a", 1], ["b", 2]], ["x", "y"], row_classes=["good"])
