"""Every model of the book behind one interface; see :mod:`helpers.models.hooks`.

``load(name, checkpoint=None, **config)`` returns a :class:`~helpers.models.hooks.HookedModel`
in eval mode. ``name`` is one of :data:`MODELS`. Weights are read from a local file only: nothing is
downloaded. A missing, truncated or wrong file raises an error naming the file, what was expected
and where to download it.
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch
from torch import nn

from helpers.models.da3 import load_da3
from helpers.models.dust3r import load_dust3r
from helpers.models.hooks import AttentionSite, HookedModel, HookPoint, Knockout, Patch, Prediction, Trace
from helpers.models.organism import load_organism
from helpers.models.vggt import load_vggt

# name -> loader; each takes (checkpoint: Path | None, **config). (helpers.models.<name> is its module.)
_LOADERS = {"organism": load_organism, "vggt": load_vggt, "dust3r": load_dust3r, "da3": load_da3}
MODELS = tuple(_LOADERS)


def load(name: str, checkpoint: str | Path | None = None, **config) -> HookedModel:
    """Build model ``name`` and load its weights from ``checkpoint`` (a local path)."""
    if name not in _LOADERS:
        raise ValueError(f"unknown model {name!r}; choose one of {MODELS}")
    model = _LOADERS[name](None if checkpoint is None else Path(checkpoint), **config)
    return model.eval()


def random_weights_like(model: nn.Module, seed: int = 0) -> nn.Module:
    """The random-weights control: a copy of ``model`` re-initialised with ``seed``.

    Every submodule with ``reset_parameters`` (Linear, Conv, LayerNorm, ...) is reset to its
    PyTorch default initialisation; parameters owned by no such module (tokens, position
    embeddings) are drawn from N(0, 0.02^2); then the model's own ``_init_weights`` runs where it
    has one (the organism's: what training started from). Hook points and buffers are unchanged.
    """
    rnd = copy.deepcopy(model)
    g = torch.Generator().manual_seed(seed)
    state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    try:
        reset: set[int] = set()
        for m in rnd.modules():
            if hasattr(m, "reset_parameters") and callable(m.reset_parameters):
                m.reset_parameters()
                reset.update(id(p) for p in m.parameters(recurse=False))
        with torch.no_grad():
            for p in rnd.parameters():
                if id(p) not in reset:
                    p.copy_((torch.randn(p.shape, generator=g) * 0.02).to(p))
        if callable(getattr(rnd, "_init_weights", None)):
            rnd._init_weights()  # the model's own initialisation, where it defines one
    finally:
        torch.random.set_rng_state(state)
    return rnd.eval()

def load_or_untrained(name: str, checkpoint: str | Path | None = None) -> tuple[HookedModel, str]:
    """``load(name, checkpoint)``, except that a missing *organism* checkpoint gives an untrained
    organism and a warning (a clone whose shipped weights were not fetched still runs every
    chapter, and says so); ``(model, warning or "")``. Missing real checkpoints still raise."""
    try:
        return load(name, checkpoint), ""
    except FileNotFoundError as err:
        if name != "organism":
            raise
        return load_organism(pretrained=False), f"WARNING: {err}. Using an untrained organism."


def untrained_twin(model: HookedModel, name: str, checkpoint: str | Path | None = None,
                   seed: int = 1) -> tuple[HookedModel, str]:
    """The random-weights control of every chapter, and what it is.

    For the organism: its shipped untrained snapshot ``"init"`` (the weights training started
    from), or ``organism_init.safetensors`` beside a checkpoint file given as ``checkpoint``; for
    every other model (or when no such snapshot exists): :func:`random_weights_like`.
    """
    if name == "organism":
        beside = None if checkpoint is None else Path(checkpoint).with_name("organism_init.safetensors")
        try:
            return (load(name, beside if beside is not None and beside.is_file() else "init"),
                    "the untrained initial weights of the training run")
        except (FileNotFoundError, ValueError):
            pass
    return random_weights_like(model, seed=seed), "a re-initialised copy (random_weights_like)"


def model_device(model) -> torch.device:
    """The device of ``model``'s first parameter (the CPU for a model without parameters)."""
    try:
        return next(model.parameters()).device
    except StopIteration:
        return torch.device("cpu")


def model_resolution(model, default: int = 224) -> int:
    """The square input size a chapter renders its pairs at: ``model.image_size`` (the hook
    interface's default resolution), else the config's nominal training size (``image_size`` /
    ``img_size``, first entry of a tuple), rounded down to a patch multiple."""
    cfg = getattr(model, "cfg", None) or getattr(model, "config", None)
    size = (getattr(model, "image_size", 0) or getattr(cfg, "image_size", None)
            or getattr(cfg, "img_size", None) or default)
    size = int(size[0] if isinstance(size, (tuple, list)) else size)
    p = int(getattr(model, "patch_size", 1) or 1)
    return max(p, size // p * p)


def patch_geometry(model, hw: tuple[int, int], patch_size: int | None = None) -> tuple[int, tuple[int, int]]:
    """``(patch_size, grid)`` of two ``hw = (H, W)`` views in ``model``'s cross-view attention.

    ``grid = (rows, cols)`` is the patch grid of the model's first cross-view attention site
    (``model.attention_sites(2, hw)``); ``patch_size`` defaults to ``model.patch_size``, else
    ``H // rows``. Raises ValueError when the model lists no cross-view site, or when the images
    cut into ``patch_size`` patches do not give the model's grid (pairs not at its input size).
    """
    sites = model.attention_sites(2, hw)
    if not sites:
        raise ValueError(f"{type(model).__name__} lists no cross-view attention sites")
    grid = tuple(sites[0].grid)
    if patch_size is None:
        patch_size = getattr(model, "patch_size", None) or hw[0] // grid[0]
    if (hw[0] // patch_size, hw[1] // patch_size) != grid:
        raise ValueError(f"images {hw[0]}x{hw[1]} with patch size {patch_size} give a "
                         f"{hw[0] // patch_size}x{hw[1] // patch_size} grid, but the model's attention "
                         f"grid is {grid}: render or resize the pairs to the model's input size")
    return patch_size, grid


__all__ = ["load", "MODELS", "load_or_untrained", "random_weights_like", "untrained_twin", "model_device",
           "model_resolution", "patch_geometry", "AttentionSite", "HookedModel", "HookPoint", "Knockout", "Patch",
           "Prediction", "Trace"]
