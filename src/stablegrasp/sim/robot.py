"""Moving the Franka Panda: inverse kinematics, the grasp plan, approach, close, carry.

Choices (``../shared/design/evaluation.md``):

* **Hand pose.** ``panda_grasptarget`` (link 11, between the fingertips) goes to the grasp centre
  with the orientation ``R_grasp @ LINK_FROM_GRASP`` (its y closes along the grasp axis X, its z
  points along minus the approach Z). A grasp wider than the open hand less ``WIDTH_MARGIN`` is
  infeasible.
* **IK** with the null space (joint limits, ranges, the rest pose) for the posture, then refined
  by plain IK from that solution; a pose outside the joint limits or not reached within
  ``IK_POSITION_TOL`` / ``IK_ANGLE_TOL`` is unreachable. When the hand frame is unreachable, the
  hand turned half a turn about the approach (``HALF_TURN``: fingers swapped, the same grasp) is
  tried.
* **Only the pads touch.** With the fingers open, at the pre-grasp and at the grasp pose, no robot
  link may come within ``CLEARANCE`` of the object or the table (the base stands on it).
  Otherwise the hand retreats along the approach axis in ``retreat_step`` steps up to
  ``max_retreat`` (the contacts then sit higher on the fingers' inner faces, which run 54 mm from
  the tips, flat over the last 18 mm and within 2.5 mm of flat over the rest), and past that the
  grasp is infeasible: never executed.
* **Motion.** Joint-space position control between IK waypoints with a smooth (cosine) profile;
  the arm's joints push with the URDF's effort limits. The fingers close by position control
  towards zero with at most ``n_max`` newtons each (so each pad presses with n_max once it
  stalls on the object), kept centred by the gear constraint of ``scene``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from stablegrasp.sim.scene import (ARM_JOINTS, FINGER_JOINTS, FINGER_OPEN, GRASP_LINK,
                                   LINK_FROM_GRASP, REST_POSE, SimConfig, World)

IK_POSITION_TOL = 1e-3
IK_ANGLE_TOL = np.radians(1.0)
#: Null-space IK (limits, rest pose) picks the arm's posture but stalls about 1.5 mm off; plain
#: IK from there then converges to 1e-7 m.
IK_NULL_SPACE_ROUNDS = 2
IK_REFINE_ROUNDS = 4
#: How close (m) a robot link may come to the object or the table before closing.
CLEARANCE = 0.0005
#: The grasp must be narrower than the open hand by this much (m).
WIDTH_MARGIN = 0.004
#: The widest pair the hand can take, m.
MAX_WIDTH = 2 * FINGER_OPEN - WIDTH_MARGIN
#: The fingers close at most this fast (m/s).
FINGER_SPEED = 0.1
#: The hand turned half a turn about the approach axis: the same two-finger grasp.
HALF_TURN = np.diag([-1.0, -1.0, 1.0])
#: Cartesian waypoints of the carry.
CARRY_WAYPOINTS = 8


@dataclass(frozen=True)
class GraspPlan:
    """A feasible grasp: joint angles (7,) before and at the grasp, the carry's joint waypoints
    (each (7,)), the retreat used (m) and the hand frame executed (3, 3)."""

    q_pre: np.ndarray
    q_grasp: np.ndarray
    carry: list[np.ndarray]
    retreat: float
    rotation: np.ndarray


def link_orientation(rotation: np.ndarray) -> list[float]:
    """The quaternion (x, y, z, w) of ``panda_grasptarget`` for a grasp frame ``rotation`` (3, 3)."""
    return Rotation.from_matrix(rotation @ LINK_FROM_GRASP).as_quat().tolist()


def grasp_frame(world: World) -> tuple[np.ndarray, np.ndarray]:
    """The live ``panda_grasptarget`` position (3,) and the grasp frame it carries (3, 3)."""
    import pybullet as p

    pos, quat = p.getLinkState(world.robot, GRASP_LINK, computeForwardKinematics=True,
                               physicsClientId=world.client)[4:6]
    rot = Rotation.from_quat(quat).as_matrix() @ LINK_FROM_GRASP.T
    return np.asarray(pos), rot


def set_arm(world: World, q: np.ndarray, fingers: float | None = None) -> None:
    """Teleport the arm to ``q`` (7,) (and the fingers to ``fingers`` m each), at rest."""
    import pybullet as p

    for joint, value in zip(ARM_JOINTS, q):
        p.resetJointState(world.robot, joint, float(value), physicsClientId=world.client)
    if fingers is not None:
        for joint in FINGER_JOINTS:
            p.resetJointState(world.robot, joint, fingers, physicsClientId=world.client)


def solve_ik(world: World, position: np.ndarray, orientation: list[float],
             seed: np.ndarray | None = None) -> np.ndarray | None:
    """Arm joints (7,) that put link 11 at ``position`` (3,), ``orientation``; None if unreachable.

    Leaves the arm at the solution.
    """
    import pybullet as p

    lower = [*world.lower, 0.0, 0.0]
    upper = [*world.upper, FINGER_OPEN, FINGER_OPEN]
    ranges = [u - lo for u, lo in zip(upper, lower)]
    rest = list(REST_POSE) + [FINGER_OPEN, FINGER_OPEN]
    set_arm(world, np.asarray(REST_POSE if seed is None else seed))
    target = Rotation.from_quat(orientation)
    for round_ in range(IK_NULL_SPACE_ROUNDS + IK_REFINE_ROUNDS):
        limits = (dict(lowerLimits=lower, upperLimits=upper, jointRanges=ranges, restPoses=rest)
                  if round_ < IK_NULL_SPACE_ROUNDS else {})
        q = np.asarray(p.calculateInverseKinematics(
            world.robot, GRASP_LINK, position.tolist(), orientation, maxNumIterations=100,
            residualThreshold=1e-7, physicsClientId=world.client, **limits)[:len(ARM_JOINTS)])
        set_arm(world, q)
        if round_ < IK_NULL_SPACE_ROUNDS:
            continue
        pos, quat = p.getLinkState(world.robot, GRASP_LINK, computeForwardKinematics=True,
                                   physicsClientId=world.client)[4:6]
        err = np.linalg.norm(np.asarray(pos) - position)
        angle = (Rotation.from_quat(quat) * target.inv()).magnitude()
        inside = np.all(q >= np.asarray(lower[:7])) and np.all(q <= np.asarray(upper[:7]))
        if err < IK_POSITION_TOL and angle < IK_ANGLE_TOL and inside:
            return q
    return None


def touches(world: World, body: int) -> bool:
    """Whether any robot link but the base (which stands on the table) is within ``CLEARANCE``
    of ``body``."""
    import pybullet as p

    p.performCollisionDetection(physicsClientId=world.client)
    points = p.getClosestPoints(world.robot, body, CLEARANCE, physicsClientId=world.client)
    return any(point[3] != -1 for point in points)


def plan_grasp(world: World, center: np.ndarray, rotation: np.ndarray, width: float,
               goal: np.ndarray, config: SimConfig) -> GraspPlan | None:
    """A collision-free plan for the grasp at ``center`` (3,) with frame ``rotation`` (3, 3),
    carrying the grasp centre to ``goal`` (3,).

    The hand turned half a turn about the approach (fingers swapped: the same grasp) is tried
    when the first is unreachable. None when the grasp is too wide, unreachable, or touches with
    anything but the pads. Teleports the arm: call it before the first simulation step.
    """
    if width > MAX_WIDTH:
        return None
    approach = rotation[:, 2]
    steps = int(round(config.max_retreat / config.retreat_step)) if config.retreat_step > 0 else 0
    for retreat in np.arange(steps + 1) * config.retreat_step:
        at = center + retreat * approach
        for hand in (rotation, rotation @ HALF_TURN):
            orientation = link_orientation(hand)
            pre = solve_ik(world, at + config.approach_distance * approach, orientation)
            if pre is None or _touches_anything(world, pre):
                continue
            q = solve_ik(world, at, orientation, seed=pre)
            if q is None or _touches_anything(world, q):
                continue
            carry = carry_waypoints(world, at, goal + retreat * approach, hand, q)
            if carry is not None:
                return GraspPlan(pre, q, carry, float(retreat), hand)
    return None


def _touches_anything(world: World, q: np.ndarray) -> bool:
    set_arm(world, q, FINGER_OPEN)
    return touches(world, world.obj) or touches(world, world.plane)


def command_arm(world: World, q: np.ndarray) -> None:
    """Drive the arm's joints towards ``q`` (7,) with their effort limits (from the next step)."""
    import pybullet as p

    for joint, value, effort in zip(ARM_JOINTS, q, world.efforts):
        p.setJointMotorControl2(world.robot, joint, p.POSITION_CONTROL, targetPosition=float(value),
                                force=effort, physicsClientId=world.client)


def drive(world: World, waypoints: list[np.ndarray], duration: float, config: SimConfig) -> None:
    """Step the simulation while the arm follows joint ``waypoints`` (each (7,)) in ``duration`` s."""
    import pybullet as p

    segments = len(waypoints) - 1
    steps = max(1, int(round(duration / config.time_step)))
    for i in range(1, steps + 1):
        s = 0.5 - 0.5 * np.cos(np.pi * i / steps)
        k = min(int(s * segments), segments - 1)
        t = s * segments - k
        command_arm(world, (1 - t) * waypoints[k] + t * waypoints[k + 1])
        p.stepSimulation(physicsClientId=world.client)


def hold(world: World, q: np.ndarray, duration: float, config: SimConfig) -> None:
    """Step the simulation for ``duration`` s with the arm held at ``q`` (7,)."""
    drive(world, [q, q], duration, config)


def command_grip(world: World, config: SimConfig) -> None:
    """Drive both fingers closed with at most ``n_max`` N each (from the next step)."""
    import pybullet as p

    for joint in FINGER_JOINTS:
        p.setJointMotorControl2(world.robot, joint, p.POSITION_CONTROL, targetPosition=0.0,
                                force=config.n_max, maxVelocity=FINGER_SPEED,
                                physicsClientId=world.client)


def close_fingers(world: World, q: np.ndarray, config: SimConfig) -> None:
    """Close both fingers with at most ``n_max`` N each while the arm holds ``q`` (7,)."""
    command_grip(world, config)
    hold(world, q, config.close_time, config)


def carry_waypoints(world: World, start: np.ndarray, goal: np.ndarray, rotation: np.ndarray,
                    q_start: np.ndarray) -> list[np.ndarray] | None:
    """Joint waypoints (each (7,)) moving link 11 on a straight line ``start`` -> ``goal`` (3,)
    with the hand frame ``rotation`` (3, 3); None if a waypoint is unreachable. Teleports."""
    orientation = link_orientation(rotation)
    path = [q_start]
    for s in np.linspace(0.0, 1.0, CARRY_WAYPOINTS + 1)[1:]:
        q = solve_ik(world, (1 - s) * start + s * goal, orientation, seed=path[-1])
        if q is None:
            return None
        path.append(q)
    return path
