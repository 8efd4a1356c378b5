"""Quasi-static probes of a simulated grasp: what it resists, measured, to set beside the model.

The knock tests a grasp with one impact; the model (``mechanics``) states limits. A probe holds
the object at P as a trial does (``trial.grasp_and_carry``), keeps the arm still and ramps one
external load on the object slowly, until the object moves in the hand past a small tolerance.
That is the simulator's own answer to a question the model also answers
(``mechanics.wrench_capacity``), so the two can be compared directly: how well pybullet's
friction and torsional friction implement the model's mu and k.
"""

from __future__ import annotations

import numpy as np

from stablegrasp.grasp import Grasp
from stablegrasp.sim import robot
from stablegrasp.sim.scene import SimConfig, SimObject, build_world
from stablegrasp.sim.trial import grasp_and_carry, object_in_hand, pose_change

#: The object has given way once it turns this much (degrees) or moves this far (m) in the hand.
PROBE_TURN_DEG = 2.0
PROBE_SLIP = 0.002


def torsion_capacity(obj: SimObject, grasp: Grasp, config: SimConfig, max_torque: float = 3.0,
                     ramp_time: float = 1.5) -> float | None:
    """The torque (N m) about the grasp axis at which the held object gives way in the hand.

    The torque is ramped linearly from 0 to ``max_torque`` over ``ramp_time`` s while the arm
    holds still; the object gives way when it turns more than ``PROBE_TURN_DEG`` or moves more
    than ``PROBE_SLIP`` in the hand's frame. None: it held the whole ramp. Raises ValueError
    when the grasp is infeasible or the object is not held.
    """
    import pybullet as p

    world = build_world(obj, config)
    try:
        plan, held, _ = grasp_and_carry(world, obj, grasp, config)
        if plan is None or not held:
            raise ValueError("the grasp is infeasible or does not hold the object")
        reference = object_in_hand(world)
        axis = robot.grasp_frame(world)[1][:, 0]
        steps = max(1, int(round(ramp_time / config.time_step)))
        for i in range(1, steps + 1):
            torque = max_torque * i / steps
            p.applyExternalTorque(world.obj, -1, (torque * axis).tolist(), p.WORLD_FRAME,
                                  physicsClientId=world.client)
            robot.hold(world, plan.carry[-1], config.time_step, config)
            moved, turned = pose_change(reference, object_in_hand(world))
            if moved > PROBE_SLIP or np.degrees(turned) > PROBE_TURN_DEG:
                return float(torque)
        return None
    finally:
        world.close()
