"""A trained policy with learnable output gains: refinement in twelve parameters instead of the network's.

``mean = policy(obs) * gain[phase]``, the phase being "airborne" where the observation flags both wheels off the
ground and "in contact" otherwise (``dbee.observation`` ``wheel_contact``), one gain per action and phase, all
starting at 1 (the policy as trained). The policy's own weights stay frozen. Refinement through the
differentiable dynamics then moves only these twelve numbers.

Why: refining every weight of the network on the differentiable task's SemiImplicit model lowered its energy by
23 % there and by 4 % on the MuJoCo task that judges it (docs/notebook/2026-12-24.md, 2026-12-22). The gradient fitted
whatever that model rewards, including where the two models disagree. A hand ablation, the airborne wheel
actions scaled by one factor, paid on both models. Twelve gains can express that kind of change and little
else, so they ask whether a low-dimensional refinement carries over where the full one did not. The phase split
is that ablation's; the gradient picks the values. With left and right tied (``paired_gains``: six numbers)
the refinement cannot make a mirror-symmetric robot asymmetric, which the twelve did on the SemiImplicit model.
"""

from __future__ import annotations

import torch
from torch import nn

PAIRED = (0, 0, 1, 1, 2, 2)
"""Which gain each action uses when left and right share one: (wheel L, wheel R, tilt L, tilt R, rotor L, rotor R)."""


class ContactGains(nn.Module):
    """``policy`` (obs (N, size) -> mean action (N, A), frozen) times per-phase gains: row 0 with a wheel on the
    ground, row 1 with both off it. ``contact`` = (start, stop) of the observation's wheel-contact flags.
    ``tie`` (A,) maps each action to its gain column (:data:`PAIRED`: left and right share one, six gains for a
    mirror-symmetric robot); None: one gain per action, twelve in all."""

    def __init__(
        self, policy: nn.Module, action_size: int, contact: tuple[int, int], tie: tuple[int, ...] | None = None
    ):
        super().__init__()
        self.policy = policy
        for p in self.policy.parameters():
            p.requires_grad_(False)
        tie = tuple(range(action_size)) if tie is None else tuple(tie)
        if len(tie) != action_size or min(tie) < 0:
            raise ValueError(f"tie = {tie}: give one gain column (>= 0) for each of the {action_size} actions")
        self.gains = nn.Parameter(torch.ones(2, max(tie) + 1))
        self.register_buffer("tie", torch.as_tensor(tie, dtype=torch.long))
        self.contact_start, self.contact_stop = int(contact[0]), int(contact[1])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        mean = self.policy(obs)
        airborne = (obs[:, self.contact_start : self.contact_stop] < 0.5).all(dim=1)
        gains = self.gains[:, self.tie]
        gain = torch.where(airborne[:, None], gains[1], gains[0])
        return mean * gain
