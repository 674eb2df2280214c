"""Several envs stepped together, in worker processes or in this one: gymnasium's vector envs
behind one function, so training and the benchmarks need not import gymnasium themselves."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym

from hil_sim.world import ENV_ID


def vector_env(factories: Sequence[Callable[[], gym.Env]], *, asynchronous: bool = True,
               same_step_autoreset: bool = False) -> gym.vector.VectorEnv:
    """One env per factory. asynchronous: each in its own worker process (AsyncVectorEnv), else
    stepped one after the other here (SyncVectorEnv). same_step_autoreset: a finished episode's
    env resets inside the step that ended it (gymnasium's AutoresetMode.SAME_STEP)."""
    kind = gym.vector.AsyncVectorEnv if asynchronous else gym.vector.SyncVectorEnv
    if same_step_autoreset:
        return kind(list(factories), autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    return kind(list(factories))


def default_env() -> gym.Env:
    """MMQN/Exploration-v0 with its default configuration."""
    return gym.make(ENV_ID)
