"""`mmqn eval`: policies side by side on held-out maps, with and without the shield.

Every policy sees the robot's perception pipeline; trained models are evaluated as they
ship, through their ONNX file and onnxruntime. The baselines: random; the hand rules, which
read only that perception (controller/policy/reactive.py, controller/policy/hand_rules.py);
and the frontier ceiling, sim-only: it sees the true pose (training/frontier.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.core.config import ControllerConfig
from controller.policy.hand_rules import CoverageArbiter, WallFollower
from controller.policy.onnx_policy import QPolicy
from controller.policy.place_input import PlaceInput
from controller.policy.reactive import ReactiveConfig, ReactivePolicy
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
    kind: str = "learned"        # "random", "hand rule" (the ratio's best), "ceiling" (sim-only)
    shield_modes: tuple[bool, ...] = (False, True)   # run without the shield, then behind it
    place_input: PlaceInput | None = None   # a model's declared place input, fed from drifted odometry


def random_candidate(seed: int) -> Candidate:
    def make() -> Policy:
        rng = np.random.default_rng(seed)
        return lambda pipeline: int(rng.integers(3))
    return Candidate("random", 0, make, kind="random")


def reactive_candidate(latch: bool = True) -> Candidate:
    """The reactive rule: latched (keeps its turn while blocked, ReactivePolicy's default) or
    re-deciding its turn every step."""
    def make() -> Policy:
        policy = ReactivePolicy(ReactiveConfig(latch=latch))
        return lambda pipeline: policy.act(pipeline.perceiver.perception().ranges)
    return Candidate(f"reactive ({'latched' if latch else 're-deciding'})", 0, make, kind="hand rule")


class _HandRule:
    """A hand rule as training.evaluate's Policy and Driven: it reads the fused ranges and the IR."""

    def __init__(self, rule: WallFollower | CoverageArbiter) -> None:
        self.rule = rule

    def __call__(self, pipeline: ObservationPipeline) -> int:
        return self.rule.act(pipeline.perceiver.perception().ranges, pipeline.perceiver.ir)

    def driven(self, action: int) -> None:
        self.rule.driven(action)


def wall_follower_candidate() -> Candidate:
    return Candidate("wall follower (right)", 0, lambda: _HandRule(WallFollower()), kind="hand rule")


def coverage_arbiter_candidate() -> Candidate:
    return Candidate("arbiter (spiral/wall/bounce)", 0, lambda: _HandRule(CoverageArbiter()), kind="hand rule")


def frontier_candidate() -> Candidate:
    from training.frontier import FrontierExplorer

    return Candidate("frontier ceiling (sim, true pose)", 0, FrontierExplorer, kind="ceiling", shield_modes=(True,))


def baseline_candidates() -> list[Candidate]:
    """Every baseline `mmqn eval` runs, in the table's order."""
    return [random_candidate(0), reactive_candidate(latch=False), reactive_candidate(), wall_follower_candidate(),
            coverage_arbiter_candidate(), frontier_candidate()]


def onnx_candidate(path: Path, commit_turns: bool = True) -> Candidate:
    """As the controller drives it: with the turn commitment (ControllerConfig's default),
    or without it, the bare greedy policy."""
    probe = QPolicy.load(path, _contract_for(path))
    memory, place = probe.metadata.memory_frames, probe.metadata.place

    def make() -> Policy:
        return lambda pipeline: int(np.argmax(probe.q_values(pipeline.state)))
    suffix = ("" if place is None else f", place {place.cells}x{place.cells}") + \
        ("" if commit_turns else ", no commitment")
    return Candidate(f"{path.stem} (memory {memory}{suffix})", memory, make, commit_turns, place_input=place)


def _contract_for(path: Path):
    """The contract of the model's own memory size: eval compares models of any size. The
    file is read with the controller's own checks (a damaged file is one ModelError)."""
    from controller.errors import UserInputError
    from controller.policy.contract import ModelError, declared_metadata

    declared = declared_metadata(path)
    memory = declared.memory_frames
    try:
        return ControllerConfig(memory_frames=memory, place_input=declared.place).expected_contract()
    except UserInputError as error:
        raise ModelError(f"{path}: metadata memory_frames {memory}: no controller config takes it ({error})") from None


def evaluate(candidates: list[Candidate], episodes: int, steps: int, families: tuple[str, ...] = ALL_FAMILIES,
             seed: int = 0, map_seeds: range = HELDOUT_SEEDS, map_start: bool = False) -> list[dict]:
    """Every candidate on the same maps and starts; map_seeds: the held-out ones (tune on others).
    Starts are random free poses drawn from each episode's seed, or with `map_start` each map's own
    start (where the HIL stand-in puts the robot: the HIL exploration test's case)."""
    env = ExplorationEnv(EnvConfig(families=families, map_seeds=map_seeds, max_episode_steps=steps,
                                   random_start=not map_start))
    rows = []
    try:
        for candidate in candidates:
            pipeline = ObservationPipeline(candidate.memory_frames,
                                           ControllerConfig(memory_frames=candidate.memory_frames,
                                                            place_input=candidate.place_input),
                                           env.config.world.ir.max_range)
            for use_shield in candidate.shield_modes:
                results = []
                for k in range(episodes):
                    results.append(run_episode(env, pipeline, candidate.make(), seed=seed + k,
                                               map_seed=map_seeds[k % len(map_seeds)],
                                               family=families[k % len(families)], steps=steps,
                                               use_shield=use_shield,
                                               commit_turns=candidate.commit_turns).metrics())
                rows.append({"policy": candidate.name, "shield": use_shield, "episodes": episodes,
                             "kind": candidate.kind, **summarise(results)})
    finally:
        env.close()
    return with_ratios(rows)


def summarise(results: list[dict]) -> dict:
    """Means over the episodes; a figure some episodes lack is the mean of those that have it
    (None where none has). left_start_room is the share of the runs on maps of more than one
    room that left their start room, left_start_room_s the mean time of those that did."""
    out: dict = {}
    for key in results[0]:
        values = [r[key] for r in results if r[key] is not None]
        if key in ("left_start_room", "left_start_room_s"):
            values = [r[key] for r in results if r["rooms_on_map"] > 1 and r[key] is not None]
        out[key] = float(np.mean(values)) if values else None
    out["multi_room_episodes"] = sum(r["rooms_on_map"] > 1 for r in results)
    return out


def with_ratios(rows: list[dict]) -> list[dict]:
    """Each row's coverage over the best hand rule's behind the shield (same maps and starts) and
    over the frontier ceiling's behind the shield; None where that row is not in the table."""
    def best(kind: str) -> float | None:
        values = [r["coverage"] for r in rows if r["kind"] == kind and r["shield"]]
        return max(values) if values else None
    hand, ceiling = best("hand rule"), best("ceiling")
    for r in rows:
        r["coverage_vs_best_hand_rule"] = r["coverage"] / hand if hand else None
        r["coverage_vs_ceiling"] = r["coverage"] / ceiling if ceiling else None
    return rows
