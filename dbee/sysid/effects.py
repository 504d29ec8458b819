"""Physically parameterised candidate effects: what the declared model may be missing.

Each effect changes one measured output (``output``: "thrust" [N], "power" [W], "yaw_torque" [N·m],
"wheel_force" [N], "wheel_torque" [N·m], ...) of a prediction ``base`` of shape (n,) that the declared model
(plus any effects already accepted) made, using regressor columns of a table (name -> array (n,), SI units).

- ``linear`` effects add ``basis(table, base) @ theta`` (basis shape (n, p)): fitted by least squares.
- the others have exactly one parameter and ``simulate`` is their forward model: fitted by output error
  (a 1-D search over the parameter's physical bounds, see :mod:`dbee.sysid.identify`).

``starts`` (bool, shape (n,)) marks the first row of each contiguous, time-ordered segment: dynamic effects
(lag, delay) restart there from steady state, because rows of two segments are not one signal.
Every parameter carries its unit, physical bounds and its ``null`` value (the value at which the effect
vanishes and ``simulate`` returns ``base`` unchanged), which the identification tests intervals against.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

Table = Mapping[str, np.ndarray]


class EffectError(ValueError):
    """An effect asked for a column the data does not have, or got values it cannot use."""


@dataclass(frozen=True)
class Parameter:
    """One effect parameter: unit, physical bounds [lower, upper] and the value meaning "no effect"."""

    name: str
    unit: str
    lower: float
    upper: float
    null: float
    doc: str


class Effect:
    """Base of the candidate effects; subclasses are frozen dataclasses naming their columns."""

    name = ""
    linear = False
    parameters: tuple[Parameter, ...] = ()
    output = ""

    @property
    def regressors(self) -> tuple[str, ...]:
        """Table columns the effect reads."""
        return ()

    @property
    def key(self) -> str:
        """Unique name of the effect on its output, e.g. "supply_voltage:thrust"."""
        return f"{self.name}:{self.output}"

    def missing(self, table: Table) -> list[str]:
        """Columns the effect needs that ``table`` lacks."""
        return [c for c in self.regressors if c not in table]

    def column(self, table: Table, name: str) -> np.ndarray:
        if name not in table:
            raise EffectError(f"{self.key}: needs column {name!r}; the data has {sorted(table)}")
        return np.asarray(table[name], dtype=np.float64)

    def basis(self, table: Table, base: np.ndarray) -> np.ndarray:
        """Regressor matrix (n, p) of a linear effect: prediction = base + basis @ theta."""
        raise EffectError(f"{self.key} is not linear in its parameters; use simulate()")

    def simulate(self, params: Sequence[float], table: Table, base: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """Prediction (n,) with the effect applied to ``base`` (n,)."""
        return np.asarray(base, dtype=np.float64) + self.basis(table, base) @ np.asarray(params, dtype=np.float64)


def linear_recurrence(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """y[k] = a[k] * y[k-1] + b[k] with y[-1] = 0, by an inclusive prefix scan (log2(n) numpy passes).

    A Python loop would cost seconds per fit on a flight log; the scan composes (a, b) pairs instead. It is
    stable for |a| <= 1: products of a only shrink (and underflow to the exact limit 0).
    """
    a, b = np.array(a, dtype=np.float64), np.array(b, dtype=np.float64)
    shift = 1
    while shift < len(a):
        b[shift:] = a[shift:] * b[:-shift] + b[shift:]  # right side is built from the old b before assignment
        a[shift:] = a[shift:] * a[:-shift]
        shift *= 2
    return b


def _segment_time(table: Table, name: str, starts: np.ndarray, key: str) -> np.ndarray:
    time = np.asarray(table[name], dtype=np.float64)
    steps = np.diff(time)
    if not np.all(np.isfinite(time)) or np.any(steps[~starts[1:]] < 0.0):
        raise EffectError(f"{key}: column {name!r} must be finite and non-decreasing within each segment")
    return time


@dataclass(frozen=True)
class SupplyVoltage(Effect):
    """Thrust or power at a fixed PWM scales as (V / V_ref)^a with the supply voltage V [V].

    Why this form: an ESC turns PWM into a duty cycle d, so the motor sees about d·V. For an ideal motor and
    propeller the speed is proportional to d·V, thrust to speed² and shaft power to speed³: a = 2 for thrust,
    3 for power. Winding resistance, ESC losses and the propeller's speed-dependent coefficients make the
    measured exponents smaller; a power law rather than a linear correction in (V - V_ref) because a 2S pack
    is 33 % below a 3S one, too far for a first-order expansion. ``reference`` holds V_ref [V] per row: the
    supply voltage the declared polynomial was fitted at (for the bench, the fitted sweep's no-load voltage).
    """

    output: str = "thrust"
    voltage: str = "voltage"
    reference: str = "reference_voltage"
    name = "supply_voltage"
    parameters = (Parameter("exponent", "-", 0.0, 4.0, 0.0, "output ∝ (V/V_ref)^exponent at fixed PWM"),)

    @property
    def regressors(self) -> tuple[str, ...]:
        return (self.voltage, self.reference)

    def simulate(self, params, table, base, starts):
        ratio = self.column(table, self.voltage) / self.column(table, self.reference)
        if not np.all(np.isfinite(ratio) & (ratio > 0.0)):
            raise EffectError(f"{self.key}: columns {self.voltage!r}/{self.reference!r} must be positive volts")
        return np.asarray(base, dtype=np.float64) * ratio ** float(params[0])


@dataclass(frozen=True)
class RotorLag(Effect):
    """First-order lag of rotor speed with time constant tau [s]; the output is speed^``power_law``.

    The asset's ``dbee:rotor:timeConstant`` lags rotor speed, not thrust: thrust ∝ speed² (power_law 2),
    power ∝ speed³ (3), 1 for an output linear in speed. The command sampled at t_k acts over (t_{k-1}, t_k]
    (exact discretisation for a command held over each interval), so tau = 0 reproduces ``base`` exactly.
    Each segment starts at steady state. Bounds: small-rotor motors have tau of 10-100 ms; 0.5 s is far
    beyond any rotor DoubleBee could carry.
    """

    output: str = "thrust"
    time: str = "time"
    power_law: float = 2.0
    name = "rotor_lag"
    parameters = (Parameter("time_constant", "s", 0.0, 0.5, 0.0, "first-order lag of rotor speed"),)

    @property
    def regressors(self) -> tuple[str, ...]:
        return (self.time,)

    def simulate(self, params, table, base, starts):
        tau = float(params[0])
        base = np.asarray(base, dtype=np.float64)
        if tau <= 0.0:
            return base.copy()
        time = _segment_time(table, self.time, starts, self.key)
        speed = np.sign(base) * np.abs(base) ** (1.0 / self.power_law)
        step = np.where(starts, 0.0, np.diff(time, prepend=time[0]))
        decay = np.where(starts, 0.0, np.exp(-step / tau))  # a segment starts at steady state: y = u there
        lagged = linear_recurrence(decay, (1.0 - decay) * speed)
        return np.sign(lagged) * np.abs(lagged) ** self.power_law


# RotorTimeConstant -> (table, declared output) of the last table it simulated: a fit evaluates one table
# for every trial time constant. Keyed on the table object itself (held here, so its id is not reused).
_DECLARED_OUTPUT: dict = {}


@dataclass(frozen=True)
class RotorTimeConstant(Effect):
    """The rotor's total first-order lag tau [s], fitted by output error through the simulator's rotor law.

    :class:`RotorLag` adds a second lag in series with the declared one; when the truth is one longer lag,
    two lags in series only approximate it (a true 0.08 s comes out as 0.03 + 0.057 s). This effect re-runs
    the rotor kernel's law (dbee/kernels/rotor.py, ``rotor_step``) on the host instead, with tau in place of
    the declared time constant: per physics step ``physics_dt`` [s], speed += (1 - exp(-dt/tau)) (u - speed),
    the target u being the previous row's command while ``i * dt < delay`` [s] and the row's own after, then
    the output curve ``polynomial`` per rotor (poly4 of (pwm - 1500 µs) / 500 µs, highest power first, clipped
    at 0) of PWM = clip(offset + gain |speed|, limits). ``sample`` "mean" averages the output over the period's
    physics steps (the one-step thrust: a velocity difference over the period); "end" takes its last step
    (the rotor power, read at the period's end).

    The prediction is ``base`` times the ratio of that output under tau to the same under ``declared`` (so
    the voltage factor, ground effect and the arm tilt that ``base`` carries apply unchanged); at tau =
    ``declared`` it is ``base`` exactly. Columns: ``target`` (n, 2) [rad/s] the rotor speed command in force
    over each row, ``history`` (n, H, 2) [rad/s] that of the H rows before it (oldest first; at a run's start
    the run's first command repeated: a run starts at steady state). Every row's start speed is the lag run
    over its own history from steady state, so rows need not be contiguous (held-out folds, bootstrap
    resamples); the start error is exp(-H * period / tau): 4e-6 for tau = 0.08 s over H = 50 rows of 20 ms.
    Bounds: 2 ms (faster than any propeller spin-up; tau > 0 for the exponential) to 0.3 s (three times
    the 10-100 ms of small-rotor motors; beyond any rotor DoubleBee could carry).
    """

    output: str = "thrust"
    declared: float = 0.03  # [s] the asset's dbee:rotor:timeConstant (the null value)
    delay: float = 0.005  # [s] the kernel's sub-period command delay (dbee:rotor:commandDelay)
    physics_dt: float = 2.5e-3  # [s] the simulator's physics step
    decimation: int = 8  # physics steps per control period (row)
    polynomial: tuple[tuple[float, ...], ...] = ((0.0, 0.0, 0.0, 0.0, 1.0),) * 2  # [N] or [W] per rotor
    pwm_offset: float = 1000.0  # [µs] eq. omegatopwm
    pwm_gain: float = 1.0  # [µs·s/rad]
    pwm_limits: tuple[float, float] = (1000.0, 2000.0)  # [µs]
    sample: str = "mean"
    target: str = "rotor_target"
    history: str = "rotor_history"
    name = "rotor_lag"

    @property
    def parameters(self) -> tuple[Parameter, ...]:  # type: ignore[override]
        return (Parameter("time_constant", "s", 0.002, 0.3, float(self.declared), "total first-order rotor lag"),)

    @property
    def regressors(self) -> tuple[str, ...]:
        return (self.target, self.history)

    def _curve(self, speed: np.ndarray) -> np.ndarray:
        """Output (..., 2) of each rotor at ``speed`` (..., 2) [rad/s]."""
        pwm = np.clip(self.pwm_offset + self.pwm_gain * np.abs(speed), *self.pwm_limits)
        x = (pwm - 1500.0) / 500.0  # dbee.calibration.PWM_CENTER, PWM_HALF_RANGE [µs]
        return np.stack([np.maximum(np.polyval(self.polynomial[k], x[..., k]), 0.0) for k in range(2)], axis=-1)

    def output_of(self, tau: float, target: np.ndarray, history: np.ndarray, delay: float | None = None) -> np.ndarray:
        """(n,) summed output of both rotors over each row's period (:meth:`rotor_outputs`)."""
        return self.rotor_outputs(tau, target, history, delay).sum(axis=-1)

    def rotor_outputs(
        self, tau: float, target: np.ndarray, history: np.ndarray, delay: float | None = None
    ) -> np.ndarray:
        """(n, 2) output of each rotor over each row's period under time constant ``tau`` [s] and total
        command ``delay`` [s] (default: the declared sub-period delay). A delay of q whole periods plus r
        shifts the commands by q rows and holds the previous one for r of the row's period (the replay's
        split, Replayer.set_model); the physics step that r ends in blends the two commands by its fraction
        (the kernel switches at a step boundary: the blend is exact there and continuous in between)."""
        dt, steps = self.physics_dt, self.decimation
        period = dt * steps
        total = self.delay if delay is None else float(delay)
        shift = int(math.floor(total / period + 1e-9))
        held = (total - shift * period) / dt  # [physics steps] on the previous command
        h = history.shape[1] - shift
        if shift and h < 2:
            raise EffectError(f"{self.key}: a {total:g} s delay needs more than {history.shape[1]} history rows")
        if shift:
            sequence = np.concatenate([history, target[:, None]], axis=1)
            history, target = sequence[:, :h], sequence[:, h]
        a = math.exp(-dt / tau)
        # speed_i = cs_i s + cp_i p + cu_i u over the row's steps i (s its start, p previous, u own command)
        on_previous = np.clip(held - np.arange(steps), 0.0, 1.0)
        cs, cp, cu = np.empty(steps), np.empty(steps), np.empty(steps)
        xs, xp, xu = 1.0, 0.0, 0.0
        for i in range(steps):
            xs, xp, xu = a * xs, a * xp + (1.0 - a) * on_previous[i], a * xu + (1.0 - a) * (1.0 - on_previous[i])
            cs[i], cp[i], cu[i] = xs, xp, xu
        A = cs[-1]
        powers = A ** np.arange(h - 1, -1, -1)
        # The lag over the history from steady state at its oldest command (whose own previous is itself).
        own = np.matmul(powers, history)
        previous = np.matmul(powers[1:], history[:, :-1]) + powers[0] * history[:, 0]
        start = A**h * history[:, 0] + cp[-1] * previous + cu[-1] * own
        last = history[:, -1]
        if self.sample == "end":
            return self._curve(cs[-1] * start + cp[-1] * last + cu[-1] * target)
        speeds = cs[:, None, None] * start + cp[:, None, None] * last + cu[:, None, None] * target
        return self._curve(speeds).mean(axis=0)

    def trial(self, value: float) -> tuple[float, float | None]:
        """(time constant [s], total delay [s] or None: declared) of a trial parameter value."""
        return value, None

    def simulate(self, params, table, base, starts):
        value = float(params[0])
        base = np.asarray(base, dtype=np.float64)
        if value == self.parameters[0].null:
            return base.copy()
        tau, delay = self.trial(value)
        if not tau > 0.0 or self.sample not in ("mean", "end"):
            raise EffectError(f"{self.key}: need time_constant > 0 s and sample 'mean' or 'end'")
        target, history = self.column(table, self.target), self.column(table, self.history)
        if target.shape != (len(base), 2) or history.ndim != 3 or history.shape[::2] != (len(base), 2):
            raise EffectError(f"{self.key}: {self.target!r} must be (n, 2) and {self.history!r} (n, H, 2) [rad/s]")
        cached = _DECLARED_OUTPUT.get(self)
        if cached is not None and cached[0] is table:
            old = cached[1]
        else:  # the declared output of these rows: the same for every value a fit tries
            old = self.output_of(self.declared, target, history)
            _DECLARED_OUTPUT.clear()  # one entry: the table being fitted
            _DECLARED_OUTPUT[self] = (table, old)
        new = self.output_of(tau, target, history, delay)
        floor = 1e-9 * max(float(np.max(np.abs(old), initial=0.0)), 1e-12)
        return np.where(np.abs(old) > floor, base * new / np.where(np.abs(old) > floor, old, 1.0), base + new - old)


@dataclass(frozen=True)
class RotorCommandDelay(RotorTimeConstant):
    """Extra pure delay d [s] of the rotor command, through the rotor law as :class:`RotorTimeConstant` does
    (the declared lag and delay, plus d): for outputs sampled too sparsely for :class:`CommandDelay`'s
    interpolation between rows (the 10 Hz battery's power samples are five 20 ms rows apart), since it
    delays the per-row command history instead. Bounds as CommandDelay's: 0 to 0.2 s (ESC and autopilot
    output delays are a few ms to tens of ms); the history must cover 0.2 s plus the lag's settling."""

    name = "command_delay"

    @property
    def parameters(self) -> tuple[Parameter, ...]:  # type: ignore[override]
        return (Parameter("delay", "s", 0.0, 0.2, 0.0, "extra pure delay of the rotor command"),)

    def trial(self, value: float) -> tuple[float, float | None]:
        return self.declared, self.delay + value


@dataclass(frozen=True)
class CommandDelay(Effect):
    """Pure delay d [s] of the command: y(t) = base(t - d), linear between samples, held before a segment.

    Bounds: ESC update and autopilot output delays are a few ms to tens of ms; 0.2 s is beyond anything a
    flying controller would survive.
    """

    output: str = "thrust"
    time: str = "time"
    name = "command_delay"
    parameters = (Parameter("delay", "s", 0.0, 0.2, 0.0, "pure delay of the command"),)

    @property
    def regressors(self) -> tuple[str, ...]:
        return (self.time,)

    def simulate(self, params, table, base, starts):
        delay = float(params[0])
        base = np.asarray(base, dtype=np.float64)
        if delay <= 0.0:
            return base.copy()
        time = _segment_time(table, self.time, starts, self.key)
        # One np.interp over all segments: shift each segment onto its own stretch of a common clock.
        segment = np.cumsum(starts) - 1
        first = time[starts][segment]
        span = float(np.max(time - first)) + delay + 1.0
        clock = (time - first) + segment * span
        query = np.maximum(clock - delay, segment * span)
        return np.interp(query, clock, base)


@dataclass(frozen=True)
class GroundEffect(Effect):
    """Cheeseman–Bennett ground effect: T / T_inf = 1 / (1 - (R / (4 z))^2), z the rotor height [m].

    The fitted parameter is the effective rotor radius R [m] (R = 0: no ground effect); compare it with the
    propeller's radius. The image-rotor derivation holds for z >~ R/2; below that the formula diverges, so
    (R/4z)^2 is capped at 1/4 (the value at z = R/2: at most +33 % thrust).
    """

    output: str = "thrust"
    height: str = "rotor_height"
    name = "ground_effect"
    parameters = (Parameter("radius", "m", 0.0, 0.3, 0.0, "effective rotor radius in the Cheeseman-Bennett law"),)

    @property
    def regressors(self) -> tuple[str, ...]:
        return (self.height,)

    def simulate(self, params, table, base, starts):
        height = self.column(table, self.height)
        if not np.all(np.isfinite(height)):
            raise EffectError(f"{self.key}: column {self.height!r} [m] has non-finite rotor heights")
        ratio = float(params[0]) / (4.0 * np.maximum(height, 1e-6))
        return np.asarray(base, dtype=np.float64) / (1.0 - np.minimum(ratio**2, 0.25))


@dataclass(frozen=True)
class RotorDragTorque(Effect):
    """Yaw reaction torque of the rotors' aerodynamic drag: Q_z = -k * sum_i s_i T_i [N·m].

    ``thrusts`` name the per-rotor thrust columns [N], ``spins`` their spin directions (+1 counter-clockwise
    seen from above, as ``dbee:rotor:spinDirection``); the body feels the reaction, hence the minus sign. k [m]
    is ``dbee:rotor:dragTorqueCoefficient``: for small propellers about 0.01-0.02 m, 0.1 m is far beyond.

    ``sensitivity`` names an optional column [N*m per m of k] that replaces the analytic basis: the simulated
    change of the output per unit k (dbee.sysid.analysis: a second one-step replay with the term on). On a
    vehicle whose tilt servos give a little under the yaw acceleration, the tilted thrusts push back on the
    yaw (7 % of the drag torque on the shipped asset), which the analytic basis does not know; fitted with
    it, k comes out low by that much.
    """

    output: str = "yaw_torque"
    thrusts: tuple[str, ...] = ("thrust_left", "thrust_right")
    spins: tuple[int, ...] = (1, -1)
    sensitivity: str = ""
    name = "rotor_drag_torque"
    linear = True
    parameters = (Parameter("drag_coefficient", "m", 0.0, 0.1, 0.0, "drag reaction torque per unit thrust"),)

    @property
    def regressors(self) -> tuple[str, ...]:
        return self.thrusts

    def basis(self, table, base):
        if self.sensitivity:
            return self.column(table, self.sensitivity)[:, None]
        if len(self.spins) != len(self.thrusts):
            raise EffectError(f"{self.key}: give one spin direction per thrust column")
        signed = sum(s * self.column(table, c) for s, c in zip(self.spins, self.thrusts, strict=True))
        return -np.asarray(signed, dtype=np.float64)[:, None]


@dataclass(frozen=True)
class RollingResistance(Effect):
    """Wheel rolling resistance: F = -C_rr * N * sign(v) [N] (times ``radius`` [m] for a torque output).

    N is the wheel normal load [N] and v the wheel speed (any unit: only its sign is used). Within
    ``deadband`` of standstill sign(v) is replaced by v / deadband: static friction is not modelled, and a
    jump at v = 0 would make the fit chase sensor noise. C_rr: 0.01-0.05 on hard floors, 0.3 on soft ground;
    0.5 bounds it.

    ``sensitivity`` names an optional column [N per unit C_rr] that replaces the analytic basis: the simulated
    change of the output per unit C_rr (dbee.sysid.analysis: a second one-step replay with the wheel kernel's
    term on, dbee.kernels.drives.wheel_step). Under a wheel-speed PI loop the analytic -N sign(v) overstates
    the force a period's mean sees: the loop's proportional action makes up part of the resistance within
    the period (its time constant, the robot's reflected inertia over kp, is ~40 ms on the shipped asset).
    """

    output: str = "wheel_force"
    normal_load: str = "wheel_normal_load"
    speed: str = "wheel_speed"
    radius: float = 1.0
    deadband: float = 1e-3
    sensitivity: str = ""
    name = "rolling_resistance"
    linear = True
    parameters = (Parameter("rolling_coefficient", "-", 0.0, 0.5, 0.0, "rolling resistance per unit normal load"),)

    @property
    def regressors(self) -> tuple[str, ...]:
        return (self.normal_load, self.speed) + ((self.sensitivity,) if self.sensitivity else ())

    def basis(self, table, base):
        if self.sensitivity:
            return self.column(table, self.sensitivity)[:, None]
        direction = np.clip(self.column(table, self.speed) / self.deadband, -1.0, 1.0)
        return (-self.radius * self.column(table, self.normal_load) * direction)[:, None]


@dataclass(frozen=True)
class BackEmfTorqueLimit(Effect):
    """Wheel-motor torque bounded by the supply through back-EMF: tau in [-tau_s - b*w, tau_s - b*w].

    For a DC motor with a voltage-limited driver, tau = k_t (V - k_e w) / R, so the available torque falls
    linearly with speed w [rad/s] from the stall torque ``stall_torque`` tau_s [N·m] (the declared limit,
    ``dbee:wheel:torqueLimit``) with slope b = k_t k_e / R [N·m·s/rad]; braking gets the same band shifted.
    b = 0 is the declared constant limit. Bounds: small gear motors have b of 1e-3..0.1 (free speeds
    tau_s / b of 1.5..150 rad/s at 0.15 N·m).

    Two forward models. Without ``responses``: the clamp itself on a motor-torque output (``wheel_torque``).
    With ``responses`` (column names, one per slope in ``probes`` [N·m·s/rad], ascending, > 0): each column is
    a simulated change of the output at that slope against the declared model (dbee.sysid.analysis: a one-step
    replay with the wheel kernel's band on, differenced), and the output at b is their piecewise-linear
    interpolation through (0, 0), extrapolated with the last segment's slope. That is what the wheel-force
    output needs: the band binds only near the free speed, where the force is ~2 (tau_s - b w) / r and changes
    by ~0.1 N per 1e-4 N·m·s/rad, and the wheel PI's anti-windup carries the clamp into the rows after it; no
    single sensitivity is linear over that, two replays bracketing the free speed the log shows are.
    """

    output: str = "wheel_torque"
    speed: str = "wheel_speed"
    stall_torque: float = 1.0
    responses: tuple[str, ...] = ()
    probes: tuple[float, ...] = ()
    name = "back_emf_torque_limit"
    parameters = (Parameter("torque_speed_slope", "N*m*s/rad", 0.0, 0.1, 0.0, "k_t*k_e/R of the wheel motor"),)

    @property
    def regressors(self) -> tuple[str, ...]:
        return self.responses if self.responses else (self.speed,)

    def simulate(self, params, table, base, starts):
        b = float(params[0])
        base = np.asarray(base, dtype=np.float64)
        if self.responses:
            probes = np.asarray(self.probes, np.float64)
            if len(probes) != len(self.responses) or not np.all(np.diff(np.r_[0.0, probes]) > 0.0):
                raise EffectError(f"{self.key}: probes {self.probes} must be ascending slopes > 0, one per response")
            knots = np.r_[0.0, probes]
            values = np.stack([np.zeros(len(base))] + [self.column(table, c) for c in self.responses])
            j = int(np.clip(np.searchsorted(knots, b) - 1, 0, len(knots) - 2))
            frac = (b - knots[j]) / (knots[j + 1] - knots[j])
            return base + values[j] + frac * (values[j + 1] - values[j])
        if not self.stall_torque > 0.0:
            raise EffectError(f"{self.key}: stall_torque must be > 0 N*m (the declared wheel torque limit)")
        drop = b * self.column(table, self.speed)
        return np.clip(base, -self.stall_torque - drop, self.stall_torque - drop)


LIBRARY: tuple[type[Effect], ...] = (
    SupplyVoltage,
    RotorLag,
    RotorTimeConstant,
    RotorCommandDelay,
    CommandDelay,
    GroundEffect,
    RotorDragTorque,
    RollingResistance,
    BackEmfTorqueLimit,
)
"""Every effect class dbee knows; build instances with the columns and outputs of a data set."""
