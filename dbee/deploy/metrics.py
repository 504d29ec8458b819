"""The paper's hardware metrics (SPEC §4, paper Sec. "Results") from a trial's .tlog files.

From the vehicle's log (what the flight controller recorded): accumulated energy ∫V·I dt from
BATTERY_STATUS over the trial window, average power, pitch (mean, std, peak) from ATTITUDE, propeller
PWM (min, max, mean) from SERVO_OUTPUT_RAW, ground speed (mean, peak) from LOCAL_POSITION_NED. From the
runtime's log: the window start, the first cycle whose controller command went out.

Pitch is reported in the paper's sign, negative leaning back (dbee.baseline's ``atan2(g_x, -g_z)`` of
the full attitude, so it passes +-90 degrees where the Euler pitch folds). Phases (paper Fig. 4):
I approach, until the robot's front (the base box, 6 cm ahead of the axle) is within 1 cm of the step
edge; II climb, until the axle stands on the step top; III post-climb. Success: the axle is on the top at
the window's end. The window ends ``post_climb_s`` after the climb completes, or with the trial.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbee.atomic import replaced_atomically
from dbee.deploy import frames
from dbee.deploy.cyclelog import CYCLE_ARRAY_ID
from dbee.deploy.link import mavutil
from dbee.deploy.terrain_map import TerrainSpec

PAPER = {  # SPEC §4, the paper's hardware numbers (3.1 s window)
    "rl": {"energy_j": 356.0, "power_w_mean": 119.0, "pitch_deg_mean": -38.3, "pitch_deg_std": 22.9,
           "pitch_deg_peak": -67.2, "pwm_min": 1145, "pwm_max": 1435, "pwm_mean": 1232, "speed_mean": 0.38,
           "speed_peak": 0.99, "success": True},
    "decouple_1": {"energy_j": 571.0, "power_w_mean": 192.0, "pitch_deg_mean": -99.5, "pitch_deg_std": 19.8,
                   "pitch_deg_peak": -123.7, "pwm_min": 1307, "pwm_max": 1395, "pwm_mean": 1355, "speed_mean": 0.31,
                   "speed_peak": 0.65, "success": True},
    "decouple_2": {"energy_j": 498.0, "power_w_mean": 168.0, "pitch_deg_mean": -6.9, "pitch_deg_std": 3.6,
                   "pwm_min": 1315, "pwm_max": 1382, "pwm_mean": 1348, "speed_mean": 0.06, "speed_peak": 0.22,
                   "success": False},
}  # fmt: skip


def read_tlog(path: str | Path, types: tuple[str, ...], source_system: int | None = None) -> dict[str, list]:
    """Messages of ``types`` in a .tlog as {type: [(t [s, Unix], msg), ...]}, optionally from one system."""
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
    out: dict[str, list] = {t: [] for t in types}
    try:
        while True:
            msg = log.recv_match(type=list(types), blocking=False)
            if msg is None:
                break
            if source_system is not None and msg.get_srcSystem() != source_system:
                continue
            out[msg.get_type()].append((float(msg._timestamp), msg))
    finally:
        log.close()
    return out


@dataclass(frozen=True)
class Series:
    """Time series of one trial, times [s] relative to the window start."""

    t_pitch: np.ndarray
    pitch_deg: np.ndarray
    t_pwm: np.ndarray
    pwm: np.ndarray  # (n, 2) [µs] the two rotors
    t_power: np.ndarray
    power_w: np.ndarray
    energy_j: np.ndarray  # accumulated ∫V·I dt from the window start
    t_position: np.ndarray
    position: np.ndarray  # (n, 3) [m] simulator frame (x forward, z up)
    speed: np.ndarray  # [m/s] horizontal ground speed


def _window_start(runtime_tlog: str | Path | None, vehicle: dict) -> float:
    """Unix time [s] of the first cycle whose controller command went out (armed, no failsafe)."""
    if runtime_tlog is not None and Path(runtime_tlog).is_file():
        for t, msg in read_tlog(runtime_tlog, ("DEBUG_FLOAT_ARRAY",))["DEBUG_FLOAT_ARRAY"]:
            if msg.array_id == CYCLE_ARRAY_ID and msg.data[5] == 0 and msg.data[6] == 1.0:
                return t
    armed = [t for t, m in vehicle["HEARTBEAT"] if m.base_mode & 128]
    return armed[0] if armed else vehicle["ATTITUDE"][0][0]


def trial_series(vehicle_tlog: str | Path, runtime_tlog: str | Path | None, rc_channels=(1, 2),
                 system_id: int = 1) -> Series:  # fmt: skip
    types = ("ATTITUDE", "SERVO_OUTPUT_RAW", "BATTERY_STATUS", "LOCAL_POSITION_NED", "HEARTBEAT")
    v = read_tlog(vehicle_tlog, types, source_system=system_id)
    if not v["ATTITUDE"] or not v["BATTERY_STATUS"] or not v["LOCAL_POSITION_NED"]:
        raise ValueError(f"{vehicle_tlog}: no ATTITUDE / BATTERY_STATUS / LOCAL_POSITION_NED; was telemetry streamed?")
    t0 = _window_start(runtime_tlog, v)
    t_att = np.array([t for t, _ in v["ATTITUDE"]]) - t0
    pitch = np.array([np.degrees(frames.pitch_down_positive(frames.sim_quat_from_ned_euler(m.roll, m.pitch, m.yaw)))
                      for _, m in v["ATTITUDE"]])  # fmt: skip
    t_pwm = np.array([t for t, _ in v["SERVO_OUTPUT_RAW"]]) - t0
    pwm = np.array([[getattr(m, f"servo{c}_raw") for c in rc_channels] for _, m in v["SERVO_OUTPUT_RAW"]], float)
    t_bat = np.array([t for t, _ in v["BATTERY_STATUS"]]) - t0
    power = np.array([m.voltages[0] * 1e-3 * m.current_battery * 1e-2 for _, m in v["BATTERY_STATUS"]])
    energy = np.zeros_like(power)
    if len(power) > 1:
        inside = np.clip(t_bat, 0.0, None)  # the integral starts at the window start
        energy[1:] = np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(inside))
    t_pos = np.array([t for t, _ in v["LOCAL_POSITION_NED"]]) - t0
    position = np.array([frames.flip([m.x, m.y, m.z]) for _, m in v["LOCAL_POSITION_NED"]])
    speed = np.array([np.hypot(m.vx, m.vy) for _, m in v["LOCAL_POSITION_NED"]])
    return Series(t_att, pitch, t_pwm, pwm.reshape(-1, len(rc_channels)), t_bat, power, energy, t_pos, position, speed)


def front_reach() -> float:
    """[m] how far ahead of the wheel axle the robot first meets a riser: the base box's front face
    (dbee.description, 6 cm; the wheels reach 3 cm), which is what hits the 8 cm step."""
    from dbee.description import RobotDescription

    return float(RobotDescription().base.box_half_extents.value[0])


def phases(series: Series, terrain: TerrainSpec, wheel_radius: float = 0.03) -> dict:
    """Phase boundaries [s] from the window start: contact (I -> II: the robot's front within 1 cm of the
    step edge) and on-top (II -> III: the axle over the step top), None if never."""
    x, z, t = series.position[:, 0], series.position[:, 2], series.t_position
    ok = t >= 0.0
    h, edge = terrain.step_height, terrain.stair_distance
    contact = np.flatnonzero(ok & (x >= edge - max(front_reach(), wheel_radius) - 0.01))
    on_top = np.flatnonzero(ok & (z >= h + wheel_radius - 0.01) & (x >= edge))
    return {"contact_s": float(t[contact[0]]) if len(contact) else None,
            "on_top_s": float(t[on_top[0]]) if len(on_top) and h > 0.0 else None}  # fmt: skip


def _in(t: np.ndarray, end: float) -> np.ndarray:
    return (t >= 0.0) & (t <= end)


COMMON_WINDOW_S = 3.1
"""[s] the paper's one window for all three gap trials (SPEC §4: 356 / 571 / 498 J over 3.1 s)."""


def trial_metrics(series: Series, terrain: TerrainSpec, wheel_radius: float = 0.03, post_climb_s: float = 0.5,
                  common_window_s: float = COMMON_WINDOW_S) -> dict:  # fmt: skip
    """The paper's numbers for one trial (see the module docstring); SI units, angles in degrees.

    Beside the trial's own window (to ``post_climb_s`` after its climb, or the trial's end), ``common`` holds the
    energy and mean power over the last ``common_window_s`` of that window: the same horizon for every trial, so
    trials compare on equal windows as the paper's do, aligned on the end of their climb phase (the trial's start
    where it is shorter)."""
    p = phases(series, terrain, wheel_radius)
    trial_end = float(series.t_position[-1])
    end = min(p["on_top_s"] + post_climb_s, trial_end) if p["on_top_s"] is not None else trial_end
    if end <= 0.0:
        raise ValueError("the trial window is empty: the controller never became active (see runtime.csv failsafe)")
    pos_in = _in(series.t_position, end)
    last = np.flatnonzero(pos_in)[-1]
    success = bool(terrain.step_height > 0.0 and series.position[last, 2] >= terrain.step_height + wheel_radius - 0.02
                   and series.position[last, 0] >= terrain.stair_distance)  # fmt: skip
    bat = _in(series.t_power, end)
    energy = float(np.interp(end, series.t_power, series.energy_j))
    pitch = series.pitch_deg[_in(series.t_pitch, end)]
    pwm = series.pwm[_in(series.t_pwm, end)].mean(axis=1) if len(series.pwm) else np.zeros(0)
    speed = series.speed[pos_in]
    return {
        "success": success,
        "window_s": end,
        "energy_j": energy,
        "power_w_mean": energy / end,
        "power_w_peak": float(series.power_w[bat].max()) if bat.any() else None,
        "pitch_deg_mean": float(pitch.mean()),
        "pitch_deg_std": float(pitch.std()),
        "pitch_deg_peak": float(pitch[np.argmax(np.abs(pitch))]),
        "pwm_min": float(pwm.min()) if len(pwm) else None,
        "pwm_max": float(pwm.max()) if len(pwm) else None,
        "pwm_mean": float(pwm.mean()) if len(pwm) else None,
        "speed_mean": float(speed.mean()),
        "speed_peak": float(speed.max()),
        "distance_m": float(series.position[last, 0] - series.position[np.flatnonzero(pos_in)[0], 0]),
        "phases": {"approach_end_s": p["contact_s"], "climb_end_s": p["on_top_s"], "window_end_s": end},
        "common": common_window(series, end, common_window_s),
    }


def common_window(series: Series, end: float, length: float) -> dict:
    """Energy [J] and mean power [W] over ``[end - length, end]`` (clipped at the window start, 0 s)."""
    start = max(0.0, end - length)
    energy = float(np.interp(end, series.t_power, series.energy_j) - np.interp(start, series.t_power, series.energy_j))
    return {"start_s": start, "end_s": end, "energy_j": energy, "power_w_mean": energy / (end - start)}


def savings(results: dict[str, dict], policy: str = "rl", reference: str = "decouple_1") -> dict:
    """The paper's two savings of ``policy`` over ``reference`` [%]: average power over each trial's own window,
    and energy over the common window (the same horizon: the paper's 37.7 %)."""
    a, b = results[policy], results[reference]
    return {
        "power_saving_pct": 100.0 * (1.0 - a["power_w_mean"] / b["power_w_mean"]),
        "common_energy_saving_pct": 100.0 * (1.0 - a["common"]["energy_j"] / b["common"]["energy_j"]),
        "common_window_s": min(
            a["common"]["end_s"] - a["common"]["start_s"], b["common"]["end_s"] - b["common"]["start_s"]
        ),
    }


def comparison_table(results: dict[str, dict], reference: str = "decouple_1", policy: str = "rl") -> str:
    """The paper's comparison as text: each controller beside the paper's number, and the power saving."""
    rows = [("success", "{}"), ("window_s", "{:.2f}"), ("energy_j", "{:.1f}"), ("power_w_mean", "{:.1f}"),
            ("pitch_deg_mean", "{:+.1f}"), ("pitch_deg_std", "{:.1f}"), ("pitch_deg_peak", "{:+.1f}"),
            ("pwm_min", "{:.0f}"), ("pwm_max", "{:.0f}"), ("pwm_mean", "{:.0f}"), ("speed_mean", "{:.2f}"),
            ("speed_peak", "{:.2f}")]  # fmt: skip
    names = list(results)
    width = 28
    lines = ["metric".ljust(16) + "".join(f"{n}: sim | paper".rjust(width) for n in names)]
    for key, fmt in rows:
        cells = []
        for n in names:
            ours = results[n].get(key)
            paper = PAPER.get(n, {}).get(key)
            text = "-" if ours is None else fmt.format(ours)
            text += " | " + ("-" if paper is None else fmt.format(paper))
            cells.append(text.rjust(width))
        lines.append(key.ljust(16) + "".join(cells))
    if policy in results and reference in results:
        ours = savings(results, policy, reference)
        paper = 100.0 * (1.0 - PAPER[policy]["power_w_mean"] / PAPER[reference]["power_w_mean"])
        paper_energy = 100.0 * (1.0 - PAPER[policy]["energy_j"] / PAPER[reference]["energy_j"])
        lines.append(f"average power of {policy} vs {reference}: {ours['power_saving_pct']:+.1f} % lower "
                     f"(paper: {paper:.1f} % lower)")  # fmt: skip
        horizon, energy = ours["common_window_s"], ours["common_energy_saving_pct"]
        lines.append(f"energy over the common {horizon:.1f} s: {energy:+.1f} % lower "
                     f"(paper: {paper_energy:.1f} % lower over 3.1 s)")  # fmt: skip
    return "\n".join(lines)


def plot_comparison(series: dict[str, Series], metrics: dict[str, dict], path: str | Path) -> Path:
    """The paper's four panels (pitch, propeller PWM, accumulated energy, ground speed) vs time; phases I-III
    of the first controller that reached the step shaded. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for name, s in series.items():
        end = metrics[name]["window_s"]
        pwm = s.pwm.mean(axis=1) if len(s.pwm) else np.zeros(0)
        panels = ((axes[0], s.t_pitch, s.pitch_deg), (axes[1], s.t_pwm, pwm), (axes[2], s.t_power, s.energy_j),
                  (axes[3], s.t_position, s.speed))  # fmt: skip
        for ax, t, y in panels:
            t = np.asarray(t)
            keep = (t >= 0.0) & (t <= end)
            ax.plot(t[keep], np.asarray(y)[keep], label=name)
    # Shade the phases of the first controller that reached the step (the paper shades its RL trial's).
    reached = [m["phases"] for m in metrics.values() if m["phases"]["approach_end_s"] is not None]
    first = reached[0] if reached else next(iter(metrics.values()))["phases"]
    approach, climb, end = first["approach_end_s"], first["climb_end_s"], first["window_end_s"]
    # A climb that never finished: phase II runs to the window's end and there is no phase III.
    bounds = [0.0, approach, climb if climb is not None else (end if approach is not None else None),
              end if climb is not None else None]  # fmt: skip
    shades = ("#dde8f5", "#f5e6d3", "#ddf0dd")
    for ax in axes:
        for i in range(3):
            lo, hi = bounds[i], bounds[i + 1]
            if lo is not None and hi is not None and hi > lo:
                ax.axvspan(lo, hi, color=shades[i], alpha=0.6, lw=0)
        ax.grid(alpha=0.3)
    for i, label in enumerate(("I", "II", "III")):
        if bounds[i] is not None and bounds[i + 1] is not None:
            axes[0].text(0.5 * (bounds[i] + bounds[i + 1]), 1.02, label, transform=axes[0].get_xaxis_transform(),
                         ha="center")  # fmt: skip
    axes[0].set_ylabel("pitch [deg]")
    axes[1].set_ylabel("propeller PWM [µs]")
    axes[2].set_ylabel("energy ∫V·I dt [J]")
    axes[3].set_ylabel("ground speed [m/s]")
    axes[3].set_xlabel("time from the first active cycle [s]")
    axes[0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with replaced_atomically(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path
