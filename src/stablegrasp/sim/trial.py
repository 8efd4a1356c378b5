"""One deterministic trial: grasp, carry to P, knock with a ball of one mass, judge.

The rules, fixed before any result was seen (``../shared/design/evaluation.md``):

* **P.** The grasp centre is carried on a straight line to the point ``carry_height`` above the
  object's starting centre of mass (so P is the same point in the robot's frame for every object
  and grasp); the hand keeps its orientation. It then holds still for ``settle_time``.
* **Held.** After settling, both finger links touch the object and its centre of mass has risen
  at least half the lift. The object's pose in the frame of ``panda_grasptarget`` is recorded
  then: it is the reference for slip.
* **The same knock for every grasp**, defined in the grasp's frame at P: the ball's centre travels
  horizontally along ``u``, the horizontal unit vector perpendicular to the grasp axis X, aimed at
  ``A = C + aim_along_axis * X - aim_below * z`` with C the point of the grasp line nearest the
  centre of mass. The ball comes from the side away from the palm (``u . Z < 0`` for the start
  side); when the approach is vertical, from the side away from the robot. ``knock_side: near``
  mirrors it to the palm's (or the robot's) side, for experiments. The ramp's flat run
  ends ``ramp_gap`` beyond the object's farthest point along ``u``; the ball starts at rest
  ``drop_height`` above the run on an incline of ``incline_deg``.
* **Failure.** Within ``observe_time`` after the first ball-object contact, the object's pose in the
  hand frame moves more than ``slip_tolerance`` (m) or turns more than ``turn_tolerance_deg``. If
  the ball never touches the object within ``roll_timeout`` the trial is survived but marked as
  not impacted (the same rule for every grasp; the stage reports how often).
* **How it gave way** (``failure``), judged at the step the grasp broke: "slip" when the move
  passed its tolerance by a larger share than the turn did, otherwise "spin" when the turn's
  axis lies within 45 degrees of the grasp axis (torsion at the pads, which the span between
  them does not change) and "tilt" when it lies across it (resisted by the pads' friction
  couple, which grows with the span).
* **Impact.** Where the ball first touches the object and the surface normal there (outward),
  from pybullet's contact, in the object's starting frame (the mesh's coordinates): the push on
  the object is along minus that normal, so the model can be asked what it predicts for this
  very disturbance (``mechanics.wrench_capacity``).
* **Pad contacts.** Once held, where each finger pad touches the object: the normal-force
  weighted centroid of its pybullet contact points and the weighted mean outward normal, in the
  same frame. Flat pads meet a curved surface where its normal lies along the closing axis, not
  necessarily at the planned contacts; these are the contacts the grasp actually has.
* **Infeasible** grasps (see ``robot``) are never executed and are not held.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import asdict, dataclass, fields, replace
from typing import Callable, Iterator, Self

import numpy as np
from scipy.spatial.transform import Rotation

from stablegrasp.grasp import DEGENERATE, Grasp
from stablegrasp.sim import robot
from stablegrasp.sim.scene import (FINGER_JOINTS, FINGER_OPEN, LINK_FROM_GRASP, SimConfig,
                                   SimObject, World, build_world, ramp_and_ball)

_UP = np.array([0.0, 0.0, 1.0])
#: Below this |u . Z| the approach counts as vertical for choosing the ball's side.
KNOCK_SIDE_TIE = 1e-3

#: The grasp axis in the frame of ``panda_grasptarget`` (its y: the hand closes along it).
_AXIS_IN_HAND = LINK_FROM_GRASP.T @ np.array([1.0, 0.0, 0.0])

#: A hook that sees the live world and the ball's id at the phases "before", "impact", "after".
Snapshot = Callable[[World, str, int], None]


@dataclass(frozen=True, kw_only=True)
class ContactRecord:
    """Where the ball and the pads touched the object, and how the grasp gave way: what a trial
    (:class:`TrialResult`) and a bisection (``critical_mass.CriticalMass``) both report, as
    keyword fields after their own. ``impact_point`` (m) and ``impact_normal`` (outward), 3
    numbers each in the object's starting frame, where the ball first touched it (None when it
    did not); ``pad_points`` (m) and ``pad_normals`` (outward), two rows of 3 in that frame, the
    contacts the pads made once the object was held (None when it was not), and
    ``pad_point_counts``, how many contact points pybullet gave each (its contact manifold: a pad
    meeting a flat face at one point has no patch to add torsion to its spinning friction);
    ``failure``, one of ``stablegrasp.sim.FAILURES``, how the grasp gave way (None when it did
    not)."""

    impact_point: list[float] | None = None
    impact_normal: list[float] | None = None
    pad_points: list[list[float]] | None = None
    pad_normals: list[list[float]] | None = None
    pad_point_counts: list[int] | None = None
    failure: str | None = None

    def to_json(self) -> dict:
        """Every field, JSON-ready: the record's own first, then these."""
        record = asdict(self)
        shared = [f.name for f in fields(ContactRecord)]
        return {**{k: v for k, v in record.items() if k not in shared},
                **{k: record[k] for k in shared}}

    def touches(self) -> dict:
        """The impact and pad fields (not ``failure``), as keywords for another record."""
        return {f.name: getattr(self, f.name) for f in fields(ContactRecord) if f.name != "failure"}

    def pad_offsets(self, c1, c2) -> list[float] | None:
        """How far (m) the pads touched from ``c1`` and from ``c2`` ((3,) each, this record's
        frame), in that order, each contact paired with a pad the way round that puts both
        nearer (the hand may close either way round); None when the pads touched nothing."""
        if self.pad_points is None:
            return None
        gap = np.linalg.norm(np.asarray(self.pad_points, dtype=np.float64)[:, None]
                             - np.stack([c1, c2])[None], axis=2)  # (pad, contact)
        return [float(d) for d in min((gap[0, 0], gap[1, 1]), (gap[1, 0], gap[0, 1]), key=sum)]

    def translated(self, offset) -> Self:
        """The same record with its points (impact, pads) moved by ``offset`` (3,) m: into the
        frame of a mesh that was moved by minus ``offset`` before the simulation."""
        offset = np.asarray(offset, dtype=np.float64)

        def moved(point):
            return (np.asarray(point) + offset).tolist()

        return replace(self, impact_point=None if self.impact_point is None else moved(self.impact_point),
                       pad_points=None if self.pad_points is None else [moved(q) for q in self.pad_points])


@dataclass(frozen=True)
class TrialResult(ContactRecord):
    """What one trial found. ``slip`` m and ``turn`` degrees are the largest after the impact;
    ``retreat`` m, how far the plan backs the grasp centre off along the approach; then the
    impact, the pads and the failure (:class:`ContactRecord`)."""

    ball_mass: float | None
    feasible: bool
    held: bool
    impacted: bool
    survived: bool
    slip: float
    turn: float
    retreat: float


def run_trial(obj: SimObject, grasp: Grasp, ball_mass: float | None, config: SimConfig,
              snapshot: Snapshot | None = None) -> TrialResult:
    """Grasp ``obj``, carry it to P and, unless ``ball_mass`` is None, knock it with the ball."""
    with carried(obj, grasp, config, snapshot) as knock:
        return knock(ball_mass)


@contextlib.contextmanager
def carried(obj: SimObject, grasp: Grasp, config: SimConfig, snapshot: Snapshot | None = None
            ) -> Iterator[Callable[[float | None], TrialResult]]:
    """Execute ``grasp`` once, carry ``obj`` to P and settle; yield ``knock``: ``knock(ball_mass)``
    is the trial of a ball of that mass (None: no ball) from that moment.

    The grasp and carry, three quarters of a trial's steps, run once, in a world that then builds
    the ramp and a ball and saves itself (pybullet's ``saveBullet``). Each knock builds a fresh
    world with the same bodies, restores that state into it (poses, velocities, joints and the
    contacts the solver starts from), sets the ball's mass and the hold's motor commands, and lets
    the ball roll: every trial is a fresh world in the same held state, whatever came before.
    """
    import pybullet as p

    held_state = tempfile.TemporaryDirectory(prefix="stablegrasp-held-")
    world = build_world(obj, config)
    try:
        plan, held, touches = grasp_and_carry(world, obj, grasp, config)
        pads = _pad_contacts(world, obj, touches) if held else {}
        if held:
            reference = object_in_hand(world)
            path = knock_path(world, obj, grasp, plan, config)
            ramp_and_ball(world, *path, float(config.mass_bounds[1]), config)
            saved = os.path.join(held_state.name, "held.bullet")
            p.saveBullet(saved, physicsClientId=world.client)
    finally:
        world.close()

    def knock(ball_mass: float | None) -> TrialResult:
        if plan is None:
            return TrialResult(ball_mass, False, False, False, False, np.inf, np.inf, np.nan)
        if ball_mass is None or not held:
            return TrialResult(ball_mass, True, held, False, held, 0.0, 0.0, plan.retreat, **pads)
        fresh = build_world(obj, config, visual=snapshot is not None)
        try:
            ball = ramp_and_ball(fresh, *path, ball_mass, config)
            p.restoreState(fileName=saved, physicsClientId=fresh.client)
            p.changeDynamics(ball, -1, mass=ball_mass, physicsClientId=fresh.client)
            robot.command_arm(fresh, plan.carry[-1])
            robot.command_grip(fresh, config)
            return _knock(fresh, obj, ball, ball_mass, reference, plan.retreat, pads, config,
                          snapshot)
        finally:
            fresh.close()

    try:
        yield knock
    finally:
        held_state.cleanup()


def carry_goal(obj: SimObject, config: SimConfig) -> np.ndarray:
    """P (3,): ``carry_height`` above the object's starting centre of mass."""
    return np.array([obj.center_of_mass[0], obj.center_of_mass[1], config.carry_height])


def first_feasible(obj: SimObject, pairs: list[tuple[np.ndarray, np.ndarray]],
                   angles: tuple[float, ...] | list[float], config: SimConfig
                   ) -> tuple[int, float] | None:
    """The index of the first contact pair of ``pairs`` (each c1, c2 (3,)) that the Panda can
    execute at one of ``angles`` (rad), with that angle; None if none can.

    Only plans (IK and the pad-only collision check of ``robot.plan_grasp``, which starts every
    plan from the rest pose) in one world; nothing moves.
    """
    world = build_world(obj, config)
    try:
        goal = carry_goal(obj, config)
        for k, (c1, c2) in enumerate(pairs):
            for theta in angles:
                grasp = Grasp(np.asarray(c1), np.asarray(c2), float(theta))
                if robot.plan_grasp(world, grasp.center, grasp.rotation, grasp.width, goal, config):
                    return k, float(theta)
        return None
    finally:
        world.close()


def choose_approach(obj: SimObject, c1: np.ndarray, c2: np.ndarray, angles: list[float],
                    config: SimConfig) -> float | None:
    """The first of ``angles`` (rad) at which the grasp ``c1``, ``c2`` (3,) is feasible, or None."""
    hit = first_feasible(obj, [(c1, c2)], angles, config)
    return None if hit is None else hit[1]


def grasp_and_carry(world: World, obj: SimObject, grasp: Grasp, config: SimConfig
                    ) -> tuple["robot.GraspPlan | None", bool, list]:
    """Plan ``grasp``, approach, close, carry the object to P and settle (before any ball).

    Returns the plan (None: infeasible, nothing moved), whether the object is held (see the
    module docstring) and the pads' pybullet contacts with it (``FINGER_JOINTS`` order).
    """
    import pybullet as p

    plan = robot.plan_grasp(world, np.asarray(grasp.center), grasp.rotation, grasp.width,
                            carry_goal(obj, config), config)
    if plan is None:
        return None, False, []
    robot.set_arm(world, plan.q_pre, FINGER_OPEN)
    robot.drive(world, [plan.q_pre, plan.q_grasp], config.approach_time, config)
    robot.close_fingers(world, plan.q_grasp, config)
    robot.drive(world, plan.carry, config.carry_time, config)
    robot.hold(world, plan.carry[-1], config.settle_time, config)
    lifted = world.object_pose()[2, 3] - obj.center_of_mass[2]
    touches = [p.getContactPoints(world.robot, world.obj, linkIndexA=j,
                                  physicsClientId=world.client) for j in FINGER_JOINTS]
    held = bool(all(touches) and lifted > 0.5 * (config.carry_height - grasp.center[2]))
    return plan, held, touches


def _knock(world: World, obj: SimObject, ball: int, ball_mass: float, reference: np.ndarray,
           retreat: float, pads: dict, config: SimConfig, snapshot: Snapshot | None
           ) -> TrialResult:
    """Let the ball (at rest on its ramp) roll into the held object and judge the grasp against
    its pose in the hand once settled, ``reference`` (4, 4; ``object_in_hand``)."""
    import pybullet as p

    c = world.client
    if snapshot:
        snapshot(world, "before", ball)
    steps = int(round(config.roll_timeout / config.time_step))
    impacted, impact = False, {}
    for _ in range(steps):
        p.stepSimulation(physicsClientId=c)
        contacts = p.getContactPoints(ball, world.obj, physicsClientId=c)
        if contacts:
            impacted, impact = True, _impact(world, obj, contacts)
            break
    slip = turn = 0.0
    failure = None
    if impacted:
        if snapshot:
            snapshot(world, "impact", ball)
        tol_turn = np.radians(config.turn_tolerance_deg)
        for _ in range(int(round(config.observe_time / config.time_step))):
            p.stepSimulation(physicsClientId=c)
            now = object_in_hand(world)
            moved, turned = pose_change(reference, now)
            slip, turn = max(slip, moved), max(turn, turned)
            if slip > config.slip_tolerance or turn > tol_turn:
                failure = failure_mode(reference, now, config)
                break
    if snapshot:
        snapshot(world, "after", ball)
    return TrialResult(ball_mass, True, True, impacted, failure is None, float(slip),
                       float(np.degrees(turn)), retreat, **impact, **pads, failure=failure)


def _impact(world: World, obj: SimObject, contacts) -> dict:
    """The deepest ball-object contact of ``contacts`` (pybullet's, ball as body A): its point on
    the object and the outward normal there, both in the object's starting frame (the
    ``impact_point`` and ``impact_normal`` of :class:`ContactRecord`)."""
    deepest = min(contacts, key=lambda cp: cp[8])
    point, normal = _in_mesh_frame(world.object_pose(), obj, np.asarray(deepest[6]),
                                   np.asarray(deepest[7]))
    return {"impact_point": point.tolist(), "impact_normal": normal.tolist()}


def _pad_contacts(world: World, obj: SimObject, touches: list) -> dict:
    """Per finger pad, from its pybullet contacts with the object (``touches``, in
    ``FINGER_JOINTS`` order, none empty), the normal-force weighted centroid of the points and
    the weighted mean outward normal, in the mesh's frame, and how many points there are (the
    ``pad_points``, ``pad_normals`` and ``pad_point_counts`` of :class:`ContactRecord`)."""
    pose = world.object_pose()
    points, normals = [], []
    for contacts in touches:
        force = np.array([max(cp[9], 0.0) for cp in contacts])
        weight = force / force.sum() if force.sum() > 0 else np.full(len(contacts), 1 / len(contacts))
        point = weight @ np.array([cp[6] for cp in contacts])
        normal = weight @ np.array([cp[7] for cp in contacts])  # on B (the object), towards A
        point, normal = _in_mesh_frame(pose, obj, point, normal)
        points.append(point.tolist())
        normals.append(normal.tolist())
    return {"pad_points": points, "pad_normals": normals,
            "pad_point_counts": [len(contacts) for contacts in touches]}


def _in_mesh_frame(pose: np.ndarray, obj: SimObject, point: np.ndarray, normal: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """A world point (3,) and direction (3,) on the object at ``pose`` (``World.object_pose``),
    in its starting frame (the direction made unit)."""
    normal = pose[:3, :3].T @ normal
    return pose[:3, :3].T @ (point - pose[:3, 3]) + obj.center_of_mass, normal / np.linalg.norm(normal)


def knock_path(world: World, obj: SimObject, grasp: Grasp, plan: "robot.GraspPlan",
               config: SimConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """The ball's path at P: the aim point (3,), the unit vector ``u`` (3,) towards the ball's
    start (it travels along -u) and where the ramp's run ends, m along ``u`` from the aim.

    The grasp frame at P is the planned one turned with the hand, so the fingers' half-turn
    alternative of ``robot.plan_grasp`` does not change the knock.
    """
    position, hand_now = robot.grasp_frame(world)
    frame = hand_now @ plan.rotation.T @ grasp.rotation
    x_axis, approach = frame[:, 0], frame[:, 2]
    center = position - plan.retreat * approach
    pose = world.object_pose()
    com = pose[:3, 3]
    nearest = center + np.dot(com - center, x_axis) * x_axis
    aim = nearest + config.aim_along_axis * x_axis - config.aim_below * _UP
    u = np.cross(_UP, x_axis)
    if np.linalg.norm(u) < DEGENERATE:
        u = frame[:, 1] - np.dot(frame[:, 1], _UP) * _UP
    u /= np.linalg.norm(u)
    side = np.dot(u, approach)
    if abs(side) > KNOCK_SIDE_TIE:
        u = -u if side > 0 else u
    elif np.dot(u, com - world.base) < 0:
        u = -u
    if config.knock_side == "near":
        u = -u
    verts = (obj.vertices - obj.center_of_mass) @ pose[:3, :3].T + com
    end = float(np.max((verts - aim) @ u)) + config.ramp_gap
    return aim, u, end


def object_in_hand(world: World) -> np.ndarray:
    """The object's pose (4, 4) in the frame of ``panda_grasptarget``.

    A knock reads it at every step, so it builds the rotations with pybullet's own conversion
    (61 microseconds a call, against 278 with scipy's). It judges the grasp and feeds nothing
    back into the simulation; ``World.object_pose`` keeps scipy's conversion because it places
    the ramp and the ball, where a change in the last bit can move a critical mass.
    """
    import pybullet as p

    c = world.client
    link_pos, link_quat = p.getLinkState(world.robot, robot.GRASP_LINK, computeForwardKinematics=True,
                                         physicsClientId=c)[4:6]
    base_pos, base_quat = p.getBasePositionAndOrientation(world.obj, physicsClientId=c)
    link, base, principal = (np.reshape(p.getMatrixFromQuaternion(q), (3, 3))
                             for q in (link_quat, base_quat, world.inertial))
    out = np.eye(4)
    # the object's frame (``World.object_pose``): the base's with its principal axes undone
    out[:3, :3] = link.T @ base @ principal.T
    out[:3, 3] = link.T @ (np.asarray(base_pos) - np.asarray(link_pos))
    return out


def failure_mode(reference: np.ndarray, now: np.ndarray, config: SimConfig) -> str:
    """How the object's pose in the hand, ``reference`` then ``now`` (4, 4; ``object_in_hand``),
    gave way: one of ``stablegrasp.sim.FAILURES`` (see the module docstring)."""
    moved, turned = pose_change(reference, now)
    if moved / config.slip_tolerance >= turned / np.radians(config.turn_tolerance_deg):
        return "slip"
    axis = Rotation.from_matrix(now[:3, :3] @ reference[:3, :3].T).as_rotvec()
    along = abs(np.dot(axis, _AXIS_IN_HAND))
    return "spin" if along >= np.sqrt(0.5) * np.linalg.norm(axis) else "tilt"


def pose_change(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (rad) between two poses (4, 4) (read at every step of a
    knock: the angle from the relative rotation's trace and skew part, no scipy)."""
    turn = a[:3, :3].T @ b[:3, :3]
    skew = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]])
    angle = np.arctan2(0.5 * np.sqrt(skew @ skew), 0.5 * (np.trace(turn) - 1.0))
    return float(np.linalg.norm(b[:3, 3] - a[:3, 3])), float(angle)
