"""Domain randomisation of a simulator's worlds, shared by the MuJoCo task and the differentiable task so that
refinement's gradient model samples the robots the judging task samples.

Per world, at each episode start (``dbee.kernels.episode.randomize_world``): every body's mass and inertia by
one factor, the robot's contact friction by one factor, each rotor's thrust scale and each servo's speed limit
by their own, all uniform in [1 - spread, 1 + spread].

The friction factor acts on the pair robot/terrain: the simulator writes each pair's coefficient on the robot's
shapes and 0 on the static ones (``dbee.sim.Simulator._combine_friction``, under either friction combination), so
scaling the robot's shapes scales the pair under every solver.

``fixed_bodies`` keep their nominal mass and inertia. The differentiable task fixes the wheels on SemiImplicit
only (the fused solver ran 64 worlds at spread 0.2 and 0.4 for 96 random-action control steps with no non-finite
state, 2026-12-25): SemiImplicit at
5e-5 s with the joint attachment of ``SimConfig`` (ke 1e3, kd 10) blows up within the first control steps once
a wheel's factor is 0.87 or less (a local probe of 2026-12-22: 16 worlds at spread 0.2, the four with a wheel
at 0.84-0.87 blew up, none with both wheels at 0.90 or more), so the nominal wheel sits only 10-15 % above its
stability limit there.
"""

from __future__ import annotations

from collections.abc import Sequence

import newton
import numpy as np
import warp as wp
from dbee.kernels.episode import randomize_world

from dbee.sim import Simulator


class DomainRandomization:
    """Randomises the worlds of ``sim`` by ``spread`` [-] (0: off, the model stays as built); ``seed`` picks
    the stream; ``fixed_bodies``: model body indices that keep their nominal mass and inertia."""

    def __init__(self, sim: Simulator, spread: float, seed: int, fixed_bodies: Sequence[int] = ()) -> None:
        if not 0.0 <= spread < 1.0:
            raise ValueError(f"randomization = {spread}: must lie in [0, 1)")
        self.sim, self.spread, self.seed = sim, float(spread), int(seed)
        model, n, dev = sim.model, sim.config.world_count, sim.device
        body_world = model.body_world.numpy()
        shape_world = model.shape_world.numpy()
        free = ~np.isin(np.arange(body_world.size), np.asarray(fixed_bodies, dtype=np.int64))
        bodies = np.stack([np.flatnonzero((body_world == w) & free) for w in range(n)])
        robot_shape = model.shape_body.numpy() >= 0  # a world's static shapes (a terrain of its own) keep theirs
        shapes = np.stack([np.flatnonzero((shape_world == w) & robot_shape) for w in range(n)])
        self.world_bodies = wp.array(bodies.astype(np.int32), dtype=int, device=dev)
        self.world_shapes = wp.array(shapes.astype(np.int32), dtype=int, device=dev)
        self.nominal_mass = wp.clone(model.body_mass)
        self.nominal_inertia = wp.clone(model.body_inertia)
        self.mujoco = sim.config.solver == "mujoco"
        self.nominal_friction = wp.clone(model.shape_material_mu)
        self.nominal_servo_speed = wp.array(
            np.asarray(sim.robot.servo_speed_limit, np.float32), dtype=float, device=dev
        )
        # host copies for world_factors, which an evaluation calls after every step that ends an episode
        self._bodies, self._first_shapes = bodies, shapes[:, 0]
        self._nominal_total_mass = model.body_mass.numpy()[bodies].sum(axis=1)
        self._nominal_friction = self.nominal_friction.numpy()[shapes[:, 0]]
        self._nominal_servo = np.asarray(sim.robot.servo_speed_limit, np.float32)

    def world_factors(self) -> dict[str, np.ndarray]:
        """Each world's robot as drawn now: ``mass_factor`` (N,) [-], its randomised bodies' total mass over
        their nominal total (each body draws its own factor); ``friction_factor`` (N,) [-]; ``thrust_scale``
        (N, 2) [-] per rotor; ``servo_speed_factor`` (N, 2) [-] per servo. All ones at spread 0. Copies to the
        host: for records, not for a training loop."""
        n, model = self.sim.config.world_count, self.sim.model
        mass = model.body_mass.numpy()[self._bodies].sum(axis=1)
        friction = model.shape_material_mu.numpy()[self._first_shapes] / self._nominal_friction
        servo = self.sim.params.servo_speed_limit.numpy().reshape(n, -1) / self._nominal_servo
        return {
            "mass_factor": mass / self._nominal_total_mass,
            "friction_factor": friction,
            "thrust_scale": self.sim.params.thrust_scale.numpy().reshape(n, -1).copy(),
            "servo_speed_factor": servo,
        }

    def apply(self, mask: wp.array, counter: wp.array) -> None:
        """New robots in the worlds of ``mask`` (N,) bool; ``counter`` (1,) int: the episode-start count that
        advances the random stream (``sample_episode`` shares it in the MuJoCo task). No-op at spread 0."""
        if self.spread == 0.0:
            return
        model, params = self.sim.model, self.sim.params
        wp.launch(
            randomize_world,
            dim=self.sim.config.world_count,
            inputs=[
                mask, counter, self.world_bodies, self.world_shapes, self.nominal_mass, self.nominal_inertia,
                self.nominal_friction, self.nominal_servo_speed, self.seed, self.spread,
            ],
            outputs=[
                model.body_mass, model.body_inv_mass, model.body_inertia, model.body_inv_inertia,
                model.shape_material_mu, params.thrust_scale, params.servo_speed_limit,
            ],
            device=self.sim.device,
        )  # fmt: skip
        if self.mujoco:  # the other solvers read the model arrays directly
            self.sim.solver.notify_model_changed(
                newton.ModelFlags.BODY_INERTIAL_PROPERTIES | newton.ModelFlags.SHAPE_PROPERTIES
            )
