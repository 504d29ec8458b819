"""Export of a (tiny, really trained) PPO checkpoint: ONNX + TorchScript + policy.json, ONNX Runtime
parity with torch on random and recorded observations, the contract's content, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from dbee.tasks.rsl import train_stair
from dbee.tasks.stair import StairTaskConfig

from dbee.deploy.contract import ONNX_OPSET, PolicyContract, config_hash
from dbee.deploy.policy import OnnxPolicy
from dbee.export import CheckpointError, ExportConfig, export_policy, load_checkpoint
from dbee.learning.ppo import PPOConfig, TrainConfig


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    task = StairTaskConfig(world_count=4, device="cpu", terrain="flat", micro_geometry=False)
    ppo = PPOConfig(steps_per_env=4, actor_hidden=(16, 16), critic_hidden=(16, 16), mini_batches=1, learning_epochs=1)
    train_stair(task, TrainConfig(ppo=ppo, iterations=1, out=root / "run", tensorboard=False), progress=False)
    cfg = ExportConfig(recorded_count=200, random_count=1000)
    contract = export_policy(root / "run" / "checkpoint.pt", root / "deploy", cfg, progress=False)
    return root, contract


def test_onnx_matches_torch_on_random_and_recorded_observations(exported):
    root, contract = exported
    parity = contract["parity"]
    assert parity["random"]["count"] == 1000 and parity["recorded"]["count"] == 200
    assert parity["random"]["max_abs_error"] < 1e-5 and parity["recorded"]["max_abs_error"] < 1e-5
    errors = parity["random"]["max_abs_error"], parity["recorded"]["max_abs_error"]
    print(f"ONNX parity: random {errors[0]:.2e}, recorded {errors[1]:.2e}")
    # Independently: ONNX Runtime against the TorchScript policy the training run itself wrote.
    trained = torch.jit.load(str(root / "run" / "policy.pt"))
    obs = np.random.default_rng(3).normal(size=(1000, 58)).astype(np.float32)
    session = ort.InferenceSession(str(root / "deploy" / "policy.onnx"), providers=["CPUExecutionProvider"])
    ours = session.run(["actions"], {"obs": obs})[0]
    assert np.abs(ours - trained(torch.from_numpy(obs)).detach().numpy()).max() < 1e-5


def test_onnx_interface_and_contract(exported):
    root, contract = exported
    model = onnx.load(str(root / "deploy" / "policy.onnx"))
    assert [i.name for i in model.graph.input] == ["obs"] and [o.name for o in model.graph.output] == ["actions"]
    assert {o.version for o in model.opset_import if o.domain in ("", "ai.onnx")} == {ONNX_OPSET}
    data = json.loads((root / "deploy" / "policy.json").read_text())
    assert data["control_rate_hz"] == 50.0 and data["observation"]["size"] == 58
    names = [t["name"] for t in data["observation"]["terms"]]
    assert names[0] == "wheel_speed" and names[-1] == "previous_action"
    assert all(t["unit"] and t["source"] and t["deployment"] for t in data["observation"]["terms"])
    assert data["commands"]["rc_passthrough"]["neutral_pwm"] == [1000, 1000, 1500, 1500, 1500, 1500]
    saved = torch.load(root / "run" / "checkpoint.pt", weights_only=False)
    assert data["training"]["config_sha256"] == config_hash(saved["config"])
    assert {"torch", "onnxruntime", "warp", "commit"} <= set(data["versions"])
    assert any(p["name"] == "RC_OVERRIDE_TIME" for p in data["ardupilot_parameters"])
    loaded = PolicyContract.load(root / "deploy" / "policy.onnx")
    assert loaded.sensing.contact_history == 3 and loaded.mapping.mode == "hybrid"
    policy = OnnxPolicy(root / "deploy" / "policy.onnx")
    assert policy(np.zeros(58)).shape == (6,)
    with pytest.raises(ValueError, match="58"):
        policy(np.zeros(23))


def test_not_a_checkpoint_is_a_clear_error(exported, tmp_path):
    root, _ = exported
    with pytest.raises(CheckpointError, match="a TorchScript export .policy.pt., not a checkpoint"):
        load_checkpoint(root / "run" / "policy.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(CheckpointError, match="not a torch checkpoint"):
        load_checkpoint(junk)
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(Path(tmp_path / "missing.pt"))


def test_a_kept_torchscript_policy_exports_with_its_record(exported, tmp_path):
    """A kept policy (TorchScript + <stem>_config.json, as docs/policies keeps them) exports to ONNX through
    torch's TorchScript exporter, with the same parity check, and its contract is the robot its record names."""
    root, _ = exported
    kept = tmp_path / "kept" / "policy_00001.pt"
    kept.parent.mkdir()
    kept.write_bytes((root / "run" / "policy.pt").read_bytes())
    config = torch.load(root / "run" / "checkpoint.pt", weights_only=False)["config"]
    record = {"robot": "doublebee_5in", "robot_asset": "assets/doublebee_5in/doublebee_5in.usda", "config": config}
    (tmp_path / "kept" / "policy_00001_config.json").write_text(json.dumps(record))
    recorded = np.random.default_rng(3).standard_normal((50, 58)).astype(np.float32)
    data = export_policy(kept, tmp_path / "deploy", recorded=recorded, progress=False)
    assert data["parity"]["max_abs_error"] < 1e-5
    assert data["training"]["kept_policy"].endswith("policy_00001.pt")
    loaded = PolicyContract.load(tmp_path / "deploy" / "policy.onnx")
    assert loaded.geometry.wheel_radius[0] == pytest.approx(0.03)  # the 5-inch robot's, as its record says
    policy = OnnxPolicy(tmp_path / "deploy" / "policy.onnx")
    with torch.no_grad():
        want = torch.jit.load(str(kept))(torch.from_numpy(recorded[:1])).numpy()[0]
    np.testing.assert_allclose(policy(recorded[0]), want, atol=1e-5)
    (tmp_path / "kept" / "policy_00001_config.json").unlink()
    with pytest.raises(CheckpointError, match="without its training record"):
        export_policy(kept, tmp_path / "deploy2", recorded=recorded, progress=False)
