"""Checked exercises: a reader sets ``answer``, a check cell calls :func:`check`, which prints
whether the answer is right (or "not attempted" while it is ``None``) without printing the
expected value."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

__all__ = ["check", "essential_solution_index", "triangulation_test"]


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


def essential_solution_index(E: Any, pts1: Any, pts2: Any, K1: Any, K2: Any) -> int:
    """The index (0-3), in the order of :func:`helpers.geometry.decompose_essential`, of the pose that
    :func:`helpers.geometry.pose_from_essential` picks by the cheirality test: the expected answer
    of an exercise, computed where the reader does not see it."""
    from helpers import geometry as G

    Rs, ts = G.decompose_essential(np.asarray(E, dtype=np.float64))
    R, t, _ = G.pose_from_essential(np.asarray(E, dtype=np.float64), np.asarray(pts1, dtype=np.float64),
                                    np.asarray(pts2, dtype=np.float64), np.asarray(K1, dtype=np.float64),
                                    np.asarray(K2, dtype=np.float64))
    same = [i for i in range(4) if np.allclose(Rs[i], R) and np.allclose(ts[i], t)]
    return same[0]


def triangulation_test(P1: Any, P2: Any, x1: Any, x2: Any, rtol: float = 1e-6) -> Callable[[Any], "bool | str"]:
    """A ``test`` for :func:`check`: the answer must be the linear (DLT) triangulation ``(3,)`` of
    one match ``x1, x2`` (pixels ``(2,)``) seen by ``P1, P2`` (``(3, 4)``), within ``rtol`` of its
    norm. A wrong answer is told its reprojection errors, never the expected point."""
    from helpers import geometry as G

    P1, P2 = np.asarray(P1, dtype=np.float64), np.asarray(P2, dtype=np.float64)
    x1, x2 = np.asarray(x1, dtype=np.float64).reshape(2), np.asarray(x2, dtype=np.float64).reshape(2)
    expected = G.triangulate_points(P1, P2, x1[None], x2[None])[0]

    def test(answer: Any) -> "bool | str":
        a = np.asarray(answer, dtype=np.float64)
        if a.shape != (3,):
            return f"expected a 3D point of shape (3,), got shape {a.shape}"
        if not np.all(np.isfinite(a)):
            return "the answer has NaN or inf entries"
        if np.linalg.norm(a - expected) <= rtol * np.linalg.norm(expected):
            return True
        errs = []
        for P, x in ((P1, x1), (P2, x2)):
            y = P @ np.append(a, 1.0)
            errs.append(np.linalg.norm(y[:2] / y[2] - x) if y[2] != 0 else np.inf)
        return (f"not the DLT solution yet (your point reprojects {errs[0]:.3g} px and {errs[1]:.3g} px "
                "from the two pixels)")

    return test
