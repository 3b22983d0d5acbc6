"""What chapter 5's measurements return: per-head and per-layer accuracy tables, as data.

:func:`helpers.experiments.attention.attention_accuracy` returns a :class:`HeadAccuracy` (argmax
attention hit rates per layer, head and direction, with exact chance levels, the same-position
baseline and per-pair tallies for intervals over pairs); :func:`helpers.experiments.attention.feature_accuracy`
a :class:`FeatureAccuracy` (cosine nearest-neighbour hit rates per layer). Both rank, subset, save
and summarise themselves as text; their figures are in :mod:`helpers.viz.attention`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from helpers.data.pairs import DIRECTIONS

__all__ = ["HeadAccuracy", "FeatureAccuracy"]


@dataclass
class HeadAccuracy:
    """Argmax-attention correspondence accuracy per layer, head and direction.

    acc, disp_acc: float ``(layers, heads, 2)`` (last axis: ``directions`` = ("12", "21")), all
        sources / the displaced subset; NaN where no site covers that direction.
    hits, disp_hits: long, same shape. counts, disp_counts: long ``(2,)``: scored source patches.
    chance, disp_chance: float ``(2,)``: exact expected accuracy of a uniformly random target.
    same_position: float ``(2,)``: accuracy of guessing the source's own patch position
        (0 on the displaced subset by construction).
    layers: the model's layer index of each row; heads: head indices.
    """

    acc: Tensor
    disp_acc: Tensor
    hits: Tensor
    disp_hits: Tensor
    counts: Tensor
    disp_counts: Tensor
    chance: Tensor
    disp_chance: Tensor
    same_position: Tensor
    layers: tuple[int, ...]
    heads: tuple[int, ...]
    directions: tuple[str, ...] = DIRECTIONS
    label: str = ""
    num_pairs: int = 0
    per_pair: dict | None = None  # the same tallies per pair (see :meth:`subset_pairs`); None if not kept

    @classmethod
    def from_per_pair(cls, per_pair: dict, covered: Tensor, layers: tuple[int, ...], heads: tuple[int, ...],
                      **fields) -> "HeadAccuracy":
        """The table pooled over per-pair tallies (``hits``/``disp_hits`` ``(N, layers, heads, 2)``,
        ``counts``/``disp_counts``/``same``/``expected``/``disp_expected`` ``(N, 2)``); ``covered``: bool,
        broadcast to ``(layers, heads, 2)``, the cells some site scores (NaN elsewhere); ``fields``: the
        other fields (``label``, ``directions``)."""
        pp = {k: v.sum(0) for k, v in per_pair.items()}
        nan = torch.tensor(math.nan)
        c, dc = pp["counts"].clamp(min=1), pp["disp_counts"].clamp(min=1)
        return cls(acc=torch.where(covered, pp["hits"] / c, nan).float(),
                   disp_acc=torch.where(covered, pp["disp_hits"] / dc, nan).float(), hits=pp["hits"],
                   disp_hits=pp["disp_hits"], counts=pp["counts"], disp_counts=pp["disp_counts"],
                   chance=(pp["expected"] / c).float(), disp_chance=(pp["disp_expected"] / dc).float(),
                   same_position=(pp["same"] / c).float(), layers=layers, heads=heads,
                   num_pairs=len(per_pair["counts"]), per_pair=per_pair, **fields)

    def subset_pairs(self, idx) -> "HeadAccuracy":
        """The table over a subset of the pairs (indices, repeats allowed: a bootstrap resample), from
        the per-pair tallies ``per_pair`` (:meth:`from_per_pair`)."""
        if self.per_pair is None:
            raise ValueError("this HeadAccuracy has no per-pair tallies: recompute it with attention_accuracy")
        idx = torch.as_tensor(idx, dtype=torch.long)
        return self.from_per_pair({k: v[idx] for k, v in self.per_pair.items()}, torch.isfinite(self.acc),
                                  self.layers, self.heads, directions=self.directions, label=self.label)

    def pair_hits(self, layer: int, head: int, direction: str = "12", subset: str = "all") -> tuple[Tensor, Tensor]:
        """Per-pair hits and scored sources ``(N,)``, ``(N,)`` of one head (for intervals over pairs)."""
        if self.per_pair is None:
            raise ValueError("this HeadAccuracy has no per-pair tallies: recompute it with attention_accuracy")
        i, h, k = self.layers.index(layer), self.heads.index(head), self.directions.index(direction)
        hits = self.per_pair["hits" if subset == "all" else "disp_hits"][:, i, h, k]
        return hits, self.per_pair["counts" if subset == "all" else "disp_counts"][:, k]

    def _table(self, subset: str) -> Tensor:
        if subset not in ("all", "displaced"):
            raise ValueError(f"subset must be 'all' or 'displaced'; got {subset!r}")
        return self.acc if subset == "all" else self.disp_acc

    def scores(self, direction: str = "12", subset: str = "all") -> Tensor:
        """``(layers, heads)`` accuracy of one direction, or of both: "mean" (NaN-aware) or "min"."""
        t = self._table(subset)
        if direction in ("mean", "both"):
            return t.nanmean(-1)
        if direction == "min":
            return torch.nan_to_num(t, nan=-1.0).amin(-1)
        return t[..., self.directions.index(direction)]

    def top(self, k: int = 5, direction: str = "mean", subset: str = "all") -> list[tuple[int, int]]:
        """The ``k`` best ``(layer, head)`` pairs (model layer index, head index), best first.

        direction: "12", "21", "mean" (of both directions) or "min" (worst direction).
        """
        s = torch.nan_to_num(self.scores(direction, subset), nan=-1.0)
        order = torch.argsort(s.flatten(), descending=True, stable=True)[:k]
        return [(self.layers[i // len(self.heads)], self.heads[i % len(self.heads)])
                for i in order.tolist()]

    def value(self, layer: int, head: int, direction: str = "12", subset: str = "all") -> float:
        """Accuracy of one head; direction "12", "21", "mean" or "min"."""
        return float(self.scores(direction, subset)[self.layers.index(layer), self.heads.index(head)])

    def per_layer(self, reduce: str = "max", subset: str = "all") -> Tensor:
        """``(layers, 2)``: the best ("max") or average ("mean") head of each layer."""
        t = self._table(subset)
        return t.amax(1) if reduce == "max" else t.nanmean(1)

    def layer_scores(self, subset: str = "all", direction: str = "mean") -> Tensor:
        """``(layers,)``: the best head of each layer, heads ranked as in :meth:`top`."""
        return torch.nan_to_num(self.scores(direction, subset), nan=-1.0).amax(1)

    def best(self, subset: str = "all", direction: str = "mean") -> tuple[int, int, float]:
        """``(layer, head, score)`` of the best head (score as :meth:`top` ranks it)."""
        (layer, head), = self.top(1, direction, subset)
        return layer, head, self.value(layer, head, direction, subset)

    def symmetry(self, subset: str = "all") -> float:
        """Pearson correlation of forward and reverse accuracy over all (layer, head) cells."""
        t = self._table(subset)
        a, b = t[..., 0].flatten(), t[..., 1].flatten()
        ok = torch.isfinite(a) & torch.isfinite(b)
        if ok.sum() < 2:
            return math.nan
        return float(torch.corrcoef(torch.stack([a[ok], b[ok]]))[0, 1])

    def save(self, path) -> None:
        """Write the table to ``path`` (``torch.save`` of a plain dict of tensors and tuples)."""
        torch.save({k: getattr(self, k) for k in self.__dataclass_fields__}, path)

    @classmethod
    def load(cls, path) -> "HeadAccuracy":
        return cls(**torch.load(path, weights_only=False))

    def summary(self, k: int = 5, direction: str = "mean", subset: str = "all") -> str:
        """Text table of the top ``k`` heads with both directions and the chance levels."""
        lines = [f"{self.label or 'model'}: {self.num_pairs} pairs, scored sources "
                 f"F {int(self.counts[0])} / R {int(self.counts[1])} "
                 f"(displaced F {int(self.disp_counts[0])} / R {int(self.disp_counts[1])})",
                 f"chance F {float(self.chance[0]):.4f} R {float(self.chance[1]):.4f}; "
                 f"displaced chance F {float(self.disp_chance[0]):.4f} R {float(self.disp_chance[1]):.4f}; "
                 f"same-position guess F {float(self.same_position[0]):.3f} R {float(self.same_position[1]):.3f}",
                 f"{'layer':>5} {'head':>4} {'acc F':>7} {'acc R':>7} {'disp F':>7} {'disp R':>7} {'x chance':>8}"]
        for layer, head in self.top(k, direction, subset):
            i, h = self.layers.index(layer), self.heads.index(head)
            a, dsp = self.acc[i, h], self.disp_acc[i, h]
            ratio = float(torch.nanmean(a / self.chance))
            lines.append(f"{layer:>5} {head:>4} {float(a[0]):7.3f} {float(a[1]):7.3f} "
                         f"{float(dsp[0]):7.3f} {float(dsp[1]):7.3f} {ratio:8.1f}")
        return "\n".join(lines)


@dataclass
class FeatureAccuracy:
    """Cosine nearest-neighbour matching of ``layers.{i}.hook_features`` per layer and direction.

    acc: float ``(layers, 2)``; hits long ``(layers, 2)``; counts long ``(2,)``; chance float
    ``(2,)`` (exact, for the dilated map); same_position float ``(2,)``: the trivial guess "the
    source's own position" under the same radius rule; disp_acc / disp_counts / disp_chance: the
    same on the displaced subset (matches >= 2 patches from the source's position); radius and
    metric of the hit rule.
    """

    acc: Tensor
    hits: Tensor
    counts: Tensor
    chance: Tensor
    layers: tuple[int, ...]
    radius: float
    metric: str
    same_position: Tensor | None = None
    disp_acc: Tensor | None = None
    disp_counts: Tensor | None = None
    disp_chance: Tensor | None = None
    directions: tuple[str, ...] = DIRECTIONS
    label: str = ""
    num_pairs: int = 0

    def best_layer(self, direction: str = "mean", subset: str = "all") -> int:
        t = self.acc if subset == "all" else self.disp_acc
        s = t.mean(-1) if direction == "mean" else t[:, self.directions.index(direction)]
        return self.layers[int(torch.nan_to_num(s, nan=-1).argmax())]
