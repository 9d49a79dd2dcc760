"""How far real data may stray from a robot's model before asqrl clips, or looks elsewhere.

Plain numbers, in a module that imports nothing, so the command line can show them as its defaults without
loading numpy.
"""

#: rad (m for a prismatic joint): how far a recorded reading may pass a URDF limit and be clipped (with a warning)
LIMIT_TOLERANCE = 0.01
#: m: how near a goal point a pool trajectory must end to count as reaching it
GOAL_TOLERANCE = 0.05
