"""The critical-ball-mass experiment of the paper, in pybullet with a Franka Panda.

``scene`` builds one world (table, robot, object, ramp, ball), ``robot`` moves the arm and hand,
``trial`` runs one knock at one ball mass, ``critical_mass`` bisects the ball's mass, ``grasps``
makes the grasps the experiment compares and ``experiments`` is the ``simulate`` stage's logic.

The names the experiment's outputs are keyed by live here, so that a reader of those outputs
(the report) can share them without importing pybullet.
"""

#: The four grasps of every simulated test object (``experiments``).
GRASP_NAMES = ("network", "analytic_best", "intuitive", "random")
#: The ways a grasp gives way in the knock (``trial.TrialResult.failure``; see ``trial``'s
#: module docstring).
FAILURES = ("slip", "spin", "tilt")
