"""Checked exercises: a reader sets ``answer``, a check cell calls :func:`check`, which prints
whether the answer is right (or "not attempted" while it is ``None``) without printing the
expected value."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from helpers import geometry as G
from helpers.experiments import attention as C
from helpers.experiments.knockout import locality_mask
from helpers.scoring import failure_threshold_px
from helpers.stats import binomial_interval

__all__ = ["check", "essential_solution_index", "triangulation_test", "multiple_choice",
           # chapter 3
           "attention_size", "relative_rotation_error_deg", "same_position_rates",
           # chapter 4
           "normalisation_matrix", "mean_root_sampson_normalised", "pixel_singular_value_ratio",
           "largest_drop_layer",
           # chapter 6
           "knockout_masks_test", "removed_attention", "paired_and_unpaired_medians",
           # chapter 7
           "scaled_threshold_px", "chance_head_hits", "failure_rate_interval"]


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


# ---------------------------------------------------------------------------------------------
# multiple-choice questions: the keys live here, out of the reader's page
# ---------------------------------------------------------------------------------------------
_CHOICES = {"3.4": "a", "4.4": "b"}   # chapter.exercise -> the letter of the right option


def multiple_choice(exercise: str) -> Callable[[Any], "bool | str"]:
    """A ``test`` for :func:`check`: the answer is one letter (``"b"``, ``"B"`` or ``"(b)"``) of
    the options of ``exercise`` (``"chapter.number"``, e.g. ``"4.4"``)."""
    key = _CHOICES[exercise]

    def test(answer: Any) -> "bool | str":
        if not isinstance(answer, str) or len(answer.strip().strip("()").strip()) != 1:
            return "answer with one letter, e.g. \"a\""
        return answer.strip().strip("()").strip().lower() == key or "not right yet"

    return test


# ---------------------------------------------------------------------------------------------
# chapter 3: feed-forward models and the hook interface
# ---------------------------------------------------------------------------------------------
def attention_size(image_px: "int | tuple[int, int]", patch_px: int, registers: int, views: int,
                   heads: int) -> tuple[int, int, int]:
    """``(tokens per view, tokens of all views, attention entries of one global block)`` of a
    VGGT-shaped model: per view one camera token, ``registers`` register tokens and one token per
    ``patch_px`` patch of an ``image_px`` (square, or ``(H, W)``) image; a global block attends
    from every token of every view to every token, in each of ``heads`` heads."""
    h, w = (image_px, image_px) if np.isscalar(image_px) else image_px
    per_view = 1 + registers + (int(h) // patch_px) * (int(w) // patch_px)
    tokens = views * per_view
    return per_view, tokens, heads * tokens * tokens


def relative_rotation_error_deg(ext_pred: Any, ext_gt: Any) -> float:
    """The geodesic angle (deg) between the predicted and the true rotation of camera 2 relative to
    camera 1 (``R = R2 R1^T``), from two views' extrinsics ``(2, 3, 4)`` each."""
    P, T = np.asarray(ext_pred, dtype=np.float64), np.asarray(ext_gt, dtype=np.float64)
    Rp = P[1, :, :3] @ P[0, :, :3].T
    Rg = T[1, :, :3] @ T[0, :, :3].T
    c = (np.trace(Rp.T @ Rg) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def same_position_rates(patch_maps: Any) -> list[float]:
    """For each bool patch-correspondence map ``(P, P)`` (source patches x target patches, one grid),
    the fraction of source patches with a match whose matches include their own grid position."""
    rates = []
    for m in patch_maps:
        m = np.asarray(m, dtype=bool)
        has = m.any(1)
        rates.append(float(np.diagonal(m)[has].mean()) if has.any() else float("nan"))
    return rates


# ---------------------------------------------------------------------------------------------
# chapter 4: probing
# ---------------------------------------------------------------------------------------------
def normalisation_matrix(image_hw: tuple[int, int]) -> np.ndarray:
    """``N (3, 3)`` with ``x_n = N x``: ``x_n = (x - c) s``, ``c = ((W-1)/2, (H-1)/2)``,
    ``s = 2 / max(H, W)`` (chapter 4's conditioning)."""
    h, w = (float(v) for v in image_hw)
    s = 2.0 / max(h, w)
    return np.array([[s, 0.0, -s * (w - 1) / 2], [0.0, s, -s * (h - 1) / 2], [0.0, 0.0, 1.0]])


def mean_root_sampson_normalised(Fn: Any, pts1: Any, pts2: Any, image_hw: tuple[int, int]) -> float:
    """The mean over the matches ``pts1, pts2 (M, 2)`` (pixels) of the root Sampson distance (px) of
    ``F_n``, a fundamental matrix in normalised coordinates (``F_px = N^T F_n N``)."""

    N = normalisation_matrix(image_hw)
    F_px = N.T @ np.asarray(Fn, dtype=np.float64) @ N
    d = G.sampson_distance(np.asarray(pts1, dtype=np.float64), np.asarray(pts2, dtype=np.float64), F_px,
                           squared=False)
    return float(np.mean(d))


def pixel_singular_value_ratio(Fn: Any, image_hw: tuple[int, int]) -> float:
    """``sigma3 / sigma1`` of ``F_px = N^T F_n N``: the rank-2 check of a normalised ``F_n`` made
    in pixel coordinates."""
    N = normalisation_matrix(image_hw)
    sv = np.linalg.svd(N.T @ np.asarray(Fn, dtype=np.float64) @ N, compute_uv=False)
    return float(sv[-1] / sv[0])


def largest_drop_layer(curve: Any) -> int:
    """The layer ``l >= 1`` where ``curve[l - 1] - curve[l]`` is largest (the first on ties)."""
    e = np.asarray(curve, dtype=np.float64).reshape(-1)
    if len(e) < 2:
        return 0
    return int(np.argmax(e[:-1] - e[1:])) + 1


# ---------------------------------------------------------------------------------------------
# chapter 6: attention knockout
# ---------------------------------------------------------------------------------------------
def knockout_masks_test(corr: Any, grid: tuple[int, int], block_size: int = 3) -> Callable[[Any], "bool | str"]:
    """A ``test`` for :func:`check`: the answer is ``(image_map, block)``, the bool masks ``(P, P)``
    that the image-map and the block (``block_size`` x ``block_size``) knockouts zero for the
    correspondence map ``corr (P, P)`` on a target ``grid``. A wrong mask is told how many of its
    entries differ, never which."""

    c = np.asarray(corr, dtype=bool)
    expected = {loc: locality_mask(c, loc, tuple(grid), block_size).numpy()
                for loc in ("image_map", "block")}

    def test(answer: Any) -> "bool | str":
        if not isinstance(answer, (tuple, list)) or len(answer) != 2:
            return "expected a pair (image_map, block) of bool arrays"
        problems = []
        for name, loc, mask in zip(("image-map", "block"), expected, answer):
            m = np.asarray(mask)
            if m.shape != c.shape:
                problems.append(f"the {name} mask has shape {m.shape}, not {c.shape}")
                continue
            wrong = int((m.astype(bool) != expected[loc]).sum())
            if wrong:
                problems.append(f"the {name} mask has {wrong} wrong entries")
        return "; ".join(problems) if problems else True

    return test


def removed_attention(block: Any, corr: Any) -> tuple[float, float]:
    """``(image_map, patch)``: the attention (mean over the source patches that have a match) that the
    image-map and the patch knockouts remove from one head's view-1-to-view-2 block ``(P1, P2)``,
    given the correspondence map ``corr (P1, P2)``."""
    a = np.asarray(block, dtype=np.float64)
    c = np.asarray(corr, dtype=bool)
    src = c.any(1)
    if not src.any():
        return float("nan"), float("nan")
    return float(a[src].sum(1).mean()), float((a * c)[src].sum(1).mean())


def paired_and_unpaired_medians(clean: Any, intervened: Any, valid: Any) -> tuple[float, float]:
    """``(median of the per-pair differences, difference of the medians)`` of ``intervened - clean``
    over the pairs where ``valid``."""
    ok = np.asarray(valid, dtype=bool)
    a, b = np.asarray(clean, dtype=np.float64)[ok], np.asarray(intervened, dtype=np.float64)[ok]
    return float(np.median(b - a)), float(np.median(b) - np.median(a))


# ---------------------------------------------------------------------------------------------
# chapter 7: learned priors
# ---------------------------------------------------------------------------------------------
def scaled_threshold_px(width: float) -> float:
    """The study's 10 px failure threshold (set at 518 px) scaled to an image ``width`` px wide:
    :func:`helpers.scoring.failure_threshold_px`, the rule the scorer applies."""
    return float(failure_threshold_px(width))


def chance_head_hits(heads: int, targets: int, patches: int) -> tuple[float, float]:
    """``(expected number of hitting heads, probability that at least one hits)`` when each of
    ``heads`` heads puts its argmax on one of ``patches`` target patches uniformly and
    independently, and ``targets`` of them are true matches."""
    p = targets / patches
    return float(heads * p), float(1.0 - (1.0 - p) ** heads)


def failure_rate_interval(failed: Any, level: float = 0.95, bound: float = 0.1) -> tuple[float, float, int]:
    """``(lo, hi, n)``: the Clopper-Pearson interval (``level``) of the failure rate of the bool
    per-pair ``failed``, and the fewest pairs ``n`` that, with no failure at all, put the interval's
    upper end below ``bound``."""

    f = np.asarray(failed, dtype=bool).reshape(-1)
    lo, hi = binomial_interval(int(f.sum()), len(f), level)
    n = 1
    while binomial_interval(0, n, level)[1] >= bound:
        n += 1
    return lo, hi, n


def patch_map_statistics(patch_map: Any, grid: tuple[int, int], min_distance: int = 2) -> tuple[int, float, int]:
    """Chapter 5, exercise 1: for a bool ``(P1, P2)`` patch map, the number of sources with a valid
    target, the chance level of the argmax rule (mean of ``|targets| / P2`` over them) and the number
    of *displaced* sources (every target at least ``min_distance`` patches away, Chebyshev)."""
    import torch

    m = torch.as_tensor(np.asarray(patch_map, bool))
    displaced = C.displaced_sources(m[None], grid, min_distance)[0]
    return int(C.num_sources(m)), float(C.chance_level(m)), int(C.num_sources(m, displaced))


def symmetry_of(acc_table: Any) -> float:
    """Chapter 5, exercise 2: Pearson correlation of forward and reverse accuracy over the
    (layer, head) cells of a ``(layers, heads, 2)`` table where both are finite."""
    t = np.asarray(acc_table, float)
    a, b = t[..., 0].ravel(), t[..., 1].ravel()
    ok = np.isfinite(a) & np.isfinite(b)
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def held_out_gap(acc_table: Any, select: Any, held: Any) -> tuple[float, float]:
    """Chapter 5, exercise 3: the best head's accuracy on the pairs it was chosen on, and on held-out
    pairs. ``acc_table`` is a :class:`helpers.experiments.attention.HeadAccuracy` with per-pair tallies."""
    chosen = acc_table.subset_pairs(select)
    (layer, head), = chosen.top(1, "12", "displaced")
    return (chosen.value(layer, head, "12", "displaced"),
            acc_table.subset_pairs(held).value(layer, head, "12", "displaced"))
