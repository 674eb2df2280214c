"""The simulated robot: the pybullet world with its gymnasium env (`hil_sim.world`) and the
ROS 2 hardware-in-the-loop stand-in that speaks the robot's driver topics (`hil_sim.standin`).

Importing the package registers `MMQN/Exploration-v0` (hil_sim/world/__init__.py).
"""

from hil_sim.world import ENV_ID

__all__ = ["ENV_ID"]
