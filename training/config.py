"""Training configuration: the paper's values where it gives them, ours where it does not.

Every value is on the `mmqn train` command line (one flag per field) and checked before
any work starts; docs/training.md gives the reasons.
"""

from __future__ import annotations

import enum
import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields

from controller import validation
from controller.core.config import ControllerConfig
from controller.errors import UserInputError
from controller.learning.reward import RewardConfig
from controller.perception.fusion import PerceptionConfig
from controller.perception.stack import MEMORY_SIZES
from controller.policy.place_input import MAX_PLACE_CELLS, PlaceInput
from hil_sim.world.env import ALL_FAMILIES


class TrainConfigError(UserInputError):
    pass


class LoopMode(enum.Enum):
    """How acting and learning share the machine (training/train.py, training/actor.py)."""
    SYNC = "sync"             # one step at a time: act, step the env while updating, store
    PIPELINED = "pipelined"   # the env's worker acts whole chunks while the learner updates


@dataclass(frozen=True)
class TrainConfig:
    # the paper
    memory_frames: int = 5                 # short-term memory n; the state is 80 * max(n, 1) wide
    hidden: tuple[int, ...] = (512, 256)   # MLP 80n -> 512 -> 256 -> 3, ReLU
    replay_size: int = 10_000              # long-term memory: the latest 10,000 transitions
    epsilon_start: float = 1.0
    epsilon_end: float = 0.1
    epsilon_anneal_steps: int = 5_000
    # what makes DQN reliable and the paper leaves open
    total_steps: int = 100_000
    gamma: float = 0.99                    # 5 Hz: a 100-step (20 s) horizon: escaping a dead end pays
    learning_rate: float = 2.5e-4
    batch_size: int = 32
    learning_starts: int = 1_000
    train_every: int = 1
    target_update_every: int = 1_000       # hard copy, in env steps
    huber_delta: float = 1.0
    double_dqn: bool = False               # choose a' with the online net, value it with the target
    n_step: int = 1                        # rewards summed over n steps before bootstrapping
    turn_commitment: bool = True           # as the controller drives (controller.policy.onnx_policy.commit_turn)
    # The reward's "closer than 0.5 m" looks here (controller/learning/reward.py).
    proximity_columns: tuple[int, ...] = (0, 80)
    side_distance: float = 0.0             # and outside them, closer than this is penalised (0: never)
    new_cell_reward: float = 0.0           # per 0.25 m cell first visited in the episode (0: the paper's reward)
    # Place memory (issue 16): a place_cells x place_cells crop of the visit memory fed after the
    # stack (0: frames only, the paper's), kept from odometry drifted by odom_drift x Kobuki's
    # (hil_sim/world/odometry.py); visit_reward pays for cells new to that memory (docs/reward.md).
    place_cells: int = 0
    visit_reward: float = 0.0
    odom_drift: float = 1.0
    grad_clip: float = 10.0
    # The loop (docs/training.md, Throughput): "sync" or "pipelined"; a pipelined actor runs
    # pipeline_chunk steps with the weights it was sent while the learner makes those steps' updates.
    loop: str = "sync"
    pipeline_chunk: int = 50
    # the world
    families: tuple[str, ...] = ALL_FAMILIES
    max_episode_steps: int = 1_000
    seed: int = 0
    # bookkeeping
    eval_every: int = 25_000
    eval_episodes: int = 4
    eval_steps: int = 500
    checkpoint_every: int = 10_000
    log_every: int = 1_000                 # progress-bar refresh of loss and epsilon, in steps

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            validation.fail(self, name, expected, TrainConfigError, qualified=False)

        if self.memory_frames not in MEMORY_SIZES:
            fail("memory_frames", f"one of {MEMORY_SIZES}")
        if not self.hidden or any(not isinstance(h, int) or h < 1 for h in self.hidden):
            fail("hidden", "a non-empty list of layer widths >= 1")
        validation.integer_at_least(self, 1, "replay_size", "total_steps", "batch_size", "train_every",
                                    "target_update_every", "max_episode_steps", "eval_episodes", "eval_steps",
                                    "checkpoint_every", "log_every", "epsilon_anneal_steps", "n_step",
                                    error=TrainConfigError, qualified=False)
        validation.integer_at_least(self, 0, "learning_starts", "eval_every", "seed",
                                    error=TrainConfigError, qualified=False)
        if not (math.isfinite(self.gamma) and 0.0 <= self.gamma < 1.0):
            fail("gamma", "a discount in [0, 1)")
        validation.positive(self, "learning_rate", "huber_delta", "grad_clip", error=TrainConfigError,
                            qualified=False)
        validation.probability(self, "epsilon_start", "epsilon_end", error=TrainConfigError, qualified=False)
        if self.replay_size < self.batch_size:
            fail("replay_size", f">= batch_size ({self.batch_size}): a batch is drawn from the replay")
        if self.learning_starts < self.batch_size:
            fail("learning_starts", f">= batch_size ({self.batch_size})")
        c = self.proximity_columns
        if not (len(c) == 2 and all(isinstance(v, int) for v in c) and 0 <= c[0] < c[1] <= PerceptionConfig().columns):
            fail("proximity_columns", f"two column indices START END, 0 <= START < END <= {PerceptionConfig().columns}")
        if not (math.isfinite(self.side_distance) and 0.0 <= self.side_distance <= RewardConfig().obstacle_distance):
            fail("side_distance", f"metres in [0, {RewardConfig().obstacle_distance}]")
        if not (math.isfinite(self.new_cell_reward) and self.new_cell_reward >= 0.0):
            fail("new_cell_reward", "a finite reward >= 0 per newly visited cell")
        cells = self.place_cells
        if not isinstance(cells, int) or isinstance(cells, bool) or not (
                cells == 0 or (cells % 2 == 1 and 1 <= cells <= MAX_PLACE_CELLS)):
            fail("place_cells", f"0 (no place input) or an odd number of cells in [1, {MAX_PLACE_CELLS}]")
        if not (math.isfinite(self.visit_reward) and self.visit_reward >= 0.0):
            fail("visit_reward", "a finite reward >= 0 per newly visited place cell")
        if self.visit_reward > 0.0 and cells == 0:
            fail("visit_reward", "0 without a place input (place_cells 0): a reward for new ground the policy "
                 "cannot see is not Markov (docs/reward.md)")
        if not (math.isfinite(self.odom_drift) and 0.0 <= self.odom_drift <= 100.0):
            fail("odom_drift", "a factor in [0, 100] of the Kobuki-class drift model")
        if self.loop not in {m.value for m in LoopMode}:
            fail("loop", f"one of {[m.value for m in LoopMode]}")
        validation.integer_at_least(self, 1, "pipeline_chunk", error=TrainConfigError, qualified=False)
        if self.loop == LoopMode.PIPELINED.value and self.learning_starts < self.pipeline_chunk + self.batch_size:
            fail("learning_starts", f">= pipeline_chunk + batch_size ({self.pipeline_chunk + self.batch_size}) with "
                 "the pipelined loop: its updates draw from the steps before the chunk in flight")
        if not self.families or any(f not in ALL_FAMILIES for f in self.families):
            fail("families", f"a non-empty subset of {list(ALL_FAMILIES)}")

    @property
    def reward(self) -> RewardConfig:
        return RewardConfig(proximity_columns=(int(self.proximity_columns[0]), int(self.proximity_columns[1])),
                            side_distance=float(self.side_distance),
                            new_cell_reward=float(self.new_cell_reward),
                            visit_reward=float(self.visit_reward))

    @property
    def loop_mode(self) -> LoopMode:
        return LoopMode(self.loop)

    @property
    def place_input(self) -> PlaceInput | None:
        """The place input the model is trained with (VisitConfig's defaults but the crop's size)."""
        return PlaceInput(cells=self.place_cells) if self.place_cells else None

    def controller_config(self) -> ControllerConfig:
        """The controller this model is trained for: its memory size and place input."""
        return ControllerConfig(memory_frames=self.memory_frames, place_input=self.place_input)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @property
    def hash(self) -> str:
        return hashlib.sha256(self.to_json().encode()).hexdigest()

    @classmethod
    def from_json(cls, text: str) -> TrainConfig:
        raw = json.loads(text)
        known = {f.name for f in fields(cls)}
        unknown = set(raw) - known
        if unknown:
            raise TrainConfigError(f"training config keys {sorted(unknown)}: expected only {sorted(known)}")
        for key in ("hidden", "families", "proximity_columns"):
            if key in raw:
                raw[key] = tuple(raw[key])
        return cls(**raw)
