"""Data-parallel training over ``torch.distributed``: one process (rank) per GPU, each simulating its own worlds.

Launch with torchrun (one node or several, torchrun's usual rendezvous)::

    NCCL_NVLS_ENABLE=0 torchrun --nproc_per_node=4 scripts/train.py --device cuda --worlds 4096 ...

:func:`init` reads torchrun's ``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK``, picks this rank's device (``cuda:LOCAL_RANK``
for torch *and* Warp, or the CPU), sets NCCL's NVLink multicast off unless told otherwise, and starts the process
group (NCCL on CUDA, gloo on the CPU). The :class:`DistContext` it returns carries the few collectives a
data-parallel learner needs; every one is a no-op in a single process, so a training loop calls them
unconditionally and single-process runs behave exactly as before:

- ``seed(base)``: ``base + rank`` (different exploration and terrain per rank; rank 0 keeps the run's seed);
- ``broadcast_module``: rank 0's parameters and buffers (normaliser statistics included) to every rank;
- ``all_reduce_gradients``: the mean gradient over ranks, i.e. the gradient of the mean loss over the global
  batch when every rank holds the same number of samples;
- ``any``: one decision (time budget, divergence) the same on every rank, so no rank waits in a collective
  that another has left;
- ``all_gather``: small Python values (episode statistics) for rank 0's log;
- :func:`all_reduce_moments` / :func:`merge_moments`: count-weighted mean/variance merges for observation
  normalisers; :func:`normalize_advantages_`: PPO's advantage normalisation over the global batch.

rsl-rl's PPO does its own gradient all-reduce, KL averaging and learning-rate broadcast when handed
``cfg["multi_gpu"]`` (:meth:`DistContext.rsl_multi_gpu`), and its ``EmpiricalNormalization`` already merges
statistics across ranks whenever a process group is initialised; :mod:`dbee.learning.ppo` adds the rest.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
import torch.distributed as tdist


class DistributedSetupError(ValueError):
    """The launch environment and the request do not fit (the message names the fix)."""


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except ValueError:
        raise DistributedSetupError(f"{name}={value!r} is not an integer; launch through torchrun") from None


def launched() -> bool:
    """True when started by torchrun (or an equivalent launcher) with more than one process (``WORLD_SIZE`` > 1)."""
    return _env_int("WORLD_SIZE", 1) > 1


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in the process group; the defaults are a single process."""

    rank: int = 0  # global rank, 0..world_size-1
    local_rank: int = 0  # rank on this node: the GPU index
    world_size: int = 1
    device: str | None = None  # torch device of this rank ("cuda:1", "cpu"); None: the caller's own (single process)
    backend: str | None = None  # "nccl" or "gloo"; None: no process group

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one that prints, logs and checkpoints."""
        return self.rank == 0

    def seed(self, base: int) -> int:
        """This rank's seed: ``base + rank``."""
        return base + self.rank

    def rsl_multi_gpu(self) -> dict | None:
        """rsl-rl's ``cfg["multi_gpu"]`` (PPO then all-reduces gradients and KL, broadcasts the learning rate)."""
        if not self.is_distributed:
            return None
        return {"global_rank": self.rank, "local_rank": self.local_rank, "world_size": self.world_size}

    def _tensor_device(self) -> str:
        # NCCL reduces CUDA tensors only, gloo CPU tensors.
        return self.device if self.device is not None else "cpu"

    def any(self, flag: bool) -> bool:
        """True on every rank if ``flag`` is true on any rank (a MAX all-reduce)."""
        if not self.is_distributed:
            return bool(flag)
        t = torch.tensor([1.0 if flag else 0.0], device=self._tensor_device())
        tdist.all_reduce(t, op=tdist.ReduceOp.MAX)
        return bool(t.item() > 0.0)

    def all_gather(self, obj: Any) -> list[Any]:
        """Every rank's picklable ``obj``, in rank order, on every rank (``[obj]`` in a single process)."""
        if not self.is_distributed:
            return [obj]
        out: list[Any] = [None] * self.world_size
        tdist.all_gather_object(out, obj)
        return out

    def all_reduce_mean_(self, tensor: torch.Tensor) -> torch.Tensor:
        """In place: the mean of ``tensor`` over ranks (for a ``wp.array``, pass ``wp.to_torch(a)``, a view)."""
        if self.is_distributed:
            tdist.all_reduce(tensor, op=tdist.ReduceOp.SUM)
            tensor /= self.world_size
        return tensor

    def broadcast_module(self, module: torch.nn.Module, src: int = 0) -> None:
        """Rank ``src``'s parameters and buffers (normaliser statistics too) onto every rank."""
        if not self.is_distributed:
            return
        with torch.no_grad():
            for tensor in module.state_dict().values():
                tdist.broadcast(tensor, src=src)

    def all_reduce_gradients(self, params: Iterable[torch.nn.Parameter]) -> None:
        """Replace each ``.grad`` by its mean over ranks, in one packed all-reduce. A missing gradient counts as
        zeros (and is then created), so every rank packs the same layout even where a branch got no gradient."""
        if not self.is_distributed:
            return
        params = [p for p in params if p.requires_grad]
        for p in params:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        if not params:
            return
        packed = torch.cat([p.grad.reshape(-1) for p in params])
        tdist.all_reduce(packed, op=tdist.ReduceOp.SUM)
        packed /= self.world_size
        offset = 0
        for p in params:
            n = p.grad.numel()
            p.grad.copy_(packed[offset : offset + n].view_as(p.grad))
            offset += n

    def barrier(self) -> None:
        if self.is_distributed:
            tdist.barrier()


_CONTEXT = DistContext()


def context() -> DistContext:
    """The context :func:`init` set up, or a single process's when no process group runs."""
    if _CONTEXT.is_distributed and not (tdist.is_available() and tdist.is_initialized()):
        return DistContext()  # shut down since
    return _CONTEXT


def _cuda_counts() -> tuple[int, int]:
    import warp as wp

    return (torch.cuda.device_count() if torch.cuda.is_available() else 0), wp.get_cuda_device_count()


def check_device(device: str | None) -> None:
    """A single process's ``--device``: None (Warp's default), "cpu", or "cuda" / "cuda:N" on a GPU that both
    torch and Warp see (the simulator runs in Warp, the networks in torch). Raises DistributedSetupError, one
    line naming the fix, before anything is built; under torchrun :func:`init` checks the rank's device."""
    if device is None or device == "cpu":
        return
    kind, _, index = device.partition(":")
    if kind != "cuda" or (index and not index.isdigit()):
        raise DistributedSetupError(f"--device {device}: choose cpu, cuda or cuda:N")
    if not torch.cuda.is_available():  # before Warp, whose first look for a driver prints a warning of its own
        raise DistributedSetupError(f"--device {device}: no CUDA GPU here (torch sees none); use --device cpu")
    torch_gpus, warp_gpus = _cuda_counts()
    gpus = min(torch_gpus, warp_gpus)
    if gpus == 0:
        raise DistributedSetupError(f"--device {device}: no CUDA GPU here (torch sees {torch_gpus}, Warp "
                                    f"{warp_gpus}); use --device cpu")  # fmt: skip
    if index and int(index) >= gpus:
        raise DistributedSetupError(f"--device {device}: this machine has {gpus} GPU(s), cuda:0 to cuda:{gpus - 1}")


def init(device: str | None = None) -> DistContext:
    """Join the process group torchrun describes; a single-process context when ``WORLD_SIZE`` <= 1.

    ``device``: "cuda" (or "cuda:N", whose index is replaced by ``LOCAL_RANK``), "cpu", or None (CUDA where
    both torch and Warp see a GPU, else the CPU). On CUDA this rank uses ``cuda:LOCAL_RANK`` for torch and as
    Warp's default device, with NCCL; on the CPU, gloo. ``NCCL_NVLS_ENABLE`` is set to 0 unless already set.
    """
    global _CONTEXT
    world_size = _env_int("WORLD_SIZE", 1)
    if world_size <= 1:
        _CONTEXT = DistContext()
        return _CONTEXT
    rank, local_rank = _env_int("RANK", -1), _env_int("LOCAL_RANK", -1)
    if not 0 <= rank < world_size or not 0 <= local_rank < world_size:
        raise DistributedSetupError(
            f"WORLD_SIZE={world_size} needs 0 <= RANK, LOCAL_RANK < WORLD_SIZE (got RANK={rank}, "
            f"LOCAL_RANK={local_rank}); launch through torchrun, which sets all three"
        )
    if not tdist.is_available():
        raise DistributedSetupError("this torch build has no torch.distributed; run a single process (no torchrun)")
    joined = tdist.is_initialized()  # e.g. by a test, through a file store: then only this context is built
    if joined and (tdist.get_world_size() != world_size or tdist.get_rank() != rank):
        raise DistributedSetupError(
            f"the running process group (rank {tdist.get_rank()} of {tdist.get_world_size()}) does not match "
            f"RANK={rank}, WORLD_SIZE={world_size}; set them as the group was started"
        )
    if not joined and ("MASTER_ADDR" not in os.environ or "MASTER_PORT" not in os.environ):
        raise DistributedSetupError(
            "WORLD_SIZE > 1 but MASTER_ADDR/MASTER_PORT are not set; launch through torchrun "
            "(e.g. torchrun --nproc_per_node=2 scripts/train.py ...)"
        )
    import warp as wp

    torch_gpus, warp_gpus = _cuda_counts()
    kind = (device or ("cuda" if min(torch_gpus, warp_gpus) > 0 else "cpu")).split(":")[0]
    if kind == "cuda":
        if min(torch_gpus, warp_gpus) < local_rank + 1:
            raise DistributedSetupError(
                f"LOCAL_RANK={local_rank} needs cuda:{local_rank}, but torch sees {torch_gpus} and Warp "
                f"{warp_gpus} CUDA device(s) (CUDA_VISIBLE_DEVICES={os.environ.get('CUDA_VISIBLE_DEVICES', 'unset')}); "
                f"start at most {min(torch_gpus, warp_gpus)} process(es) per node (torchrun --nproc_per_node=N) "
                "or pass --device cpu to train on the CPU over gloo"
            )
        if not tdist.is_nccl_available():
            raise DistributedSetupError("CUDA training needs NCCL, which this torch build lacks; pass --device cpu")
        os.environ.setdefault("NCCL_NVLS_ENABLE", "0")  # NVLink multicast off: see docs/design.md
        rank_device, backend = f"cuda:{local_rank}", "nccl"
        torch.cuda.set_device(local_rank)
        wp.set_device(rank_device)
    elif kind == "cpu":
        if not tdist.is_gloo_available():
            raise DistributedSetupError("CPU training over several processes needs gloo, which this torch build lacks")
        rank_device, backend = "cpu", "gloo"
    else:
        raise DistributedSetupError(f"device {device!r}: use cuda or cpu under torchrun")
    if not joined:
        kwargs = {"device_id": torch.device(rank_device)} if backend == "nccl" else {}
        tdist.init_process_group(backend=backend, rank=rank, world_size=world_size, **kwargs)
    _CONTEXT = DistContext(rank, local_rank, world_size, rank_device, backend)
    return _CONTEXT


def shutdown() -> None:
    """Leave the process group (idempotent); later :func:`context` calls see a single process."""
    global _CONTEXT
    if tdist.is_available() and tdist.is_initialized():
        tdist.destroy_process_group()
    _CONTEXT = DistContext()


def quiet_unless_main(ctx: DistContext) -> None:
    """Send this process's stdout to /dev/null unless it is rank 0 (libraries print model summaries and
    progress); stderr stays, so an error on any rank still shows."""
    if not ctx.is_main:
        sys.stdout = open(os.devnull, "w")  # left open: it serves until the process exits


class Moments(NamedTuple):
    """Sample statistics per feature: ``count`` [samples] (scalar), ``mean`` and population ``var`` (biased,
    divided by ``count``), each of the feature shape."""

    count: torch.Tensor
    mean: torch.Tensor
    var: torch.Tensor


def moments(x: torch.Tensor) -> Moments:
    """The moments of ``x``, shape (samples, *features), over its first axis."""
    count = torch.tensor(float(x.shape[0]), dtype=x.dtype, device=x.device)
    return Moments(count, x.mean(dim=0), x.var(dim=0, unbiased=False))


def merge_moments(parts: Iterable[Moments]) -> Moments:
    """The moments of the concatenated samples from each part's: the count-weighted mean, and the variance as
    the count-weighted mean of (var_i + (mean_i - mean)^2) (Chan et al.'s parallel update, in one step)."""
    parts = list(parts)
    count = sum(p.count for p in parts)
    mean = sum(p.count * p.mean for p in parts) / count
    var = sum(p.count * (p.var + (p.mean - mean).square()) for p in parts) / count
    return Moments(count, mean, var)


def all_reduce_moments(x: torch.Tensor, ctx: DistContext | None = None) -> Moments:
    """The moments of every rank's ``x`` (samples, *features) together, on every rank; ranks may hold different
    sample counts. Two all-reduces: the global mean first, then the spreads about it (as rsl-rl's normaliser)."""
    ctx = ctx or context()
    local = moments(x)
    if not ctx.is_distributed:
        return local
    count = local.count.clone()
    tdist.all_reduce(count)
    mean = local.count * local.mean
    tdist.all_reduce(mean)
    mean /= count
    spread = local.count * (local.var + (local.mean - mean).square())
    tdist.all_reduce(spread)
    return Moments(count, mean, spread / count)


def global_mean_std(x: torch.Tensor, ctx: DistContext | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and unbiased standard deviation (``torch.std``'s) of all elements of every rank's ``x``."""
    m = all_reduce_moments(x.reshape(-1, 1), ctx)
    n = m.count
    return m.mean[0], torch.sqrt(m.var[0] * n / (n - 1))


def normalize_advantages_(storage, ctx: DistContext | None = None) -> None:
    """Redo rsl-rl PPO's advantage normalisation over the global batch. ``PPO.compute_returns`` normalises
    ``storage.advantages`` with the local mean and std, which differ per rank, so the all-reduced gradient
    would not be the combined batch's; ``returns - values`` are the raw advantages it started from.
    Call right after ``compute_returns`` (with ``normalize_advantage_per_mini_batch`` off)."""
    ctx = ctx or context()
    if not ctx.is_distributed:
        return
    raw = storage.returns - storage.values
    mean, std = global_mean_std(raw, ctx)
    storage.advantages = (raw - mean) / (std + 1e-8)
