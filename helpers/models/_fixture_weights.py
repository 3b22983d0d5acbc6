"""The deterministic weight rule of ``../shared/fixtures`` (its README, "Deterministic weight rule").

For every state-dict tensor ``key`` of shape ``shape``::

    rng = numpy.random.default_rng(zlib.crc32(key.encode("utf-8")))
    w   = rng.standard_normal(shape).astype(numpy.float32) * 0.02

and ``1.0 + w`` for the 1-D ``.weight`` of a normalisation layer. With these weights our
re-implementations reproduce the official code's stored outputs, so they are tested in CI without
the official code. Any model can be filled this way (:func:`rule_state_dict` reads the rule off the
modules), or a key list with rules can be expanded (:func:`state_dict_from_keys`, the
``*_keys.json`` files). Usable by every model in ``helpers.models``.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
import torch
from torch import nn

_NORMS = (nn.LayerNorm, nn.GroupNorm, nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)
if hasattr(nn, "RMSNorm"):
    _NORMS = _NORMS + (nn.RMSNorm,)


def rule_tensor(key: str, shape: Iterable[int], rule: str = "normal") -> np.ndarray:
    """The tensor the rule gives ``key``: ``rule`` is ``"normal"`` or ``"one_plus_normal"``."""
    rng = np.random.default_rng(zlib.crc32(key.encode("utf-8")))
    w = rng.standard_normal(tuple(shape)).astype(np.float32) * np.float32(0.02)
    if rule == "one_plus_normal":
        return (np.float32(1.0) + w).astype(np.float32)
    if rule != "normal":
        raise ValueError(f"unknown weight rule {rule!r} for {key}")
    return w


def rule_of(model: nn.Module, key: str, shape: Iterable[int]) -> str:
    """``"one_plus_normal"`` for a 1-D ``.weight`` owned by a normalisation layer, else ``"normal"``."""
    shape = tuple(shape)
    if key.endswith(".weight") and len(shape) == 1:
        owner = model.get_submodule(key.rsplit(".", 1)[0])
        if isinstance(owner, _NORMS):
            return "one_plus_normal"
    return "normal"


def rule_state_dict(model: nn.Module, share_aliases: bool = False) -> dict[str, torch.Tensor]:
    """The rule applied to every entry of ``model.state_dict()`` (keys in state-dict order).

    ``share_aliases``: a tensor registered under several keys (DUSt3R's DPT ``layer_rn`` convs) gets
    the value of its first key, the fixtures' ``alias_of`` rule; without it every key gets its own
    draw (DA3's fixtures, loaded with ``assign=True``, keep the last key's).
    """
    out: dict[str, torch.Tensor] = {}
    first: dict[int, str] = {}
    for key, value in model.state_dict(keep_vars=True).items():
        if share_aliases and id(value) in first:
            out[key] = out[first[id(value)]]
            continue
        first.setdefault(id(value), key)
        out[key] = torch.from_numpy(rule_tensor(key, value.shape, rule_of(model, key, value.shape)))
    return out


def read_keys(path: str | Path) -> list[dict]:
    """The ``keys`` list (``{key, shape, rule}`` in state-dict order) of a ``*_keys.json`` file."""
    return json.loads(Path(path).read_text())["keys"]


def state_dict_from_keys(entries: Iterable[Mapping]) -> dict[str, torch.Tensor]:
    """Expand ``{key, shape, rule}`` entries into tensors; ``alias_of:<key>`` reuses that key's tensor."""
    entries = list(entries)
    out: dict[str, torch.Tensor] = {}
    for e in entries:
        if not e["rule"].startswith("alias_of:"):
            out[e["key"]] = torch.from_numpy(rule_tensor(e["key"], e["shape"], e["rule"]))
    for e in entries:
        if e["rule"].startswith("alias_of:"):
            out[e["key"]] = out[e["rule"].split(":", 1)[1]]
    return {e["key"]: out[e["key"]] for e in entries}


def sha256_of(entries: Iterable[Mapping], tensors: Mapping[str, torch.Tensor]) -> str:
    """The README's digest: float32 C-order bytes of the ``normal``/``one_plus_normal`` tensors, in order."""
    h = hashlib.sha256()
    for e in entries:
        if e["rule"] in ("normal", "one_plus_normal"):
            h.update(np.ascontiguousarray(tensors[e["key"]].numpy(), dtype=np.float32).tobytes())
    return h.hexdigest()
