"""DD-PPO collectives (alp.rl.distributed) in real process groups: two gloo ranks on CPU,
and, where a GPU is present, one NCCL rank (NCCL rejects CPU tensors)."""
import os
import socket

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import torch.nn as nn

from alp.rl import distributed as ddp


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _gloo_rank(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank))
    info = ddp.init_from_env("cpu")
    try:
        torch.manual_seed(rank)  # different weights per rank until the broadcast
        net = nn.Sequential(nn.Linear(3, 2), nn.BatchNorm1d(2))
        ddp.broadcast_module(net)
        net[1].running_mean.fill_(float(rank))  # each rank's own statistics
        ddp.all_reduce_buffers(net)
        params = list(net.parameters())
        for p in params:
            p.grad = torch.full_like(p, float(rank + 1))  # rank 0: 1, rank 1: 2 -> mean 1.5
        params[-1].grad = None  # a parameter without a gradient on every rank counts as zeros
        ddp.all_reduce_grads(params)
        torch.save({"backend": dist.get_backend(), "device": str(ddp.collective_device()),
                    "info": (info.rank, info.world_size, info.enabled, info.is_main),
                    "any_one": ddp.any_rank(rank == 1), "any_none": ddp.any_rank(False),
                    "weight": net[0].weight.detach().clone(), "running_mean": net[1].running_mean.clone(),
                    "grads": [p.grad.clone() for p in params], "owns": info.owns_group}, f"{out}/rank{rank}.pt")
    finally:
        ddp.shutdown(info)  # what the trainer's close() does
    torch.save({"initialized_after_shutdown": dist.is_initialized()}, f"{out}/rank{rank}_after.pt")


def test_gloo_two_ranks_agree_on_flags_weights_buffers_and_gradients(tmp_path):
    mp.start_processes(_gloo_rank, args=(2, _free_port(), str(tmp_path)), nprocs=2, start_method="spawn")
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1))
    assert r0["backend"] == "gloo" and r0["device"] == "cpu"
    assert r0["info"] == (0, 2, True, True) and r1["info"] == (1, 2, True, False)
    assert r0["any_one"] and r1["any_one"], "a flag set on rank 1 only is seen on both"
    assert not r0["any_none"] and not r1["any_none"]
    assert torch.equal(r0["weight"], r1["weight"]), "broadcast gives every rank rank 0's weights"
    assert torch.equal(r0["running_mean"], torch.full((2,), 0.5))
    assert torch.equal(r1["running_mean"], r0["running_mean"])
    for g0, g1 in zip(r0["grads"][:-1], r1["grads"][:-1]):
        assert torch.equal(g0, torch.full_like(g0, 1.5)) and torch.equal(g0, g1)
    assert torch.equal(r0["grads"][-1], torch.zeros(2))
    assert r0["owns"] and r1["owns"]
    assert not any(torch.load(tmp_path / f"rank{r}_after.pt")["initialized_after_shutdown"] for r in (0, 1))


def test_without_a_process_group_the_collectives_are_the_identity():
    assert not dist.is_initialized()
    assert ddp.any_rank(True) is True and ddp.any_rank(False) is False
    net = nn.Linear(2, 2)
    net.weight.grad = torch.ones(2, 2)
    ddp.all_reduce_grads([net.weight])
    assert torch.equal(net.weight.grad, torch.ones(2, 2))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="NCCL needs a GPU")
def test_nccl_any_rank_reduces_on_the_gpu(tmp_path):
    """The bug this guards against: a CPU flag tensor, which NCCL refuses to all-reduce."""
    store = dist.FileStore(str(tmp_path / "store"), 1)
    dist.init_process_group("nccl", store=store, rank=0, world_size=1)
    try:
        assert ddp.collective_device().type == "cuda"
        assert ddp.any_rank(True) is True and ddp.any_rank(False) is False
    finally:
        dist.destroy_process_group()
