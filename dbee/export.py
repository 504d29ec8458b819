"""Export a PPO checkpoint as a deployable policy: ``policy.onnx``, ``policy.pt`` (TorchScript) and
``policy.json`` (the contract: :class:`dbee.deploy.contract.PolicyContract`), verified against torch.

The exported network is rsl-rl's deterministic actor (``MLPModel.as_onnx``: observation normaliser, MLP,
mean action), with the fixed tensor names ``obs`` (batch, layout.size) and ``actions`` (batch, 6), float32,
ONNX opset 18. Parity: ONNX Runtime against the torch module on random observations (drawn around the
normaliser's statistics, so they span what the network was trained on) and on observations recorded by
running the policy in the task; the largest absolute difference must stay below ``tolerance`` (1e-5).
"""

from __future__ import annotations

import logging
import math
import os
import platform
import shutil
import tempfile
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from dbee.actuation import ActionMapping
from dbee.atomic import replaced_atomically, save_torchscript_atomic, write_text_atomic
from dbee.deploy.contract import (
    ONNX_INPUT,
    ONNX_OPSET,
    ONNX_OUTPUT,
    PolicyContract,
    SensingConfig,
    config_hash,
    file_sha256,
    to_jsonable,
)  # fmt: skip
from dbee.observation import ObservationLayout, SensingNoise


class CheckpointError(ValueError):
    """A file that is not a dbee PPO checkpoint (or one this exporter cannot rebuild)."""


@dataclass(frozen=True)
class ExportConfig:
    random_count: int = 1000
    recorded_count: int = 1000
    record_worlds: int = 4  # worlds of the recording task (CPU)
    record_physics_dt: float = 2.0e-3  # [s] the recording needs the observation distribution, not 1 ms accuracy
    tolerance: float = 1.0e-5
    seed: int = 0
    device: str = "cpu"


def load_checkpoint(path: str | Path) -> tuple[torch.nn.Module, dict, dict]:
    """Rebuild the actor of ``OUT/checkpoint.pt`` (rsl-rl ``MLPModel``); returns (actor, config, checkpoint)."""
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file; pass OUT/checkpoint.pt of a scripts/train.py run")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # torch.load's note when handed a TorchScript archive
            saved = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # noqa: BLE001 - any unreadable file gets the same clear message
        raise CheckpointError(f"{path}: not a torch checkpoint ({error})") from error
    if isinstance(saved, torch.jit.ScriptModule):
        raise CheckpointError(f"{path}: a TorchScript export (policy.pt), not a checkpoint; pass OUT/checkpoint.pt")
    if not isinstance(saved, dict) or "alg" not in saved or "config" not in saved:
        raise CheckpointError(
            f"{path}: not a dbee checkpoint (expected keys 'alg' and 'config', as dbee.learning.ppo writes)"
        )
    state = saved["alg"].get("actor_state_dict")
    if state is None:
        raise CheckpointError(f"{path}: 'alg' holds no actor_state_dict")
    config = saved["config"]
    ppo, task = config["ppo"], config["task"]
    layout = ObservationLayout(task.get("observation", "scan6x6"))
    obs = TensorDict({"policy": torch.zeros(1, layout.size)}, batch_size=[1])
    actor = MLPModel(obs, {"actor": ["policy"]}, "actor", 6, hidden_dims=list(ppo["actor_hidden"]),
                     activation=ppo["activation"], obs_normalization=True,
                     distribution_cfg={"class_name": "GaussianDistribution", "init_std": ppo["init_std"]})  # fmt: skip
    try:
        actor.load_state_dict(state, strict=True)
    except RuntimeError as error:
        raise CheckpointError(f"{path}: actor weights do not fit the configured network ({error})") from error
    return actor.eval(), config, saved


def export_onnx(actor, path: Path) -> None:
    """The deterministic actor as ONNX (opset 18, names obs -> actions, dynamic batch), written atomically."""
    import onnx

    module = actor.as_onnx(verbose=False).to("cpu").eval()
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # the exporter logs every torchvision op it cannot find
    with replaced_atomically(path) as tmp:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)  # torch's own deprecations inside torch.export
                torch.onnx.export(module, module.get_dummy_inputs(), str(tmp), input_names=[ONNX_INPUT],
                                  output_names=[ONNX_OUTPUT], opset_version=ONNX_OPSET, dynamo=True,
                                  external_data=False, dynamic_shapes=({0: torch.export.Dim("batch")},),
                                  verbose=False)  # fmt: skip
        finally:
            quiet.setLevel(level)
        onnx.checker.check_model(onnx.load(str(tmp)))


def export_torchscript(actor, path: Path) -> None:
    scripted = torch.jit.script(actor.as_jit().to("cpu").eval())
    save_torchscript_atomic(scripted, path)


def random_observations(actor, count: int, seed: int) -> np.ndarray:
    """``count`` observations drawn around the normaliser's statistics: mean + 3 std * U(-1, 1)."""
    norm = actor.obs_normalizer
    mean = norm._mean.detach().cpu().numpy().reshape(-1)
    std = norm._std.detach().cpu().numpy().reshape(-1)
    rng = np.random.default_rng(seed)
    return (mean + 3.0 * np.maximum(std, 1e-2) * rng.uniform(-1.0, 1.0, (count, mean.size))).astype(np.float32)


def record_observations(
    policy: torch.nn.Module, task_config: dict, cfg: ExportConfig, progress: bool = True
) -> np.ndarray:
    """Observations the policy meets in its own task: run it (TorchScript, deterministic) in a small CPU
    copy of the training task until ``recorded_count`` have been seen. Imports the task lazily: the
    exporter is a research-side tool, the runtime (dbee.deploy) never imports dbee.tasks."""
    import warp as wp

    from dbee.sensors import HeightScanConfig
    from dbee.tasks.stair import RewardWeights, StairTask, StairTaskConfig

    known = set(StairTaskConfig.__dataclass_fields__)
    values = {k: v for k, v in task_config.items() if k in known}
    values["scan"] = HeightScanConfig.from_record(values.get("scan", {}))
    values["weights"] = RewardWeights(**values.get("weights", {}))
    values["tilt_gains"] = tuple(values.get("tilt_gains", (3.0, 7.0)))
    values["sensing"] = SensingNoise.from_dict(values.get("sensing"))
    values.update(world_count=cfg.record_worlds, device=cfg.device, physics_dt=cfg.record_physics_dt,
                  use_cuda_graph=False, terrain_dir=Path(tempfile.mkdtemp(prefix="dbee-export-")))  # fmt: skip
    if values.get("terrain") == "pyramid":
        values.update(terrain_levels=2, terrain_variations=1)  # same tiles' kind, a small grid on the CPU
    with wp.ScopedDevice(cfg.device):
        task = StairTask(StairTaskConfig(**values))
    steps = math.ceil(cfg.recorded_count / cfg.record_worlds)
    rows, started = [], time.monotonic()
    obs = task.obs_t.clone()
    with torch.no_grad():
        for k in range(steps):
            rows.append(obs.numpy().copy())
            obs = task.step(policy(obs).clamp(-1.0, 1.0))[0].clone()
            if progress and (k + 1) % 25 == 0:
                print(f"  recorded {min((k + 1) * cfg.record_worlds, cfg.recorded_count)}/{cfg.recorded_count} "
                      f"observations ({time.monotonic() - started:.0f} s)", flush=True)  # fmt: skip
    shutil.rmtree(values["terrain_dir"], ignore_errors=True)
    return np.concatenate(rows)[: cfg.recorded_count].astype(np.float32)


def parity(onnx_path: Path, module: torch.nn.Module, observations: np.ndarray) -> float:
    """Largest |ONNX Runtime - torch| over the actions of ``observations`` (n, size)."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    ours = session.run([ONNX_OUTPUT], {ONNX_INPUT: observations})[0]
    with torch.no_grad():
        theirs = module(torch.from_numpy(observations)).numpy()
    return float(np.abs(ours - theirs).max())


def versions() -> dict:
    import onnx
    import onnxruntime
    import rsl_rl
    import warp as wp

    from dbee.provenance import git_commit

    def version(module) -> str:
        return getattr(module, "__version__", "unknown")

    return {"commit": git_commit(), "python": platform.python_version(), "torch": torch.__version__,
            "onnx": onnx.__version__, "onnxruntime": onnxruntime.__version__, "warp": wp.__version__,
            "numpy": np.__version__, "rsl_rl": version(rsl_rl)}  # fmt: skip


def export_policy(checkpoint: str | Path, out: str | Path, cfg: ExportConfig = ExportConfig(),
                  recorded: np.ndarray | None = None, progress: bool = True) -> dict:  # fmt: skip
    """Write ``out/policy.onnx``, ``out/policy.pt`` and ``out/policy.json``; returns policy.json's content.

    ``checkpoint``: a run's ``checkpoint.pt``, or a kept TorchScript policy (``runs/X/checkpoints/policy_N.pt``,
    ``docs/policies/...``) with its training record ``<stem>_config.json`` beside it (as docs/policies keeps them,
    or the run's ``config.json`` two folders up). ``recorded``: observations to check parity on instead of recording
    them in the task. Raises ValueError if the parity error exceeds ``cfg.tolerance`` (the files are then not
    written)."""
    checkpoint = Path(checkpoint)
    kept = _kept_policy(checkpoint)
    if kept is None:
        actor, config, saved = load_checkpoint(checkpoint)
        reference = actor.as_jit().eval()
        training = {"checkpoint": str(checkpoint.resolve()), "iteration": saved.get("iteration"),
                    "env_steps": saved.get("env_steps")}  # fmt: skip
    else:
        reference, config, record = kept
        actor = None
        training = {"kept_policy": str(checkpoint.resolve()), "record": str(record)}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    task = config["task"]
    layout = ObservationLayout(task.get("observation", "scan6x6"))
    work = Path(tempfile.mkdtemp(prefix="dbee-export-", dir=out))
    try:
        if progress:
            print(f"exporting {checkpoint} ({training.get('iteration', 'kept policy')}) -> {out}", flush=True)
        if actor is not None:
            export_onnx(actor, work / "policy.onnx")
            export_torchscript(actor, work / "policy.pt")
        else:
            export_onnx_from_torchscript(reference, layout.size, work / "policy.onnx")
            shutil.copyfile(checkpoint, work / "policy.pt")
        jit = torch.jit.load(str(work / "policy.pt"))
        if actor is not None:
            random_obs = random_observations(actor, cfg.random_count, cfg.seed)
        else:  # no normaliser statistics in a TorchScript file: a standard normal instead
            random_obs = np.random.default_rng(cfg.seed).standard_normal((cfg.random_count, layout.size))
            random_obs = random_obs.astype(np.float32)
        if recorded is None:
            recorded = record_observations(jit, task, cfg, progress)
        recorded = np.asarray(recorded, dtype=np.float32)
        layout.check(recorded)
        errors = {
            "random": {"count": len(random_obs), "max_abs_error": parity(work / "policy.onnx", reference, random_obs)},
            "recorded": {"count": len(recorded), "max_abs_error": parity(work / "policy.onnx", reference, recorded)},
            "torchscript_vs_eager": float(np.abs(jit(torch.from_numpy(recorded)).detach().numpy()
                                                 - reference(torch.from_numpy(recorded)).detach().numpy()).max()),
        }  # fmt: skip
        worst = max(errors["random"]["max_abs_error"], errors["recorded"]["max_abs_error"])
        if not worst < cfg.tolerance:
            raise ValueError(f"ONNX parity {worst:.3g} exceeds the tolerance {cfg.tolerance:g}; files not written")
        asset = task.get("asset")
        contract = PolicyContract.for_asset(
            *(() if asset is None else (asset,)),
            layout=layout,
            mapping=ActionMapping(mode=task.get("actuation", "hybrid")),
            sensing=SensingConfig.from_task_config(task),
        )
        contract = replace(
            contract, extra=to_jsonable({
                "onnx": {"file": "policy.onnx", "sha256": file_sha256(work / "policy.onnx"), "opset": ONNX_OPSET,
                         "input": {"name": ONNX_INPUT, "shape": ["batch", layout.size], "dtype": "float32"},
                         "output": {"name": ONNX_OUTPUT, "shape": ["batch", 6], "dtype": "float32"},
                         "contents": "observation normaliser + MLP + deterministic (mean) action; not clipped"},
                "torchscript": {"file": "policy.pt", "sha256": file_sha256(work / "policy.pt")},
                "parity": {**errors, "tolerance": cfg.tolerance, "max_abs_error": worst},
                "training": {**training, "config_sha256": config_hash(config), "config": config},
                "versions": versions(),
                "ardupilot_parameters": _parameters(contract),
            }),
        )  # fmt: skip
        for name in ("policy.onnx", "policy.pt"):
            os.replace(work / name, out / name)
        write_text_atomic(out / "policy.json", _dumps(contract.to_dict()))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return contract.to_dict()


def _kept_policy(path: Path) -> tuple[torch.jit.ScriptModule, dict, Path] | None:
    """A kept TorchScript policy, its training config and the record it came from; None for a checkpoint."""
    import json

    if not path.is_file():
        raise CheckpointError(f"{path}: no such file; pass a run's checkpoint.pt or a kept policy")
    try:
        module = torch.jit.load(str(path), map_location="cpu")
    except Exception:  # noqa: BLE001 - not TorchScript: a checkpoint, which load_checkpoint reads and judges
        return None
    # docs/policies/<stem>_config.json, a run's checkpoints/policy_N.pt two folders below it, or its policy.pt
    for record in (path.with_name(path.stem + "_config.json"), path.parent.parent / "config.json",
                   path.parent / "config.json"):  # fmt: skip
        if record.is_file():
            try:
                data = json.loads(record.read_text())
            except ValueError as error:
                raise CheckpointError(f"{record}: not valid JSON ({error})") from error
            config = data.get("config", data)
            if "task" not in config:
                raise CheckpointError(f"{record}: no task configuration ('config.task'); not a dbee training record")
            if data.get("robot_asset") and config["task"].get("asset") is None:
                # A kept policy names the robot it was trained on (docs/policies): the contract and the recording
                # task must be that robot's, not whatever the shipped asset is today.
                repo = Path(__file__).resolve().parents[1]
                config = {**config, "task": {**config["task"], "asset": str(repo / data["robot_asset"])}}
            return module.eval(), config, record
    raise CheckpointError(
        f"{path}: a TorchScript policy without its training record: put <stem>_config.json beside it (as "
        "docs/policies keeps them) or export the run's checkpoint.pt"
    )


def export_onnx_from_torchscript(module: torch.jit.ScriptModule, size: int, path: Path) -> None:
    """A kept TorchScript policy as ONNX (opset 18, obs -> actions, dynamic batch) through torch's TorchScript
    exporter, written atomically: the actor it was scripted from is not in the file, so torch.export cannot trace
    it."""
    import onnx

    with replaced_atomically(path) as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the legacy exporter's deprecation and signature notes
            torch.onnx.export(module, (torch.zeros(1, size),), str(tmp), input_names=[ONNX_INPUT],
                              output_names=[ONNX_OUTPUT], opset_version=ONNX_OPSET, dynamo=False,
                              dynamic_axes={ONNX_INPUT: {0: "batch"}, ONNX_OUTPUT: {0: "batch"}})  # fmt: skip
        onnx.checker.check_model(onnx.load(str(tmp)))


def _parameters(contract: PolicyContract) -> list[dict]:
    from dbee.deploy.ardupilot import required_parameters

    g = contract.geometry
    return [p.__dict__ for p in required_parameters(contract.channels, g.wheel_radius[0], g.wheel_offsets[0][1])]


def _dumps(data: dict) -> str:
    import json

    return json.dumps(to_jsonable(data), indent=2) + "\n"


class OnnxController:
    """An exported ONNX policy (``policy.onnx`` + ``policy.json``, :class:`dbee.deploy.policy.OnnxPolicy`)
    for every world: one ONNX Runtime call per world and step (the export has a batch of one)."""

    def __init__(self, path: Path, layout: ObservationLayout, world_count: int):
        from dbee.deploy.policy import OnnxPolicy

        self.policy = OnnxPolicy(path)
        if self.policy.layout.variant != layout.variant:
            wanted = self.policy.layout.variant
            raise ValueError(f"{path}: the policy reads the {wanted} observation layout; the task builds "
                             f"{layout.variant} (give --observation {wanted})")  # fmt: skip
        self.world_count = world_count

    def reset(self, mask: torch.Tensor | None = None) -> None:
        pass

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        obs = observation.detach().cpu().numpy()
        action = np.stack([self.policy(row) for row in obs])
        return torch.as_tensor(action, dtype=torch.float32, device=observation.device)
