"""The one place that converts between Warp and torch: zero-copy views, no host round-trip."""

from __future__ import annotations

import torch
import warp as wp


def to_torch(array: wp.array) -> torch.Tensor:
    """A torch tensor sharing ``array``'s memory (same device, same shape); writes go both ways."""
    return wp.to_torch(array, requires_grad=False)


def from_torch(tensor: torch.Tensor, dtype=None) -> wp.array:
    """A Warp array sharing ``tensor``'s memory; ``tensor`` must be contiguous."""
    if not tensor.is_contiguous():
        raise ValueError("from_torch needs a contiguous tensor (call .contiguous() first); a copy would not be a view")
    return wp.from_torch(tensor, dtype=dtype)


class TorchViews:
    """Zero-copy torch views of a simulator's command and current state, valid for its lifetime.

    Shapes: ``command`` (world_count, 6); ``body_q`` (body_count, 7) [m, quat xyzw]; ``body_qd``
    (body_count, 6) [m/s, rad/s]; actuator pairs (world_count, 2); ``energy`` (world_count,) [J].
    """

    def __init__(self, sim) -> None:
        state = sim.state
        self.command = to_torch(sim.command)
        self.body_q = to_torch(state.physics.body_q)
        self.body_qd = to_torch(state.physics.body_qd)
        act = state.actuators
        self.rotor_speed = to_torch(act.rotor_speed)
        self.pwm = to_torch(act.pwm)
        self.thrust = to_torch(act.thrust)
        self.tilt = to_torch(act.tilt)
        self.wheel_speed = to_torch(act.wheel_speed)
        self.wheel_torque = to_torch(act.wheel_torque)
        self.rotor_power = to_torch(act.rotor_power)
        self.wheel_power = to_torch(act.wheel_power)
        self.energy = to_torch(act.energy)
