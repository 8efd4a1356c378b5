"""The critical ball mass of one grasp: bisection on the ball's mass, every trial a fresh world
restored to the same held object at P (``trial.carried``: the grasp and carry run once).

The first trial uses the upper bound of ``mass_bounds``: a grasp that does not hold the object
(or cannot be executed) has critical mass 0, one that survives the heaviest ball has the upper
bound. Otherwise the bracket [low, high] (survived, failed) halves until it is narrower than
``tolerance``, and the critical mass is its lower end: the heaviest ball seen survived; how the
grasp gave way is the failure of its upper end, the lightest ball seen to break it. A trial
is deterministic, so the same inputs give the same number.

The number is deterministic but not smooth: moving a contact by a nanometre can move it by a few
bisection steps (README, "critical-mass"). :func:`repeated_critical_masses` bisects a grasp
again with its contacts moved by a micrometre, and :func:`median_run` picks the run to report.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from tqdm import tqdm

from stablegrasp.grasp import Grasp
from stablegrasp.sim.scene import SimConfig, SimObject
from stablegrasp.sim.trial import ContactRecord, carried


@dataclass(frozen=True)
class CriticalMass(ContactRecord):
    """``critical_mass`` kg; ``held``: the grasp held the object before any ball; ``feasible``:
    the robot could execute it; ``impacted``: the heaviest ball (the first trial) touched
    the object; ``trials``: how many simulations it took; then (:class:`trial.ContactRecord`)
    where that ball first touched the object (the ball's path and the carry are the same at
    every mass, so it is where every ball strikes) and the pads' contacts (the same in every
    trial), and how the lightest ball that broke the grasp did it (None when no ball did)."""

    critical_mass: float
    held: bool
    feasible: bool
    impacted: bool
    trials: int


def resolution(config: SimConfig) -> float:
    """The width (kg) of the bracket the bisection ends on: a critical mass m below the upper
    bound means the grasp survived m and failed at a ball less than this much heavier, so two
    critical masses closer than this are not told apart."""
    low, high = (float(b) for b in config.mass_bounds)
    while high - low > config.tolerance:
        high = 0.5 * (low + high)
    return high - low


def critical_mass(obj: SimObject, grasp: Grasp, config: SimConfig) -> CriticalMass:
    """Bisect the ball's mass for ``grasp`` on ``obj`` (see the module docstring)."""
    low, high = (float(b) for b in config.mass_bounds)
    with carried(obj, grasp, config) as knock:
        first = knock(high)
        if not first.held:
            return CriticalMass(0.0, False, first.feasible, False, 1)
        seen = first.touches()
        if first.survived:
            return CriticalMass(high, True, True, first.impacted, 1, **seen)
        trials, failure = 1, first.failure
        while high - low > config.tolerance:
            mid = 0.5 * (low + high)
            result = knock(mid)
            trials += 1
            if result.survived:
                low = mid
            else:
                high, failure = mid, result.failure
    return CriticalMass(low, True, True, first.impacted, trials, **seen, failure=failure)


def moved_contacts(c1: np.ndarray, c2: np.ndarray, distance: float, gen: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``c1`` and ``c2`` (3,), each moved by ``distance`` (m) in a random direction of ``gen``."""
    step = gen.normal(size=(2, 3))
    step *= distance / np.linalg.norm(step, axis=1, keepdims=True)
    return np.asarray(c1, dtype=float) + step[0], np.asarray(c2, dtype=float) + step[1]


def repeated_critical_masses(obj: SimObject, grasp: Grasp, config: SimConfig, repeats: int,
                             distance: float, gen: np.random.Generator) -> list[CriticalMass]:
    """``repeats`` bisections of ``grasp`` on ``obj``: the first of the grasp as given, each
    other with both contacts moved by ``distance`` (m, :func:`moved_contacts` of ``gen``)."""
    grasps = [grasp] + [replace(grasp, c1=c1, c2=c2) for c1, c2 in
                        (moved_contacts(grasp.c1, grasp.c2, distance, gen)
                         for _ in range(repeats - 1))]
    return [critical_mass(obj, g, config) for g in
            tqdm(grasps, desc="critical mass", unit="run", disable=None if repeats > 1 else True)]


def median_run(masses) -> int:
    """The index of the run whose critical mass is the median of ``masses`` (the lower of the
    middle two for an even count; the first such run on a tie), so that the run reported is one
    that happened, taken whole."""
    return int(np.argsort(np.asarray(masses, dtype=float), kind="stable")[(len(masses) - 1) // 2])
