"""The foundation demo: the DoubleBee driving, turning, tilting and hovering in four worlds at once.

Each world gets its own command schedule; world 3 takes off and holds 0.3 m with a small altitude PD
loop around the calibrated hover PWM. Everything the plot shows is read back from the simulator.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dbee.actuation import rotor_speed_for_pwm
from dbee.atomic import replaced_atomically, write_text_atomic
from dbee.sim import SimConfig, Simulator, read_base

SCENARIOS = ("drive", "turn", "tilt", "hover")


@dataclass(frozen=True)
class DemoConfig:
    """Settings of the demo run; saved with its results."""

    duration: float = 3.0  # [s]
    device: str | None = "cpu"
    physics_dt: float = SimConfig.physics_dt  # [s]
    out: Path = Path("runs/demo")
    wheel_speed: float = 20.0  # [rad/s] drive reference (0.6 m/s on 6 cm wheels)
    turn_speed: float = 10.0  # [rad/s] +- differential reference for the turn
    tilt_amplitude: float = 0.8  # [rad] servo sweep amplitude
    hover_height: float = 0.3  # [m] altitude the hover world climbs to
    altitude_kp: float = 300.0  # [µs/m] altitude loop proportional gain (demo controller, hand-tuned)
    altitude_kd: float = 150.0  # [µs·s/m] altitude loop damping


def commands_at(t: float, z: np.ndarray, vz: np.ndarray, hover_pwm: float, cfg: DemoConfig, robot) -> np.ndarray:
    """Commands (4, 6) for the four scenario worlds at time ``t`` [s], given altitude and climb rate."""
    cmd = np.zeros((4, 6), dtype=np.float64)
    cmd[0, 2:4] = cfg.wheel_speed
    cmd[1, 2:4] = (-cfg.turn_speed, cfg.turn_speed)
    cmd[2, 4:6] = cfg.tilt_amplitude * math.sin(2 * math.pi * 0.5 * t)
    target = cfg.hover_height * min(1.0, t / 1.0)  # climb over the first second
    pwm = hover_pwm + cfg.altitude_kp * (target - z[3]) - cfg.altitude_kd * vz[3]
    w = float(rotor_speed_for_pwm(pwm, robot))
    cmd[3, 0:2] = (w, -w)  # counter-rotating pair (SPEC §2)
    return cmd


def run_demo(cfg: DemoConfig) -> dict:
    """Simulate the four scenarios, write ``demo.png`` and ``demo.json`` to ``cfg.out``; returns the report."""
    started = time.time()
    sim = Simulator(SimConfig(world_count=4, device=cfg.device, physics_dt=cfg.physics_dt))
    print(f"built {sim.world_count} worlds on {sim.device} in {time.time() - started:.1f} s", flush=True)
    hover_pwm = sim.robot.hover_pwm()
    steps = int(round(cfg.duration / sim.control_dt))
    names = ("time", "position", "velocity", "tilt", "pwm", "thrust", "wheel_speed", "power", "energy")
    log: dict[str, list] = {name: [] for name in names}
    for k in range(steps):
        base = read_base(sim)
        sim.set_command(
            commands_at(
                k * sim.control_dt, base.base_position[:, 2], base.base_velocity[:, 2], hover_pwm, cfg, sim.robot
            )
        )
        state = sim.step()
        if (k + 1) % 25 == 0 or k == 0:
            sim.check_finite(state)
            print(
                f"step {k + 1}/{steps}  t={(k + 1) * sim.control_dt:.2f} s  wall {time.time() - started:.1f} s",
                flush=True,
            )
        base = read_base(sim, state)
        act = state.actuators
        log["time"].append((k + 1) * sim.control_dt)
        log["position"].append(base.base_position.copy())
        log["velocity"].append(base.base_velocity.copy())
        log["tilt"].append(act.tilt.numpy().copy())
        log["pwm"].append(act.pwm.numpy().copy())
        log["thrust"].append(act.thrust.numpy().copy())
        log["wheel_speed"].append(act.wheel_speed.numpy().copy())
        log["power"].append(act.rotor_power.numpy().sum(1) + act.wheel_power.numpy().sum(1))
        log["energy"].append(act.energy.numpy().copy())
    data = {name: np.asarray(values) for name, values in log.items()}
    cfg.out.mkdir(parents=True, exist_ok=True)
    plot_demo(data, cfg.out / "demo.png")
    last = {
        SCENARIOS[w]: {
            "position_m": data["position"][-1, w].round(4).tolist(),
            "speed_m_s": float(np.linalg.norm(data["velocity"][-1, w, :2]).round(4)),
            "energy_J": float(data["energy"][-1, w].round(3)),
            "mean_power_W": float(data["power"][:, w].mean().round(3)),
        }
        for w in range(4)
    }
    report = {
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
        "sim": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(sim.config).items()},
        "hover_pwm_us": hover_pwm,
        "worlds": last,
        "wall_time_s": round(time.time() - started, 2),
    }
    write_text_atomic(cfg.out / "demo.json", json.dumps(report, indent=2))
    return report


def plot_demo(data: dict, path: Path) -> None:
    """Six panels: x, altitude, tilt, PWM, wheel speed and electrical power of each world over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = data["time"]
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    panels = (
        ("base x [m]", data["position"][:, :, 0]),
        ("base z [m]", data["position"][:, :, 2]),
        ("left servo tilt [rad]", data["tilt"][:, :, 0]),
        ("left rotor PWM [µs]", data["pwm"][:, :, 0]),
        ("left wheel speed [rad/s]", data["wheel_speed"][:, :, 0]),
        ("electrical power [W]", data["power"]),
    )
    for ax, (label, values) in zip(axes.flat, panels, strict=True):
        for w, name in enumerate(SCENARIOS):
            ax.plot(t, values[:, w], label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    axes[0, 0].legend(loc="upper left")
    fig.suptitle("DoubleBee in four Newton worlds: drive, turn, servo sweep, take-off and hover")
    fig.tight_layout()
    with replaced_atomically(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
