"""The device and the CPU threads a Stage-2 command runs on."""
from __future__ import annotations

import torch

from alp.errors import UserError


def set_threads(n: int) -> None:
    """Use ``n`` torch CPU threads (0 = leave torch's default)."""
    if int(n) > 0:
        torch.set_num_threads(int(n))


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"device={name} asked but CUDA is not available; use device=cpu or auto")
    return torch.device(name)
