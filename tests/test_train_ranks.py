"""pipeline.distributed and pipeline.train under several ranks: global-batch
BatchNorm on CPU, the process group's timeout, the per-rank batch, and ranks that
would resume from different epochs.

Guards against CPU DDP normalising each rank's half batch on its own (the 2-rank run
then trains something else than one process), a process group left at the default
collective timeout, a 16-GPU run of the paper's batch 16 refused for BatchNorm's sake,
and a multi-node resume where one node cannot see the checkpoint and starts over
while the other resumes (the job then hangs or trains garbage).
"""

import os
import socket
import sys
import threading
from datetime import timedelta
from pathlib import Path

import pytest
import torch
import torch.distributed as dist

from pipeline import distributed

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _train_worker import run


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _spawn(fn, *args) -> None:
    method = "fork" if threading.active_count() == 1 else "spawn"
    torch.multiprocessing.start_processes(
        fn, args=args, nprocs=2, join=True, start_method=method
    )


def _env(rank: int, port: int) -> None:
    os.environ.update(
        WORLD_SIZE="2",
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )


def _bn_data():
    g = torch.Generator().manual_seed(0)
    x2 = torch.randn(6, 5, 4, 3, generator=g, dtype=torch.float64) * 3 + 1
    x1 = torch.randn(6, 5, generator=g, dtype=torch.float64) - 2
    w2 = torch.randn(6, 5, 4, 3, generator=g, dtype=torch.float64)
    w1 = torch.randn(6, 5, generator=g, dtype=torch.float64)
    return (x2, w2, torch.nn.BatchNorm2d(5)), (x1, w1, torch.nn.BatchNorm1d(5))


def _bn_rank(rank: int, port: int, out: Path) -> None:
    _env(rank, port)
    dist.init_process_group("gloo")
    results = []
    for x, w, bn in _bn_data():
        bn = distributed.all_reduce_batchnorm(bn.double())
        torch.manual_seed(0)
        with torch.no_grad():  # non-trivial affine parameters
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(-1, 1)
        mine = x[rank::2].clone().requires_grad_(True)
        y = bn(mine)
        (y * w[rank::2]).sum().backward()
        results.append((y.detach(), mine.grad, bn.weight.grad, bn.running_var))
    torch.save(results, out / f"bn{rank}.pt")
    dist.destroy_process_group()


def test_all_reduce_batchnorm_equals_one_batchnorm_over_the_union(tmp_path):
    _spawn(_bn_rank, _free_port(), tmp_path)
    ranks = [torch.load(tmp_path / f"bn{r}.pt", weights_only=True) for r in (0, 1)]
    for i, (x, w, bn) in enumerate(_bn_data()):
        torch.manual_seed(0)
        bn = bn.double()
        with torch.no_grad():
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(-1, 1)
        x = x.clone().requires_grad_(True)
        y = bn(x)
        (y * w).sum().backward()
        for r in (0, 1):
            y_r, gx_r, gw_r, rv_r = ranks[r][i]
            torch.testing.assert_close(y_r, y.detach()[r::2], rtol=1e-10, atol=1e-10)
            torch.testing.assert_close(gx_r, x.grad[r::2], rtol=1e-10, atol=1e-10)
            # each rank's weight grad is its own share; DDP averages (x 2 = sum)
            torch.testing.assert_close(rv_r, bn.running_var, rtol=1e-10, atol=1e-12)
        gw = ranks[0][i][2] + ranks[1][i][2]
        torch.testing.assert_close(gw, bn.weight.grad, rtol=1e-10, atol=1e-10)


def test_process_group_gets_the_timeout(monkeypatch, tmp_path):
    calls = {}
    monkeypatch.setattr(dist, "is_initialized", lambda: False)
    monkeypatch.setattr(
        dist, "init_process_group", lambda backend, **kw: calls.update(kw, b=backend)
    )
    monkeypatch.setattr(dist, "barrier", lambda: calls.update(barrier=True))
    monkeypatch.setattr(dist, "destroy_process_group", lambda: None)
    with distributed.process_group(2, torch.device("cpu"), 5400.0):
        pass
    assert calls["timeout"] == timedelta(seconds=5400)
    assert calls["b"] == "gloo" and calls["barrier"]
    with pytest.raises(ValueError, match="train.dist_timeout_s must be > 0"):
        with distributed.process_group(2, torch.device("cpu"), 0.0):
            pass


def test_per_rank_batch_of_one_is_allowed_under_ddp():
    assert distributed.per_rank_batch(16, 1000, 16) == 1  # 2 nodes x 8 GPUs, batch 16
    assert distributed.per_rank_batch(16, 1000, 2) == 8
    with pytest.raises(ValueError, match="at least 2 training samples per batch"):
        distributed.per_rank_batch(1, 1000, 1)
    with pytest.raises(ValueError, match="not divisible by 3 ranks"):
        distributed.per_rank_batch(16, 1000, 3)


def _split_rank(rank: int, port: int, out: Path) -> None:
    _env(rank, port)
    # rank 0 sees the checkpoint of epoch 1; rank 1 (another node, no shared disk) not
    run(out / ("ckpt" if rank == 0 else "empty"), epochs=2, batch_size=4, n_train=8)


def test_ranks_that_see_different_checkpoints_refuse_to_start(tmp_path):
    run(tmp_path / "ckpt", epochs=1, batch_size=4, n_train=8)
    with pytest.raises(Exception, match="must be on a filesystem every node sees"):
        _spawn(_split_rank, _free_port(), tmp_path)
