"""Checked exercises: a reader sets ``answer``, a check cell calls :func:`check`, which prints
whether the answer is right (or "not attempted" while it is ``None``) without printing the
expected value."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

__all__ = ["check"]


def check(name: str, answer: Any, expected: Any = None, *, rtol: float = 1e-3, atol: float = 1e-6,
          up_to_scale: bool = False, test: Callable[[Any], "bool | str"] | None = None,
          hint: str | None = None) -> bool | None:
    """Compare ``answer`` with ``expected`` (numbers or arrays, to ``rtol``/``atol``) or run
    ``test(answer)`` (True, or a string saying what is wrong). ``up_to_scale`` compares arrays
    after scaling both to unit norm and fixing the sign (for F, E, lines, homogeneous points).

    Prints one line and returns True (right), False (wrong) or None (not attempted).
    """
    if answer is None:
        print(f"{name}: not attempted (set `answer`, then run this cell again)")
        return None
    problem: str | None = None
    if test is not None:
        try:
            verdict = test(answer)
        except Exception as err:  # the reader's answer may have any shape or type
            verdict = f"{type(err).__name__}: {err}"
        if verdict is not True:
            problem = verdict if isinstance(verdict, str) else "not right yet"
    else:
        try:
            a = np.asarray(answer, dtype=np.float64)
            e = np.asarray(expected, dtype=np.float64)
        except (TypeError, ValueError):
            a, e, problem = None, None, f"expected a number or an array, got {type(answer).__name__}"
        if problem is None and a.shape != e.shape:
            problem = f"expected shape {e.shape}, got {a.shape}"
        elif problem is None:
            if up_to_scale:
                a, e = a / max(np.linalg.norm(a), 1e-300), e / np.linalg.norm(e)
                a = a * (1.0 if np.sum(a * e) >= 0 else -1.0)
            if not np.all(np.isfinite(a)):
                problem = "the answer has NaN or inf entries"
            elif not np.allclose(a, e, rtol=rtol, atol=atol):
                problem = "not right yet"
    if problem is None:
        print(f"{name}: correct")
        return True
    print(f"{name}: {problem}" + (f" (hint: {hint})" if hint else ""))
    return False
