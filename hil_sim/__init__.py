"""The simulated world: pybullet robot, sensors, maps, and the gymnasium env.

Importing the package registers `MMQN/Exploration-v0`.
"""

import gymnasium as _gym

ENV_ID = "MMQN/Exploration-v0"

if ENV_ID not in _gym.registry:
    _gym.register(id=ENV_ID, entry_point="hil_sim.env:ExplorationEnv")
