"""The stair-traversal task (SPEC §2) on the batched simulator: ``world_count`` episodes at once.

One :meth:`StairTask.step` is one 50 Hz control step, all on the device (one CUDA graph on the GPU):
action -> command, the physics substeps, goal command, propeller strike, reward and terminations,
episode bookkeeping, in-kernel resets of finished worlds (curricula, spawn, goal, domain randomisation),
wheel contact flags, height scan and the observation. Torch sees the buffers through zero-copy views.

Two interfaces: a gymnasium-style vector API (:meth:`reset`, :meth:`step` returning ``obs, reward,
terminated, truncated, info``, finished worlds reset in the same step) and rsl-rl-lib's ``VecEnv``
(:func:`dbee.tasks.rsl.RslVecEnv`).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import newton
import numpy as np
import torch
import warp as wp
from dbee.kernels.actuation import action_to_command
from dbee.kernels.contact import asymmetric_contact, propeller_strike, wheel_contact, wheel_ground_height
from dbee.kernels.episode import advance_counter, sample_episode
from dbee.kernels.goal import goal_command
from dbee.kernels.observation import assemble_observation, perturb_observation
from dbee.kernels.reward import TARGET_LEVEL, TARGET_PROGRESS, TERM_COUNT, task_reward
from dbee.kernels.statistics import TOTALS_HEAD, accumulate_episodes, store_action
from dbee.kernels.terrain import place_world_tiles
from dbee.tasks.randomization import DomainRandomization

from dbee import terrain as terrains
from dbee.actuation import ActionMapping
from dbee.bridge import to_torch
from dbee.capture import CapturedCall
from dbee.observation import SENSOR_LIMITS, ObservationLayout, SensingNoise
from dbee.sensors import HeightScanConfig, HeightScanner
from dbee.sim import DEFAULT_ASSET, FRICTION_COMBINATIONS, WHEEL_POWER_SOURCES, SimConfig, Simulator

TERRAINS = ("pyramid", "single_stair", "gap8", "flat")
# StairTaskConfig.terrain_layout: the level grid in world -1 (dbee's curriculum), one tile per world (the paper's), or
# the level grid with each world holding only its current level's tile (its boxes rewritten at each episode start)
TERRAIN_LAYOUTS = ("shared_grid", "per_world", "per_world_grid")
# [-] the per-world pyramid's difficulty when StairTaskConfig.pyramid_difficulty is None: the top of SPEC §2's range
# d in [0.01, 0.70] (0.129 m risers). The paper trains on one pyramid (SPEC §6) and gives its range, not the one value
# its generator drew (Isaac Lab draws one d in the range for a single tile); an assumption: the top is the grid's
# hardest level, so no riser the paper's tile could have had is taller.
PAPER_PYRAMID_DIFFICULTY = 0.70
# [m] the per-world pyramid's flat skirt (dbee.terrain.with_skirt) reaches this far past out_of_bounds_extent, so a
# world that leaves its lone tile stays on ground until the out-of-bounds termination (the grid's tiles have neighbours)
PER_WORLD_SKIRT_MARGIN = 0.5
TARGET_TERMS = ("level", "progress")  # indexed by kernels/reward.py's TARGET_LEVEL, TARGET_PROGRESS
TERM_NAMES = ("align", "target", "energy", "heading", "tilt", "speed", "terminal")
TOTALS = (
    "episodes", "goal", "collision", "out_of_bounds", "timeout", "non_finite", "asymmetric_contact",
    "energy_j", "length_steps", "success_energy_j", "success_length_steps",
)  # fmt: skip
assert len(TOTALS) == TOTALS_HEAD
assert (TARGET_TERMS.index("level"), TARGET_TERMS.index("progress")) == (TARGET_LEVEL, TARGET_PROGRESS)


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the seven reward terms (SPEC §2, paper Table tab:rewards)."""

    align: float = 0.2
    target: float = 1.0
    energy: float = 0.05
    heading: float = 0.3
    tilt: float = 0.3
    speed: float = 0.1
    terminal: float = 1.0

    def as_array(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in TERM_NAMES], dtype=np.float32)


@dataclass(frozen=True)
class StairTaskConfig:
    """Every setting of the task; SPEC §2 values unless a comment says why otherwise."""

    world_count: int = 4096
    device: str | None = None  # None: Warp's default device
    seed: int = 0
    terrain: str = "pyramid"  # one of TERRAINS
    # Pyramid grid: difficulty levels x variations. MuJoCo checks every robot geom against every terrain
    # box, so the box count sets the contact cost (docs/design.md): 8 x 2 tiles with 8 bumps each.
    terrain_levels: int = 8
    terrain_variations: int = 2
    micro_geometry: bool = True
    bumps_per_tile: int = 8
    initial_max_level: int = 2  # worlds start on levels 0..this (terrain curriculum)
    terrain_curriculum: bool = True
    # TERRAIN_LAYOUTS (docs/design.md, "Terrain layouts"). "shared_grid": the terrain_levels x terrain_variations grid
    # of pyramids in world -1 with the level curriculum above. "per_world": the paper's protocol (SPEC §2, §6, issue
    # 41): one 10 x 10 m pyramid at pyramid_difficulty in a flat skirt (PER_WORLD_SKIRT_MARGIN), a static part of
    # every world at the same coordinates (worlds never collide with each other), difficulty by the goal-distance
    # curriculum alone; one level, so terrain_levels, terrain_variations, initial_max_level and terrain_curriculum do
    # not apply. A world's contact cost is then one tile's boxes, whatever the grid would have been (issue 38). Other
    # terrains: their one tile, in every world (no skirt).
    # "per_world_grid": the shared grid's levels, variations and curriculum, but every world holds one tile's boxes
    # (skirt included), rewritten to its level's tile at each episode start (kernels/terrain.py): one tile's contact
    # cost at any grid size; tiles PER_WORLD_SKIRT_MARGIN past out_of_bounds_extent apart. Pyramid and MuJoCo only.
    terrain_layout: str = "shared_grid"
    # [-] difficulty in [0, 1] of the pyramid where one is built: per_world (None: PAPER_PYRAMID_DIFFICULTY), or a
    # shared grid of terrain_levels = 1 (None: the bottom of TerrainConfig.difficulty_range, as before).
    pyramid_difficulty: float | None = None
    mujoco_broadphase: str | None = None  # dbee.sim.SimConfig.mujoco_broadphase; None: MuJoCo-Warp's own choice
    stair_height: float = 0.10  # [m] single_stair's step (gap8 is 0.08 m)
    stair_distance: float = 1.0  # [m] from the spawn to the step, single_stair and gap8
    goal_distance: float | None = None  # [m]; None: the paper's curriculum (pyramid, flat), 2.0 on the stairs
    distance_min: float = 0.5  # [m] curriculum lower bound
    distance_scale: float = 10.0  # [m] curriculum upper bound scale: 10 exp(-1/(k+1))
    goal_margin: float = 0.5  # [m] goals stay this far inside the tile's outer edge (the 10 m bound exceeds it)
    observation: str = "scan6x6"  # ObservationLayout variant
    actuation: str = "hybrid"  # ActionMapping mode
    episode_length_s: float = 20.0  # [s] the paper gives none; Isaac Lab's usual locomotion length
    goal_radius: float = 0.2  # [m]
    out_of_bounds_height: float = 3.0  # [m]
    out_of_bounds_extent: float = 10.0  # [m] from the tile centre in x or y
    terminal_reward: float = 10.0
    align_speed: float = 2.0  # [m/s] speed at which the align term saturates
    # "level": SPEC's target term exp(-d^2/sigma^2) every step. "progress" (a departure from SPEC, for the energy
    # study of docs/notebook/2026-12-24.md): the distance gained per step at progress_speed earns 1, so an episode's
    # sum is the same however slowly it gets there and the per-step energy term decides how (kernels/reward.py).
    target_term: str = "level"
    progress_speed: float = 2.0  # [m/s] align_speed's value: the speed at which both terms saturate
    energy_scale: float = 20.0  # [J]
    speed_limit: float = 3.0  # [m/s]
    tilt_gains: tuple[float, float] = (3.0, 7.0)  # [-] on sqrt|g_x|, sqrt|g_y|
    weights: RewardWeights = field(default_factory=RewardWeights)
    randomization: float = 0.2  # [-] half-width of the uniform factors (mass, inertia, friction, thrust, servo speed)
    spawn_clearance: float = 0.015  # [m] above resting height, over micro-geometry bumps (<= 9 mm)
    contact_margin: float = 0.005  # [m] wheel-terrain distance that counts as contact
    contact_history: int = 3  # [control steps] a flag stays up this long after the last touch
    propeller_margin: float = 0.003  # [m] rim-terrain distance that counts as a strike
    propeller_rim_points: int = 8
    propeller_ray_height: float = 0.2  # [m] above a rim point: finds terrain it has sunk into (steps <= 0.13 m)
    # A timeout is the asymmetric-contact failure (the paper's second mode: one wheel up, one down) when the
    # terrain under the two wheel centres differs by more than this fraction of the world's step height: half a
    # step is the midpoint between the same tread (0) and one step (h). Micro-geometry moves one surface by up to
    # 2 x 3 mm (box tops) + 6 mm (a bump) = 12 mm, below half of every step but the pyramid's lowest (11.7 mm).
    asymmetry_fraction: float = 0.5  # [-] of the level's step height; flat ground: never asymmetric
    ground_ray_height: float = 0.2  # [m] above a wheel centre, where its downward terrain ray starts (as above)
    # clamp the measured terms to the sensor ranges (dbee.observation.ObservationLimits); False: the ablation of
    # docs/notebook/2026-12-24.md ("Observation outliers"), as every run before 2026-12-21 observed
    saturate_observation: bool = True
    validate_actions: bool = True  # one host check per step that actions are finite (a clear error on NaN)
    log_every: int = 24  # [control steps] how often info["log"] carries episode statistics
    solver: str = "mujoco"
    physics_dt: float = 1.0e-3  # [s]
    use_cuda_graph: bool = True  # replay the task step as a CUDA graph on GPUs
    # Replay it as a Warp CPU graph on CPUs: same launches, bit-identical results, 3-6x faster at 16-64
    # worlds (docs/notebook/2026-12-24.md, "CPU graphs"), where Python's per-launch cost dominates.
    use_cpu_graph: bool = True
    scan: HeightScanConfig = field(default_factory=HeightScanConfig)
    # Sensing noise, bias and delay on what the policy reads (dbee.observation.SensingNoise: the ranges and their
    # sources); on by default, as the paper randomises "dynamics and sensing parameters" (SPEC §2).
    # dbee.observation.NO_SENSING_NOISE: exact observations, every run before 2026-12-25's second session.
    sensing: SensingNoise = field(default_factory=SensingNoise)
    terrain_dir: Path | None = None  # where the terrain USD is written; None: a temporary folder
    # The robot USD, or an override layer over it (scripts/sysid.py writes one); None: the shipped asset.
    asset: Path | None = None
    # Wheel electrical power accounting (dbee.sim.SimConfig.wheel_power): "reference_speed" (the paper's text),
    # "measured_speed" (the reference code) or "load" (a DC motor's draw for the torque applied).
    wheel_power: str = "reference_speed"
    # Robot/terrain friction pair (dbee.sim.FRICTION_COMBINATIONS): "product", the paper's mu_r * mu_t (0.64 for the
    # 0.8 wheel on 0.8 ground, SPEC §2), or "solver", MuJoCo's larger-of-the-two (0.8): every run before 2026-12-25's
    # second session. Randomisation scales the pair's value either way.
    friction_combination: str = "product"
    # [V] battery voltage in every world, read by the rotors' (V/V_ref)^a thrust and (V/V_ref)^b power terms;
    # None: each rotor's reference voltage V_ref, the operating point of the PWM-only model.
    supply_voltage: float | None = None

    def __post_init__(self) -> None:
        if self.terrain not in TERRAINS:
            raise ValueError(f"StairTaskConfig.terrain = {self.terrain!r}: choose one of {TERRAINS}")
        if self.terrain_layout not in TERRAIN_LAYOUTS:
            raise ValueError(
                f"StairTaskConfig.terrain_layout = {self.terrain_layout!r}: choose one of {TERRAIN_LAYOUTS}"
            )
        d = self.pyramid_difficulty
        if d is not None and not (isinstance(d, int | float) and not isinstance(d, bool) and 0.0 <= d <= 1.0):
            raise ValueError(f"StairTaskConfig.pyramid_difficulty = {d!r}: must be a difficulty in [0, 1] or None")
        if self.terrain_layout == "per_world_grid" and (self.terrain != "pyramid" or self.solver != "mujoco"):
            raise ValueError(f"StairTaskConfig.terrain_layout = 'per_world_grid' lays out the pyramid grid for MuJoCo "
                             f"(terrain {self.terrain!r}, solver {self.solver!r})")  # fmt: skip
        if d is not None and self.terrain_layout != "per_world" and self.terrain_levels != 1:
            raise ValueError(f"StairTaskConfig.pyramid_difficulty = {d} sets one tile's difficulty; a shared grid of "
                             f"{self.terrain_levels} levels spreads its range (use terrain_levels=1)")  # fmt: skip
        if self.world_count < 1:
            raise ValueError(f"StairTaskConfig.world_count = {self.world_count}: need at least one world")
        if self.target_term not in TARGET_TERMS:
            raise ValueError(f"StairTaskConfig.target_term = {self.target_term!r}: choose one of {TARGET_TERMS}")
        if not (math.isfinite(self.progress_speed) and self.progress_speed > 0.0):
            raise ValueError(f"StairTaskConfig.progress_speed = {self.progress_speed}: must be a positive speed in m/s")
        if not (math.isfinite(self.stair_height) and self.stair_height > 0.0):
            raise ValueError(f"StairTaskConfig.stair_height = {self.stair_height}: must be a positive height in m "
                             "(the default stair is 0.10 m, the pyramid's top level 0.129 m)")  # fmt: skip
        if self.wheel_power not in WHEEL_POWER_SOURCES:
            raise ValueError(f"StairTaskConfig.wheel_power = {self.wheel_power!r}: choose one of {WHEEL_POWER_SOURCES}")
        if self.friction_combination not in FRICTION_COMBINATIONS:
            raise ValueError(f"StairTaskConfig.friction_combination = {self.friction_combination!r}: choose one of "
                             f"{FRICTION_COMBINATIONS}")  # fmt: skip
        if not 0.0 <= self.randomization < 1.0:
            raise ValueError(f"StairTaskConfig.randomization = {self.randomization}: must lie in [0, 1)")
        v = self.supply_voltage
        if v is not None and (isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v > 0)):
            raise ValueError(
                f"StairTaskConfig.supply_voltage = {v!r}: must be a positive, finite voltage in V "
                "(e.g. 10.8 for a loaded 3S LiPo), or None for the rotors' reference voltage"
            )
        if not (math.isfinite(self.asymmetry_fraction) and 0.0 < self.asymmetry_fraction <= 1.0):
            raise ValueError(f"StairTaskConfig.asymmetry_fraction = {self.asymmetry_fraction}: must lie in (0, 1] "
                             "(a fraction of the step height; 0.5 is the default)")  # fmt: skip
        ObservationLayout(self.observation)
        ActionMapping(mode=self.actuation)
        if not isinstance(self.sensing, SensingNoise):
            raise ValueError(f"StairTaskConfig.sensing = {self.sensing!r}: give a dbee.observation.SensingNoise "
                             "(SensingNoise.from_dict reads a run record's)")  # fmt: skip

    def to_dict(self) -> dict:
        """Plain data for run records."""
        out = asdict(self)
        out["terrain_dir"] = None if self.terrain_dir is None else str(self.terrain_dir)
        out["asset"] = None if self.asset is None else str(self.asset)
        return out


def build_terrain(cfg: StairTaskConfig) -> tuple[terrains.Terrain, np.ndarray, np.ndarray]:
    """The task's terrain, its tile origins (levels, variations, 3) [m] and each level's step height [m]."""
    if cfg.terrain == "pyramid":
        micro = terrains.MicroGeometry(bump_count=cfg.bumps_per_tile) if cfg.micro_geometry else None
        levels, variations, d = cfg.terrain_levels, cfg.terrain_variations, cfg.pyramid_difficulty
        if cfg.terrain_layout == "per_world":  # the paper's one pyramid: one level, one variation
            levels, variations, d = 1, 1, PAPER_PYRAMID_DIFFICULTY if d is None else d
        tile = terrains.TerrainConfig() if d is None else terrains.TerrainConfig(difficulty_range=(d, d))
        skirt = cfg.out_of_bounds_extent + PER_WORLD_SKIRT_MARGIN if cfg.terrain_layout == "per_world_grid" else None
        grid = terrains.pyramid_grid(levels, variations, tile, micro=micro, seed=cfg.seed, skirt=skirt)
        heights = np.array([tile.step_height(float(d)) for d in grid.difficulty])
        if cfg.terrain_layout == "per_world":  # a lone tile: a flat skirt out to the out-of-bounds limit
            extent = cfg.out_of_bounds_extent + PER_WORLD_SKIRT_MARGIN
            return terrains.with_skirt(grid.terrain, grid.origins[0, 0, :2], extent), grid.origins, heights
        return grid.terrain, grid.origins, heights
    if cfg.terrain == "single_stair":
        tile, height = terrains.single_stair(cfg.stair_height, cfg.stair_distance), cfg.stair_height
    elif cfg.terrain == "gap8":
        tile, height = terrains.gap8(cfg.stair_distance), 0.08
    else:
        tile, height = terrains.flat(), 0.0
    if cfg.micro_geometry:
        micro = terrains.MicroGeometry(bump_count=cfg.bumps_per_tile)
        tile = terrains.roughen(tile, np.random.default_rng(cfg.seed), micro)
    return tile, tile.spawn.reshape(1, 1, 3), np.array([height])


def tile_table(terrain: terrains.Terrain, tiles: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A grid's boxes per tile: centres and half extents (levels, variations, boxes, 3) [m], for a grid whose tiles
    (``tiles`` = (levels, variations), level-major as :func:`dbee.terrain.pyramid_grid` lays them) hold as many boxes
    each."""
    count = tiles[0] * tiles[1]
    if len(terrain.centers) % count:
        raise ValueError(f"{terrain.name}: {len(terrain.centers)} boxes do not split into {count} equal tiles")
    shape = (*tiles, len(terrain.centers) // count, 3)
    return terrain.centers.reshape(shape), terrain.half_extents.reshape(shape)


class StairTask:
    """The task in ``world_count`` worlds; observations (N, layout.size), actions (N, 6) in [-1, 1]."""

    def __init__(self, cfg: StairTaskConfig = StairTaskConfig()):
        self.cfg = cfg
        self.layout = ObservationLayout(cfg.observation, saturate=cfg.saturate_observation)
        self.mapping = ActionMapping(mode=cfg.actuation)
        self.terrain, origins, self.level_step_height = build_terrain(cfg)
        folder = (
            Path(cfg.terrain_dir) if cfg.terrain_dir is not None else Path(tempfile.mkdtemp(prefix="dbee-terrain-"))
        )
        folder.mkdir(parents=True, exist_ok=True)
        self.terrain_path = folder / f"{self.terrain.name}.usda"
        if cfg.terrain_layout == "per_world_grid":  # colliders: one tile per world (moved per episode); surface: all
            self.tile_boxes = tile_table(self.terrain, origins.shape[:2])
            reach = np.abs(self.tile_boxes[0][..., :2] - origins[:, :, None, :2]).max()
            if reach > cfg.out_of_bounds_extent + PER_WORLD_SKIRT_MARGIN:  # a box of another tile in this one's block
                raise RuntimeError(f"per_world_grid: the tiles of {self.terrain.name} differ in their box counts")
            first = terrains.Terrain(self.terrain.name, self.tile_boxes[0][0, 0], self.tile_boxes[1][0, 0],
                                     self.terrain.spawn, self.terrain.friction)  # fmt: skip
            terrains.write_usd(first, self.terrain_path, surface=self.terrain)
        else:
            terrains.write_usd(self.terrain, self.terrain_path)
        self.sim = Simulator(
            SimConfig(
                world_count=cfg.world_count,
                device=cfg.device,
                solver=cfg.solver,
                physics_dt=cfg.physics_dt,
                use_cuda_graph=cfg.use_cuda_graph,
                terrain_per_world=cfg.terrain_layout != "shared_grid",
                mujoco_broadphase=cfg.mujoco_broadphase,
                terrain=self.terrain_path,
                asset=Path(cfg.asset) if cfg.asset is not None else DEFAULT_ASSET,
                wheel_power=cfg.wheel_power,
                friction_combination=cfg.friction_combination,
            )
        )
        if cfg.supply_voltage is not None:  # before any step or graph capture: every world, every rotor
            self.sim.params.supply_voltage.fill_(float(cfg.supply_voltage))
        sim, n, dev = self.sim, cfg.world_count, self.sim.device
        self.device = dev
        self.world_count = n
        self.control_dt = sim.control_dt
        self.max_episode_steps = int(round(cfg.episode_length_s / sim.control_dt))
        self.scanner = HeightScanner(self.terrain, n, dev, cfg.scan)
        self.tile_origins = wp.array(origins.astype(np.float32), dtype=wp.vec3, device=dev)
        self.level_count = origins.shape[0]
        stairs = cfg.terrain in ("single_stair", "gap8")
        if cfg.terrain == "pyramid":
            platform = 0.5 * terrains.TerrainConfig().size - terrains.TerrainConfig().border_width
            platform -= terrains.TerrainConfig().ring_count * terrains.TerrainConfig().step_width
            self.spawn_half_width = platform - 0.5  # [m] keep the spawn on the flat platform, off its edge
        else:
            self.spawn_half_width = 0.0 if stairs else 1.0
        self.goal_heading = 0.0 if stairs else math.nan
        self.goal_distance = cfg.goal_distance if cfg.goal_distance is not None else (2.0 if stairs else 0.0)
        self.random_yaw = 0 if stairs else 1
        self.goal_extent = 0.5 * terrains.TerrainConfig().size - cfg.goal_margin
        q0 = sim.index.free_q_start[0]
        self.rest_height = float(sim.model.joint_q.numpy()[q0 + 2]) + cfg.spawn_clearance

        def zeros(shape, dtype=float):
            return wp.zeros(shape, dtype=dtype, device=dev)

        self.action = zeros((n, 6))
        self.previous_action = zeros((n, 6))
        self.goal_cmd = zeros((n, 3))
        self.goal = zeros(n, wp.vec3)
        self.tile_origin = zeros(n, wp.vec3)
        self.start_distance = zeros(n)
        self.spawn_position = zeros(n, wp.vec3)
        self.spawn_orientation = zeros(n, wp.quat)
        self.energy_before = zeros(n)
        self.distance_before = zeros(n)
        self.distance_now = zeros(n)
        self.strike = zeros(n, int)
        self.reward = zeros(n)
        self.terms = zeros((n, TERM_COUNT))
        self.reason = zeros(n, int)
        self.done = zeros(n, bool)
        self.time_out = zeros(n, bool)
        self.episode_step = zeros(n, int)
        self.episode_count = zeros(n, int)
        self.variation = zeros(n, int)
        self.contact_bits = zeros((n, 2), int)
        self.wheel_flag = zeros((n, 2))
        self.episode_sums = zeros((n, TERM_COUNT))
        self.totals = zeros(TOTALS_HEAD + TERM_COUNT)
        self.level_totals = zeros((self.level_count, 3))
        self.last_reason = zeros(n, int)
        self.last_energy = zeros(n)
        self.last_length = zeros(n, int)
        self.wheel_ground = zeros((n, 2))  # [m] terrain z under each wheel centre
        self.asymmetric = zeros(n, int)  # 1: this step's timeout has the wheels on terrain of different heights
        self.last_asymmetric = zeros(n, int)
        heights = np.asarray(self.level_step_height, np.float64)
        threshold = np.where(heights > 0.0, cfg.asymmetry_fraction * heights, np.inf)  # flat: no step to straddle
        self.level_asymmetry_height = wp.array(threshold.astype(np.float32), dtype=float, device=dev)  # [m]
        self.counter = zeros(1, int)
        self.observation = zeros((n, self.layout.size))  # what the policy reads
        white, bias_width, delay_max = cfg.sensing.per_value(self.layout)
        self.noisy = bool(white.any() or bias_width.any() or delay_max > 0)
        # The exact observation, before the sensing noise (the same array as what the policy reads without noise).
        self.exact_observation = zeros((n, self.layout.size)) if self.noisy else self.observation
        self.noise_white = wp.array(white, dtype=float, device=dev)
        self.noise_bias_width = wp.array(bias_width, dtype=float, device=dev)
        self.noise_delay_max = delay_max
        self.observation_history = zeros((n, delay_max + 1, self.layout.size))
        self.observation_bias = zeros((n, self.layout.size))
        self.observation_delay = zeros(n, int)
        self.weights = wp.array(cfg.weights.as_array(), dtype=float, device=dev)
        rng = np.random.default_rng(cfg.seed)
        top = min(cfg.initial_max_level, self.level_count - 1) if cfg.terrain_curriculum else self.level_count - 1
        self.level = wp.array(rng.integers(0, top + 1, n).astype(np.int32), dtype=int, device=dev)
        self.randomizer = DomainRandomization(sim, cfg.randomization, cfg.seed)
        self._tiles = self._world_tiles() if cfg.terrain_layout == "per_world_grid" else None
        r = sim.robot
        self.wheel_radius = wp.array(np.asarray(r.wheel_radius, np.float32), dtype=float, device=dev)
        self.propeller_radius = wp.array(np.asarray(r.propeller_radius, np.float32), dtype=float, device=dev)

        # Zero-copy torch views.
        self.obs_t = to_torch(self.observation)
        # How often a measured term reads at or beyond its sensor range (dbee.observation.SENSOR_LIMITS, whether
        # or not the layout clamps it): the finite blow-ups of docs/notebook/2026-12-24.md ("Observation outliers").
        ranges = torch.full((self.layout.size,), math.inf, device=self.obs_t.device)
        self._range_terms: list[tuple[str, slice]] = []
        for name, part in self.layout.slices().items():
            if (limit := SENSOR_LIMITS.of(name)) is not None:
                ranges[part] = float(np.float32(limit))  # the clamp's float32 value: a clamped reading counts
                self._range_terms.append((name, part))
        self._sensor_range = ranges
        self._at_range = torch.zeros(len(self._range_terms), dtype=torch.long, device=self.obs_t.device)
        self._at_range_steps = 0
        self.action_t = to_torch(self.action)
        self.reward_t = to_torch(self.reward)
        self.done_t = to_torch(self.done)
        self.time_out_t = to_torch(self.time_out)
        self.episode_step_t = to_torch(self.episode_step)
        self.reason_t = to_torch(self.reason)
        self.validate_actions = cfg.validate_actions  # switchable at run time (benchmarks turn it off)
        graph = cfg.use_cuda_graph if self.device.is_cuda else cfg.use_cpu_graph
        self._stepper = CapturedCall(self._step_device, self.device, enabled=graph, name="StairTask step")
        self._steps = 0
        self.reset()

    # ------------------------------------------------------------------------------------------------
    # set-up

    def _world_tiles(self) -> tuple[wp.array, wp.array, wp.array]:
        """The per-world grid's device tables: tile box centres and half extents (levels, variations, boxes) [m], and
        each world's static shapes (world_count, boxes) in the tile's box order."""
        model, dev = self.sim.model, self.device
        static = model.shape_body.numpy() < 0
        shape_world = model.shape_world.numpy()
        shapes = np.stack([np.flatnonzero(static & (shape_world == w)) for w in range(self.world_count)])
        centers, halves = self.tile_boxes
        if shapes.shape[1] != centers.shape[2]:
            raise RuntimeError(
                f"per_world_grid: {shapes.shape[1]} static shapes per world, {centers.shape[2]} tile boxes"
            )

        def table(a):
            return wp.array(a.astype(np.float32), dtype=wp.vec3, device=dev)

        return table(centers), table(halves), wp.array(shapes.astype(np.int32), dtype=int, device=dev)

    # ------------------------------------------------------------------------------------------------
    # the step, in launch order

    def _start_episodes(self, mask: wp.array) -> None:
        """New episodes in the worlds of ``mask``: sample, randomise, reset the simulator's worlds."""
        cfg, sim, dev = self.cfg, self.sim, self.device
        wp.launch(
            sample_episode,
            dim=self.world_count,
            inputs=[
                mask, self.reason, sim.state.physics.body_q, sim.index.base_body, self.goal, self.start_distance,
                self.tile_origins, self.counter, cfg.seed, int(cfg.terrain_curriculum), self.spawn_half_width,
                self.rest_height, self.random_yaw, self.goal_heading, self.goal_distance, cfg.distance_min,
                cfg.distance_scale, self.goal_extent,
            ],
            outputs=[
                self.level, self.variation, self.episode_count, self.episode_step, self.tile_origin,
                self.spawn_position, self.spawn_orientation, self.goal, self.start_distance,
            ],
            device=dev,
        )  # fmt: skip
        if self._tiles is not None:  # each restarting world's boxes to its (new) level's tile, before it respawns
            wp.launch(place_world_tiles, dim=self._tiles[2].shape,
                      inputs=[mask, self.level, self.variation, *self._tiles],
                      outputs=[sim.model.shape_transform, sim.model.shape_scale], device=dev)  # fmt: skip
            sim.solver.notify_model_changed(newton.ModelFlags.SHAPE_PROPERTIES)
        self.randomizer.apply(mask, self.counter)
        sim.reset_worlds(mask, self.spawn_position, self.spawn_orientation)
        wp.copy(self.energy_before, sim.state.actuators.energy)

    def _observe(self, restart: wp.array) -> None:
        cfg, sim, dev = self.cfg, self.sim, self.device
        phys = sim.state.physics
        wp.launch(goal_command, dim=self.world_count, inputs=[phys.body_q, sim.index.base_body, self.goal, 1e-6],
                  outputs=[self.goal_cmd], device=dev)  # fmt: skip
        wp.launch(
            wheel_contact,
            dim=(self.world_count, 2),
            inputs=[self.scanner.mesh.id, phys.body_q, sim.index.wheel_body, self.wheel_radius, restart,
                    cfg.contact_margin, cfg.contact_history],
            outputs=[self.contact_bits, self.wheel_flag],
            device=dev,
        )  # fmt: skip
        if self.layout.variant == "scan6x6":
            heights = self.scanner.scan(phys.body_q, sim.index.base_body)
        else:
            heights = self.scanner.ahead(phys.body_q, phys.body_qd, sim.index.base_body)
        wp.launch(store_action, dim=(self.world_count, 6), inputs=[self.action, restart],
                  outputs=[self.previous_action], device=dev)  # fmt: skip
        wp.launch(
            assemble_observation,
            dim=self.world_count,
            inputs=[phys.body_q, phys.body_qd, sim.index.base_body, sim.state.actuators.wheel_speed, self.wheel_flag,
                    self.goal_cmd, heights, self.previous_action, *self.layout.limits_args()],
            outputs=[self.exact_observation],
            device=dev,
        )  # fmt: skip
        if self.noisy:
            wp.launch(
                perturb_observation,
                dim=(self.world_count, self.layout.size),
                inputs=[self.exact_observation, restart, self.episode_step, self.counter, self.noise_white,
                        self.noise_bias_width, cfg.seed, self.noise_delay_max],
                outputs=[self.observation_history, self.observation_bias, self.observation_delay, self.observation],
                device=dev,
            )  # fmt: skip

    def _step_device(self) -> None:
        cfg, sim, dev = self.cfg, self.sim, self.device
        wheels, servos, rotors = self.mapping.enabled
        m = self.mapping
        wp.launch(
            action_to_command,
            dim=self.world_count,
            inputs=[self.action, m.wheel_scale, m.tilt_scale, m.rotor_scale, wheels, servos, rotors],
            outputs=[sim.command],
            device=dev,
        )
        sim.control_step()
        wp.launch(advance_counter, dim=1, inputs=[], outputs=[self.counter], device=dev)
        phys, act = sim.state.physics, sim.state.actuators
        wp.launch(goal_command, dim=self.world_count, inputs=[phys.body_q, sim.index.base_body, self.goal, 1e-6],
                  outputs=[self.goal_cmd], device=dev)  # fmt: skip
        wp.launch(
            propeller_strike,
            dim=self.world_count,
            inputs=[self.scanner.mesh.id, phys.body_q, sim.index.arm_body, sim.params.rotor_position,
                    self.propeller_radius, cfg.propeller_rim_points, cfg.propeller_margin, cfg.propeller_ray_height],
            outputs=[self.strike],
            device=dev,
        )  # fmt: skip
        wp.launch(
            task_reward,
            dim=self.world_count,
            inputs=[
                phys.body_q, phys.body_qd, sim.index.base_body, self.goal, self.tile_origin, self.start_distance,
                self.goal_cmd, act.energy, self.energy_before, self.distance_before, self.strike, self.episode_step,
                self.weights, self.max_episode_steps, cfg.goal_radius, cfg.out_of_bounds_height,
                cfg.out_of_bounds_extent, cfg.terminal_reward, cfg.align_speed, cfg.energy_scale, cfg.speed_limit,
                *cfg.tilt_gains, TARGET_TERMS.index(cfg.target_term), cfg.progress_speed * self.control_dt,
            ],
            outputs=[self.reward, self.terms, self.reason, self.done, self.time_out, self.episode_step,
                     self.distance_now],
            device=dev,
        )  # fmt: skip
        wp.copy(self.energy_before, act.energy)
        wp.copy(self.distance_before, self.distance_now)
        # Judged here, on the state the episode ended in: the reset below moves the worlds that finished.
        wp.launch(wheel_ground_height, dim=(self.world_count, 2),
                  inputs=[self.scanner.mesh.id, phys.body_q, sim.index.wheel_body, cfg.ground_ray_height,
                          cfg.scan.max_distance],
                  outputs=[self.wheel_ground], device=dev)  # fmt: skip
        wp.launch(asymmetric_contact, dim=self.world_count,
                  inputs=[self.wheel_ground, self.time_out, self.level, self.level_asymmetry_height],
                  outputs=[self.asymmetric], device=dev)  # fmt: skip
        wp.launch(
            accumulate_episodes,
            dim=self.world_count,
            inputs=[self.terms, self.weights, self.done, self.reason, self.episode_step, act.energy, self.asymmetric,
                    self.level],
            outputs=[self.episode_sums, self.totals, self.level_totals, self.last_reason, self.last_energy,
                     self.last_length, self.last_asymmetric],
            device=dev,
        )  # fmt: skip
        self._start_episodes(self.done)
        self._observe(self.done)

    # ------------------------------------------------------------------------------------------------
    # public API

    @property
    def observation_size(self) -> int:
        return self.layout.size

    CURRICULUM_FIELDS = ("level", "variation", "episode_count", "counter")

    def curriculum_state(self) -> dict[str, np.ndarray]:
        """Host copies of what a training run must carry across a resume: each world's terrain level [-] and
        variation [-], its episode count k (the distance curriculum's 10 exp(-1/(k+1)) m), and the random
        stream counter. Without them a resumed run restarts every world at level 0 with k = 0."""
        return {name: getattr(self, name).numpy().copy() for name in self.CURRICULUM_FIELDS}

    def load_curriculum_state(self, state: dict[str, np.ndarray]) -> tuple[torch.Tensor, dict]:
        """Restore :meth:`curriculum_state` and start a new episode in every world (on its restored level);
        returns what :meth:`reset` returns. Refuses a state of another world count or level count."""
        for name in self.CURRICULUM_FIELDS:
            if name not in state:
                raise ValueError(f"curriculum state lacks {name!r}; it has {sorted(state)}")
            target = getattr(self, name)
            value = np.asarray(state[name])
            if value.shape != tuple(target.shape):
                raise ValueError(
                    f"curriculum state {name!r} has shape {value.shape}; this task's is {tuple(target.shape)} "
                    f"(world count {self.world_count}): resume with the same task"
                )
        if np.any(np.asarray(state["level"]) >= self.level_count) or np.any(np.asarray(state["level"]) < 0):
            raise ValueError(f"curriculum state levels outside [0, {self.level_count}): resume with the same terrain")
        for name in self.CURRICULUM_FIELDS:
            getattr(self, name).assign(np.asarray(state[name]).astype(getattr(self, name).numpy().dtype))
        return self.reset()

    def reset(self) -> tuple[torch.Tensor, dict]:
        """Start a new episode in every world; returns the observation (N, size) and an empty info dict."""
        everyone = wp.full(self.world_count, True, dtype=bool, device=self.device)
        self.reason.zero_()
        self.action.zero_()
        self.episode_sums.zero_()
        self._start_episodes(everyone)
        self._observe(everyone)
        self.reason.zero_()
        self.done.zero_()
        self.time_out.zero_()
        return self.obs_t, {}

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """Apply ``actions`` (N, 6) in [-1, 1] for one control step.

        Returns ``(observation, reward, terminated, truncated, info)``: shapes (N, size), (N,), (N,), (N,).
        Finished worlds are already reset: their observation is the new episode's first. ``truncated`` marks
        timeouts (bootstrap them), ``terminated`` goal, collision, out of bounds and non-finite states.
        ``info["log"]`` holds episode statistics every ``log_every`` steps. The returned tensors are views
        that the next step overwrites.
        """
        actions = torch.as_tensor(actions)
        if actions.shape != (self.world_count, 6):
            raise ValueError(f"actions have shape {tuple(actions.shape)}; expected ({self.world_count}, 6)")
        if self.validate_actions and not bool(torch.isfinite(actions).all()):
            bad = torch.nonzero(~torch.isfinite(actions))[0].tolist()
            raise ValueError(f"actions[{bad[0]}, {bad[1]}] is not finite; the policy produced NaN or inf")
        self.action_t.copy_(actions)
        self._stepper()  # eager on the first call, recorded on the second, replayed after (dbee.capture)
        self._steps += 1
        over = self.obs_t.abs() >= self._sensor_range  # on the device, no host sync
        self._at_range += torch.stack([over[:, part].any(dim=1).sum() for _, part in self._range_terms])
        self._at_range_steps += 1
        info: dict = {"time_outs": self.time_out_t, "reason": self.reason_t}
        if self._steps % self.cfg.log_every == 0:
            info["log"] = self.episode_statistics(clear=True, as_log=True)
        terminated = self.done_t & ~self.time_out_t
        return self.obs_t, self.reward_t, terminated, self.time_out_t, info

    def episode_statistics(self, clear: bool = True, as_log: bool = False) -> dict:
        """Means over the episodes finished since the last clear (one host copy). ``as_log``: the keys
        rsl-rl logs (``reward/<term>``, ``episode/...``, ``curriculum/...``), omitted when none finished."""
        totals = self.totals.numpy().astype(np.float64)
        levels = self.level_totals.numpy().astype(np.float64)
        level = self.level.numpy()
        at_range = self._at_range.cpu().numpy() / max(self._at_range_steps * self.world_count, 1)
        if clear:
            self.totals.zero_()
            self.level_totals.zero_()
            self._at_range.zero_()
            self._at_range_steps = 0
        raw = dict(zip(TOTALS, totals[:TOTALS_HEAD], strict=True))
        episodes = raw["episodes"]
        out: dict = {"episodes": int(episodes), "level_mean": float(level.mean()),
                     # per term: the fraction of world-steps since the last clear reading at the sensor range
                     "at_sensor_range": {name: float(f) for (name, _), f in zip(self._range_terms, at_range,
                                                                               strict=True)}}  # fmt: skip
        if episodes > 0:
            valid = max(episodes - raw["non_finite"], 1.0)
            out.update(
                success_rate=raw["goal"] / episodes,
                collision_rate=raw["collision"] / episodes,
                out_of_bounds_rate=raw["out_of_bounds"] / episodes,
                timeout_rate=raw["timeout"] / episodes,
                asymmetric_contact_rate=raw["asymmetric_contact"] / episodes,  # a subset of the timeouts
                non_finite=int(raw["non_finite"]),
                energy_j=raw["energy_j"] / valid,
                length_s=raw["length_steps"] / episodes * self.control_dt,
            )
            if raw["goal"] > 0:
                out["success_energy_j"] = raw["success_energy_j"] / raw["goal"]
                out["time_to_goal_s"] = raw["success_length_steps"] / raw["goal"] * self.control_dt
            for i, name in enumerate(TERM_NAMES):
                out[f"reward_{name}"] = totals[TOTALS_HEAD + i] / episodes
        out["per_level"] = [
            {
                "level": i,
                "step_height_m": float(self.level_step_height[i]),
                "episodes": int(levels[i, 0]),
                "success_rate": float(levels[i, 1] / levels[i, 0]) if levels[i, 0] else None,
                "energy_j": float(levels[i, 2] / levels[i, 0]) if levels[i, 0] else None,
            }
            for i in range(self.level_count)
        ]
        if not as_log:
            return out
        log = {"/curriculum/level_mean": out["level_mean"]}
        for name, fraction in out["at_sensor_range"].items():
            log[f"/observation/at_range_{name}"] = fraction
        if episodes > 0:
            for name in TERM_NAMES:
                log[f"/reward/{name}"] = out[f"reward_{name}"]
            for key in ("success_rate", "collision_rate", "out_of_bounds_rate", "timeout_rate",
                        "asymmetric_contact_rate", "energy_j", "length_s"):  # fmt: skip
                log[f"/episode/{key}"] = out[key]
            log["/episode/non_finite"] = out["non_finite"]
        return log
