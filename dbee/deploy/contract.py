"""The deployment contract (``policy.json``): what a policy expects and what its outputs drive.

One :class:`PolicyContract` holds everything the runtime needs besides the network: the observation
layout with units and sources, the sensing settings the observation was trained with (height scan,
contact margin and history), the robot geometry the runtime rebuilds the simulator's bodies from, the
action -> command mapping, the RC passthrough maps, the control rate and the ONNX interface. The
export writes it (:mod:`dbee.export`); the runtime and the simulated vehicle read it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from dbee.actuation import ActionMapping
from dbee.asset import ROOT, SIDES, RobotParams, load_robot_params, open_stage
from dbee.deploy.channels import COMMAND_NAMES, PassthroughMap
from dbee.observation import ObservationLayout
from dbee.sensors import HeightScanConfig

CONTRACT_FORMAT = "dbee-policy/1"
ONNX_INPUT = "obs"  # fixed ONNX tensor names: (batch, layout.size) float32 in, (batch, 6) float32 out
ONNX_OUTPUT = "actions"
ONNX_OPSET = 18
ACTION_NAMES = ("wheel_left", "wheel_right", "servo_left", "servo_right", "propeller_left", "propeller_right")
DEFAULT_ASSET = Path(__file__).resolve().parents[2] / "assets" / "doublebee" / "doublebee.usda"
# Where the runtime gets each observation term on the robot (ArduPilot telemetry + the terrain map).
DEPLOY_SOURCES = {
    "wheel_speed": "WHEEL_DISTANCE.distance[0:2] differentiated over time_usec, divided by the wheel radius",
    "base_linear_velocity": "LOCAL_POSITION_NED (or ODOMETRY) velocity, NED -> z-up, base origin -> COM "
    "(+ omega x R r_com), rotated into the body frame",
    "base_angular_velocity": "ATTITUDE rollspeed/pitchspeed/yawspeed, FRD -> FLU",
    "projected_gravity": "ATTITUDE roll/pitch/yaw -> base attitude; R^T (0, 0, -1)",
    "wheel_contact": "geometric, as in training: the wheel centre (base pose + wheel offset) within radius + "
    "contact_margin of the terrain map in the last contact_history cycles (dbee.kernels.contact.wheel_contact)",
    "goal_command": "base pose and the goal in the terrain map (dbee.kernels.goal.goal_command)",
    "height_scan": "base pose and the terrain map, 6x6 downward rays (dbee.kernels.height_scan.height_scan)",
    "terrain_height_ahead": "base pose, velocity and the terrain map: the scan point best aligned with the velocity "
    "(dbee.kernels.height_scan.height_aligned, scan.ahead_rule aligned_point) or one fixed ray (height_ahead)",
    "previous_action": "the action applied in the previous cycle, clipped; zero while neutral commands went out",
}


@dataclass(frozen=True)
class RobotGeometry:
    """What the runtime needs to place the simulator's bodies from a measured base pose, all in the base
    frame (x forward, y left, z up) [m]: the base centre of mass (the simulator's base velocity is the
    COM's; motion capture measures the origin's) and the wheel centres (the wheel contact flags)."""

    base_com: tuple[float, float, float] = (0.0, 0.0, -0.005)
    wheel_offsets: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.0, 0.085, 0.0),
        (0.0, -0.085, 0.0),
    )
    wheel_radius: tuple[float, float] = (0.03, 0.03)

    @staticmethod
    def from_asset(path: str | Path = DEFAULT_ASSET) -> RobotGeometry:
        """Read the base COM and the wheel joints' anchors on the base from a DoubleBee USD asset."""
        from pxr import UsdPhysics

        stage = open_stage(path)
        robot = load_robot_params(stage)  # validates the stage
        base = stage.GetPrimAtPath(f"{ROOT}/base")
        com = tuple(float(v) for v in UsdPhysics.MassAPI(base).GetCenterOfMassAttr().Get())
        offsets = []
        for side in SIDES:
            joint = UsdPhysics.RevoluteJoint(stage.GetPrimAtPath(f"{ROOT}/joints/{side}_wheel_joint"))
            body0 = [str(t) for t in joint.GetBody0Rel().GetTargets()]
            if body0 != [f"{ROOT}/base"]:
                raise ValueError(f"{side}_wheel_joint: body0 is {body0}; the runtime expects the base")
            offsets.append(tuple(float(v) for v in joint.GetLocalPos0Attr().Get()))
        return RobotGeometry(base_com=com, wheel_offsets=tuple(offsets), wheel_radius=tuple(robot.wheel_radius))


@dataclass(frozen=True)
class SensingConfig:
    """The task's sensing settings that shape the observation; the runtime must use the trained values."""

    scan: HeightScanConfig = field(default_factory=HeightScanConfig)
    contact_margin: float = 0.005  # [m] (StairTaskConfig.contact_margin)
    contact_history: int = 3  # [control steps] (StairTaskConfig.contact_history)
    goal_eps: float = 1e-6  # [m] keeps the goal direction finite at the goal (StairTask's value)

    @staticmethod
    def from_task_config(task: dict) -> SensingConfig:
        return SensingConfig(
            scan=HeightScanConfig.from_record(task.get("scan", {})),
            contact_margin=float(task.get("contact_margin", 0.005)),
            contact_history=int(task.get("contact_history", 3)),
        )


@dataclass(frozen=True)
class PolicyContract:
    """Everything about a policy except its weights; :meth:`to_dict` is ``policy.json``."""

    layout: ObservationLayout = field(default_factory=ObservationLayout)
    mapping: ActionMapping = field(default_factory=ActionMapping)
    channels: PassthroughMap = field(default_factory=PassthroughMap)
    geometry: RobotGeometry = field(default_factory=RobotGeometry)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    control_rate_hz: float = 50.0
    extra: dict = field(default_factory=dict)  # provenance, training, parity, files: carried verbatim

    @staticmethod
    def for_asset(path: str | Path = DEFAULT_ASSET, **overrides) -> PolicyContract:
        """The contract of the shipped asset with the default layout (for controllers with no policy.json)."""
        robot: RobotParams = load_robot_params(open_stage(path))
        values = dict(
            channels=PassthroughMap.from_robot(robot), geometry=RobotGeometry.from_asset(path),
            control_rate_hz=float(robot.control_rate),
        )  # fmt: skip
        values.update(overrides)
        return PolicyContract(**values)

    @property
    def control_period_us(self) -> int:
        return int(round(1e6 / self.control_rate_hz))

    def to_dict(self) -> dict:
        sensing = asdict(self.sensing)
        return {
            "format": CONTRACT_FORMAT,
            "control_rate_hz": self.control_rate_hz,
            "observation": {
                "variant": self.layout.variant,
                "size": self.layout.size,
                "terms": [{**t, "deployment": DEPLOY_SOURCES[t["name"]]} for t in self.layout.describe()],
                "frames": "body x forward, y left, z up; world z up over the terrain map (x north, y west of the "
                "motion-capture NED frame); ArduPilot NED/FRD values are converted by dbee.deploy.frames",
                "sensing": sensing,
                "geometry": asdict(self.geometry),
            },
            "action": {
                "size": 6,
                "names": list(ACTION_NAMES),
                "range": [-1.0, 1.0],
                "clip": "actions are clipped to [-1, 1] before the mapping, as in training",
                "mapping": asdict(self.mapping),
                "formulas": {
                    "rotor_speed_1": "rotor_scale * a[4] [rad/s]",
                    "rotor_speed_2": "-rotor_scale * a[5] [rad/s] (counter-rotation)",
                    "wheel_ref_1, wheel_ref_2": "wheel_scale * a[0], wheel_scale * a[1] [rad/s]",
                    "tilt_ref_1, tilt_ref_2": "tilt_scale * a[2], tilt_scale * a[3] [rad]",
                },
            },
            "commands": {"names": list(COMMAND_NAMES), "rc_passthrough": self.channels.describe()},
            **self.extra,
        }

    @staticmethod
    def from_dict(data: dict) -> PolicyContract:
        if data.get("format") != CONTRACT_FORMAT:
            raise ValueError(f"policy.json format is {data.get('format')!r}; this runtime reads {CONTRACT_FORMAT!r}")
        obs, act = data["observation"], data["action"]
        layout = ObservationLayout(obs["variant"])
        if obs["size"] != layout.size:
            raise ValueError(
                f"policy.json observation.size = {obs['size']} but layout {layout.variant} has {layout.size}"
            )
        for term in obs.get("terms", []):  # exported before 2026-12-21: no limits recorded, nothing to compare
            if term.get("limit") is not None and term["limit"] != layout.limits.of(term["name"]):
                raise ValueError(
                    f"policy.json observation term {term['name']} was clamped to +-{term['limit']} in training; "
                    f"this runtime clamps it to +-{layout.limits.of(term['name'])} (ObservationLimits): "
                    "export the policy again with this version or run the version it was trained with"
                )
        sensing = dict(obs["sensing"])
        sensing["scan"] = HeightScanConfig.from_record(sensing["scan"])
        channels = {k: v for k, v in data["commands"]["rc_passthrough"].items() if k in _field_names(PassthroughMap)}
        geometry = obs["geometry"]
        known = {"format", "control_rate_hz", "observation", "action", "commands"}
        return PolicyContract(
            layout=layout,
            mapping=ActionMapping(**act["mapping"]),
            channels=PassthroughMap(**{k: tuple(v) if isinstance(v, list) else v for k, v in channels.items()}),
            geometry=RobotGeometry(
                base_com=tuple(geometry["base_com"]),
                wheel_offsets=tuple(tuple(o) for o in geometry["wheel_offsets"]),
                wheel_radius=tuple(geometry["wheel_radius"]),
            ),
            sensing=SensingConfig(**sensing),
            control_rate_hz=float(data["control_rate_hz"]),
            extra={k: v for k, v in data.items() if k not in known},
        )

    @staticmethod
    def load(path: str | Path) -> PolicyContract:
        """Read ``policy.json`` (or the one beside a ``policy.onnx``)."""
        path = Path(path)
        if path.suffix == ".onnx":
            path = path.with_name("policy.json")
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no policy.json; export the checkpoint with scripts/export_policy.py")
        return PolicyContract.from_dict(json.loads(path.read_text()))


def _field_names(cls) -> set[str]:
    return {f.name for f in fields(cls)}


def config_hash(config: dict) -> str:
    """sha256 of the canonical JSON of a training configuration (sorted keys, tuples as lists)."""
    text = json.dumps(config, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def to_jsonable(value):
    """numpy scalars and arrays, tuples and paths -> plain JSON types."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value
