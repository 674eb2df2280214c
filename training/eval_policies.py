"""`mmqn eval`: policies side by side on held-out maps, with and without the shield.

Every policy sees the robot's perception pipeline; trained models are evaluated as they
ship, through their ONNX file and onnxruntime.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.core.config import ControllerConfig
from controller.policy.onnx_policy import QPolicy
from controller.policy.reactive import ReactivePolicy
from hil_sim.world.env import ALL_FAMILIES, EnvConfig, ExplorationEnv
from hil_sim.world.maps import HELDOUT_SEEDS
from training.evaluate import Policy, run_episode
from training.pipeline import ObservationPipeline


@dataclass(frozen=True)
class Candidate:
    name: str
    memory_frames: int
    make: object  # () -> Policy, a fresh one per episode
    commit_turns: bool = False   # drive it through the controller's turn commitment


def random_candidate(seed: int) -> Candidate:
    def make() -> Policy:
        rng = np.random.default_rng(seed)
        return lambda pipeline: int(rng.integers(3))
    return Candidate("random", 0, make)


def reactive_candidate() -> Candidate:
    def make() -> Policy:
        policy = ReactivePolicy()
        return lambda pipeline: policy.act(pipeline.perceiver.perception().ranges)
    return Candidate("reactive", 0, make)


def onnx_candidate(path: Path, commit_turns: bool = True) -> Candidate:
    """As the controller drives it: with the turn commitment (ControllerConfig's default),
    or without it, the bare greedy policy."""
    probe = QPolicy.load(path, _contract_for(path))
    memory = probe.metadata.memory_frames

    def make() -> Policy:
        return lambda pipeline: int(np.argmax(probe.q_values(pipeline.state)))
    suffix = "" if commit_turns else ", no commitment"
    return Candidate(f"{path.stem} (memory {memory}{suffix})", memory, make, commit_turns)


def _contract_for(path: Path):
    """The contract of the model's own memory size: eval compares models of any size. The
    file is read with the controller's own checks (a damaged file is one ModelError)."""
    from controller.errors import UserInputError
    from controller.policy.contract import ModelError, declared_metadata

    memory = declared_metadata(path).memory_frames
    try:
        return ControllerConfig(memory_frames=memory).expected_contract()
    except UserInputError as error:
        raise ModelError(f"{path}: metadata memory_frames {memory}: no controller config takes it ({error})") from None


def evaluate(candidates: list[Candidate], episodes: int, steps: int, families: tuple[str, ...] = ALL_FAMILIES,
             seed: int = 0) -> list[dict]:
    env = ExplorationEnv(EnvConfig(families=families, map_seeds=HELDOUT_SEEDS, max_episode_steps=steps))
    rows = []
    try:
        for candidate in candidates:
            pipeline = ObservationPipeline(candidate.memory_frames,
                                           ControllerConfig(memory_frames=candidate.memory_frames),
                                           env.config.world.ir.max_range)
            for use_shield in (False, True):
                results = []
                for k in range(episodes):
                    results.append(run_episode(env, pipeline, candidate.make(), seed=seed + k,
                                               map_seed=HELDOUT_SEEDS[k % len(HELDOUT_SEEDS)],
                                               family=families[k % len(families)], steps=steps,
                                               use_shield=use_shield,
                                               commit_turns=candidate.commit_turns).row())
                rows.append({"policy": candidate.name, "shield": use_shield, "episodes": episodes,
                             **{key: float(np.mean([r[key] for r in results])) for key in results[0]}})
    finally:
        env.close()
    return rows
