"""Runtime and simulated vehicle end to end over UDP loopback: the lock-step driver and one gap trial.

Lock-step (deterministic, however slow the CPU): one :class:`~dbee.deploy.link.ManualClock` is shared;
each control period the vehicle publishes its telemetry at t_k, the runtime runs its cycle at t_k (it
waits, in wall time, for the vehicle's SYSTEM_TIME of t_k), the vehicle takes the override and steps its
physics to t_k + 20 ms, and the clock advances. Every packet really crosses a UDP socket.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from dbee.deploy.contract import PolicyContract
from dbee.deploy.link import ManualClock
from dbee.deploy.policy import Controller
from dbee.deploy.runtime import Runtime, RuntimeConfig
from dbee.deploy.sim_vehicle import SimVehicle, VehicleConfig
from dbee.deploy.terrain_map import TerrainSpec


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lockstep(vehicle: SimVehicle, runtime: Runtime, clock: ManualClock, steps: int, on_step=None,
             progress: bool = False) -> None:  # fmt: skip
    """``steps`` control periods of vehicle and runtime in lock-step; ``on_step(k)`` runs before period k."""
    period = runtime.period_us
    started = time.monotonic()
    for k in range(steps):
        if on_step is not None:
            on_step(k)
        vehicle.publish()
        runtime.cycle()
        vehicle.service()
        vehicle.advance()
        clock.advance_us(period)
        if progress and (k + 1) % 50 == 0:
            wall = time.monotonic() - started
            print(f"  {(k + 1) * period * 1e-6:5.1f} s simulated in {wall:5.1f} s wall | "
                  f"{runtime.last.failsafe or 'active':>18} | x {vehicle.state.position[0]:+.3f} m "
                  f"z {vehicle.state.position[2]:.3f} m | {vehicle.state.energy_j:6.1f} J", flush=True)  # fmt: skip


@dataclass(frozen=True)
class TrialConfig:
    """One gap-climb trial; times in seconds, distances in metres."""

    terrain: TerrainSpec = field(default_factory=lambda: TerrainSpec("gap8", stair_distance=1.0))
    duration_s: float = 8.0
    physics_dt: float = 1.0e-3  # [s] the simulator's (SimConfig default)
    device: str = "cpu"
    goal_beyond_step: float = 1.0  # [m] the goal lies this far past the step edge (the task's 2 m from the spawn)
    runtime: RuntimeConfig = field(default_factory=lambda: RuntimeConfig(arm=True))
    vehicle_rates_hz: dict | None = None  # None: what the runtime requests


def build_pair(controller: Controller, contract: PolicyContract, cfg: TrialConfig, out: Path, backend=None,
               clock: ManualClock | None = None) -> tuple[SimVehicle, Runtime, ManualClock]:  # fmt: skip
    """A lock-step vehicle and runtime on a fresh UDP port; the vehicle's tlog and the runtime's logs in ``out``."""
    from dbee.deploy.vehicle_backend import NewtonBackend

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    clock = clock if clock is not None else ManualClock()
    terrain = cfg.terrain.build()
    port = free_udp_port()
    goal = (cfg.terrain.stair_distance + cfg.goal_beyond_step, 0.0)
    rcfg = replace(cfg.runtime, connect=f"udpin:127.0.0.1:{port}", log_dir=out, goal=goal)
    runtime = Runtime(rcfg, controller, contract, terrain, clock, lockstep=True)  # binds before the vehicle sends
    if backend is None:
        backend = NewtonBackend(terrain, physics_dt=cfg.physics_dt, device=cfg.device, terrain_dir=out / "terrain")
    vcfg = VehicleConfig(connect=f"udpout:127.0.0.1:{port}", tlog=out / "vehicle.tlog")
    if cfg.vehicle_rates_hz is not None:
        vcfg.rates_hz.update(cfg.vehicle_rates_hz)
    vehicle = SimVehicle(vcfg, backend, clock, contract.channels)
    return vehicle, runtime, clock


def run_trial(controller: Controller, contract: PolicyContract, cfg: TrialConfig, out: Path,
              progress: bool = True) -> dict:  # fmt: skip
    """Run one trial in lock-step; returns the runtime summary and the log paths."""
    vehicle, runtime, clock = build_pair(controller, contract, cfg, out)
    steps = int(round(cfg.duration_s * 1e6 / runtime.period_us))
    started = time.monotonic()
    try:
        lockstep(vehicle, runtime, clock, steps, progress=progress)
    finally:
        summary = runtime.close()
        vehicle.service()  # the closing neutral, disarm and release land in the vehicle's tlog
        vehicle.close()
    return {
        "controller": controller.name,
        "steps": steps,
        "wall_s": time.monotonic() - started,
        "vehicle_tlog": str(Path(out) / "vehicle.tlog"),
        "runtime_tlog": summary.files.get("tlog"),
        "runtime_csv": summary.files.get("csv"),
        "failsafe": summary.failsafe,
        "active_cycles": summary.active_cycles,
        "counts": summary.counts,
        "crashed": vehicle.crashed,
        "energy_j_simulator": float(vehicle.state.energy_j),  # [J] the simulator's own integral since reset
    }
