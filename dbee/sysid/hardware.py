"""The model judged against the paper's own hardware figures: its three 8 cm gap trials (SPEC §4) as measured data.

The paper reports, per trial over a 3.1 s window, the mean propeller PWM and the mean electrical power
(``∫V·I dt``). Replayed through the model at those PWMs, the rotor power the robot's propulsion table predicts
(``PWM2TE.csv`` read per rotor, as the reference code reads it) exceeds the whole robot's measured power in every
trial: a residual no wheel power can close (it is >= 0). Each candidate effect below is fitted on the two decoupled
trials and checked on the RL trial, with ``P_aux`` [W], the power of everything but the rotors (wheels, avionics),
taken as one constant the fit shares:

- ``per_rotor``: the table as the reference reads it, ``P = 2 P_tab(pwm) + P_aux`` (the shipped asset);
- ``both_rotors``: the table is for the two rotors together, ``P = P_tab(pwm) + P_aux`` (no free parameter);
- ``power_scale``: a factor on the rotor power, ``P = 2 k P_tab(pwm) + P_aux`` (a pack at (V/V_ref) = k^(1/b)
  under the bench-identified power exponent b, or a mis-scaled table);
- ``esc_offset``: the ESCs read the PWM ``delta`` µs lower than the table's stand did, ``P = 2 P_tab(pwm - delta)
  + P_aux`` (ESC calibration).

The same effect moves the PWM at which the robot holds Decouple-1's -80 degrees: the model's static balance needs
a fixed total thrust there (``hold_thrust``), and each candidate says at which PWM the table gives it; the
hardware held 1307-1395 µs. That is a second, independent check on the same candidates.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dbee.asset import RobotParams


@dataclass(frozen=True)
class HardwareTrial:
    """One of the paper's gap trials (SPEC §4; the paper's Sec. on the hardware experiment)."""

    name: str
    pwm_mean: float  # [µs] mean propeller PWM over the window
    pwm_range: tuple[float, float]  # [µs]
    power_mean: float  # [W] mean electrical power over the 3.1 s window
    energy: float  # [J] over the window
    climbed: bool
    pitch_mean: float  # [deg]


PAPER_TRIALS: tuple[HardwareTrial, ...] = (
    HardwareTrial("decouple_1", 1355.0, (1307.0, 1395.0), 192.0, 571.0, True, -99.5),
    HardwareTrial("decouple_2", 1348.0, (1315.0, 1382.0), 168.0, 498.0, False, -6.9),
    HardwareTrial("rl", 1232.0, (1145.0, 1435.0), 119.0, 356.0, True, -38.3),
)
FIT_TRIALS = ("decouple_1", "decouple_2")  # the fit; "rl" is the check (issue 36 §2)
CANDIDATES = ("per_rotor", "both_rotors", "power_scale", "esc_offset")


@dataclass(frozen=True)
class Explanation:
    """One candidate fitted on the decoupled trials: its parameter, P_aux, and the power it predicts per trial."""

    candidate: str
    parameter: float | None  # k [-] for power_scale, delta [µs] for esc_offset, None otherwise
    aux_power: float  # [W] fitted P_aux; negative is unphysical (the candidate cannot explain the data)
    predicted: dict[str, float]  # [W] per trial
    error: dict[str, float]  # [W] predicted - measured, per trial
    hold_pwm: float  # [µs] PWM of Decouple-1's static balance under the candidate's thrust reading

    def as_dict(self) -> dict:
        return asdict(self)


def _table(robot: RobotParams, column: str, pwm: np.ndarray) -> np.ndarray:
    """The left rotor's fitted table [N or W] at ``pwm`` [µs], as the simulator evaluates it."""
    coeffs = robot.thrust_polynomial[0] if column == "thrust" else robot.power_polynomial[0]
    return np.maximum(np.polyval(coeffs, (np.asarray(pwm, np.float64) - 1500.0) / 500.0), 0.0)


def _pwm_for_thrust(robot: RobotParams, thrust: float, offset: float = 0.0) -> float:
    """PWM [µs] at which the table's thrust curve, shifted by ``offset`` µs, reaches ``thrust`` [N]."""
    grid = np.linspace(1000.0, 2000.0, 20001)
    curve = _table(robot, "thrust", grid - offset)
    return float(grid[np.argmax(curve >= thrust)]) if curve.max() >= thrust else float("nan")


def _fit_aux(power: np.ndarray, measured: np.ndarray) -> tuple[float, float]:
    """P_aux >= 0 [W] that best closes ``measured - power`` in least squares, and the squared error it leaves."""
    aux = max(0.0, float(np.mean(measured - power)))
    return aux, float(np.sum((power + aux - measured) ** 2))


def explain(
    robot: RobotParams, hold_thrust: float, trials: tuple[HardwareTrial, ...] = PAPER_TRIALS
) -> list[Explanation]:
    """Fit every candidate of the module docstring on :data:`FIT_TRIALS`, predict every trial. ``hold_thrust`` [N]:
    the total thrust of Decouple-1's static balance in the model (see :func:`decouple_1_hold_thrust`).

    P_aux is held >= 0 (wheels and avionics draw power, they do not supply it); a candidate that needs a negative
    one to match is reported at P_aux = 0 with its error. The decoupled trials' PWMs lie 7 µs apart, so they fix
    one rotor parameter and P_aux poorly together: the parameter is fitted on a grid, P_aux in closed form."""
    fit = [t for t in trials if t.name in FIT_TRIALS]
    pwm = np.array([t.pwm_mean for t in fit])
    measured = np.array([t.power_mean for t in fit])

    def rotor_power(candidate: str, parameter: float | None, p: np.ndarray) -> np.ndarray:
        if candidate == "both_rotors":
            return _table(robot, "power", p)
        if candidate == "power_scale":
            return 2.0 * parameter * _table(robot, "power", p)
        if candidate == "esc_offset":
            return 2.0 * _table(robot, "power", np.asarray(p) - parameter)
        return 2.0 * _table(robot, "power", p)

    grids = {"power_scale": np.linspace(0.05, 2.0, 3901), "esc_offset": np.linspace(-300.0, 400.0, 7001)}
    out = []
    for candidate in CANDIDATES:
        parameter = None
        if candidate in grids:
            scores = [(_fit_aux(rotor_power(candidate, v, pwm), measured)[1], float(v)) for v in grids[candidate]]
            parameter = min(scores)[1]
        aux, _ = _fit_aux(rotor_power(candidate, parameter, pwm), measured)
        predicted = {t.name: float(rotor_power(candidate, parameter, np.array([t.pwm_mean]))[0] + aux) for t in trials}
        error = {t.name: predicted[t.name] - t.power_mean for t in trials}
        share = 1.0 if candidate == "both_rotors" else 2.0  # the thrust reading: power_scale changes power only
        offset = parameter if candidate == "esc_offset" else 0.0
        hold = _pwm_for_thrust(robot, hold_thrust / share, offset=offset)
        out.append(Explanation(candidate, parameter, aux, predicted, error, hold))
    return out


def decouple_1_hold_thrust(
    robot: RobotParams,
    com_height: float,
    pivot_height: float,
    wheel_radius: float,
    theta: float = np.radians(-80.0),
    delta_sigma: float = np.radians(-5.0),
) -> float:
    """Total thrust [N] that balances the robot at pitch ``theta`` [rad] about the wheels' contact line with the
    decoupled tilt law (thrust at ``delta_sigma`` from vertical): m g h sin(theta) + F (d sin(ds - theta) + r sin
    ds) = 0 (dbee.baseline's module docstring); lengths [m] above the axle."""
    weight_moment = robot.total_mass * 9.81 * com_height * np.sin(theta)
    lever = pivot_height * np.sin(delta_sigma - theta) + wheel_radius * np.sin(delta_sigma)
    return float(-weight_moment / lever)


def write_both_rotors_override(base: Path, out: Path) -> None:
    """The ``both_rotors`` reading as an override layer over ``base``: each rotor's thrust and power polynomials
    halved (the table then gives the two rotors together), everything else the base's."""
    from dbee.asset import ROOT, SIDES, open_stage, write_override

    stage = open_stage(base)
    edits = {}
    for side in SIDES:
        arm = stage.GetPrimAtPath(f"{ROOT}/{side}_arm")
        for name in ("dbee:rotor:thrustPolynomial", "dbee:rotor:powerPolynomial"):
            halved = [0.5 * float(c) for c in arm.GetAttribute(name).Get()]
            edits[f"{side}_arm.{name}"] = "[" + ", ".join(repr(c) for c in halved) + "]"
    write_override(base, edits, out)
