"""The ``"fused"`` solver: the DoubleBee's own reduced-coordinate dynamics in one Warp launch per physics step.

Newton's SemiImplicit holds the robot's joints together with penalty springs, which need 5e-5 s steps (400 per
control period, each a dozen launches) and give a tape 400 states per control step. This solver integrates the
tree in joint coordinates (``dbee.kernels.articulation``): no joint springs, implicit contacts, a 1e-3 s step,
one launch. It has the interface of a Newton solver (``step(state_in, state_out, control, contacts, dt)``) and
reads everything from the Newton model the asset built (masses, inertias, centres of mass, joint frames, shape
sizes and friction, the terrain's boxes), so the USD asset stays the one source and domain randomisation's writes
to the model reach it. What it leaves out against MuJoCo (the judge): the tilt joints' range limits (the servo
setpoints are clamped inside them), colliders beyond wheel spheres, the base box's corners and points on the
propeller rims, and the contact model itself (penalty springs with implicit friction, not MuJoCo's soft
constraints): ``tests/dbee/test_articulated.py`` measures the trajectory gap on the same commands.
"""

from __future__ import annotations

import newton
import numpy as np
import warp as wp

from dbee.kernels.articulation import BASE_CORNERS, RIM_POINTS, articulated_step

JOINT_ORDER = ("left_tilt_joint", "right_tilt_joint", "left_wheel_joint", "right_wheel_joint")
"""The solver's joint order j = 0..3; its bodies are the base then these joints' children."""

PLANE_BOX_HALF = (1.0e3, 1.0e3, 1.0)
"""[m] a ground plane becomes an axis-aligned box this large with its top at the plane (z = 0)."""


class ArticulatedSolverError(ValueError):
    """The model is not a DoubleBee this solver can integrate (one line: what and the fix)."""


class FusedSolver:
    """The DoubleBee in reduced coordinates: ``step`` reads ``state_in.joint_q/joint_qd/body_f`` and writes
    ``state_out.joint_q/joint_qd/body_q/body_qd``. Arrays are allocated here, once."""

    def __init__(self, model: newton.Model, world_count: int):
        self.model = model
        self.world_count = n = world_count
        dev = model.device
        labels = list(model.joint_label)
        q_start, qd_start = model.joint_q_start.numpy(), model.joint_qd_start.numpy()
        joint_type, child = model.joint_type.numpy(), model.joint_child.numpy()
        free = np.flatnonzero(joint_type == int(newton.JointType.FREE))
        if len(free) != n:
            raise ArticulatedSolverError(f"fused solver: {len(free)} free joints for {n} worlds; one base per world")
        joints = np.zeros((n, 4), np.int64)
        for j, name in enumerate(JOINT_ORDER):
            found = [i for i, label in enumerate(labels) if label.endswith(f"/{name}")]
            if len(found) != n:
                raise ArticulatedSolverError(f"fused solver: the asset needs one {name} per world, found {len(found)}")
            joints[:, j] = found
        if (joint_type[joints] != int(newton.JointType.REVOLUTE)).any():
            raise ArticulatedSolverError("fused solver: the tilt and wheel joints must be revolute")
        x_p, x_c = model.joint_X_p.numpy(), model.joint_X_c.numpy()
        frames = np.concatenate([x_p[joints[0]][:, 3:], x_c[joints[0]][:, 3:]])
        if not np.allclose(np.abs(frames[:, 3]), 1.0, atol=1e-6) or not np.allclose(x_c[joints[0]][:, :3], 0.0):
            raise ArticulatedSolverError(
                "fused solver: joint frames must be unrotated with the child frame on the joint (the asset's layout); "
                "use solver='semi_implicit' for another robot"
            )
        axis = model.joint_axis.numpy()[qd_start[joints[0]]]
        bodies = np.concatenate([child[free][:, None], child[joints]], axis=1)

        def ints(a):
            return wp.array(np.ascontiguousarray(a).astype(np.int32), dtype=int, device=dev)

        self.free_q, self.free_qd = ints(q_start[free]), ints(qd_start[free])
        self.joint_q_index, self.joint_qd_index = ints(q_start[joints]), ints(qd_start[joints])
        self.bodies = ints(bodies)
        self.pivot = wp.array(x_p[joints[0]][:, :3].astype(np.float32), dtype=wp.vec3, device=dev)
        self.joint_axis = wp.array(axis.astype(np.float32), dtype=wp.vec3, device=dev)

        shape_body, shape_type = model.shape_body.numpy(), model.shape_type.numpy()
        scale, tf = model.shape_scale.numpy(), model.shape_transform.numpy()
        wheel_shapes = np.zeros((n, 2), np.int64)
        for k in range(2):
            wheel_shapes[:, k] = [self._shape_on(shape_body, b, newton.GeoType.SPHERE) for b in bodies[:, 3 + k]]
        base_shape = np.array([self._shape_on(shape_body, b, newton.GeoType.BOX) for b in bodies[:, 0]])
        self.wheel_shapes, self.base_shape = ints(wheel_shapes), ints(base_shape)
        self.wheel_radius = float(scale[wheel_shapes[0, 0], 0])
        rotor_shapes = np.zeros((n, 2), np.int64)
        for k in range(2):
            rotor_shapes[:, k] = [self._shape_on(shape_body, b, newton.GeoType.CYLINDER) for b in bodies[:, 1 + k]]
        self.rotor_shapes = ints(rotor_shapes)
        half, centre = scale[base_shape[0]], tf[base_shape[0], :3]
        signs = [(sx, sy, sz) for sz in (-1, 1) for sx in (-1, 1) for sy in (-1, 1)]
        corners = np.array(signs) * half + centre
        assert len(corners) == BASE_CORNERS  # the kernel's unrolled loop
        self.base_corner = wp.array(corners.astype(np.float32), dtype=wp.vec3, device=dev)
        radius, hub = float(scale[rotor_shapes[0, 0], 0]), tf[rotor_shapes[0, 0], :3]
        rim = [(radius, 0.0, 0.0), (-radius, 0.0, 0.0), (0.0, radius, 0.0), (0.0, -radius, 0.0)]
        assert len(rim) == RIM_POINTS  # the kernel's unrolled loop
        self.rotor_rim = wp.array((np.array(rim) + hub).astype(np.float32), dtype=wp.vec3, device=dev)

        mu = model.shape_material_mu.numpy()
        static = np.flatnonzero(shape_body == -1)
        centres, halves = self._terrain_boxes(static, shape_type, scale, tf, model.shape_world.numpy())
        self.box_centre = wp.array(centres.astype(np.float32), dtype=wp.vec3, device=dev)
        self.box_half = wp.array(halves.astype(np.float32), dtype=wp.vec3, device=dev)
        self.terrain_friction = float(mu[static].max()) if len(static) else 0.0
        self.gravity = wp.vec3(*np.asarray(model.gravity.numpy()).ravel()[:3].tolist())

    @staticmethod
    def _shape_on(shape_body: np.ndarray, body: int, kind) -> int:
        found = np.flatnonzero(shape_body == body)
        if len(found) != 1:
            raise ArticulatedSolverError(f"fused solver: body {body} needs exactly one collider ({kind.name})")
        return int(found[0])

    @staticmethod
    def _terrain_boxes(static, shape_type, scale, tf, shape_world) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned boxes (centres, half extents) [m] of the static colliders of world -1 and world 0 (a
        per-world terrain repeats world 0's in every world at the same coordinates); a plane becomes a large box."""
        centres, halves = [], []
        for s in static:
            if shape_world[s] not in (-1, 0):
                continue
            if shape_type[s] == int(newton.GeoType.PLANE):
                if not np.allclose(tf[s], [0, 0, 0, 0, 0, 0, 1], atol=1e-6):
                    raise ArticulatedSolverError("fused solver: only the z = 0 ground plane is supported")
                centres.append((0.0, 0.0, -PLANE_BOX_HALF[2]))
                halves.append(PLANE_BOX_HALF)
            elif shape_type[s] == int(newton.GeoType.BOX):
                if not np.allclose(np.abs(tf[s, 6]), 1.0, atol=1e-6):
                    raise ArticulatedSolverError(
                        f"fused solver: terrain box {s} is rotated; boxes must be axis-aligned"
                    )
                centres.append(tf[s, :3])
                halves.append(scale[s])
            else:
                kind = newton.GeoType(shape_type[s]).name
                raise ArticulatedSolverError(
                    f"fused solver: terrain shape {s} is a {kind}; it collides with boxes and the ground plane only"
                )
        if not centres:
            centres, halves = [(0.0, 0.0, -1.0e3)], [(1.0, 1.0, 1.0)]  # nothing to touch: one box far below
        return np.array(centres, np.float64).reshape(-1, 3), np.array(halves, np.float64).reshape(-1, 3)

    def kernel_inputs(self, state_in, dt: float) -> list:
        """``articulated_step``'s inputs for one step from ``state_in`` (the step's, and a gradient check's)."""
        m = self.model
        return [
            state_in.joint_q, state_in.joint_qd, state_in.body_f, m.body_mass, m.body_inertia, m.body_com,
            m.shape_material_mu, m.shape_material_ke, m.shape_material_kd, m.shape_material_kf,
            self.free_q, self.free_qd, self.joint_q_index, self.joint_qd_index, self.bodies,
            self.wheel_shapes, self.base_shape, self.rotor_shapes, self.pivot, self.joint_axis,
            self.box_centre, self.box_half, self.base_corner, self.rotor_rim, self.wheel_radius,
            self.terrain_friction, self.gravity, dt,
        ]  # fmt: skip

    def step(self, state_in, state_out, control, contacts, dt: float) -> None:
        """One physics step of every world (``control`` and ``contacts`` unused: forces arrive in body_f)."""
        wp.launch(
            articulated_step,
            dim=self.world_count,
            inputs=self.kernel_inputs(state_in, dt),
            outputs=[state_out.joint_q, state_out.joint_qd, state_out.body_q, state_out.body_qd],
            device=self.model.device,
        )
