"""Batched, differentiable Newton simulation of the DoubleBee.

Model / State / Control, as Newton has them:

- :class:`Simulator` builds one Newton model from the USD asset, replicated into ``world_count`` worlds
  over shared static ground (world -1), and owns the solver, the contact pipeline and the actuator
  parameter buffers. It advances one 50 Hz control step with :meth:`Simulator.step` (``decimation``
  physics steps, CUDA-graph captured on the GPU).
- :class:`SimState` is one physics step's full state: Newton's ``State`` plus the actuator states
  (rotor speeds, servo setpoints, wheel PI integrals and torques, PWM, thrust, power, energy).
- The command, shape (world_count, 6), holds ``[rotor_speed_1, rotor_speed_2, wheel_speed_ref_1,
  wheel_speed_ref_2, tilt_ref_1, tilt_ref_2]`` in rad/s, rad/s, rad (left first). The paper's command
  vector (eq. u_channels) has PWM in the first two channels; :func:`dbee.actuation.command_channels`
  converts.

Differentiable use: build with ``SimConfig(requires_grad=True)`` and call :meth:`Simulator.rollout`
inside a ``wp.Tape``: it allocates one :class:`SimState` per physics step, as Warp's tape requires.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import newton
import numpy as np
import warp as wp

from dbee.asset import ROOT, SIDES, RobotParams, load_robot_params, open_stage
from dbee.bridge import TorchViews
from dbee.calibration import PWM_CENTER, PWM_HALF_RANGE
from dbee.capture import CapturedCall
from dbee.kernels.drives import servo_step, wheel_step
from dbee.kernels.power import power_step
from dbee.kernels.reset import reset_worlds
from dbee.kernels.rotor import rotor_step

DEFAULT_ASSET = Path(__file__).resolve().parents[1] / "assets" / "doublebee" / "doublebee.usda"  # the paper's robot
# The 0.38 kg 5-inch robot of every result before 2026-12-25 (assets/doublebee_5in/README.md): the kept policies'.
FIVE_INCH_ASSET = Path(__file__).resolve().parents[1] / "assets" / "doublebee_5in" / "doublebee_5in.usda"
COMMAND_SIZE = 6
ROTOR, WHEEL, TILT = 0, 2, 4  # offsets of the three channel pairs in the command
JOINT_AXIS = (0.0, 1.0, 0.0)
SOLVERS = ("featherstone", "semi_implicit", "mujoco", "fused")
# SimConfig.friction_combination: "product", the paper's rule (SPEC §2: mu = 0.8 "multiplicatively combined across
# contact pairs", 0.64 for wheel on ground), or "solver", each solver's own (MuJoCo the larger of the two,
# Newton's SemiImplicit and Featherstone contacts their mean): every result before 2026-12-25's second session.
FRICTION_COMBINATIONS = ("product", "solver")
# [-] the static shapes' own coefficient once the robot's shapes carry each pair's: below any pair (>= 0.5), so
# MuJoCo's larger-of-two returns the robot's exactly, and above MuJoCo-Warp's MJ_MINMU (1e-5), below which it warns
# of NaN; the averaging solvers' robot value is 2 p - this (randomised by f, the pair is f p within 1e-4).
STATIC_SHAPE_FRICTION = 1.0e-3
MUJOCO_BROADPHASES = ("nxn", "sap_tile", "sap_segmented")  # SimConfig.mujoco_broadphase: mujoco_warp BroadphaseType
WHEEL_POWER_SOURCES = (
    "reference_speed",
    "measured_speed",
    "load",
)  # SimConfig.wheel_power, kernel codes 0, 1, 2  # wheels and servos turn about the body's lateral axis
# Ground effect (dbee.kernels.rotor.ground_effect_factor), on where ActuatorParams.ground_effect_radius > 0:
# [-] hub height is clamped at this multiple of R: the Cheeseman-Bennett image-rotor law holds for z >~ R/2 and
# diverges at z = R/4 (at 0.5 thrust gains at most 4/3; dbee.sysid.effects.GroundEffect uses the same cap).
GROUND_EFFECT_MIN_HEIGHT_RATIO = 0.5
# [m] downward ray from each hub onto a terrain mesh: beyond 2 m, (R/4z)^2 < 6e-4 for R <= 0.2 m (negligible).
GROUND_RAY_LENGTH = 2.0
# [m] height used where nothing lies under a hub (no ground, or off the terrain): (R/4z)^2 rounds to 0 in float32.
GROUND_MISS_HEIGHT = 1.0e6
GROUND_NONE, GROUND_PLANE, GROUND_MESH = 0, 1, 2  # kernel ground modes: none, the z = 0 plane, the terrain mesh
# [m] SemiImplicit's joint attachment sag under the robot's weight when SimConfig.semi_implicit_joint_ke is None:
# 0.38 kg * 9.81 / 1e3 N/m, the 5-inch robot's measured-stable setting (SimConfig's comment).
SEMI_IMPLICIT_JOINT_SAG = 3.73e-3
# Wheel rolling resistance (dbee.kernels.drives.wheel_step), on where ActuatorParams.wheel_rolling_resistance > 0:
# [m/s] rolling speed below which sign(w) becomes the ramp w / deadband: dbee.sysid.effects.RollingResistance's
# default deadband (1e-3) read as a contact-point speed, far below any commanded motion (20 rad/s = 0.6 m/s), and
# a ramp rather than a jump so a resting wheel does not chatter. The kernel takes it as w_db = this / r [rad/s].
ROLLING_DEADBAND_SPEED = 1.0e-3
# [m] a wheel carries its share of the load while its centre lies within r + this of the ground: a loaded wheel sits
# 0.05 mm (MuJoCo, measured) to 0.4 mm (penalty contact at 1e4 N/m) deep, so any margin above ~0.5 mm holds it through
# contact ripple; 2 mm also covers bounces and a wheel lifted clear by more than 2 mm feels none (the contact flags
# of kernels/contact.py use 5 mm, for a held observation rather than a force).
WHEEL_CONTACT_MARGIN = 2.0e-3


def pair_friction(robot, ground: float, combination: str = "product", solver: str = "mujoco"):
    """The friction coefficient [-] of a robot shape with coefficient ``robot`` [-] (scalar or array) on ground
    with ``ground`` [-], under ``combination`` (FRICTION_COMBINATIONS) with ``solver``'s own rule for "solver"."""
    if combination == "product":
        return robot * ground
    return np.maximum(robot, ground) if solver == "mujoco" else 0.5 * (robot + ground)


@dataclass(frozen=True)
class SimConfig:
    """Every setting of the simulator; the defaults are the measured decision in docs/design.md."""

    asset: Path = DEFAULT_ASSET
    world_count: int = 1
    device: str | None = None  # None: Warp's default device (CUDA when present)
    # "mujoco", "featherstone", "semi_implicit" (measured choice: docs/design.md) or "fused" (dbee.articulated: the
    # robot's own reduced-coordinate dynamics, differentiable at 1e-3 s)
    solver: str = "mujoco"
    physics_dt: float = 1.0e-3  # [s]; the control period must be an even multiple of it
    requires_grad: bool = False
    # The paper applies no rotor torque; a declared, switchable effect (also on where the asset's optional
    # dbee:rotor:dragTorqueEnabled says so: Simulator.rotor_drag_torque is the OR of the two).
    rotor_drag_torque: bool = False
    use_cuda_graph: bool = True  # capture one control step on CUDA devices
    use_cpu_graph: bool = True  # and as a Warp CPU graph on CPUs (same launches, bit-identical: tests/dbee/test_sim.py)
    gravity: float = 9.81  # [m/s^2]
    spawn_height: float = 0.0  # [m] extra base height above resting on the wheels
    # SemiImplicit holds joints together with penalty springs that also act on angular errors. On the 5-inch robot
    # (3.6e-6 kg*m^2 wheels) kd 1e2 diverged at any dt tried; kd 10 with ke 1e3 was stable at 5e-5 s. None: ke =
    # weight / SEMI_IMPLICIT_JOINT_SAG, so every robot sags as much as that one did (8.5e3 N/m for the 3.2 kg
    # robot, whose flight gradient missed finite differences at 1e3: the joints sagged 3 cm; 2026-12-25).
    semi_implicit_joint_ke: float | None = None  # [N/m, N*m/rad] joint attachment stiffness
    semi_implicit_joint_kd: float = 1.0e1  # [N*s/m, N*m*s/rad] joint attachment damping
    semi_implicit_angular_damping: float = 0.0  # [1/s] Newton's default 0.05 would drain spin energy
    # Wheel electrical power (dbee.kernels.power): "reference_speed" P_rpm on the speed reference (the paper's
    # text, SPEC §1), "measured_speed" P_rpm on the encoder speed (the reference code, SPEC §6), or "load" (a DC
    # motor's tau*w + c*tau^2 from the applied torque, c = P_rpm(0)/tau_limit^2: the table's stall power at the
    # stall torque). An accounting only: it changes energy and rewards, never the dynamics.
    wheel_power: str = "reference_speed"
    # How a robot/ground contact pair combines the two friction coefficients (FRICTION_COMBINATIONS): the
    # Simulator writes the pair's value on the robot's shapes and 0 on the static ones, so any solver applies it.
    friction_combination: str = "product"
    ground: bool = True  # a flat ground plane at z = 0, when no terrain is given
    terrain: Path | None = None  # a terrain USD (dbee.terrain.write_usd), static in world -1, replaces the plane
    # Where the terrain's colliders live: False, static shapes of the shared world -1 (every world collides with all
    # of them); True, static shapes (body -1) of every world, added to the robot's builder before replicate, all
    # worlds at the same coordinates (worlds never collide with each other), so the one terrain mesh still serves
    # the height scan, ground effect and contact flags. MuJoCo-Warp's pair list is the same either way (one tile
    # in world -1 costs what one tile per world does); what a layout changes is how many boxes a world holds.
    terrain_per_world: bool = False
    # The wheel motors' torque slew limit as a smooth saturation (dbee.kernels.drives.slew_limited) instead of a hard
    # clamp: for tape gradients through the wheel PI (the differentiable task turns it on); the forward torque then
    # moves within 1 % of the clamp's below half the limit and at 84-100 % of the limit's rate beyond it.
    smooth_torque_slew: bool = False
    # MuJoCo-Warp's broadphase (MUJOCO_BROADPHASES): None keeps its own choice (NXN below 250k filtered pairs,
    # mujoco_warp io.py), else "nxn", "sap_tile" or "sap_segmented" (set on solver.mjw_model.opt after building).
    mujoco_broadphase: str | None = None

    @staticmethod
    def for_gradients(**overrides) -> SimConfig:
        """The configuration whose tape gradients agree with finite differences (docs/design.md)."""
        values = dict(solver="semi_implicit", physics_dt=5.0e-5, requires_grad=True)
        values.update(overrides)
        return SimConfig(**values)


@dataclass
class ActuatorState:
    """Actuator state of one physics step; every array has shape (world_count, 2) unless noted."""

    rotor_speed: wp.array  # [rad/s] lagged rotor speed magnitude
    pwm: wp.array  # [µs]
    thrust: wp.array  # [N]
    servo_setpoint: wp.array  # [rad] slew-limited servo setpoint
    tilt: wp.array  # [rad] measured servo angle
    wheel_integral: wp.array  # [rad] PI integral of the wheel speed error
    wheel_torque: wp.array  # [N*m] applied wheel torque
    wheel_speed: wp.array  # [rad/s] encoder (relative) wheel speed
    rotor_power: wp.array  # [W]
    wheel_power: wp.array  # [W]
    energy: wp.array  # [J] electrical energy since reset, shape (world_count,)

    @staticmethod
    def allocate(world_count: int, device, requires_grad: bool) -> ActuatorState:
        def pair():
            return wp.zeros((world_count, 2), dtype=float, device=device, requires_grad=requires_grad)

        return ActuatorState(
            rotor_speed=pair(),
            pwm=pair(),
            thrust=pair(),
            servo_setpoint=pair(),
            tilt=pair(),
            wheel_integral=pair(),
            wheel_torque=pair(),
            wheel_speed=pair(),
            rotor_power=pair(),
            wheel_power=pair(),
            energy=wp.zeros(world_count, dtype=float, device=device, requires_grad=requires_grad),
        )

    def assign(self, other: ActuatorState) -> None:
        for name in self.__dataclass_fields__:
            getattr(self, name).assign(getattr(other, name))


@dataclass
class SimState:
    """The state of all worlds after one physics step."""

    physics: newton.State
    actuators: ActuatorState

    def assign(self, other: SimState) -> None:
        for name in ("body_q", "body_qd", "joint_q", "joint_qd"):
            getattr(self.physics, name).assign(getattr(other.physics, name))
        self.actuators.assign(other.actuators)


@dataclass
class _Indices:
    base_body: wp.array  # (N,)
    arm_body: wp.array  # (N, 2)
    wheel_body: wp.array  # (N, 2)
    free_q_start: np.ndarray  # (N,) start of each world's free-joint coordinates in joint_q
    free_qd_start: np.ndarray  # (N,)
    tilt_q: np.ndarray  # (N, 2) joint_q index of each world's left and right tilt joint


@dataclass
class ActuatorParams:
    """Actuator parameters on the device: per side (2,), or per (world, side) where randomised."""

    rotor_position: wp.array
    spin_direction: wp.array
    rotor_time_constant: wp.array
    rotor_delay: wp.array
    drag_torque_coefficient: wp.array
    thrust_polynomial: wp.array  # (2, 5)
    power_polynomial: wp.array  # (2, 5)
    thrust_scale: wp.array  # (N, 2) [-], 1 by default; domain randomisation scales it
    supply_voltage: wp.array  # (N,) [V] each world's battery voltage; V_ref by default (PWM-only model)
    reference_voltage: wp.array  # (2,) [V]
    thrust_voltage_exponent: wp.array  # (2,) [-]
    power_voltage_exponent: wp.array  # (2,) [-]
    servo_kp: wp.array
    servo_kd: wp.array
    servo_torque_limit: wp.array
    servo_speed_limit: wp.array  # (N, 2) [rad/s]
    servo_delay: wp.array
    tilt_lower: wp.array
    tilt_upper: wp.array
    wheel_kp: wp.array
    wheel_ki: wp.array
    wheel_torque_limit: wp.array
    wheel_torque_rate_limit: wp.array
    wheel_power_polynomial: wp.array  # (2, 3)
    wheel_power_speed_limit: wp.array  # (2,) [1/min] P_rpm evaluated at min(n, limit); 0: no cap (SPEC)
    # (2,) [W/(N*m)^2] copper loss c = R/k_t^2 of the load-dependent wheel power: P_rpm(0) / tau_limit^2, so a
    # wheel held at its stall torque draws the table's stall power (SimConfig.wheel_power = "load")
    wheel_copper_loss: wp.array
    # (N, 2) [m] Cheeseman-Bennett effective rotor radius per (world, rotor); 0 (the asset's default): no ground
    # effect, thrust bit-identical to the declared model. Per world so a batch can mix it on and off.
    ground_effect_radius: wp.array
    # (2,) [N*m*s/rad] back-EMF torque-speed slope b = k_t*k_e/R per wheel (dbee:wheel:torqueSpeedSlope): the motor
    # torque band [-tau_s, tau_s] becomes [-tau_s - b*w, tau_s - b*w]; 0 (the asset's default): the constant limit.
    wheel_torque_speed_slope: wp.array
    # (2,) [-] rolling-resistance coefficient C_rr per wheel (dbee:wheel:rollingResistance): a torque
    # -C_rr*N*r*clamp(w/w_db, -1, 1) on the wheel about its axle; 0 (the asset's default): none.
    wheel_rolling_resistance: wp.array
    wheel_radius: wp.array  # (2,) [m] the wheel colliders' radii (lever arm of the rolling resistance)

    @staticmethod
    def from_robot(p: RobotParams, world_count: int, device) -> ActuatorParams:
        def side(values, dtype=float):
            return wp.array(np.asarray(values, dtype=np.float32), dtype=dtype, device=device)

        def per_world(values):
            return wp.array(np.tile(np.asarray(values, dtype=np.float32), (world_count, 1)), dtype=float, device=device)

        return ActuatorParams(
            rotor_position=side(p.rotor_position, wp.vec3),
            spin_direction=side(p.spin_direction),
            rotor_time_constant=side(p.rotor_time_constant),
            rotor_delay=side(p.rotor_delay),
            drag_torque_coefficient=side(p.drag_torque_coefficient),
            thrust_polynomial=wp.array(np.asarray(p.thrust_polynomial, np.float32), dtype=float, device=device),
            power_polynomial=wp.array(np.asarray(p.power_polynomial, np.float32), dtype=float, device=device),
            thrust_scale=per_world((1.0, 1.0)),
            supply_voltage=wp.full(world_count, float(p.reference_voltage[0]), dtype=float, device=device),
            reference_voltage=side(p.reference_voltage),
            thrust_voltage_exponent=side(p.thrust_voltage_exponent),
            power_voltage_exponent=side(p.power_voltage_exponent),
            servo_kp=side(p.servo_kp),
            servo_kd=side(p.servo_kd),
            servo_torque_limit=side(p.servo_torque_limit),
            servo_speed_limit=per_world(p.servo_speed_limit),
            servo_delay=side(p.servo_delay),
            tilt_lower=side([lim[0] for lim in p.tilt_limits]),
            tilt_upper=side([lim[1] for lim in p.tilt_limits]),
            wheel_kp=side(p.wheel_kp),
            wheel_ki=side(p.wheel_ki),
            wheel_torque_limit=side(p.wheel_torque_limit),
            wheel_torque_rate_limit=side(p.wheel_torque_rate_limit),
            wheel_power_polynomial=wp.array(
                np.asarray(p.wheel_power_polynomial, np.float32), dtype=float, device=device
            ),
            wheel_power_speed_limit=side(p.wheel_power_speed_limit),
            wheel_copper_loss=side(wheel_copper_loss(p)),
            ground_effect_radius=per_world(p.ground_effect_radius),
            wheel_torque_speed_slope=side(p.wheel_torque_speed_slope),
            wheel_rolling_resistance=side(p.wheel_rolling_resistance),
            wheel_radius=side(p.wheel_radius),
        )


def wheel_copper_loss(p: RobotParams) -> tuple[float, float]:
    """[W/(N*m)^2] per wheel: the load model's c = P_rpm(0) / tau_limit^2 (SimConfig.wheel_power = "load")."""
    return tuple(
        max(float(np.polyval(p.wheel_power_polynomial[k], 0.0)), 0.0) / p.wheel_torque_limit[k] ** 2 for k in range(2)
    )


def _terrain_mesh(path: Path, device) -> wp.Mesh | None:
    """The terrain's surface as a Warp mesh in world coordinates (every triangulated UsdGeom.Mesh of the file,
    as :func:`dbee.terrain.write_usd` writes one), or None if it has none."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    points, faces = [], []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), np.int64)
        if len(counts) == 0 or np.any(counts != 3):
            continue  # only triangle meshes (write_usd's); others are skipped rather than re-triangulated
        local = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
        X = np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()), np.float64)
        world = local @ X[:3, :3] + X[3, :3]  # USD matrices act on row vectors
        faces.append(np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64) + sum(len(p) for p in points))
        points.append(world)
    if not points:
        return None
    return wp.Mesh(
        points=wp.array(np.concatenate(points).astype(np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(np.concatenate(faces).astype(np.int32), dtype=int, device=device),
    )


class SimulationError(RuntimeError):
    """The simulation produced non-finite values or was driven with bad input."""


class Simulator:
    """The DoubleBee in ``world_count`` Newton worlds; one :meth:`step` is one control period."""

    def __init__(self, config: SimConfig = SimConfig()):
        self.config = config
        self.device = wp.get_device(config.device)
        stage = open_stage(config.asset)
        self.robot: RobotParams = load_robot_params(stage)
        self.control_dt = 1.0 / self.robot.control_rate
        decimation = self.control_dt / config.physics_dt
        self.decimation = int(round(decimation))
        if abs(decimation - self.decimation) > 1e-6 or self.decimation % 2:
            raise ValueError(
                f"SimConfig.physics_dt = {config.physics_dt} s: the control period {self.control_dt} s must be an "
                "even multiple of it (e.g. 1e-3, 5e-4, 1e-4) so the state double-buffer returns to its start"
            )
        if config.world_count < 1:
            raise ValueError(f"SimConfig.world_count = {config.world_count}: need at least one world")
        if config.solver not in SOLVERS:
            raise ValueError(f"SimConfig.solver = {config.solver!r}: choose one of {SOLVERS}")
        if config.wheel_power not in WHEEL_POWER_SOURCES:
            raise ValueError(f"SimConfig.wheel_power = {config.wheel_power!r}: choose one of {WHEEL_POWER_SOURCES}")
        if config.friction_combination not in FRICTION_COMBINATIONS:
            raise ValueError(
                f"SimConfig.friction_combination = {config.friction_combination!r}: choose one of "
                f"{FRICTION_COMBINATIONS}"
            )
        if config.solver == "mujoco" and config.requires_grad:
            raise ValueError("SimConfig.solver = 'mujoco' is not differentiable; use SimConfig.for_gradients()")
        if config.mujoco_broadphase is not None and config.mujoco_broadphase not in MUJOCO_BROADPHASES:
            raise ValueError(
                f"SimConfig.mujoco_broadphase = {config.mujoco_broadphase!r}: choose one of {MUJOCO_BROADPHASES} "
                "or None"
            )
        if config.terrain_per_world and config.terrain is None:
            raise ValueError("SimConfig.terrain_per_world = True needs a terrain USD (SimConfig.terrain)")

        robot = newton.ModelBuilder(gravity=(0.0, 0.0, -config.gravity))
        result = robot.add_usd(stage, enable_self_collisions=False, load_visual_shapes=False)
        self._body_local = {path.rsplit("/", 1)[-1]: i for path, i in result["path_body_map"].items()}
        wheel_shape = result["path_shape_map"][f"{ROOT}/left_wheel/collision"]
        scene = newton.ModelBuilder(gravity=(0.0, 0.0, -config.gravity))
        # The ground takes the robot's contact material so the pair's averaged parameters are the asset's;
        # a terrain keeps its own friction.
        contact = {
            "ke": robot.shape_material_ke[wheel_shape],
            "kd": robot.shape_material_kd[wheel_shape],
            "kf": robot.shape_material_kf[wheel_shape],
        }
        if config.terrain is not None:
            terrain_path = Path(config.terrain)
            if not terrain_path.is_file():
                raise ValueError(f"SimConfig.terrain = {terrain_path}: file not found (write one with dbee.terrain)")
            # World -1 (the scene's builder), or every world (the robot's builder, which replicate copies).
            owner = robot if config.terrain_per_world else scene
            first = len(owner.shape_type)
            # Colliders only: the render mesh is for viewers (loading it runs a CPU kernel for normals).
            owner.add_usd(str(terrain_path), load_visual_shapes=False)
            for i in range(first, len(owner.shape_type)):
                for key, value in contact.items():
                    getattr(owner, f"shape_material_{key}")[i] = value
        elif config.ground:
            scene.add_ground_plane(
                cfg=newton.ModelBuilder.ShapeConfig(mu=robot.shape_material_mu[wheel_shape], **contact)
            )
        scene.replicate(robot, config.world_count)
        self.model = scene.finalize(device=self.device, requires_grad=config.requires_grad)
        self.pair_friction = self._combine_friction()  # before any solver reads the model's materials
        self.world_count = config.world_count
        self.index = self._find_indices()
        self.params = ActuatorParams.from_robot(self.robot, self.world_count, self.device)
        # What the rotors' ground effect measures hub heights against: the terrain's surface mesh, the z = 0
        # plane, or nothing (no ground: the effect vanishes).
        self.ground_mode, self.terrain_mesh = GROUND_NONE, None
        if config.terrain is not None:
            self.terrain_mesh = _terrain_mesh(Path(config.terrain), self.device)
            if self.terrain_mesh is not None:
                self.ground_mode = GROUND_MESH
            elif max(self.robot.ground_effect_radius) > 0.0 or max(self.robot.wheel_rolling_resistance) > 0.0:
                raise ValueError(
                    f"SimConfig.terrain = {config.terrain}: no UsdGeom.Mesh surface to measure rotor heights and "
                    "wheel clearances on, but the asset declares a ground effect or rolling resistance; write the "
                    "terrain with dbee.terrain.write_usd"
                )
        elif config.ground:
            self.ground_mode = GROUND_PLANE
        self.wheel_power_code = WHEEL_POWER_SOURCES.index(config.wheel_power)  # the power kernel's source switch
        # The rotor drag reaction torque: switched on by the config or by the asset (dbee:rotor:dragTorqueEnabled).
        self.rotor_drag_torque = bool(config.rotor_drag_torque or self.robot.drag_torque_enabled)
        # [rad/s] the rolling-resistance deadband as a wheel rate: the larger wheel's, so neither ramps beyond 1 mm/s.
        self.rolling_deadband = ROLLING_DEADBAND_SPEED / max(self.robot.wheel_radius)

        self.collision = None
        ke = config.semi_implicit_joint_ke
        self.semi_implicit_joint_ke = (
            ke if ke is not None else self.robot.total_mass * config.gravity / SEMI_IMPLICIT_JOINT_SAG
        )
        if config.solver == "featherstone":
            self.solver = newton.solvers.SolverFeatherstone(self.model)
        elif config.solver == "mujoco":
            # MuJoCo-Warp with its own contacts (the non-differentiable peer); body_f is applied as xfrc.
            self.solver = newton.solvers.SolverMuJoCo(self.model, use_mujoco_contacts=True)
            if config.mujoco_broadphase is not None:
                set_mujoco_broadphase(self.solver, config.mujoco_broadphase)
        elif config.solver == "fused":
            from dbee.articulated import FusedSolver

            self.solver = FusedSolver(self.model, config.world_count)
        else:
            self.solver = newton.solvers.SolverSemiImplicit(
                self.model,
                joint_attach_ke=self.semi_implicit_joint_ke,
                joint_attach_kd=config.semi_implicit_joint_kd,
                angular_damping=config.semi_implicit_angular_damping,
            )
        if config.solver not in ("mujoco", "fused"):  # these find their own contacts
            self.collision = newton.CollisionPipeline(
                self.model, reduce_contacts=False, requires_grad=config.requires_grad
            )
        self.contacts = self.collision.contacts() if self.collision is not None else None
        self.control = self.model.control()

        self.states = [self.new_state(), self.new_state()]
        self.initial = self.new_state()
        self.command = wp.zeros((self.world_count, COMMAND_SIZE), dtype=float, device=self.device)
        self.previous_command = wp.zeros_like(self.command)
        # A graph replays launches on fixed arrays only. Every array control_step reads (states, command, params,
        # contacts) is allocated once above and written in place by set_command, reset and params[...].assign;
        # the scalar launch arguments (ground mode, drag switch, deadband) are fixed here: audited 2026-12-15
        # for every caller of step() (sysid replay and truth, the simulated vehicle, the demo, bench_sim).
        graph = config.use_cuda_graph if self.device.is_cuda else config.use_cpu_graph
        self._stepper = CapturedCall(self.control_step, self.device, enabled=graph, name="Simulator.step")
        self._reset_starts = None
        self.reset()
        self.views = TorchViews(self)

    # ------------------------------------------------------------------------------------------------
    # construction helpers

    def _combine_friction(self) -> float:
        """Write each robot/ground pair's friction on the robot's shapes and STATIC_SHAPE_FRICTION on the static
        ones: solvers differ in how they combine a pair (MuJoCo takes the larger, Newton's contact pipeline the
        mean), so the robot's value is the pair's p under MuJoCo and 2 p - STATIC_SHAPE_FRICTION under the others.
        Returns the pair's nominal coefficient [-] for the wheels (``dbee.crossing`` and the tasks read it)."""
        model = self.model
        mu = model.shape_material_mu.numpy()
        static = model.shape_body.numpy() < 0
        if not static.any():  # no ground: nothing to combine with
            return float(mu[~static].max())
        ground = np.unique(mu[static])
        if ground.size != 1:
            raise ValueError(
                f"SimConfig.terrain = {self.config.terrain}: its shapes carry {ground.size} friction coefficients "
                f"{ground.tolist()}; a robot/ground pair needs one (write the terrain with one friction)"
            )
        mu[~static] = pair_friction(mu[~static], float(ground[0]), self.config.friction_combination, self.config.solver)
        wheel = float(mu[~static].max())
        if self.config.solver != "mujoco":
            mu[~static] = 2.0 * mu[~static] - STATIC_SHAPE_FRICTION
        mu[static] = STATIC_SHAPE_FRICTION
        model.shape_material_mu.assign(mu)
        return wheel

    def _find_indices(self) -> _Indices:
        model = self.model
        per_world = len(self._body_local)
        if model.body_count != per_world * self.world_count:
            raise RuntimeError(f"expected {per_world} bodies per world, model has {model.body_count} in total")
        offsets = np.arange(self.world_count) * per_world
        local = self._body_local
        base = offsets + local["base"]
        arms = np.stack([offsets + local[f"{s}_arm"] for s in SIDES], axis=1)
        wheels = np.stack([offsets + local[f"{s}_wheel"] for s in SIDES], axis=1)
        body_world = model.body_world.numpy()
        if not (body_world[base] == np.arange(self.world_count)).all():
            raise RuntimeError("replicated bodies are not laid out world by world")
        joint_type = model.joint_type.numpy()
        free = np.flatnonzero(joint_type == int(newton.JointType.FREE))
        if len(free) != self.world_count:
            raise RuntimeError(f"expected one free root joint per world, found {len(free)}")

        labels = list(model.joint_label)
        q_start = model.joint_q_start.numpy()
        tilt_q = np.zeros((self.world_count, 2), np.int64)
        for k, side in enumerate(SIDES):
            joints = [j for j, label in enumerate(labels) if label.endswith(f"/{side}_tilt_joint")]
            if len(joints) != self.world_count:
                raise RuntimeError(f"expected one {side}_tilt_joint per world, found {len(joints)}")
            tilt_q[:, k] = q_start[joints]

        def arr(a):
            return wp.array(a.astype(np.int32), dtype=int, device=self.device)

        return _Indices(
            base_body=arr(base),
            arm_body=arr(arms),
            wheel_body=arr(wheels),
            free_q_start=model.joint_q_start.numpy()[free],
            free_qd_start=model.joint_qd_start.numpy()[free],
            tilt_q=tilt_q,
        )

    def new_state(self) -> SimState:
        """A fresh, zeroed state buffer of this simulator's shape."""
        grad = self.config.requires_grad
        return SimState(
            physics=self.model.state(requires_grad=grad),
            actuators=ActuatorState.allocate(self.world_count, self.device, grad),
        )

    # ------------------------------------------------------------------------------------------------
    # reset

    def reset(
        self,
        base_position: np.ndarray | None = None,
        base_velocity: np.ndarray | None = None,
        base_orientation: np.ndarray | None = None,
        command: np.ndarray | None = None,
    ) -> SimState:
        """Put every world at rest on its wheels (or at ``base_position`` [m], (N, 3) or (3,)), servos at 0.

        ``base_velocity`` [m/s] (N, 3) sets the initial linear velocity, ``base_orientation`` (N, 4) the
        base quaternion (x, y, z, w). ``command`` (N, 6) or (6,) starts the worlds as if that command had
        long been in force (rotor speeds at its magnitudes, servo setpoints at its tilt references, command
        history filled with it), e.g. a hover start; otherwise actuators start at rest with a zero command.
        Clears energy and the wheel PI states.
        """
        n = self.world_count
        joint_q = self.model.joint_q.numpy().copy()
        joint_qd = np.zeros(self.model.joint_dof_count, dtype=np.float32)
        q0 = self.index.free_q_start
        default = joint_q[q0[0] : q0[0] + 3].copy()
        default[2] += self.config.spawn_height
        pos = np.broadcast_to(default if base_position is None else np.asarray(base_position, np.float32), (n, 3))
        for i in range(3):
            joint_q[q0 + i] = pos[:, i]
        if base_orientation is not None:
            quat = np.broadcast_to(np.asarray(base_orientation, np.float32), (n, 4))
            for i in range(4):
                joint_q[q0 + 3 + i] = quat[:, i]
        if base_velocity is not None:
            vel = np.broadcast_to(np.asarray(base_velocity, np.float32), (n, 3))
            for i in range(3):
                # Free-joint qd is (v, w) of the base in the world frame.
                joint_qd[self.index.free_qd_start + i] = vel[:, i]
        for name in ("rotor_speed", "servo_setpoint", "wheel_integral", "wheel_torque", "energy", "pwm", "thrust"):
            getattr(self.initial.actuators, name).zero_()
        start_command = np.zeros((n, COMMAND_SIZE), np.float32)
        if command is not None:
            start_command = self._checked_command(command)
            lower, upper = np.asarray(self.robot.tilt_limits, np.float32).T
            tilt = np.clip(start_command[:, TILT : TILT + 2], lower, upper)
            self.initial.actuators.rotor_speed.assign(np.abs(start_command[:, ROTOR : ROTOR + 2]))
            self.initial.actuators.servo_setpoint.assign(np.ascontiguousarray(tilt))
            for k in range(2):  # the arms already stand at their references
                joint_q[self.index.tilt_q[:, k]] = tilt[:, k]
        self.initial.physics.joint_q.assign(joint_q)
        self.initial.physics.joint_qd.assign(joint_qd)
        newton.eval_fk(self.model, self.initial.physics.joint_q, self.initial.physics.joint_qd, self.initial.physics)
        self.states[0].assign(self.initial)
        if self.config.solver == "mujoco":
            # MuJoCo warm-starts each step from the last one's accelerations: left over from the previous run, they
            # changed the first steps after a reset by up to 2e-6 m on the CPU (the 3.2 kg robot, 2026-12-25), so
            # two identical runs differed. Flags 0: only the solver's buffers, the joint state is set above.
            self.solver.reset(self.states[0].physics, flags=0)
        self.command.assign(start_command)
        self.previous_command.assign(start_command)
        return self.states[0]

    def reset_worlds(self, mask: wp.array, base_position: wp.array, base_orientation: wp.array | None = None) -> None:
        """Reset only the worlds with ``mask`` (bool, (N,)) to rest at ``base_position`` (vec3, (N,)) [m]
        with ``base_orientation`` (quat xyzw, (N,); default upright, heading +x), on the device: default
        joint coordinates, zero velocities, actuators at rest, energy 0, command history cleared. The caller
        writes the new command rows. Works inside a CUDA graph."""
        n, q0, qd0 = self.world_count, self.index.free_q_start, self.index.free_qd_start
        q_count = self.model.joint_coord_count // n
        qd_count = self.model.joint_dof_count // n
        if not (np.diff(q0) == q_count).all() or not (np.diff(qd0) == qd_count).all():
            raise RuntimeError("reset_worlds needs each world's joint coordinates in one block, free joint first")
        if self._reset_starts is None:
            self._reset_starts = (
                wp.array(q0.astype(np.int32), dtype=int, device=self.device),
                wp.array(qd0.astype(np.int32), dtype=int, device=self.device),
                wp.array(np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)).astype(np.float32), dtype=wp.quat, device=self.device),
            )
        q_starts, qd_starts, upright = self._reset_starts
        base_orientation = upright if base_orientation is None else base_orientation
        phys, act = self.states[0].physics, self.states[0].actuators
        wp.launch(
            reset_worlds,
            dim=n,
            inputs=[mask, self.model.joint_q, base_position, base_orientation, q_starts, qd_starts, q_count, qd_count],
            outputs=[
                phys.joint_q,
                phys.joint_qd,
                self.previous_command,
                act.rotor_speed,
                act.servo_setpoint,
                act.wheel_integral,
                act.wheel_torque,
                act.wheel_speed,
                act.tilt,
                act.thrust,
                act.energy,
            ],
            device=self.device,
        )
        newton.eval_fk(self.model, phys.joint_q, phys.joint_qd, phys, mask=mask)

    @property
    def state(self) -> SimState:
        """The current state (after the last control step)."""
        return self.states[0]

    # ------------------------------------------------------------------------------------------------
    # stepping

    def physics_step(
        self,
        state_in: SimState,
        state_out: SimState,
        command: wp.array,
        previous_command: wp.array,
        substep: int,
        contacts: newton.Contacts | None = None,
    ) -> None:
        """One physics step: actuators -> forces -> contacts -> solver, ``state_in`` -> ``state_out``."""
        cfg, p, idx = self.config, self.params, self.index
        dt = cfg.physics_dt
        since = substep * dt
        n = self.world_count
        contacts = contacts if contacts is not None else self.contacts
        phys_in, act_in, act_out = state_in.physics, state_in.actuators, state_out.actuators
        r = self.robot
        phys_in.clear_forces()
        wp.launch(
            rotor_step,
            dim=(n, 2),
            inputs=[
                command,
                previous_command,
                act_in.rotor_speed,
                phys_in.body_q,
                self.model.body_com,
                idx.arm_body,
                p.rotor_position,
                p.spin_direction,
                p.rotor_time_constant,
                p.rotor_delay,
                p.drag_torque_coefficient,
                p.thrust_polynomial,
                p.thrust_scale,
                p.supply_voltage,
                p.reference_voltage,
                p.thrust_voltage_exponent,
                since,
                dt,
                r.pwm_offset,
                r.pwm_gain,
                r.pwm_limits[0],
                r.pwm_limits[1],
                PWM_CENTER,
                PWM_HALF_RANGE,
                int(self.rotor_drag_torque),
                p.ground_effect_radius,
                self.ground_mode,
                0.0,  # [m] the ground plane's height (Newton's add_ground_plane: z = 0)
                self.terrain_mesh.id if self.terrain_mesh is not None else wp.uint64(0),
                GROUND_RAY_LENGTH,
                GROUND_MISS_HEIGHT,
                GROUND_EFFECT_MIN_HEIGHT_RATIO,
            ],
            outputs=[act_out.rotor_speed, act_out.pwm, act_out.thrust, phys_in.body_f],
            device=self.device,
        )
        axis = wp.vec3(*JOINT_AXIS)
        wp.launch(
            wheel_step,
            dim=(n, 2),
            inputs=[
                command,
                phys_in.body_q,
                phys_in.body_qd,
                idx.base_body,
                idx.wheel_body,
                act_in.wheel_integral,
                act_in.wheel_torque,
                p.wheel_kp,
                p.wheel_ki,
                p.wheel_torque_limit,
                p.wheel_torque_rate_limit,
                p.wheel_torque_speed_slope,
                p.wheel_rolling_resistance,
                p.wheel_radius,
                act_out.thrust,  # this step's rotor thrust (rotor_step above): the wheels' normal load estimate
                idx.arm_body,
                self.model.body_mass,
                axis,
                WHEEL,
                dt,
                cfg.gravity,
                self.rolling_deadband,
                self.ground_mode,
                0.0,  # [m] the ground plane's height (Newton's add_ground_plane: z = 0)
                self.terrain_mesh.id if self.terrain_mesh is not None else wp.uint64(0),
                WHEEL_CONTACT_MARGIN,
                int(cfg.smooth_torque_slew),
            ],
            outputs=[act_out.wheel_integral, act_out.wheel_torque, act_out.wheel_speed, phys_in.body_f],
            device=self.device,
        )
        wp.launch(
            servo_step,
            dim=(n, 2),
            inputs=[
                command,
                previous_command,
                phys_in.body_q,
                phys_in.body_qd,
                idx.base_body,
                idx.arm_body,
                act_in.servo_setpoint,
                p.servo_kp,
                p.servo_kd,
                p.servo_torque_limit,
                p.servo_speed_limit,
                p.servo_delay,
                p.tilt_lower,
                p.tilt_upper,
                axis,
                TILT,
                since,
                dt,
            ],
            outputs=[act_out.servo_setpoint, act_out.tilt, phys_in.body_f],
            device=self.device,
        )
        wp.launch(
            power_step,
            dim=n,
            inputs=[
                act_out.pwm,
                command,
                act_in.energy,
                p.power_polynomial,
                p.wheel_power_polynomial,
                p.wheel_power_speed_limit,
                act_out.wheel_speed,
                act_out.wheel_torque,
                p.wheel_copper_loss,
                p.supply_voltage,
                p.reference_voltage,
                p.power_voltage_exponent,
                WHEEL,
                self.wheel_power_code,
                PWM_CENTER,
                PWM_HALF_RANGE,
                dt,
            ],
            outputs=[act_out.rotor_power, act_out.wheel_power, act_out.energy],
            device=self.device,
        )
        if self.collision is not None:
            self.collision.collide(phys_in, contacts)
        tape = active_tape()
        scopes = len(tape.scopes) if tape is not None else 0
        self.solver.step(phys_in, state_out.physics, self.control, contacts, dt)
        if tape is not None:
            # SemiImplicit wraps its step in wp.ScopedTimer, which records a scope on an active tape; Warp uses
            # scopes only to draw a tape, and ending one scans them all. Over a 60 ms rollout (1200 steps) the
            # scans took 2 s of 4.9 s (CPU, 2026-12-21). The step's own scopes are balanced: forget them.
            del tape.scopes[scopes:]

    def control_step(self) -> None:
        """One control period of physics, launched eagerly (no graph of its own): for callers that capture
        a larger step, such as a task, in their own CUDA graph. :meth:`step` is the usual entry point."""
        a, b = self.states
        for i in range(self.decimation):
            src, dst = (a, b) if i % 2 == 0 else (b, a)
            self.physics_step(src, dst, self.command, self.previous_command, i)
        wp.copy(self.previous_command, self.command)

    def step(self) -> SimState:
        """Advance one control period with the current :attr:`command`; returns the new state."""
        if self.config.requires_grad:
            raise SimulationError("a requires_grad simulator steps through rollout() on a wp.Tape, not step()")
        self._stepper()  # eager first (compile, lazy buffers), then a CUDA graph on GPUs (dbee.capture)
        return self.states[0]

    def set_command(self, command: np.ndarray) -> None:
        """Write the (world_count, 6) command from host memory; rejects wrong shapes and non-finite values."""
        self.command.assign(self._checked_command(command))

    def _checked_command(self, command: np.ndarray) -> np.ndarray:
        command = np.asarray(command, dtype=np.float32)
        if command.shape == (COMMAND_SIZE,):
            command = np.broadcast_to(command, (self.world_count, COMMAND_SIZE))
        if command.shape != (self.world_count, COMMAND_SIZE):
            raise SimulationError(
                f"command has shape {command.shape}; expected ({self.world_count}, {COMMAND_SIZE}) = "
                "[rotor_speed_1, rotor_speed_2, wheel_ref_1, wheel_ref_2, tilt_ref_1, tilt_ref_2]"
            )
        if not np.isfinite(command).all():
            bad = np.argwhere(~np.isfinite(command))[0]
            raise SimulationError(f"command[{bad[0]}, {bad[1]}] is not finite; refusing to simulate it")
        return np.ascontiguousarray(command)

    def rollout_buffers(self, control_steps: int) -> list[tuple[SimState, newton.Contacts | None]]:
        """Per-physics-step state and contact buffers for :meth:`rollout`, to reuse once their tape is done."""
        return [(self.new_state(), self._step_contacts()) for _ in range(control_steps * self.decimation)]

    def _step_contacts(self) -> newton.Contacts | None:
        """A physics step's contact buffer on a tape: its own where Newton's pipeline collides (each step's
        contacts must survive until the backward), the shared one otherwise (MuJoCo; the fused solver has none)."""
        if self.config.requires_grad and self.collision is not None:
            return self.collision.contacts()
        return self.contacts

    def rollout(
        self,
        commands: list[wp.array],
        start: SimState | None = None,
        previous: wp.array | None = None,
        buffers: list[tuple[SimState, newton.Contacts | None]] | None = None,
    ) -> list[SimState]:
        """Run ``len(commands)`` control steps on per-physics-step buffers (tape-friendly); returns all states.

        ``commands[t]`` has shape (world_count, 6) and is held for control step t; the command before
        the first is ``previous`` (default: the simulator's :attr:`previous_command`). Every physics step
        writes its own state and contact buffer: fresh ones, or ``buffers`` from :meth:`rollout_buffers`
        (allocation costs as much as the launches; reuse them only after the tape that recorded them ran).
        """
        start = start if start is not None else self.states[0]
        states = [start]
        previous = previous if previous is not None else self.previous_command
        if buffers is not None and len(buffers) != len(commands) * self.decimation:
            raise ValueError(f"rollout: {len(buffers)} buffers for {len(commands) * self.decimation} physics steps")
        for t, command in enumerate(commands):
            for i in range(self.decimation):
                if buffers is not None:
                    nxt, contacts = buffers[t * self.decimation + i]
                else:
                    nxt, contacts = self.new_state(), self._step_contacts()
                self.physics_step(states[-1], nxt, command, previous, i, contacts)
                states.append(nxt)
            previous = command
        return states

    def check_finite(self, state: SimState | None = None) -> None:
        """Raise :class:`SimulationError` naming the worlds whose state went non-finite."""
        state = state or self.states[0]
        q = state.physics.body_q.numpy().reshape(self.world_count, -1)
        bad = np.flatnonzero(~np.isfinite(q).all(axis=1))
        if len(bad):
            raise SimulationError(
                f"simulation diverged in {len(bad)} world(s), first {bad[:8].tolist()}: reduce physics_dt or "
                "check the asset's gains against docs/design.md"
            )


def set_mujoco_broadphase(solver, name: str) -> None:
    """Switch a SolverMuJoCo's MuJoCo-Warp broadphase to ``name`` (MUJOCO_BROADPHASES). The collision driver reads
    ``opt.broadphase`` when it launches, so this holds for every later step (and graph capture)."""
    from mujoco_warp._src.types import BroadphaseType

    if name not in MUJOCO_BROADPHASES:
        raise ValueError(f"broadphase {name!r}: choose one of {MUJOCO_BROADPHASES}")
    solver.mjw_model.opt.broadphase = BroadphaseType[name.upper()]


def mujoco_contact_pairs(sim: Simulator) -> dict:
    """What MuJoCo-Warp's broadphase tests per world, read from the solver's model (MuJoCo solver only).

    ``geoms``: MuJoCo geoms per world; ``static_geoms``: those on the world body (a terrain, in world -1 or
    per world); ``pairs``: ``nxn_geom_pair_filtered``, the candidate pairs the NXN broadphase tests in every
    world (one thread per (world, pair) per physics step); ``robot_static_pairs``: those between a robot geom and
    a static one; ``broadphase``: the type in force. Also Newton's side: ``newton_static_shapes_global`` (world
    -1) and ``newton_static_shapes_per_world`` (static shapes of world 0)."""
    from mujoco_warp._src.types import BroadphaseType

    if sim.config.solver != "mujoco":
        raise ValueError(f"mujoco_contact_pairs: the simulator's solver is {sim.config.solver!r}, not 'mujoco'")
    m = sim.solver.mjw_model
    pairs = m.nxn_geom_pair_filtered.numpy()
    body = m.geom_bodyid.numpy()
    static = body == 0
    shape_world = sim.model.shape_world.numpy()
    shape_body = sim.model.shape_body.numpy()
    return {
        "geoms": int(m.ngeom),
        "static_geoms": int(static.sum()),
        "pairs": int(len(pairs)),
        "robot_static_pairs": int(np.sum(static[pairs[:, 0]] != static[pairs[:, 1]])),
        "broadphase": BroadphaseType(int(m.opt.broadphase)).name.lower(),
        "newton_static_shapes_global": int(np.sum((shape_body < 0) & (shape_world < 0))),
        "newton_static_shapes_per_world": int(np.sum((shape_body < 0) & (shape_world == 0))),
    }


def active_tape() -> wp.Tape | None:
    """The ``wp.Tape`` recording now, or None (Warp keeps it on its runtime; no public accessor in 1.19)."""
    runtime = getattr(getattr(getattr(wp, "_src", None), "context", None), "runtime", None)
    return getattr(runtime, "tape", None)


@dataclass
class Readout:
    """Host copies of the quantities a plot or test wants, one row per world."""

    base_position: np.ndarray  # (N, 3) [m]
    base_velocity: np.ndarray  # (N, 3) [m/s], COM velocity in the world frame
    base_quaternion: np.ndarray  # (N, 4) (x, y, z, w)


def read_base(sim: Simulator, state: SimState | None = None) -> Readout:
    """Base pose [m, quat xyzw] and COM velocity [m/s] of every world, on the host."""
    state = state or sim.state
    idx = sim.index.base_body.numpy()
    q = state.physics.body_q.numpy()[idx]
    qd = state.physics.body_qd.numpy()[idx]
    return Readout(base_position=q[:, :3], base_velocity=qd[:, :3], base_quaternion=q[:, 3:])
