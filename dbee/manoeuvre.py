"""A scripted drive-and-hop controller: what crossing a riser on the wheels with one thrust burst costs.

Issue 4's 4x energy target asks for a hybrid policy that drives the treads and spends thrust only at the
risers. No trained policy does that yet, so this module measures what such a behaviour would cost, with
a controller simple enough to search exhaustively:

* **Drive.** Both wheels at ``wheel_speed`` [rad/s] towards the goal, steered by the goal command's
  sin(alpha) as :class:`dbee.baseline.DecoupledController` steers (``turn_gain``). Rotors at the ESC's
  minimum (1000 µs: no thrust, the idle power SPEC's P_poly gives there).
* **Detect.** The 6x6 height scan (yaw-aligned, rows 0.1 m apart from 0.25 m behind to 0.25 m ahead) gives
  the terrain's rise at each row against the two rows under the base, over the two middle columns. The
  front row's rise above ``rise_threshold`` [m] latches the burst (with a :class:`RiserSchedule`, the one
  sized for the rise it measured); when row ``trigger_row`` sees the rise too, the burst starts
  ``burst_delay`` control steps later. A row's first sight of a riser puts that riser at the row's
  distance ahead (to within one control step's travel), so the trigger row and the delay set where the
  burst starts, whatever the speed.
* **Burst.** Both rotors at ``burst_pwm`` [µs] for ``burst_steps`` control steps, the arms held at the
  world-frame angle ``burst_lean`` [rad] from vertical (the decoupled tilt law, sigma = lean - (theta +
  T_lead q), so the thrust direction does not follow the body's pitch; positive lean tilts the thrust the
  way positive pitch leans the body, forward). Then back to the drive, with ``refractory_steps`` before the
  next burst can arm: the next riser of the pyramid is one 0.40 m tread ahead.

Every parameter is a tensor of shape (world_count,) so that one batched run searches a grid of them
(``experiments/riser_cost/riser_manoeuvres.py``). :class:`RiserSchedule` instead chooses the burst by the measured rise,
from the best grid point per riser height, which is how the same controller runs on the pyramid.

Hardware: like the baseline, this module imports no simulator and no task; it reads the observation only.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, fields

import torch

from dbee.asset import RobotParams
from dbee.baseline import (
    CommandToAction,
    checked_observation,
    load_default_robot,
    pitch_from_gravity,
    reset_mask,
    steered_wheel_references,
)
from dbee.observation import ObservationLayout
from dbee.sensors import HeightScanConfig

IDLE, LATCHED, WAITING, FIRING, COOLING = range(5)
"""Burst stages of a world in :class:`DriveHopController`."""

BURST_FIELDS = ("trigger_row", "burst_delay", "burst_steps", "burst_pwm", "burst_lean")
"""The per-world burst parameters a :class:`RiserSchedule` chooses by riser height."""


@dataclass(frozen=True)
class ManoeuvreConfig:
    """Fixed settings of :class:`DriveHopController`; lengths in m, angles in rad, PWM in µs."""

    rise_threshold: float = 0.015  # [m] above the terrain's micro-geometry bumps (<= 9 mm) and noise of the mean
    refractory_steps: int = 10  # [control steps] 0.2 s: past the landing, short of the next 0.40 m tread at 1 m/s
    idle_pwm: float = 1000.0  # [µs] the ESC minimum: no thrust
    turn_gain: float = 3.0  # [rad/s] per unit sin(alpha): the decoupled baseline's (1.1 rad/s yaw rate at 1)
    tilt_lead: float = 0.08  # [s] servo lead on the pitch rate: the decoupled baseline's damping of the arm loop
    # [rad/s^2] slew of the forward wheel reference: a step kicks the base back by the wheels' reaction torque
    # (the decoupled baseline's reason). Measured on flat ground (CPU, 1/2/4 m, 30-50 rad/s): with a step the
    # 1 m and 2 m drives took 1.2-5.3 s at the same speeds; at 30 rad/s^2 their times followed the speed.
    wheel_acceleration: float = 30.0
    control_dt: float = 0.02  # [s] the policy period (50 Hz, SPEC §1)

    def __post_init__(self) -> None:
        if not self.rise_threshold > 0.0:
            raise ValueError(f"ManoeuvreConfig.rise_threshold = {self.rise_threshold}: must be a positive height in m")
        if self.refractory_steps < 0:
            raise ValueError(f"ManoeuvreConfig.refractory_steps = {self.refractory_steps}: must be >= 0 steps")


@dataclass(frozen=True)
class Manoeuvre:
    """One point of the search: the drive speed and the burst (see the module docstring for each field)."""

    wheel_speed: float = 40.0  # [rad/s] 1.2 m/s on the 3 cm wheels
    trigger_row: int = 4  # [-] scan row 0..5 (rear to front); row 4 lies 0.15 m ahead of the base
    burst_delay: int = 0  # [control steps]
    burst_steps: int = 0  # [control steps]; 0: drive only
    burst_pwm: float = 1800.0  # [µs]
    burst_lean: float = 0.0  # [rad]

    def __post_init__(self) -> None:
        for name in ("wheel_speed", "burst_pwm", "burst_lean"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"Manoeuvre.{name} = {getattr(self, name)}: must be finite")
        for name in ("burst_delay", "burst_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"Manoeuvre.{name} = {getattr(self, name)}: must be >= 0 control steps")


@dataclass(frozen=True)
class ManoeuvreGrid:
    """The Cartesian product searched per riser height; each field lists the values of one Manoeuvre field."""

    wheel_speed: tuple[float, ...] = (30.0, 50.0)
    trigger_row: tuple[int, ...] = (5, 4, 3)
    burst_delay: tuple[int, ...] = (0, 2)
    burst_steps: tuple[int, ...] = (2, 3, 4, 6, 9)
    burst_pwm: tuple[float, ...] = (1600.0, 1800.0, 2000.0)
    burst_lean: tuple[float, ...] = (-0.3, 0.0, 0.3)

    def points(self) -> list[Manoeuvre]:
        """Every combination, in a fixed order."""
        names = [f.name for f in fields(Manoeuvre)]
        return [
            Manoeuvre(**dict(zip(names, values, strict=True)))
            for values in itertools.product(*(getattr(self, n) for n in names))
        ]


def manoeuvre_tensors(points: list[Manoeuvre], device: str | torch.device) -> dict[str, torch.Tensor]:
    """The fields of ``points`` as tensors of shape (len(points),): one world per point."""
    if not points:
        raise ValueError("manoeuvre_tensors: no manoeuvres given")
    out = {}
    for f in fields(Manoeuvre):
        values = [getattr(p, f.name) for p in points]
        dtype = torch.int64 if f.type in ("int", int) else torch.float32
        out[f.name] = torch.tensor(values, dtype=dtype, device=device)
    return out


@dataclass(frozen=True)
class RiserSchedule:
    """Burst parameters by measured riser height: ``heights`` [m] ascending, one Manoeuvre per height (its
    wheel speed unused). A rise r takes the entry of the smallest height >= r - ``tolerance`` (the tallest
    above them all): a burst sized for a taller riser is the better guess for a lower one."""

    heights: tuple[float, ...]
    manoeuvres: tuple[Manoeuvre, ...]
    # [m] the scan's error on a rise: the terrain's micro-geometry bumps reach 9 mm, averaged over four rays
    tolerance: float = 0.005

    def __post_init__(self) -> None:
        if len(self.heights) != len(self.manoeuvres) or not self.heights:
            raise ValueError("RiserSchedule: give one manoeuvre per height, at least one")
        if list(self.heights) != sorted(self.heights):
            raise ValueError(f"RiserSchedule.heights {self.heights}: must be ascending")

    def to_dict(self) -> dict:
        return {"heights": list(self.heights), "manoeuvres": [asdict(m) for m in self.manoeuvres],
                "tolerance": self.tolerance}  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict) -> RiserSchedule:
        try:
            return cls(
                tuple(float(h) for h in data["heights"]),
                tuple(Manoeuvre(**m) for m in data["manoeuvres"]),
                float(data.get("tolerance", 0.005)),
            )
        except (KeyError, TypeError) as error:
            raise ValueError(f"RiserSchedule.from_dict: expected 'heights' and 'manoeuvres' ({error})") from None

    def tensors(self, device: str | torch.device) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The heights [m] (H,) and the manoeuvres' fields (H,) each, on ``device``: :meth:`lookup`'s table."""
        return torch.tensor(self.heights, dtype=torch.float32, device=device), manoeuvre_tensors(
            list(self.manoeuvres), device
        )

    def lookup(
        self, rise: torch.Tensor, tables: tuple[torch.Tensor, dict[str, torch.Tensor]] | None = None
    ) -> dict[str, torch.Tensor]:
        """The burst fields for each measured rise [m], shape (N,) each; ``tables`` from :meth:`tensors` saves
        building them on every call."""
        heights, table = tables if tables is not None else self.tensors(rise.device)
        index = torch.searchsorted(heights, (rise - self.tolerance).contiguous()).clamp(max=len(self.heights) - 1)
        return {name: table[name][index] for name in BURST_FIELDS}


class DriveHopController:
    """Drive, detect a riser in the height scan, fire one thrust burst: observation (N, 58) -> action (N, 6).

    ``manoeuvres`` holds each world's fields (:func:`manoeuvre_tensors`); with a ``schedule`` the burst
    fields are chosen per riser from the rise the front scan row measured instead. After a call, ``pwm`` [µs]
    and ``bursts`` (bursts fired per world since its reset) hold what was commanded.
    """

    def __init__(
        self,
        manoeuvres: dict[str, torch.Tensor],
        layout: ObservationLayout,
        config: ManoeuvreConfig = ManoeuvreConfig(),
        schedule: RiserSchedule | None = None,
        scan: HeightScanConfig | None = None,
        robot: RobotParams | None = None,
    ):
        scan = scan if scan is not None else HeightScanConfig()
        if layout.variant != "scan6x6":
            raise ValueError(f"DriveHopController reads the 6x6 height scan; the {layout.variant} layout has none")
        missing = [f.name for f in fields(Manoeuvre) if f.name not in manoeuvres]
        if missing:
            raise ValueError(f"DriveHopController: manoeuvre fields missing: {missing}")
        n = int(manoeuvres["wheel_speed"].shape[0])
        for name, value in manoeuvres.items():
            if value.shape != (n,):
                raise ValueError(
                    f"DriveHopController: manoeuvres[{name!r}] has shape {tuple(value.shape)}; expected ({n},)"
                )
        rows = manoeuvres["trigger_row"]
        if bool(((rows < 0) | (rows >= scan.rows)).any()):
            raise ValueError(
                f"DriveHopController: trigger_row must lie in 0..{scan.rows - 1} (scan rows, rear to front)"
            )
        self.world_count = n
        self.device = manoeuvres["wheel_speed"].device
        self.manoeuvres = manoeuvres
        self.layout = layout
        self.config = config
        self.schedule = schedule
        self._tables = schedule.tensors(self.device) if schedule is not None else None
        self.scan = scan
        self.to_action = CommandToAction(robot if robot is not None else load_default_robot())
        slices = layout.slices()
        self._gravity = slices["projected_gravity"]
        self._omega = slices["base_angular_velocity"]
        self._goal = slices["goal_command"]
        self._scan = slices["height_scan"]
        middle = [scan.columns // 2 - 1, scan.columns // 2]
        # (rows, 2) indices into the scan of the middle columns; the rows under the base are the central two.
        self._columns = torch.tensor(
            [[r * scan.columns + c for c in middle] for r in range(scan.rows)], device=self.device
        )
        self._under = [scan.rows // 2 - 1, scan.rows // 2]
        # Per world: stage (IDLE, LATCHED, WAITING, FIRING, COOLING) and the control steps left in it.
        self.stage = torch.full((n,), IDLE, dtype=torch.int64, device=self.device)
        self.timer = torch.zeros(n, dtype=torch.int64, device=self.device)
        self.bursts = torch.zeros(n, dtype=torch.int64, device=self.device)
        self.latched = {name: manoeuvres[name].clone() for name in BURST_FIELDS}
        self.latched_rise = torch.zeros(n, dtype=torch.float32, device=self.device)
        self.pwm = torch.zeros(n, dtype=torch.float32, device=self.device)
        self.forward = torch.zeros(n, dtype=torch.float32, device=self.device)  # [rad/s] slewed wheel reference

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Clear the burst state of the worlds in ``mask`` (bool (N,)); all worlds when None."""
        mask = reset_mask(mask, self.world_count, self.device)
        self.stage.masked_fill_(mask, IDLE)
        self.timer.masked_fill_(mask, 0)
        self.bursts.masked_fill_(mask, 0)
        self.forward.masked_fill_(mask, 0.0)

    def rise(self, observation: torch.Tensor) -> torch.Tensor:
        """Terrain rise [m] at every scan row against the rows under the base, shape (N, rows)."""
        scan = observation[:, self._scan]
        by_row = scan[:, self._columns].mean(dim=2)  # base height minus terrain height, (N, rows)
        return by_row[:, self._under].mean(dim=1, keepdim=True) - by_row

    @torch.no_grad()
    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Action in [-1, 1], shape (world_count, 6), from the observation (world_count, layout.size)."""
        cfg = self.config
        obs = checked_observation(observation, self.world_count, self.layout, self.device)
        rise = self.rise(obs)
        front = rise[:, -1]
        # The front row sees a riser first: latch the burst (by the rise it measured, with a schedule).
        latch = (self.stage == IDLE) & (front > cfg.rise_threshold)
        if bool(latch.any()):
            chosen = self.schedule.lookup(front, self._tables) if self.schedule is not None else self.manoeuvres
            for name in BURST_FIELDS:
                self.latched[name] = torch.where(latch, chosen[name], self.latched[name])
            self.latched_rise = torch.where(latch, front, self.latched_rise)
            self.stage = torch.where(latch, LATCHED, self.stage)
        p = self.latched
        # The latched trigger row sees it: count down the delay. A zero-step burst only cools down.
        seen = rise.gather(1, p["trigger_row"].view(-1, 1)).squeeze(1)
        arm = (self.stage == LATCHED) & (seen > cfg.rise_threshold)
        self.stage = torch.where(arm, WAITING, self.stage)
        self.timer = torch.where(arm, p["burst_delay"], self.timer)
        due = (self.stage == WAITING) & (self.timer <= 0)
        fire = due & (p["burst_steps"] > 0)
        self.bursts += fire.long()
        self.stage = torch.where(fire, FIRING, torch.where(due, COOLING, self.stage))
        self.timer = torch.where(fire, p["burst_steps"], torch.where(due, cfg.refractory_steps, self.timer))
        firing = self.stage == FIRING
        self.pwm = torch.where(firing, p["burst_pwm"], torch.full_like(self.pwm, cfg.idle_pwm))
        lean = torch.where(firing, p["burst_lean"], torch.zeros_like(self.pwm))
        # Count this step off the stage's timer; a finished burst cools down, a finished cooling re-arms.
        counted = (self.stage == WAITING) | firing | (self.stage == COOLING)
        self.timer = torch.where(counted, self.timer - 1, self.timer)
        burnt = firing & (self.timer <= 0)
        self.stage = torch.where(burnt, COOLING, self.stage)
        self.timer = torch.where(burnt, cfg.refractory_steps, self.timer)
        cooled = (self.stage == COOLING) & (self.timer <= 0) & ~burnt
        self.stage = torch.where(cooled, IDLE, self.stage)

        theta = pitch_from_gravity(obs[:, self._gravity])
        rate = obs[:, self._omega][:, 1]
        tilt = lean - (theta + cfg.tilt_lead * rate)
        goal = obs[:, self._goal]  # (d_x^B, d_y^B, sin(alpha))
        target = self.manoeuvres["wheel_speed"] * goal[:, 0].clamp(0.0, 1.0)
        if cfg.wheel_acceleration > 0.0:
            step = cfg.wheel_acceleration * cfg.control_dt
            self.forward += (target - self.forward).clamp(-step, step)
        else:
            self.forward = target
        forward = self.forward
        wheels = steered_wheel_references(goal, forward, cfg.turn_gain)
        return self.to_action(self.pwm, wheels, tilt)


def write_schedule(path, wheel_speed: float, schedule: RiserSchedule, config: ManoeuvreConfig, source: dict) -> None:
    """A drive-and-hop controller as JSON (atomic): its wheel speed [rad/s], schedule, settings and where the
    schedule came from; ``scripts/evaluate.py --controller drivehop:PATH`` runs it."""
    import json

    from dbee.atomic import write_text_atomic

    data = {"wheel_speed": wheel_speed, "schedule": schedule.to_dict(), "config": asdict(config), "source": source}
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def load_drive_hop(
    path, layout: ObservationLayout, world_count: int, device: str | torch.device
) -> tuple[DriveHopController, dict]:
    """The controller a :func:`write_schedule` file describes, for ``world_count`` worlds, and that file's data."""
    import json
    from pathlib import Path

    path = Path(path)
    try:
        data = json.loads(path.read_text())
        wheel_speed = float(data["wheel_speed"])
        schedule = RiserSchedule.from_dict(data["schedule"])
        config = ManoeuvreConfig(**data.get("config", {}))
    except FileNotFoundError:
        raise ValueError(
            f"drivehop:{path}: no such file (experiments/riser_cost/riser_manoeuvres.py writes schedule.json)"
        ) from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise ValueError(
            f"drivehop:{path}: not a drive-and-hop schedule ({error}); it needs 'wheel_speed' [rad/s] and "
            "'schedule' {'heights', 'manoeuvres'}, as experiments/riser_cost/riser_manoeuvres.py writes them"
        ) from None
    first = schedule.manoeuvres[0]
    points = [Manoeuvre(wheel_speed, *(getattr(first, name) for name in BURST_FIELDS))] * world_count
    controller = DriveHopController(manoeuvre_tensors(points, device), layout, config, schedule)
    return controller, data
