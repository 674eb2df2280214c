"""The simulated world: grid maps, the pybullet robot, its sensors and battery, the dock,
sensor faults, coverage, and the gymnasium env. The only place pybullet and gymnasium are
imported (import-linter contracts in pyproject.toml).

Importing the package registers `MMQN/Exploration-v0`.
"""

import gymnasium as _gym

ENV_ID = "MMQN/Exploration-v0"

if ENV_ID not in _gym.registry:
    _gym.register(id=ENV_ID, entry_point="hil_sim.world.env:ExplorationEnv")
