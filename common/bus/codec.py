"""The weight codec: named torch modules <-> the flat `<module>.<tensor>` float32 arrays a
weights message carries (and back), so published weights need no pickle."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

Modules = Mapping[str, nn.Module | None]  # None: a module the method does not have


def module_tensors(modules: Modules) -> dict[str, torch.Tensor]:
    """Every tensor of every present module, named `<module>.<tensor>`."""
    return {f"{name}.{k}": v for name, m in modules.items() if m is not None
            for k, v in m.state_dict().items()}


def module_arrays(modules: Modules) -> dict[str, np.ndarray]:
    """`module_tensors` as numpy arrays, as a weights message carries them."""
    return {k: v.detach().numpy() for k, v in module_tensors(modules).items()}


def array_shapes(modules: Modules) -> dict[str, tuple[int, ...]]:
    """The names and shapes a weights message of these modules carries."""
    return {k: tuple(v.shape) for k, v in module_tensors(modules).items()}


def load_module_arrays(modules: Modules, arrays: Mapping[str, Any]) -> None:
    """Copy arrays (already validated against `array_shapes`) into the present modules."""
    for name, module in modules.items():
        if module is not None:
            prefix = f"{name}."
            module.load_state_dict({k[len(prefix):]: torch.from_numpy(np.array(v, copy=True))
                                    for k, v in arrays.items() if k.startswith(prefix)})
