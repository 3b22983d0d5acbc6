"""Models whose mechanism is known, for testing the book's verdict rules end to end.

A rule that decides "the model matches patches and computes its cameras from the matches" must say
"reproduced" on a model built to do exactly that, and must never say it on a model that cannot.
This module has both kinds, behind the book's hook interface (:mod:`helpers.models.hooks`), so the
chapters' own pipelines (probing, attention accuracy, knockout) run on them unchanged:

* :class:`PlantedModel`: a small camera-token model whose mechanism is planted by hand. In one
  chosen layer (``plant_layer``) the chosen heads (``plant_heads``) attend from every patch of one
  view to its ground-truth corresponding patches in the other view (the pairs' depth and cameras
  are given to the model by :meth:`PlantedModel.plant`, which registers the samples it will see).
  The model then *reads the correspondences off that attention pattern*, after any hook edited it:
  the attention-weighted mean of the other view's patch centres is a row's match, kept where the
  row's mass on the other view passes a threshold and the two directions agree (mutual matches).
  The normalised 8-point algorithm on those matches (:func:`helpers.geometry.eight_point`) gives F,
  the essential matrix and the relative pose (:func:`helpers.geometry.pose_from_essential`); the
  second view's camera token carries that pose and F from the planted layer on (before it: a fixed
  prior pose), and the predicted cameras are decoded from the last layer's camera token. Every other
  head attends by random fixed query/key projections of the patches' colours and positions, and
  nothing reads those heads. So: knocking out the planted heads' cross-view attention really
  destroys the cameras (the prior pose is left), knocking out other heads does nothing, and a probe
  can read F from the camera token only from the planted layer on.
* :class:`IgnoresViewTwo`: a wrapper that feeds view 1 in place of view 2 to any model, so that its
  output cannot depend on what view 2 shows (a null model for every causal claim).

The random-weights twin of a planted model (:func:`helpers.models.random_weights_like`, which calls
:meth:`PlantedModel._init_weights`) has no planted heads: its attention is all random, its cameras
are the prior. ``PlantedModel()`` (or :func:`load_planted`) builds the default planted model (register pairs
with ``model.plant(samples)`` before running it).
"""

from __future__ import annotations

import hashlib
import math
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from helpers import geometry
from helpers.data.pairs import patch_correspondences
from helpers.models.hooks import AttentionSite, HookedModel, HookPoint, LayerHooks, Prediction, check_views
from helpers.models.pose_encoding import mat_to_quat, quat_to_mat

__all__ = ["PlantedModel", "IgnoresViewTwo", "load_planted"]

PRIOR_T = (0.0, 0.0, -1.0)  # the prior pose of view 2: the identity rotation, a step forward


def _view_key(image: Tensor) -> str:
    """A fingerprint of one view ``(3, H, W)`` in [0, 1] (its uint8 pixels): how a view is recognised."""
    u8 = (image.detach().float().cpu().clamp(0, 1) * 255).round().to(torch.uint8)
    return hashlib.sha1(u8.numpy().tobytes()).hexdigest()


class _Attention(nn.Module):
    """Holds the block's pattern hook point (``blocks.{i}.attn.hook_pattern``)."""

    def __init__(self) -> None:
        super().__init__()
        self.hook_pattern = HookPoint()


class _Block(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.attn = _Attention()


class PlantedModel(HookedModel):
    """A camera-token model with matching heads planted in layer ``plant_layer`` (module docstring).

    Token layout per view: ``[camera, patches (row-major)]`` (``patch_start = 1``); one global
    attention site per layer over both views' tokens, ``(B, num_heads, 2T, 2T)``.

    Args:
        num_layers, num_heads: the model's shape (layers 0..L-1, each one global attention).
        plant_layer: the layer whose ``plant_heads`` attend to the true correspondences.
        plant_heads: the planted heads of that layer: the first a fine matcher (bilinear attention on
            the four patches around the true match: its weighted mean is the match), the second (if
            given) a coarse one (uniform on the 5x5 neighbourhood of the corresponding patches, without
            them). A patch-level knockout removes most of the fine head's attention and leaves the
            coarse head's; a 5x5 block knockout removes both.
        dim: camera-token width (half carries the 9-d pose encoding, half the 9 entries of F, each
            through a fixed random linear map and a tanh).
        patch_size: pixels per patch; image_size: the nominal input side.
        seed: the random projections.
    """

    def __init__(self, num_layers: int = 8, num_heads: int = 4, plant_layer: int = 3,
                 plant_heads: Sequence[int] = (1, 2), dim: int = 32,
                 patch_size: int = 8, image_size: int = 64, seed: int = 0) -> None:
        super().__init__()
        if not 0 <= plant_layer < num_layers:
            raise ValueError(f"plant_layer {plant_layer} is not a layer of a {num_layers}-layer model")
        if any(not 0 <= h < num_heads for h in plant_heads):
            raise ValueError(f"plant_heads {tuple(plant_heads)} must be heads 0..{num_heads - 1}")
        if dim < 18 or dim % 2:
            raise ValueError(f"dim must be even and >= 18 (two 9-d codes); got {dim}")
        self.num_layers, self.num_heads, self.patch_size, self.image_size = num_layers, num_heads, patch_size, image_size
        self.plant_layer, self.plant_heads = int(plant_layer), tuple(plant_heads)
        g = torch.Generator().manual_seed(seed)
        d = 8  # query/key width of the random heads
        # (parameters, so that a random-weights twin re-draws them; nothing trains them)
        self.w_query = nn.Parameter(torch.randn(num_layers, num_heads, 5, d, generator=g), requires_grad=False)
        self.w_key = nn.Parameter(torch.randn(num_layers, num_heads, 5, d, generator=g), requires_grad=False)
        self.w_pose = nn.Parameter(torch.randn(dim // 2, 9, generator=g) / 3, requires_grad=False)
        self.w_f = nn.Parameter(torch.randn(dim // 2, 9, generator=g) / 3, requires_grad=False)
        self.w_feat = nn.Parameter(torch.randn(5, dim, generator=g), requires_grad=False)
        self.blocks = nn.ModuleList(_Block() for _ in range(num_layers))
        self.layers = nn.ModuleList(LayerHooks() for _ in range(num_layers))
        self._views: dict[str, tuple[int, int]] = {}   # view fingerprint -> (pair, view)
        self._pairs: list[dict] = []                   # per pair: K (2, 3, 3), corr {"12", "21"} (P, P)
        self.setup_hooks()

    # ------------------------------------------------------------------------------------ the plant
    def plant(self, samples: Sequence) -> "PlantedModel":
        """Register PairSamples (images, K, dense depth-derived correspondences): the model will
        recognise their views and attend along their ground-truth correspondences. Returns self."""
        for s in samples:
            imgs = torch.as_tensor(np.asarray(s.images)).permute(0, 3, 1, 2).float() / 255.0
            if imgs.shape[-1] % self.patch_size or imgs.shape[-2] % self.patch_size:
                raise ValueError(f"images {tuple(imgs.shape[-2:])} are not a multiple of the patch size "
                                 f"{self.patch_size}: render the pairs at a multiple of it")
            grid = (imgs.shape[-2] // self.patch_size, imgs.shape[-1] // self.patch_size)
            k = len(self._pairs)
            entry = {"K": np.asarray(s.K, np.float64), "corr": {}, "anchor_match": {}}
            for d, pair in (("12", s), ("21", s.swapped())):
                entry["corr"][d] = torch.as_tensor(patch_correspondences(s, self.patch_size, d))
                entry["anchor_match"][d] = self._anchor_matches(pair, grid)
            self._pairs.append(entry)
            for v in range(2):
                self._views[_view_key(imgs[v])] = (k, v)
        return self

    def _anchor_matches(self, pair, grid: tuple[int, int]) -> Tensor:
        """``(P, 2)`` pixel position in the target view of each source patch's anchor pixel (NaN where
        the anchor has no visible match), from the pair's dense correspondences."""
        out = torch.full((grid[0] * grid[1], 2), float("nan"), dtype=torch.float64)
        a = self._anchors(grid).numpy().round().astype(int)
        lookup = {(int(x), int(y)): i for i, (x, y) in enumerate(np.asarray(pair.pts1).round().astype(int))}
        for p, (x, y) in enumerate(a):
            i = lookup.get((x, y))
            if i is not None:
                out[p] = torch.as_tensor(np.asarray(pair.pts2[i], np.float64))
        return out

    def _init_weights(self) -> None:
        """The random-weights twin's initialisation: no planted heads (see ``random_weights_like``)."""
        self.plant_heads = ()

    # ------------------------------------------------------------------------------------ geometry
    def attention_sites(self, num_views: int, image_hw: tuple[int, int]) -> list[AttentionSite]:
        grid = (image_hw[0] // self.patch_size, image_hw[1] // self.patch_size)
        views = tuple(range(num_views))
        return [AttentionSite(f"blocks.{i}.attn.hook_pattern", i, views, views, 1 + grid[0] * grid[1], 1, grid)
                for i in range(self.num_layers)]

    def _anchors(self, grid: tuple[int, int]) -> Tensor:
        """``(P, 2)`` the anchor pixel (x, y) of each patch: the pixel at ``patch_size // 2`` from its corner."""
        r, c = torch.meshgrid(torch.arange(grid[0]), torch.arange(grid[1]), indexing="ij")
        p, o = self.patch_size, self.patch_size // 2
        return torch.stack([c.flatten() * p + o, r.flatten() * p + o], -1).double()

    def _lookup(self, views: Tensor) -> list[tuple[dict | None, np.ndarray]]:
        """Per batch element: the registered pair when the views are its views 1 and 2 (else None),
        and the two views' intrinsics (a 50 mm camera for a view never registered)."""
        h, w = views.shape[-2:]
        default = np.asarray(geometry.intrinsics_from_focal(50.0, w, h), np.float64)
        out = []
        for b in range(views.shape[0]):
            keys = [self._views.get(_view_key(views[b, v])) for v in range(2)]
            K = np.stack([self._pairs[k[0]]["K"][k[1]] if k else default for k in keys])
            same = keys[0] is not None and keys[1] is not None and keys[0][0] == keys[1][0] and \
                keys[0][1] == 0 and keys[1][1] == 1
            out.append((self._pairs[keys[0][0]] if same else None, K))
        return out

    def _fine_rows(self, match: Tensor, grid: tuple[int, int]) -> Tensor:
        """``(P, P)``: each source patch's attention on the 4 target anchors around its anchor's true
        match, with bilinear weights (so the attention-weighted mean of the anchors *is* the match);
        zero rows for sources without a match."""
        rows = torch.zeros(match.shape[0], grid[0] * grid[1], dtype=torch.float64)
        ok = torch.isfinite(match).all(-1)
        o, p = self.patch_size // 2, self.patch_size
        u, v = (match[:, 0] - o) / p, (match[:, 1] - o) / p
        ok &= (u >= 0) & (u <= grid[1] - 1) & (v >= 0) & (v <= grid[0] - 1)  # inside the anchors' hull
        u, v = torch.nan_to_num(u), torch.nan_to_num(v)
        u0, v0 = u.floor().clamp(0, grid[1] - 2), v.floor().clamp(0, grid[0] - 2)
        fu, fv = u - u0, v - v0
        for du, dv, wgt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
            j = ((v0 + dv) * grid[1] + u0 + du).long()
            rows[ok, j[ok]] += wgt[ok]
        return rows

    @staticmethod
    def _coarse_rows(corr: Tensor, grid: tuple[int, int]) -> Tensor:
        """``(P, P)``: a coarse matcher: a quarter of a source patch's attention on its corresponding
        patches (so its argmax is a match), the rest spread over their 5x5 neighbourhood (which a
        patch-level knockout leaves intact)."""
        corr = corr.double()
        ring = F.max_pool2d(corr.reshape(-1, 1, *grid), 5, stride=1, padding=2).reshape(corr.shape) - corr
        on = corr / corr.sum(-1, keepdim=True).clamp_min(1)
        around = ring / ring.sum(-1, keepdim=True).clamp_min(1)
        return torch.where(ring.sum(-1, keepdim=True) > 0, 0.25 * on + 0.75 * around, on)

    def _pattern(self, x: Tensor, layer: int, pairs: list, grid: tuple[int, int]) -> Tensor:
        """``(B, H, 2T, 2T)`` post-softmax attention of one layer (``x``: ``(B, 2T, 5)`` token inputs)."""
        q = torch.einsum("bnf,hfd->bhnd", x, self.w_query[layer].double())
        k = torch.einsum("bnf,hfd->bhnd", x, self.w_key[layer].double())
        pattern = (q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1])).softmax(-1)
        if layer != self.plant_layer or not self.plant_heads:
            return pattern
        P = grid[0] * grid[1]
        t = 1 + P
        pattern = pattern.clone()
        for n, head in enumerate(self.plant_heads):  # head 1: fine matcher, head 2: coarse (if planted)
            planted = torch.zeros(pattern.shape[0], 2 * t, 2 * t, dtype=pattern.dtype)
            planted[:, range(2 * t), range(2 * t)] = 1.0  # tokens without a match attend to themselves
            for b, (pair, _) in enumerate(pairs):
                if pair is None:
                    continue
                for src, dst in ((0, 1), (1, 0)):
                    d = f"{src + 1}{dst + 1}"
                    rows = self._fine_rows(pair["anchor_match"][d], grid)
                    if n % 2:  # the coarse head matches the same patches as the fine one, coarsely
                        rows = self._coarse_rows(pair["corr"][d], grid) * (rows.sum(-1, keepdim=True) > 0)
                    has = rows.sum(-1) > 0
                    idx = torch.arange(P)[has] + src * t + 1
                    planted[b, idx] = 0.0
                    planted[b, idx, dst * t + 1:dst * t + 1 + P] = rows[has]
            pattern[:, head] = planted
        return pattern

    def _read_matches(self, pattern: Tensor, grid: tuple[int, int]) -> tuple[Tensor, Tensor, Tensor]:
        """Matches read off the planted heads' (possibly edited) attention: ``pts1, pts2 (B, P, 2)``
        pixels and ``keep (B, P)`` bool.

        A view-1 patch's match is the attention-weighted mean of view 2's patch anchors, from the fine
        head where its row kept enough mass, else from the coarse head; it is kept when the coarse
        head's reverse row (view 2 -> view 1) of the matched patch kept enough mass too and points
        back to within 2 patches (a mutual check). "Enough" is a per-patch threshold spread over
        (0, 1), so a knockout that removes part of the rows' mass removes that share of the matches."""
        P = grid[0] * grid[1]
        t = 1 + P
        c = self._anchors(grid)
        theta = torch.frac((torch.arange(P, dtype=torch.float64) + 1) * 0.6180339887)
        fine, coarse = self.plant_heads[0], self.plant_heads[-1]

        def rows(head: int, src: int) -> tuple[Tensor, Tensor, Tensor]:
            q0, k0 = (1, t + 1) if src == 0 else (t + 1, 1)
            a = pattern[:, head, q0:q0 + P, k0:k0 + P].double()
            m = a.sum(-1)
            return (a @ c) / m.clamp_min(1e-12)[..., None], m > theta, m

        def cell(xy: Tensor) -> Tensor:
            col = ((xy[..., 0] + 0.5) // self.patch_size).clamp(0, grid[1] - 1)
            row = ((xy[..., 1] + 0.5) // self.patch_size).clamp(0, grid[0] - 1)
            return (row * grid[1] + col).long()

        est_f, ok_f, _ = rows(fine, 0)
        est_c, ok_c, _ = rows(coarse, 0)
        est = torch.where(ok_f[..., None], est_f, est_c)
        q = cell(est)                                                       # view-2 patch of each match
        back_xy, back_ok, _ = rows(coarse, 1)
        back = torch.gather(cell(back_xy), 1, q)
        rp, cp = torch.arange(P) // grid[1], torch.arange(P) % grid[1]
        mutual = ((back // grid[1] - rp).abs() <= 2) & ((back % grid[1] - cp).abs() <= 2)
        keep = (ok_f | ok_c) & torch.gather(back_ok, 1, q) & mutual
        return c.expand(len(pattern), P, 2), est, keep

    def _pose(self, pts1: Tensor, pts2: Tensor, keep: Tensor, K: np.ndarray) -> tuple[Tensor, Tensor]:
        """Relative pose ``(R (3, 3), t (3,))`` of view 2 from the kept matches (8-point, E, cheirality),
        or the prior pose where there are too few matches or no consistent pose."""
        prior = torch.eye(3, dtype=torch.float64), torch.tensor(PRIOR_T, dtype=torch.float64)
        if int(keep.sum()) < 12:
            return prior
        x1, x2 = pts1[keep], pts2[keep]
        K1, K2 = (torch.as_tensor(k) for k in K)
        try:
            # the 8-point F, or where the matches leave a 2-d null space (most lie on the floor plane)
            # the 7-point solution in it whose essential matrix is most nearly a calibrated one
            cands = [geometry.eight_point(x1, x2)]
            F7, n7 = geometry.seven_point(x1, x2)
            cands += [F7[i] for i in range(int(n7))]
            Es = [K2.T @ f.double() @ K1 for f in cands]

            def off(E: Tensor) -> float:
                sv = torch.linalg.svdvals(E)
                return float((sv[0] - sv[1]) / sv[0].clamp_min(1e-12))

            E = min(Es, key=off)
            R, t, _ = geometry.pose_from_essential(E, x1, x2, K1, K2)
        except (ValueError, RuntimeError):
            return prior
        return (R, t) if torch.isfinite(R).all() and torch.isfinite(t).all() else prior

    # ------------------------------------------------------------------------------------ the token
    def _encode(self, R: Tensor, t: Tensor, K: np.ndarray, hw: tuple[int, int]) -> Tensor:
        """Camera token ``(dim,)`` of view 2: ``tanh(W_pose [t, quaternion, 0, 0])`` and
        ``tanh(W_f f)`` with f the unit-norm F in the probes' normalised coordinates."""
        pose = torch.cat([t, mat_to_quat(R[None])[0], torch.zeros(2, dtype=R.dtype)])
        K = torch.as_tensor(K, dtype=torch.float64)
        Fpx = geometry.fundamental_from_essential(geometry.skew(t) @ R, K[0], K[1])
        h, w = hw
        s = 2.0 / max(h, w)
        N = torch.tensor([[s, 0, -(w - 1) / 2 * s], [0, s, -(h - 1) / 2 * s], [0, 0, 1]], dtype=torch.float64)
        Fn = geometry.normalize_fundamental(torch.linalg.inv(N).T @ Fpx.double() @ torch.linalg.inv(N))
        return torch.cat([torch.tanh(self.w_pose.double() @ pose), torch.tanh(self.w_f.double() @ Fn.flatten())])

    def _decode(self, token: Tensor) -> tuple[Tensor, Tensor]:
        """``(B, dim)`` camera tokens of view 2 -> ``R (B, 3, 3)``, ``t (B, 3)`` (inverse of the pose code)."""
        z = torch.atanh(token[:, : self.w_pose.shape[0]].double().clamp(-0.999999, 0.999999))
        pose = z @ torch.linalg.pinv(self.w_pose.double()).T
        return quat_to_mat(pose[:, 3:7]), pose[:, :3]

    # ------------------------------------------------------------------------------------ forward
    @torch.no_grad()
    def forward(self, views: Tensor) -> Prediction:
        check_views(views, self.patch_size, "planted model")
        b, s, _, h, w = views.shape
        if s != 2:
            raise ValueError(f"the planted model takes pairs (2 views); got {s}")
        grid = (h // self.patch_size, w // self.patch_size)
        P = grid[0] * grid[1]
        pairs = self._lookup(views)
        colour = F.avg_pool2d(views.reshape(b * s, 3, h, w).double(), self.patch_size)  # (BS, 3, rows, cols)
        colour = colour.flatten(2).transpose(1, 2).reshape(b, s, P, 3)
        pos = (self._anchors(grid) / max(h, w) - 0.5).expand(b, s, P, 2)
        patch_in = torch.cat([colour, pos], -1)                                      # (B, S, P, 5)
        tokens_in = torch.cat([torch.zeros(b, s, 1, 5, dtype=torch.float64), patch_in], 2).reshape(b, -1, 5)
        feats = torch.tanh(patch_in @ self.w_feat.double()).float()                  # (B, S, P, dim)
        prior = (torch.eye(3, dtype=torch.float64), torch.tensor(PRIOR_T, dtype=torch.float64))
        hyp = [prior] * b
        cam = None
        for i in range(self.num_layers):
            pattern = self.blocks[i].attn.hook_pattern(self._pattern(tokens_in, i, pairs, grid))
            if i == self.plant_layer and self.plant_heads:
                pts1, pts2, keep = self._read_matches(pattern, grid)
                hyp = [self._pose(pts1[k], pts2[k], keep[k], pairs[k][1]) for k in range(b)]
            if i == self.plant_layer or cam is None:  # the camera token changes where the hypothesis does
                # view 1's token carries the prior only (its camera is the world frame)
                cam = torch.stack([torch.stack([self._encode(*prior, pairs[k][1], (h, w)),
                                                self._encode(*hyp[k], pairs[k][1], (h, w))]) for k in range(b)]).float()
            cam = self.layers[i].hook_camera_token(cam)
            self.layers[i].hook_features(feats)
        R, t = self._decode(cam[:, 1])
        ext = torch.zeros(b, 2, 3, 4, dtype=torch.float64)
        ext[:, 0, :, :3] = torch.eye(3, dtype=torch.float64)
        ext[:, 1, :, :3], ext[:, 1, :, 3] = R, t
        K = torch.as_tensor(np.stack([p[1] for p in pairs]))
        valid = torch.isfinite(ext).flatten(1).all(1)
        return Prediction(extrinsics=ext.float(), intrinsics=K.float(), valid=valid, image_hw=(h, w))


class IgnoresViewTwo(HookedModel):
    """``model`` run on (view 1, view 1, ...) whatever the second view is: its output cannot depend
    on view 2. Hook points, attention sites and parameters are the wrapped model's (same names)."""

    def __init__(self, model: HookedModel) -> None:
        super().__init__()
        self.inner = model
        self.num_layers, self.patch_size = model.num_layers, model.patch_size
        self.image_size = getattr(model, "image_size", 0)
        self._hook_points = dict(model._hook_points)  # the inner model's names: "layers.0.hook_camera_token", ...

    def forward(self, views: Tensor) -> Prediction:
        blind = views.clone()
        blind[:, 1:] = views[:, :1]
        return self.inner(blind)

    def attention_sites(self, num_views: int, image_hw: tuple[int, int]) -> list[AttentionSite]:
        return self.inner.attention_sites(num_views, image_hw)


def load_planted(checkpoint=None, **config) -> PlantedModel:
    """A :class:`PlantedModel` (no weights file), in the loaders' signature ``(checkpoint, **config)``."""
    if checkpoint is not None:
        raise ValueError("the planted model has no weights file: pass checkpoint=None")
    return PlantedModel(**config)
