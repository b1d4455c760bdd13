"""Reading and writing PyTorch ``.pth`` files: the only module that imports torch, and only
when called (``pip install -e '.[torch]'``).

    loaded = read_torch_file("g_100.pth")            # tensors as NumPy arrays, nested as saved
    write_state_dict("model_0.pth", {"cnn.conv1.weight": array, ...})

Files are read with ``torch.load(..., weights_only=True)``: tensors and plain containers only,
never arbitrary pickled objects (loading those runs code from the file). A whole pickled
``nn.Module`` is therefore refused; save its ``state_dict()`` instead.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cict_jax.io import files

INSTALL_HINT = "pip install -e '.[torch]' (or pip install torch)"


class TorchNotInstalledError(ImportError):
    """PyTorch is needed for a ``.pth`` file and is not installed."""


def import_torch(purpose: str) -> Any:
    """The ``torch`` module; raises :class:`TorchNotInstalledError` (one line naming
    ``purpose`` and the install command) when it is absent."""
    try:
        import torch
    except ImportError as err:
        raise TorchNotInstalledError(
            f"{purpose} needs PyTorch, which is not installed ({err}); install it with "
            f"{INSTALL_HINT}"
        ) from None
    return torch


def _to_numpy(value: Any, torch: Any) -> Any:
    if isinstance(value, torch.Tensor):
        tensor = value.detach().cpu()
        if tensor.dtype == torch.bfloat16:  # NumPy has no bfloat16
            tensor = tensor.float()
        return tensor.numpy()
    if isinstance(value, Mapping):
        return {k: _to_numpy(v, torch) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_to_numpy(v, torch) for v in value)
    return value


def read_torch_file(path: str | Path) -> Any:
    """What ``torch.save`` wrote to ``path``, with every tensor as a NumPy array (bfloat16 as
    float32) and containers kept (a state dict is a dict of arrays).

    Raises:
      TorchNotInstalledError without torch; FileNotFoundError; ValueError naming the file
      when it is not a PyTorch file of tensors and plain containers.
    """
    path = Path(path)
    torch = import_torch(f"reading {path}")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        loaded = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
        raise ValueError(
            f"{path}: not a PyTorch file of tensors ({type(err).__name__}: {str(err)[:200]}); "
            "expected what torch.save(model.state_dict(), path) writes"
        ) from err
    return _to_numpy(loaded, torch)


def write_state_dict(path: str | Path, state_dict: Mapping[str, np.ndarray]) -> Path:
    """Writes ``{name: array}`` as a PyTorch state dict (CPU tensors) to ``path``, atomically
    (``io.files.write_bytes``), so ``path`` is never half-written."""
    path = Path(path)
    torch = import_torch(f"writing {path}")
    tensors = {name: torch.from_numpy(np.ascontiguousarray(value))
               for name, value in state_dict.items()}
    buffer = io.BytesIO()
    torch.save(tensors, buffer)
    return files.write_bytes(path, buffer.getvalue())
