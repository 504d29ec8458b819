"""Controllers the runtime can run, behind one interface: observation (layout.size,) -> action (6,).

* :class:`OnnxPolicy`: an exported policy (``policy.onnx`` + ``policy.json``) in ONNX Runtime;
* :class:`DecoupledPolicy`: the paper's decoupled baseline (:class:`dbee.baseline.DecoupledController`),
  which reads the same observation, so it runs through the same runtime and failsafes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from dbee.deploy.contract import ONNX_INPUT, ONNX_OUTPUT, PolicyContract
from dbee.observation import ObservationLayout


class Controller(Protocol):
    layout: ObservationLayout
    name: str

    def __call__(self, observation: np.ndarray) -> np.ndarray: ...

    def reset(self) -> None: ...


class OnnxPolicy:
    """ONNX Runtime session of an exported policy; one thread (the companion computer runs one policy)."""

    def __init__(self, path: str | Path, contract: PolicyContract | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"--policy {self.path}: file not found (export one with scripts/export_policy.py)")
        self.contract = contract if contract is not None else PolicyContract.load(self.path)
        self.layout = self.contract.layout
        self.name = self.path.stem
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1  # a 58 -> 6 MLP: threads cost more than they save, and add jitter
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if [i.name for i in inputs] != [ONNX_INPUT] or ONNX_OUTPUT not in [o.name for o in outputs]:
            raise ValueError(
                f"{self.path}: ONNX inputs {[i.name for i in inputs]} / outputs {[o.name for o in outputs]}; the "
                f"contract is input {ONNX_INPUT!r} and output {ONNX_OUTPUT!r} (re-export with scripts/export_policy.py)"
            )
        size = inputs[0].shape[-1]
        if isinstance(size, int) and size != self.layout.size:
            raise ValueError(f"{self.path}: the network takes {size} inputs; policy.json's {self.layout.variant} "
                             f"layout has {self.layout.size}")  # fmt: skip

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        """The deterministic action (6,) float32 (not clipped: the runtime checks and clips it)."""
        obs = np.asarray(observation, dtype=np.float32).reshape(1, -1)
        if obs.shape[1] != self.layout.size:
            raise ValueError(f"observation has {obs.shape[1]} values; the policy's layout has {self.layout.size}")
        return self.session.run([ONNX_OUTPUT], {ONNX_INPUT: obs})[0][0]

    def reset(self) -> None:
        """An MLP has no state."""


class DecoupledPolicy:
    """The decoupled controller (one world, CPU torch) as a runtime controller."""

    def __init__(self, preset: int | object = 1, layout: ObservationLayout | None = None, robot=None):
        import torch

        from dbee.baseline import PRESETS, DecoupledController

        cfg = PRESETS[preset] if isinstance(preset, int) else preset
        self._torch = torch
        layout = layout if layout is not None else ObservationLayout()
        self.controller = DecoupledController(cfg, layout, 1, "cpu", robot=robot)
        self.layout = layout
        self.name = f"decouple_{preset}" if isinstance(preset, int) else "decoupled"

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        obs = self._torch.as_tensor(np.asarray(observation, dtype=np.float32).reshape(1, -1))
        return self.controller(obs)[0].numpy()

    def reset(self) -> None:
        self.controller.reset()


def load_runtime_controller(spec: str, contract: PolicyContract | None = None) -> Controller:
    """The MAVLink runtime's controller (numpy, one vehicle): ``decouple1`` / ``decouple2`` (the baseline presets) or
    a path to ``policy.onnx``. (The simulated task's controllers are :func:`dbee.evaluation.make_controller`'s.)"""
    if spec in ("decouple1", "decouple2"):
        layout = contract.layout if contract is not None else ObservationLayout()
        return DecoupledPolicy(int(spec[-1]), layout)
    return OnnxPolicy(spec, contract)
