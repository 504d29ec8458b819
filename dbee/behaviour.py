"""The paper's emergent behaviour sequence (Fig. sim_run), measured on recorded rollouts.

The paper: "the robot first leans backward and accelerates when the stair is detected (around time step 40) [...].
At stair contact, the propeller orientation is adjusted [...]. Short post-contact thrust is then applied [...]. The
learned policy rarely uses thrust exceeding body weight." Each of those is an event or a number per episode here,
computed with numpy from the arrays :class:`dbee.trace.Trace` records (time along axis 0, worlds along axis 1),
at the first riser each episode meets. Definitions, with their thresholds (:class:`BehaviourConfig`):

- **rise** of scan ray i [m]: terrain height under ray i minus the terrain under the scan's rear row (the ground
  the robot stands on or came from): ``median(scan[rear row]) - scan[i]``, scan = base height minus terrain height.
- **detection** (step t_d): the first step at which a ray ahead of the base (offset x > 0) sees a rise of at least
  ``rise_fraction`` of the episode's step height: the riser has entered the 6x6 scan (0.25 m ahead at most).
- **contact** (step t_c): the first step from t_d at which either wheel's riser rise (terrain height one wheel
  radius + 1 cm ahead of the wheel centre minus the terrain under it, kernels/contact.py::wheel_riser_rise) reaches
  that threshold: the riser's face is within a radius of the axle, where the wheel meets it (the 6x6 scan's 0.10 m
  rows are too coarse for this: its 0.05 m row sees a riser taller than the wheel radius only once climbing).
- **lean-back onset** (step t_l): the first step from t_d at which the pitch lies ``lean_threshold`` below its mean
  over the ``baseline_s`` before t_d (pitch positive forward: leaning back lowers it); the lead is (t_l - t_d) dt.
- **speed gain** [m/s]: body-frame v_x at contact minus its mean over the baseline window ("accelerates").
- **tilt change at contact** [rad]: the servos' mean tilt over ``tilt_window_s`` from t_c minus that over the same
  window before t_c.
- **post-contact thrust** [s]: the run of consecutive steps with thrust above the baseline window's mean thrust
  plus ``burst_rise`` of the weight that starts within ``burst_search_s`` of t_c (counted from t_c); 0 if none.
- **thrust above weight**: the fraction of an episode's steps with both rotors' thrust above m g.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class BehaviourConfig:
    """Thresholds of the behaviour events; each with its reason."""

    # [-] of the step height: half a step, the midpoint between no riser and the riser (the asymmetric-contact
    # test's fraction, StairTaskConfig.asymmetry_fraction); micro-geometry (<= 12 mm) stays below it on all but
    # the pyramid's lowest level
    rise_fraction: float = 0.5
    # [rad] 5 degrees: an eighth of the paper's hardware RL mean pitch (-38.3 deg), so a deliberate lean, not the
    # balancing wobble of an inverted pendulum (assumed; the paper gives no number)
    lean_threshold: float = math.radians(5.0)
    baseline_s: float = 0.2  # [s] before detection: the posture and thrust the riser changes (10 control steps)
    tilt_window_s: float = 0.1  # [s] either side of contact: the 2 rad/s servo turns 0.2 rad (11 deg) in it
    # [-] of the weight above the baseline thrust: 10 % of m g (3.2 N, a fifth of one rotor's hover thrust), so a
    # burst, not the steady thrust a balancing policy holds
    burst_rise: float = 0.1
    burst_search_s: float = 0.2  # [s] after contact within which the burst must start to count as post-contact

    def __post_init__(self) -> None:
        for name in ("rise_fraction", "lean_threshold", "baseline_s", "tilt_window_s",
                     "burst_rise", "burst_search_s"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"BehaviourConfig.{name} = {value}: must be a positive, finite number")


@dataclass(frozen=True)
class EpisodeBehaviour:
    """One episode's events (control-step indices from its start, -1: did not happen) and measures, SI units;
    NaN where the event a measure needs did not happen."""

    world: int
    detection_step: int
    contact_step: int
    lean_onset_step: int
    lean_lead_s: float  # [s] lean-back onset minus detection (>= 0)
    speed_gain_mps: float  # [m/s]
    tilt_change_rad: float  # [rad] servo tilt after contact minus before
    post_contact_thrust_s: float  # [s]
    thrust_over_weight_fraction: float  # [-] of the episode's steps


def _check(name: str, array: np.ndarray, shape: tuple) -> np.ndarray:
    array = np.asarray(array)
    if array.shape != shape:
        raise ValueError(f"behaviour: {name} has shape {array.shape}, expected {shape} (steps, worlds[, ...])")
    return array


def episode_behaviour(
    scan: np.ndarray,
    offsets: np.ndarray,
    wheel_rise: np.ndarray,
    pitch: np.ndarray,
    forward_velocity: np.ndarray,
    tilt: np.ndarray,
    thrust: np.ndarray,
    active: np.ndarray,
    step_height: np.ndarray,
    weight: float,
    control_dt: float,
    config: BehaviourConfig | None = None,
) -> list[EpisodeBehaviour]:
    """The events and measures of each world's recorded episode (module docstring), one per world.

    ``scan`` (T, N, R) [m] base height minus terrain height per ray; ``offsets`` (R, 2) [m] the rays' yaw-frame
    offsets (x forward); ``wheel_rise`` (T, N, 2) [m] each wheel's riser rise (NaN off the tile); ``pitch`` (T, N)
    [rad] positive forward; ``forward_velocity`` (T, N) [m/s] body-frame v_x; ``tilt`` (T, N, 2) [rad]; ``thrust``
    (T, N) [N] both rotors; ``active`` (T, N) bool, a prefix of each column (the episode is running);
    ``step_height`` (N,) [m] the riser each world meets (<= 0: no riser, no events); ``weight`` [N] m g;
    ``control_dt`` [s]; ``config`` None: :class:`BehaviourConfig`'s defaults."""
    pitch = np.asarray(pitch, np.float64)
    steps, worlds = pitch.shape
    rays = np.asarray(offsets).shape[0]
    scan = _check("scan", scan, (steps, worlds, rays)).astype(np.float64)
    offsets = _check("offsets", offsets, (rays, 2)).astype(np.float64)
    wheel_rise = _check("wheel_rise", wheel_rise, (steps, worlds, 2)).astype(np.float64)
    forward_velocity = _check("forward_velocity", forward_velocity, (steps, worlds)).astype(np.float64)
    tilt = _check("tilt", tilt, (steps, worlds, 2)).astype(np.float64)
    thrust = _check("thrust", thrust, (steps, worlds)).astype(np.float64)
    active = _check("active", active, (steps, worlds)).astype(bool)
    step_height = _check("step_height", step_height, (worlds,)).astype(np.float64)
    if not (math.isfinite(weight) and weight > 0.0 and math.isfinite(control_dt) and control_dt > 0.0):
        raise ValueError(f"behaviour: weight = {weight} N and control_dt = {control_dt} s must be positive")
    c = config if config is not None else BehaviourConfig()
    rear = np.isclose(offsets[:, 0], offsets[:, 0].min())
    ahead = offsets[:, 0] > 0.0
    rise = np.median(scan[:, :, rear], axis=2)[:, :, None] - scan  # (T, N, R) [m]
    baseline = max(int(round(c.baseline_s / control_dt)), 1)
    window = max(int(round(c.tilt_window_s / control_dt)), 1)
    search = max(int(round(c.burst_search_s / control_dt)), 1)
    out = []
    for w in range(worlds):
        length = int(active[:, w].sum())
        over = float((thrust[:length, w] > weight).mean()) if length else math.nan
        events = dict(detection_step=-1, contact_step=-1, lean_onset_step=-1, lean_lead_s=math.nan,
                      speed_gain_mps=math.nan, tilt_change_rad=math.nan, post_contact_thrust_s=math.nan)  # fmt: skip
        threshold = c.rise_fraction * step_height[w]
        seen = np.flatnonzero((rise[:length, w][:, ahead] >= threshold).any(axis=1)) if threshold > 0 else []
        if len(seen):
            t_d = int(seen[0])
            events["detection_step"] = t_d
            before = slice(max(t_d - baseline, 0), max(t_d, 1))
            pitch0, speed0, thrust0 = (float(a[before, w].mean()) for a in (pitch, forward_velocity, thrust))
            lean = np.flatnonzero(pitch[t_d:length, w] < pitch0 - c.lean_threshold)
            if len(lean):
                events["lean_onset_step"] = t_d + int(lean[0])
                events["lean_lead_s"] = float(lean[0]) * control_dt
            with np.errstate(invalid="ignore"):  # NaN (a wheel off the tile) never meets a riser
                met = np.flatnonzero((wheel_rise[t_d:length, w] >= threshold).any(axis=1))
            if len(met):
                t_c = t_d + int(met[0])
                events["contact_step"] = t_c
                events["speed_gain_mps"] = float(forward_velocity[t_c, w]) - speed0
                if t_c >= window and t_c + window <= length:
                    mean_tilt = tilt[:, w].mean(axis=1)
                    events["tilt_change_rad"] = float(mean_tilt[t_c : t_c + window].mean()
                                                      - mean_tilt[t_c - window : t_c].mean())  # fmt: skip
                burst = thrust[t_c:length, w] > thrust0 + c.burst_rise * weight
                start = np.flatnonzero(burst[:search])
                duration = 0
                if len(start):
                    rest = burst[start[0] :]
                    duration = int(np.argmin(rest)) if not rest.all() else len(rest)
                events["post_contact_thrust_s"] = duration * control_dt
        out.append(EpisodeBehaviour(world=w, thrust_over_weight_fraction=over, **events))
    return out


def _quartiles(values: list[float]) -> list[float] | None:
    values = [v for v in values if math.isfinite(v)]
    return [float(q) for q in np.quantile(values, (0.25, 0.5, 0.75))] if values else None


def summarize_behaviour(episodes: list[EpisodeBehaviour], control_dt: float, config: BehaviourConfig) -> dict:
    """Over the episodes: how many detected a riser, met it and leaned back (by contact); quartiles (25, 50, 75 %)
    of detection time [s], lean lead [s], speed gain [m/s], tilt change [deg], post-contact thrust [s]; the share
    of episodes with a post-contact burst; thrust above weight, pooled over episodes (mean of their fractions)."""
    detected = [e for e in episodes if e.detection_step >= 0]
    met = [e for e in detected if e.contact_step >= 0]
    leaned = [e for e in met if 0 <= e.lean_onset_step <= e.contact_step]
    burst = [e for e in met if e.post_contact_thrust_s > 0.0]
    over = [e.thrust_over_weight_fraction for e in episodes if math.isfinite(e.thrust_over_weight_fraction)]
    return {
        "episodes": len(episodes),
        "detected": len(detected),
        "met_riser": len(met),
        "leaned_back_by_contact": len(leaned),
        "post_contact_burst": len(burst),
        "detection_time_s_quartiles": _quartiles([e.detection_step * control_dt for e in detected]),
        "detection_step_quartiles": _quartiles([float(e.detection_step) for e in detected]),
        "lean_lead_s_quartiles": _quartiles([e.lean_lead_s for e in detected]),
        "speed_gain_mps_quartiles": _quartiles([e.speed_gain_mps for e in met]),
        "tilt_change_deg_quartiles": _quartiles([math.degrees(e.tilt_change_rad) for e in met]),
        "post_contact_thrust_s_quartiles": _quartiles([e.post_contact_thrust_s for e in met]),
        "thrust_over_weight_fraction_mean": float(np.mean(over)) if over else None,
        "config": asdict(config),
    }
