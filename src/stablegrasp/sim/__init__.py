"""The critical-ball-mass experiment of the paper, in pybullet with a Franka Panda.

``scene`` builds one world (table, robot, object, ramp, ball), ``robot`` moves the arm and hand,
``trial`` runs one knock at one ball mass, ``critical_mass`` bisects the ball's mass, ``grasps``
makes the grasps the experiment compares and ``experiments`` is the ``simulate`` stage's logic.
"""
