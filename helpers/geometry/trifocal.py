"""The trifocal tensor (Hartley & Zisserman ch. 15), torch, float64, batched over leading dimensions.

The trifocal tensor of three cameras ``P1, P2, P3`` is a ``3 x 3 x 3`` array ``T[i, j, k] = T_i^{jk}``
(view 1 index ``i`` covariant, views 2 and 3 contravariant). With the cameras moved to the canonical
form ``P1 = [I | 0]``, ``P2 = [A | a4]``, ``P3 = [B | b4]`` (H&Z eq. 15.1)::

    T_i = a_i b4^T - a4 b_i^T            (a_i, b_i: the i-th columns of A, B)

Its incidence relations (H&Z table 15.1), for a point ``x`` in view 1, ``x'`` in view 2, ``x''`` in view 3
and lines ``l'`` through ``x'``, ``l''`` through ``x''``::

    point-line-line    x^i l'_j l''_k T_i^{jk} = 0
    point-point-point  [x']_x (sum_i x^i T_i) [x'']_x = 0_{3x3}
    point transfer     x''^k = x^i l'_j T_i^{jk}    (l' through x', not the epipolar line of x)

:func:`transfer_point` takes ``l'`` through ``x'`` perpendicular to the epipolar line ``F_12 x``
(H&Z sec. 15.3, the well-conditioned choice). The three fundamental matrices and the canonical
cameras come back out of ``T`` by H&Z algorithm 15.1 (:func:`fundamentals_from_trifocal`,
:func:`cameras_from_trifocal`). A ``3x3x3`` array has 26 degrees of freedom up to scale, a trifocal
tensor 18: :func:`trifocal_consistency` measures how far an array is from the tensor of its own
recovered cameras (0 for a true tensor), and :func:`epipolar_compatibility` checks three F's
against each other (H&Z sec. 15.4: each camera centre's two images are corresponding points).

Indices follow the rest of the book: views 0, 1, 2 (view 0 the reference), ``F[(i, j)]`` with
``x_j^T F x_i = 0``; :data:`TRIFOCAL_PAIRS` lists the three ``(i, j)``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from helpers.geometry.epipolar import epipoles, normalize_fundamental, skew

TRIFOCAL_PAIRS = ((0, 1), (0, 2), (1, 2))


def _t(x: Any, name: str, tail: tuple[int, ...]) -> Tensor:
    x = torch.as_tensor(x)
    if x.dim() < len(tail) or tuple(x.shape[-len(tail):]) != tail:
        raise ValueError(f"{name} must have shape (*, {', '.join(map(str, tail))}); got {tuple(x.shape)}")
    return x if x.is_floating_point() else x.double()


def _hom(x: Tensor, name: str) -> Tensor:
    if x.shape[-1] == 2:
        return torch.cat([x, torch.ones_like(x[..., :1])], -1)
    if x.shape[-1] == 3:
        return x
    raise ValueError(f"{name} must be (*, M, 2) pixels or (*, M, 3) homogeneous; got {tuple(x.shape)}")


def normalize_trifocal(T: Tensor, eps: float = 1e-12) -> Tensor:
    """Unit Frobenius norm and a fixed sign (the entry of largest magnitude positive): ``(*, 3, 3, 3)``."""
    T = _t(T, "T", (3, 3, 3))
    flat = T.flatten(-3)
    sign = torch.sign(flat.gather(-1, flat.abs().argmax(-1, keepdim=True)))
    return T / (flat.norm(dim=-1, keepdim=True).clamp_min(eps) * sign.where(sign != 0, torch.ones_like(sign)))[..., None, None]


def trifocal_from_cameras(P1, P2, P3) -> Tensor:
    """Trifocal tensor of three ``(*, 3, 4)`` camera matrices (H&Z eq. 15.1), unit norm.

    The cameras are first moved to the canonical form ``P1 = [I | 0]`` by the world transformation
    ``H = [[P1], [0 0 0 1]]^-1`` (needs ``P1``'s left 3x3 block invertible, i.e. a finite camera); any
    other such transformation changes ``T`` only by its scale.

    Returns:
        ``T (*, 3, 3, 3)`` with ``T[..., i, j, k] = T_i^{jk}`` (:func:`normalize_trifocal`).
    """
    P1, P2, P3 = (_t(P, n, (3, 4)).double() for P, n in ((P1, "P1"), (P2, "P2"), (P3, "P3")))
    bottom = torch.zeros(*P1.shape[:-2], 1, 4, dtype=P1.dtype)
    bottom[..., 0, 3] = 1
    H = torch.linalg.inv(torch.cat([P1, bottom], -2))
    A, B = P2 @ H, P3 @ H
    T = (torch.einsum("...ji,...k->...ijk", A[..., :3], B[..., 3])
         - torch.einsum("...j,...ki->...ijk", A[..., 3], B[..., :3]))
    return normalize_trifocal(T)


def transform_trifocal(T, H1, H2, H3) -> Tensor:
    """The tensor of the same cameras after the image transformations ``x_v -> H_v x_v`` (e.g. pixel ->
    normalised coordinates): ``T'_i^{jk} = (H1^-1)^r_i H2^j_s H3^k_t T_r^{st}`` (H&Z sec. 15.1.3).

    Args:
        T: ``(*, 3, 3, 3)``; H1, H2, H3: ``(*, 3, 3)`` invertible. Returns ``(*, 3, 3, 3)``, unit norm.
    """
    T = _t(T, "T", (3, 3, 3))
    H1, H2, H3 = (_t(H, n, (3, 3)).to(T.dtype) for H, n in ((H1, "H1"), (H2, "H2"), (H3, "H3")))
    return normalize_trifocal(torch.einsum("...ri,...js,...kt,...rst->...ijk", torch.linalg.inv(H1), H2, H3, T))


def perpendicular_lines(x1, x2, F12) -> Tensor:
    """Lines in view 2 through ``x2``, perpendicular to the epipolar lines ``F12 x1`` (H&Z sec. 15.3):
    ``l' = (l_2, -l_1, -x'_1 l_2 + x'_2 l_1)`` for ``F12 x1 = (l_1, l_2, l_3)``.

    Args:
        x1, x2: ``(*, M, 2)`` points (pixels, or any coordinates F12 is expressed in); F12: ``(*, 3, 3)``
            with ``x2^T F12 x1 = 0``. Returns ``(*, M, 3)``.
    """
    x1h = _hom(torch.as_tensor(x1), "x1")
    x2 = torch.as_tensor(x2)[..., :2]
    le = x1h @ torch.as_tensor(F12).to(x1h.dtype).transpose(-1, -2)
    a, b = le[..., 0], le[..., 1]
    return torch.stack([b, -a, -x2[..., 0] * b + x2[..., 1] * a], -1)


def transfer_point(T, x1, x2, F12) -> Tensor:
    """Point transfer to view 3, ``x''^k = x^i l'_j T_i^{jk}`` with ``l'`` from :func:`perpendicular_lines`.

    Args:
        T: ``(*, 3, 3, 3)``; x1, x2: ``(*, M, 2)`` corresponding points of views 1 and 2; F12: ``(*, 3, 3)``
            (only chooses the line through ``x2``; the ground truth when scoring a predicted ``T``).
    Returns:
        ``(*, M, 3)`` homogeneous points of view 3 (unnormalised; any scale of ``T`` gives the same point).
    """
    T = _t(T, "T", (3, 3, 3))
    x1h = _hom(torch.as_tensor(x1).to(T.dtype), "x1")
    l2 = perpendicular_lines(x1h, torch.as_tensor(x2).to(T.dtype), torch.as_tensor(F12).to(T.dtype))
    return torch.einsum("...mi,...mj,...ijk->...mk", x1h, l2, T)


def dehomogenize(xh: Tensor, eps: float = 1e-6) -> Tensor:
    """Euclidean points of homogeneous ones, finite even at infinity: ``(*, 3)`` -> ``(*, 2)``.

    ``xh`` is first scaled to unit norm, so ``eps`` is a bound on the last coordinate of a unit
    vector whatever the scale of ``xh``: where ``|z| < eps`` the point is divided by ``eps`` with
    ``z``'s sign (``+eps`` for ``z = 0``) instead of by ``z``. A point at (or near) infinity then lands
    far away, about ``1 / eps`` in its direction, rather than at inf / NaN: a transferred point
    (:func:`transfer_point`) of a bad tensor costs a large, finite, differentiable error.
    """
    xh = xh / xh.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    z = xh[..., 2:]
    z = torch.where(z.abs() < eps, torch.full_like(z, eps) * torch.where(z < 0, -1.0, 1.0), z)
    return xh[..., :2] / z


def transfer_error(T, x1, x2, x3, F12) -> Tensor:
    """Euclidean distance ``|x3_transferred - x3|`` (in the points' units, e.g. px): ``(*, M)``."""
    return (dehomogenize(transfer_point(T, x1, x2, F12)) - torch.as_tensor(x3).to(torch.as_tensor(T).dtype)[..., :2]
            ).norm(dim=-1)


def point_line_line(T, x1, l2, l3) -> Tensor:
    """Algebraic point-line-line residual ``x^i l'_j l''_k T_i^{jk}``: ``(*, M)`` (0 for a true incidence)."""
    T = _t(T, "T", (3, 3, 3))
    x1h = _hom(torch.as_tensor(x1).to(T.dtype), "x1")
    return torch.einsum("...mi,...mj,...mk,...ijk->...m", x1h, torch.as_tensor(l2).to(T.dtype),
                        torch.as_tensor(l3).to(T.dtype), T)


def point_point_point(T, x1, x2, x3) -> Tensor:
    """``[x']_x (sum_i x^i T_i) [x'']_x``, ``(*, M, 3, 3)``: zero for a true triple correspondence (H&Z 15.8)."""
    T = _t(T, "T", (3, 3, 3))
    x1h, x2h, x3h = (_hom(torch.as_tensor(x).to(T.dtype), n) for x, n in ((x1, "x1"), (x2, "x2"), (x3, "x3")))
    return skew(x2h) @ torch.einsum("...mi,...ijk->...mjk", x1h, T) @ skew(x3h)


def epipoles_from_trifocal(T) -> tuple[Tensor, Tensor]:
    """The epipoles ``e'`` (view 2) and ``e''`` (view 3) of camera 1's centre (H&Z alg. 15.1 (i)): the
    common null vectors of the left null vectors ``u_i`` (``u_i^T T_i = 0``) and of the right null
    vectors ``v_i`` (``T_i v_i = 0``). Least squares (SVD) for an array that is not quite a tensor.

    Returns: ``e2, e3 (*, 3)`` unit vectors.
    """
    T = _t(T, "T", (3, 3, 3))
    U, _, Vh = torch.linalg.svd(T)                        # T_i for each i: (*, 3, 3, 3)
    u = U[..., :, :, 2]                                   # (*, 3 (i), 3): left null vector of T_i
    v = Vh[..., :, 2, :]                                  # right null vector of T_i
    e2 = torch.linalg.svd(u.transpose(-1, -2))[0][..., :, 2]   # e2^T [u1 u2 u3] = 0
    e3 = torch.linalg.svd(v.transpose(-1, -2))[0][..., :, 2]
    return e2, e3


def cameras_from_trifocal(T) -> tuple[Tensor, Tensor]:
    """Canonical cameras ``P2, P3 (*, 3, 4)`` of a tensor, with ``P1 = [I | 0]`` (H&Z alg. 15.1 (iii)):
    ``P2 = [[T1, T2, T3] e'' | e']``, ``P3 = [(e'' e''^T - I) [T1^T, T2^T, T3^T] e' | e'']``."""
    T = _t(T, "T", (3, 3, 3))
    e2, e3 = epipoles_from_trifocal(T)
    Te3 = torch.einsum("...ijk,...k->...ji", T, e3)         # column i: T_i e''
    Tte2 = torch.einsum("...ijk,...j->...ki", T, e2)        # column i: T_i^T e'
    eye = torch.eye(3, dtype=T.dtype)
    P2 = torch.cat([Te3, e2[..., None]], -1)
    P3 = torch.cat([(e3[..., :, None] * e3[..., None, :] - eye) @ Tte2, e3[..., None]], -1)
    return P2, P3


def fundamental_from_projections(Pa, Pb) -> Tensor:
    """F of two projective cameras ``(*, 3, 4)``, ``x_b^T F x_a = 0``: ``[Pb C_a]_x Pb Pa^+`` (H&Z 9.1),
    unit norm (sign fixed as :func:`helpers.geometry.normalize_fundamental`)."""
    Pa, Pb = _t(Pa, "Pa", (3, 4)).double(), _t(Pb, "Pb", (3, 4)).double()
    C = torch.linalg.svd(Pa)[2][..., -1, :]                   # centre: Pa C = 0
    return normalize_fundamental(skew((Pb @ C[..., None])[..., 0]) @ Pb @ torch.linalg.pinv(Pa))


def fundamentals_from_trifocal(T) -> dict[tuple[int, int], Tensor]:
    """The three pairwise F of a tensor (H&Z alg. 15.1 (ii)), ``{(i, j): F (*, 3, 3)}`` with ``x_j^T F x_i = 0``:
    ``F01 = [e']_x [T1, T2, T3] e''``, ``F02 = [e'']_x [T1^T, T2^T, T3^T] e'``, ``F12`` from the canonical
    cameras. Each unit norm. Three F's that come out of one array are compatible by construction
    (they are the F's of three cameras): an inconsistent array shows in :func:`trifocal_consistency`."""
    T = _t(T, "T", (3, 3, 3)).double()
    e2, e3 = epipoles_from_trifocal(T)
    F01 = skew(e2) @ torch.einsum("...ijk,...k->...ji", T, e3)
    F02 = skew(e3) @ torch.einsum("...ijk,...j->...ki", T, e2)
    P2, P3 = cameras_from_trifocal(T)
    return {(0, 1): normalize_fundamental(F01), (0, 2): normalize_fundamental(F02),
            (1, 2): fundamental_from_projections(P2, P3)}


def trifocal_consistency(T) -> Tensor:
    """How far a ``(*, 3, 3, 3)`` array is from a trifocal tensor: the sine of the angle between it and
    the tensor of its own recovered cameras (:func:`cameras_from_trifocal`), as 27-vectors (sign
    ignored). 0 for a true tensor; about 1 for a random array. Returns ``(*,)``."""
    T = _t(T, "T", (3, 3, 3)).double()
    P2, P3 = cameras_from_trifocal(T)
    P1 = torch.zeros_like(P2)
    P1[..., :3, :3] = torch.eye(3, dtype=T.dtype)
    a, b = normalize_trifocal(T).flatten(-3), trifocal_from_cameras(P1, P2, P3).flatten(-3)
    cos = (a * b).sum(-1).abs().clamp(max=1.0)
    return (1 - cos ** 2).clamp_min(0).sqrt()


def epipolar_compatibility(F01, F02, F12) -> Tensor:
    """H&Z sec. 15.4: three F's belong to one camera triple only if, for each camera ``k``, its centre's
    images in the other two views correspond: ``e_{j,k}^T F_ij e_{i,k} = 0`` (``e_{a,b}``: the epipole in
    view ``a`` of camera ``b``). Returns ``(*, 3)`` residuals ``|e^T F e|`` of unit vectors and unit-norm
    F, for ``k = 2, 1, 0``: 0 for a compatible triple."""
    F01, F02, F12 = (normalize_fundamental(_t(F, n, (3, 3)).double())
                     for F, n in ((F01, "F01"), (F02, "F02"), (F12, "F12")))
    e01_r, e01_l = epipoles(F01)      # e_{0,1}, e_{1,0}
    e02_r, e02_l = epipoles(F02)      # e_{0,2}, e_{2,0}
    e12_r, e12_l = epipoles(F12)      # e_{1,2}, e_{2,1}

    def form(a, F, b):
        return (a[..., None, :] @ F @ b[..., :, None])[..., 0, 0].abs()

    return torch.stack([form(e12_r, F01, e02_r), form(e12_l, F02, e01_r), form(e02_l, F12, e01_l)], -1)


