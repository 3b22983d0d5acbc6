"""Every model of the book behind one interface; see :mod:`helpers.models.hooks`.

``load(name, checkpoint=None, **config)`` returns a :class:`~helpers.models.hooks.HookedModel`
in eval mode. ``name`` is one of :data:`MODELS`. Weights are read from a local file only: nothing is
downloaded. A missing, truncated or wrong file raises an error naming the file, what was expected
and where to download it.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from .hooks import AttentionSite, HookedModel, HookPoint, Knockout, Patch, Prediction, Trace

# name -> "module:function"; each loader takes (checkpoint: Path | None, **config).
_LOADERS = {
    "organism": "helpers.models.organism:load_organism",
    "vggt": "helpers.models.vggt:load_vggt",
    "dust3r": "helpers.models.dust3r:load_dust3r",
    "da3": "helpers.models.da3:load_da3",
}
MODELS = tuple(_LOADERS)


def load(name: str, checkpoint: str | Path | None = None, **config) -> HookedModel:
    """Build model ``name`` and load its weights from ``checkpoint`` (a local path)."""
    if name not in _LOADERS:
        raise ValueError(f"unknown model {name!r}; choose one of {MODELS}")
    module, fn = _LOADERS[name].split(":")
    try:
        loader = getattr(importlib.import_module(module), fn)
    except ModuleNotFoundError as err:
        if err.name == module:
            raise NotImplementedError(f"model {name!r} is not built yet ({module} is missing)") from None
        raise
    model = loader(None if checkpoint is None else Path(checkpoint), **config)
    return model.eval()


__all__ = ["load", "MODELS", "AttentionSite", "HookedModel", "HookPoint", "Knockout", "Patch",
           "Prediction", "Trace"]
