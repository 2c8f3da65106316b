"""DD-PPO plumbing: one process per rank (torchrun), gradients averaged by all-reduce.

Every rank steps its own envs and computes gradients on its own rollout; averaging the
gradients before each optimiser step keeps the weights identical on all ranks (Wijmans
et al. 2019, without the preemption of stragglers). Backend: gloo on CPU, nccl on GPU;
the tensors of a collective live on the backend's device (the gradients and buffers are
the model's, which is on that device; a flag is made there, see ``collective_device``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn as nn


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    owns_group: bool = False  # init_from_env started the process group, so shutdown() ends it

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_from_env(device: str = "auto") -> DistInfo:
    """Read torchrun's RANK/WORLD_SIZE/LOCAL_RANK; start the process group when > 1 rank."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() if device == "auto" else device.startswith("cuda")
    dev = torch.device(f"cuda:{local}") if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    owns = world > 1 and not dist.is_initialized()
    if owns:
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    return DistInfo(rank, world, local, dev, owns)


def shutdown(info: DistInfo) -> None:
    """End the process group ``init_from_env`` started (nccl warns of a leak otherwise, and a
    second trainer in the same process could not start its own)."""
    if info.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def all_reduce_grads(params: list[nn.Parameter]) -> None:
    """Average the gradients of ``params`` over all ranks (one flat buffer, one all-reduce)."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    flat /= dist.get_world_size()
    off = 0
    for p, g in zip(params, grads):
        n = g.numel()
        p.grad = flat[off:off + n].view_as(p).clone()
        off += n


def all_reduce_buffers(module: nn.Module) -> None:
    """Average floating-point buffers (BatchNorm running stats), which each rank updates
    from its own frames, so that the whole state, not only the weights, stays identical."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return
    for b in module.buffers():
        if b.is_floating_point():
            dist.all_reduce(b.data)
            b.data /= dist.get_world_size()


def broadcast_module(module: nn.Module, src: int = 0) -> None:
    """Copy rank ``src``'s parameters and buffers to every rank (same start everywhere)."""
    if not (dist.is_available() and dist.is_initialized()):
        return
    for t in list(module.parameters()) + list(module.buffers()):
        dist.broadcast(t.data, src)


def collective_device() -> torch.device:
    """Where a tensor made for a collective must live: NCCL reduces CUDA tensors only
    (this process's GPU), gloo CPU tensors."""
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def any_rank(flag: bool) -> bool:
    """True on every rank if ``flag`` is true on any rank (e.g. a stop request)."""
    if not (dist.is_available() and dist.is_initialized()):
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=collective_device())
    dist.all_reduce(t)
    return bool(t.item() > 0)
