"""Reading weight files for every model (VGGT, DUSt3R, DA3, the organism): one reader, one strict loader.

Nothing is downloaded: a model module passes its own ``what`` (the model's name, for messages) and
``hint`` (what to download and where to put it), and every failure says which file, what was
expected and what to do:

* a missing file -> ``FileNotFoundError``;
* a truncated or foreign file, or one without a state dict of tensors -> :class:`CheckpointError`
  (a ``ValueError``);
* :func:`load_state_dict_checked`: missing, unexpected or wrongly shaped keys -> :class:`CheckpointError`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple, Sequence

import torch
from safetensors import safe_open
from torch import Tensor, nn

__all__ = ["CheckpointError", "Checkpoint", "read_checkpoint", "read_metadata", "load_state_dict_checked"]


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: the message names the file, what was expected, where to get it."""


class Checkpoint(NamedTuple):
    """What :func:`read_checkpoint` found in a file.

    ``state_dict``: key -> tensor. ``metadata``: the safetensors header's string metadata (``{}`` for
    ``.pt`` files). ``extras``: the other entries of a ``{"model": state_dict, ...}`` wrapper (e.g.
    DUSt3R's ``args``; ``{}`` otherwise).
    """

    state_dict: dict[str, Tensor]
    metadata: dict[str, str]
    extras: dict[str, Any]


def _unreadable(path: Path, what: str, hint: str, err: Exception) -> CheckpointError:
    return CheckpointError(f"could not read {what} checkpoint {path} ({path.stat().st_size:,} bytes): "
                           f"{type(err).__name__}: {str(err)[:200]}. The file is probably truncated or "
                           f"not a PyTorch/safetensors weights file (expected the {what} state dict, "
                           f"read with torch.load(weights_only=True) or safetensors). {hint}")


def read_checkpoint(path: str | Path, what: str, hint: str = "", *,
                    allowed_globals: Sequence[type] = ()) -> Checkpoint:
    """A state dict from ``.pt``/``.pth`` (``torch.load(weights_only=True)``, memory-mapped where the
    file allows) or ``.safetensors``.

    Unwraps ``{"model": ...}`` / ``{"state_dict": ...}`` (the rest of the wrapper goes to
    ``extras``) and a ``module.`` prefix on every key.

    Args:
        path: the file.
        what: the model's name, for the messages (``"VGGT"``, ``"DUSt3R"``, ...).
        hint: what to download and where to put it, appended to every message.
        allowed_globals: classes ``torch.load(weights_only=True)`` may unpickle besides tensors
            (DUSt3R's official files pickle an ``argparse.Namespace``).
    Raises:
        FileNotFoundError: no such file. CheckpointError: unreadable, or not a state dict of tensors.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"{what} checkpoint not found: {path} does not exist. {hint}")
    metadata: dict[str, str] = {}
    try:
        if path.suffix == ".safetensors":
            with safe_open(str(path), framework="pt") as f:
                metadata = dict(f.metadata() or {})
                sd = {k: f.get_tensor(k) for k in f.keys()}
        else:
            with torch.serialization.safe_globals(list(allowed_globals)):
                try:
                    sd = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
                except RuntimeError as err:
                    if "mmap" not in str(err):
                        raise
                    sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated, corrupt, or not a weights file (safetensors has its own error types)
        raise _unreadable(path, what, hint, err) from None
    extras: dict[str, Any] = {}
    for wrapper in ("model", "state_dict"):
        if isinstance(sd, dict) and wrapper in sd and isinstance(sd[wrapper], dict):
            extras.update({k: v for k, v in sd.items() if k != wrapper})
            sd = sd[wrapper]
    if not isinstance(sd, dict) or not all(isinstance(v, Tensor) for v in sd.values()):
        raise CheckpointError(f"{path} does not hold a state dict of tensors (got {type(sd).__name__}); "
                              f"expected the {what} weights. {hint}")
    if sd and all(k.startswith("module.") for k in sd):
        sd = {k[len("module."):]: v for k, v in sd.items()}
    return Checkpoint(sd, metadata, extras)


def read_metadata(path: str | Path, what: str, hint: str = "") -> dict[str, str]:
    """``read_checkpoint(path, what, hint).metadata`` without reading the tensors of a ``.safetensors``
    file (only its header); a ``.pt`` file (no metadata: ``{}``) is read whole, for the same errors."""
    path = Path(path).expanduser()
    if path.suffix != ".safetensors":
        return read_checkpoint(path, what, hint).metadata
    if not path.is_file():
        raise FileNotFoundError(f"{what} checkpoint not found: {path} does not exist. {hint}")
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except Exception as err:  # as read_checkpoint
        raise _unreadable(path, what, hint, err) from None


def load_state_dict_checked(model: nn.Module, sd: dict[str, Tensor], path: str | Path, what: str,
                            ignore_prefixes: Sequence[str] = (), hint: str = "", config_hint: str = "",
                            assign: bool = False) -> list[str]:
    """Strict load of every key of ``model``; keys under ``ignore_prefixes`` may be extra. Returns those.

    ``config_hint``: what to check when the shapes do not fit (e.g. which preset the file needs).
    ``assign=True`` makes the loaded tensors the parameters (no copy: a model built on the meta
    device then needs no memory beyond the checkpoint's), cast to the model's dtype.
    """
    own = model.state_dict()
    missing = [k for k in own if k not in sd]
    extra = [k for k in sd if k not in own]
    ignored = [k for k in extra if k.startswith(tuple(ignore_prefixes))]
    unexpected = [k for k in extra if k not in ignored]
    if missing or unexpected:
        raise CheckpointError(
            f"{path} is not a {what} checkpoint: {len(missing)} of the {len(own)} expected tensors are missing "
            f"(e.g. {missing[:3]}) and {len(unexpected)} keys are unexpected (e.g. {unexpected[:3]}). "
            f"Expected keys like {list(own)[:2] + list(own)[-1:]}. {hint}")
    bad = [(k, tuple(sd[k].shape), tuple(v.shape)) for k, v in own.items() if tuple(sd[k].shape) != tuple(v.shape)]
    if bad:
        raise CheckpointError(f"{path} has {what} keys with the wrong shapes for this config "
                              f"(key, file, model): {bad[:3]}. {config_hint or 'Check the config.'} {hint}")
    model.load_state_dict({k: sd[k] if sd[k].dtype == v.dtype else sd[k].to(v.dtype) for k, v in own.items()},
                          strict=True, assign=assign)
    return ignored
