"""Tables that read well in the book and in a terminal.

:class:`Table` is a ``str`` (the plain-text table, so ``print``, ``in`` and file writes work as
before) that Jupyter shows as an HTML table: the first ``max_rows`` rows, the rest folded behind
a "show the other N rows" toggle (an HTML ``<details>`` element, no script needed, so it works in the
static HTML book), scrolled sideways rather than run off the page when it is wide.

    >>> t = Table([["organism", "small", 4.46]], ["method", "config", "rot med"])
    >>> print(t)        # plain text (tabulate)
    >>> t               # last expression of a notebook cell: the HTML table
"""

from __future__ import annotations

import html
from typing import Sequence

__all__ = ["Table"]


class Table(str):
    """A plain-text table (``str``) with an HTML view for notebooks.

    Args:
        rows: the body, one sequence of cell values per row (numbers are formatted by the caller).
        header: column names.
        max_rows: rows shown before the fold in HTML (the text view always has them all).
        caption: optional line shown above the HTML table.
        text: the plain-text form; default ``tabulate(rows, header, "simple")``.
    """

    def __new__(cls, rows: Sequence[Sequence], header: Sequence[str], max_rows: int = 12,
                caption: str | None = None, text: str | None = None,
                row_classes: Sequence[str] | None = None) -> "Table":
        if text is None:
            from tabulate import tabulate

            text = tabulate([list(r) for r in rows], list(header), tablefmt="simple")
        self = super().__new__(cls, text)
        self.rows = [list(r) for r in rows]
        self.header = list(header)
        self.max_rows = int(max_rows)
        self.caption = caption
        self.row_classes = list(row_classes) if row_classes is not None else [""] * len(self.rows)
        if len(self.row_classes) != len(self.rows):
            raise ValueError(f"{len(self.row_classes)} row classes for {len(self.rows)} rows")
        for r in self.rows:
            if len(r) != len(self.header):
                raise ValueError(f"a row has {len(r)} cells but the header has {len(self.header)}: {r}")
        return self

    def _html_table(self, rows: list[list], classes: list[str]) -> str:
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in self.header)
        body = "".join((f'<tr class="{html.escape(k)}">' if k else "<tr>")
                       + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r, k in zip(rows, classes))
        return f'<table class="book-table"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'

    def _repr_html_(self) -> str:
        parts = ['<div class="book-table-wrap" style="overflow-x:auto">']
        if self.caption:
            parts.append(f'<p class="book-table-caption">{html.escape(self.caption)}</p>')
        m = self.max_rows
        parts.append(self._html_table(self.rows[:m], self.row_classes[:m]))
        if self.rows[m:]:
            parts.append(f"<details><summary>show the other {len(self.rows) - m} rows</summary>"
                         f"{self._html_table(self.rows[m:], self.row_classes[m:])}</details>")
        parts.append("</div>")
        return "".join(parts)

    def __repr__(self) -> str:  # the cell's text/plain output: the table, not a quoted string
        return str.__str__(self)
