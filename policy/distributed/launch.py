"""The process group of a training job, from torchrun's environment (or a world of one without torchrun).

torchrun (torch.distributed.run) starts one process per device and sets, in each, RANK, WORLD_SIZE, LOCAL_RANK,
LOCAL_WORLD_SIZE, MASTER_ADDR and MASTER_PORT; `init_process_group("env://")` reads them. The backend follows the
device: gloo on the CPU, and on CUDA NCCL for CUDA tensors with gloo beside it for CPU tensors
("cpu:gloo,cuda:nccl": torch.distributed.checkpoint's planning and the small bookkeeping collectives stay on the
CPU). Each CUDA process takes device cuda:LOCAL_RANK.

A process started without torchrun (one GPU, or the tests' reference run) joins a world of one over an in-memory
store (no port, no network), so DDP / FSDP and the checkpoint code run the same way in it.

Workers die with their launcher: torchrun starts each worker in a session of its own, so a torchrun that is killed
outright (SIGKILL) would leave its workers blocked in a collective forever; `init_distributed` arms the parent-death
signal (prctl PR_SET_PDEATHSIG) in a worker, so the kernel kills it when its launcher goes.

Workers end without the interpreter's finalization (`end_worker`): after FSDP2 has run, destroy_process_group() does
not free the gloo group (DTensor's module-level caches of sharding plans and mesh topology keep the DeviceMesh, and
through it the group, alive), so its C++ threads (pt_gloo_runloop x2, gloo_tcp_loop) would be torn down while
Python finalizes its modules. Once, in CI, a rank aborted there ("terminate called without an active exception",
SIGABRT) after a complete run, and torchrun failed the job. By then the outputs are written and closed, so the worker
flushes its streams and leaves with os._exit.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import datetime
import logging
import os
import signal
import sys
from dataclasses import dataclass
from typing import NoReturn

import torch
import torch.distributed as dist

TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
DEFAULT_TIMEOUT_S = 600.0
_PR_SET_PDEATHSIG = 1


def launched_by_torchrun() -> bool:
    """Whether this process is a worker of torchrun (or of anything that sets its variables)."""
    return all(v in os.environ for v in TORCHRUN_VARS)


class RankFailure(RuntimeError):
    """A training step failed on this rank (often: a collective broke because another rank stopped)."""


@dataclass
class DistEnv:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    backend: str
    owns_group: bool  # this module created the process group (and destroys it in shutdown)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def describe(self) -> str:
        return f"rank {self.rank} of {self.world_size} ({self.backend}, {self.device})"


def _die_with_launcher() -> None:
    """Arm SIGKILL on the parent's death (Linux); exit now if the parent died before it was armed."""
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # re-parented between the two calls: the launcher is gone
        os._exit(70)


def resolve_device(requested: str, local_rank: int) -> torch.device:
    """The device of this process: cuda -> cuda:LOCAL_RANK (one process per GPU); cpu stays cpu."""
    device = torch.device(requested)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {requested!r} requested but CUDA is not available here")
        index = local_rank if device.index is None else device.index
        torch.cuda.set_device(index)
        return torch.device("cuda", index)
    return device


def init_distributed(requested_device: str = "cpu", timeout_s: float = DEFAULT_TIMEOUT_S) -> DistEnv:
    """Join (or create) the default process group; returns where this process stands in it."""
    torchrun = launched_by_torchrun()
    local_rank = int(os.environ.get("LOCAL_RANK", "0")) if torchrun else 0
    device = resolve_device(requested_device, local_rank)
    backend = "cpu:gloo,cuda:nccl" if device.type == "cuda" else "gloo"
    if dist.is_available() and dist.is_initialized():  # a caller set it up: use it as it is
        return DistEnv(dist.get_rank(), dist.get_world_size(), local_rank, device, str(dist.get_backend()), False)
    timeout = datetime.timedelta(seconds=timeout_s)
    if torchrun:
        _die_with_launcher()
        kwargs = {"device_id": device} if device.type == "cuda" else {}
        dist.init_process_group(backend=backend, init_method="env://", timeout=timeout, **kwargs)
    else:
        dist.init_process_group(backend=backend, store=dist.HashStore(), rank=0, world_size=1, timeout=timeout)
    return DistEnv(dist.get_rank(), dist.get_world_size(), local_rank, device, backend, True)


def shutdown(env: DistEnv | None) -> None:
    if env is not None and env.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def end_worker(code: int) -> NoReturn:
    """Leave a torchrun worker with `code` once its work is done: flush the logs and streams, then os._exit.

    Skips the interpreter's finalization, where a gloo group that outlived destroy_process_group() would be torn
    down (see the module's docstring). Only for the end of a worker: atexit handlers do not run."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more can be said on it
            pass
    os._exit(code)


def barrier(env: DistEnv) -> None:
    if env.world_size > 1:
        dist.barrier()


def all_mean(values: list[float], env: DistEnv) -> list[float]:
    """The mean over ranks of each of `values` (float64 on the CPU group)."""
    if env.world_size == 1:
        return list(values)
    t = torch.tensor(values, dtype=torch.float64)  # CPU: gloo (alone, or beside NCCL)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return (t / env.world_size).tolist()


def broadcast_module_(module: torch.nn.Module, env: DistEnv) -> None:
    """Rank 0's parameters and buffers in every rank (for freshly initialised parts, before sharding)."""
    if env.world_size == 1:
        return
    with torch.no_grad():
        for t in list(module.parameters()) + list(module.buffers()):
            dist.broadcast(t.detach(), src=0)  # CPU tensors over gloo, CUDA tensors over NCCL
