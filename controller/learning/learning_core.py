"""The learning half of on-robot learning: transitions, replay, DQN updates, swaps, rollbacks.

`LearningCore` is single-threaded and deterministic: the runtime (controller/learning/runtime.py) calls
it inline (synchronous mode) or from its worker thread. It owns the replay, the learner and
the models; the control thread only ever receives finished, checked QPolicy objects through
the `offer` callback. Its whole state goes into a checkpoint (`get_state` / `set_state`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from controller.core.config import ControllerConfig
from controller.core.controller import StepSample
from controller.learning.learner import LearnerConfig, NumpyDQN, Weights
from controller.learning.model_swap import SwapConfig, build_candidate, default_max_abs_q, try_candidate
from controller.learning.replay import Batch, FrameReplay
from controller.learning.reward import RewardConfig, nearest_obstacle, reward, trained_reward
from controller.learning.trial import CANDIDATE, GOOD, PerformanceWatch
from controller.perception.fusion import PerceptionConfig, perceive
from controller.policy.onnx_policy import EpsilonSchedule, PolicyConfig, QPolicy

STATE_VERSION = 2   # 2: the interleaved trial (1: a before/after window)


@dataclass(frozen=True)
class OnlineConfig:
    """Training's values (training/config.py) where a robot continues as it was trained; ours
    where it starts from trained weights (docs/online_learning.md gives the reasons)."""
    replay_size: int = 10_000           # the paper's long-term memory
    batch_size: int = 32
    learning_starts: int = 300          # transitions before the first update (training: 1,000 from scratch)
    train_every: int = 1                # updates per transition
    target_update_every: int = 1_000    # updates between target syncs
    swap_every: int = 500               # updates between candidate models
    max_backlog: int = 25               # asynchronous mode: transitions queued beyond this get no update
    # The trained model ended its training at the schedule's end, 0.1: continue there, not at 1.0.
    epsilon: EpsilonSchedule = field(default_factory=lambda: EpsilonSchedule(0.1, 0.1, 0))
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    swap: SwapConfig = field(default_factory=SwapConfig)
    reward: RewardConfig | None = None  # None: the reward the model was trained with (reward.trained_reward)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    seed: int = 0                       # the replay's sampling RNG (the controller's RNG is its own)

    def __post_init__(self) -> None:
        for name in ("replay_size", "batch_size", "learning_starts", "train_every", "target_update_every",
                     "swap_every", "max_backlog", "seed"):
            value = getattr(self, name)
            low = 0 if name in ("seed", "train_every") else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"OnlineConfig.{name} = {value!r}: expected an integer >= {low}")
        if self.learning_starts < self.batch_size:
            raise ValueError(f"OnlineConfig.learning_starts = {self.learning_starts}: expected >= batch_size "
                             f"({self.batch_size})")
        if self.replay_size < self.learning_starts:
            raise ValueError(f"OnlineConfig.replay_size = {self.replay_size}: expected >= learning_starts "
                             f"({self.learning_starts})")

    def summary(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if not isinstance(v, dict)}


def nearest_range(depth: np.ndarray, ir: np.ndarray, cfg: PerceptionConfig, reward_cfg: RewardConfig) -> float:
    """The reward's distance, as hil_sim/world/env.py computes it: on the unfiltered fusion."""
    return nearest_obstacle(perceive(depth, ir, cfg).ranges, reward_cfg)


def transition_reward(action: int, sample: StepSample, perception: PerceptionConfig, cfg: RewardConfig) -> float:
    """The reward (docs/design.md §1; controller/learning/reward.py, training's) for `action`, given where it led:
    with a place input, the visit reward for the cell it arrived in (none without odometry)."""
    assert sample.depth is not None and sample.ir is not None
    return reward(action, nearest_range(sample.depth, sample.ir, perception, cfg), sample.contact, cfg,
                  visit_weight=sample.visit_weight)


def largest_reward(cfg: RewardConfig, place: bool) -> float:
    """The largest |reward| of one step: a visit bonus (only paid with a place input) adds to any
    but the collision's."""
    visit = cfg.visit_reward if place else 0.0
    return max(abs(cfg.collision_penalty), *(max(abs(r), abs(r + visit)) for r in
                                             (cfg.obstacle_penalty, cfg.turn_penalty, cfg.forward_reward)))


def _copy(weights: Weights) -> Weights:
    return [(np.array(w, dtype=np.float32), np.array(b, dtype=np.float32)) for w, b in weights]


class ShadowRing:
    """The latest transitions as stacked states: what a candidate is evaluated on."""

    def __init__(self, size: int, width: int) -> None:
        self.states = np.zeros((size, width), np.float32)
        self.next_states = np.zeros((size, width), np.float32)
        self.actions = np.zeros(size, np.int64)
        self.rewards = np.zeros(size, np.float32)
        self.count = 0

    def add(self, state: np.ndarray, action: int, r: float, next_state: np.ndarray) -> None:
        i = self.count % len(self.actions)
        self.states[i], self.actions[i], self.rewards[i], self.next_states[i] = state, action, r, next_state
        self.count += 1

    def batch(self) -> Batch:
        n = min(self.count, len(self.actions))
        return Batch(self.states[:n], self.actions[:n], self.rewards[:n], self.next_states[:n],
                     np.zeros(n, np.float32))

    def get_state(self) -> dict[str, np.ndarray]:
        return {"shadow.states": self.states.copy(), "shadow.next_states": self.next_states.copy(),
                "shadow.actions": self.actions.copy(), "shadow.rewards": self.rewards.copy(),
                "shadow.count": np.array(self.count, np.int64)}

    def set_state(self, arrays: dict[str, np.ndarray]) -> None:
        """A ring of another size (a changed shadow_size) starts empty: it refills in that many steps."""
        if any(np.shape(arrays[f"shadow.{n}"]) != getattr(self, n).shape for n in ("states", "next_states")):
            return
        for name in ("states", "next_states", "actions", "rewards"):
            getattr(self, name)[...] = arrays[f"shadow.{name}"]
        self.count = int(arrays["shadow.count"])


Offer = Callable[[QPolicy, str], None]


class LearningCore:
    def __init__(self, config: OnlineConfig, controller: ControllerConfig, base: QPolicy, weights: Weights,
                 offer: Offer, logger: logging.Logger) -> None:
        self.config = config
        self.perception = controller.perception
        self.contract = controller.expected_contract()
        self.base = base
        self.offer = offer
        self.log = logger
        place = controller.place_input   # its crop follows the stack in every state (place_feed.py)
        self.replay = FrameReplay(config.replay_size, controller.memory_frames, controller.perception.columns,
                                  extra_width=0 if place is None else place.width)
        self._stack_width = self.replay.frames_per_state * self.replay.columns
        self.learner = NumpyDQN(_copy(weights), config.learner)
        self.rng = np.random.default_rng(config.seed)
        self.shadow = ShadowRing(config.swap.shadow_size, base.width)
        self.watch = PerformanceWatch(config.swap)
        self.reward = config.reward if config.reward is not None else trained_reward(base.metadata.training_config)
        largest = largest_reward(self.reward, place is not None)
        self.max_abs_q = default_max_abs_q(config.swap, largest, config.learner.gamma)
        self.good, self.good_weights, self.good_at = base, _copy(weights), -1   # -1: the base model
        self.candidate: QPolicy | None = None       # the model on trial, with its weights and update count
        self.candidate_weights: Weights = []
        self.candidate_at = -1
        self.prev_action: int | None = None         # the newest replay frame's action, awaiting its outcome
        self.prev_vetoed = False
        self.prev_model: str | None = None          # the model id that chose prev_action
        self.prev_state: np.ndarray | None = None
        self.counters = dict.fromkeys(("transitions", "updates", "swaps", "rollbacks", "refused",
                                       "skipped_updates", "episodes"), 0)
        self.last_candidate = 0                     # update count of the last candidate tried
        self.loss = math.nan
        self.reason = ""

    @property
    def deployed(self) -> QPolicy:
        """The model that should drive now: the candidate in its turns of a trial, else the last good one."""
        if self.candidate is not None and self.watch.driving == CANDIDATE:
            return self.candidate
        return self.good

    def arm_of(self, model_id: str | None) -> int | None:
        """GOOD or CANDIDATE for the model that drove a transition; None outside a trial or for another model."""
        if self.candidate is None:
            return None
        if model_id is None:          # synchronous callers: the model offered is the one that drove
            return self.watch.driving
        ids = (self.good.model_id, self.candidate.model_id)
        if ids[0] == ids[1]:
            return self.watch.driving if model_id == ids[0] else None
        return GOOD if model_id == ids[0] else CANDIDATE if model_id == ids[1] else None

    # -- transitions ---------------------------------------------------------------------

    def on_sample(self, sample: StepSample, state: np.ndarray | None, update: bool = True,
                  model_id: str | None = None) -> None:
        """One control step, `model_id` the model that drove it: close the pending transition,
        open the next, then learn. `state` is what the network was fed: the scaled stack, then
        the place input if the model has one."""
        if not sample.learning or sample.frame is None or state is None:
            self.prev_action, self.prev_state = None, None   # a fault or a pause ends the episode
            return
        n = self._stack_width
        frame, extra = state[n - self.perception.columns:n], (state[n:] if self.replay.extra_width else None)
        if self.prev_action is not None:
            assert self.prev_state is not None
            r = transition_reward(self.prev_action, sample, self.perception, self.reward)
            self.replay.add(self.prev_action, r, frame, False, extra)   # the robot never ends in a terminal state
            self.shadow.add(self.prev_state, self.prev_action, r, state)
            self.counters["transitions"] += 1
            self.observe(r, self.prev_vetoed, sample.collision, self.arm_of(self.prev_model))
            if update:
                self._learn()
            else:
                self.counters["skipped_updates"] += self.config.train_every
        elif sample.action is not None:
            self.replay.start_episode(frame, extra)
            self.counters["episodes"] += 1
        if sample.action is None:          # backing off, docking: not the policy's, the chain breaks
            self.prev_action, self.prev_state = None, None
        else:
            self.prev_action, self.prev_vetoed, self.prev_state = sample.action, sample.vetoed, state
            self.prev_model = model_id

    def _learn(self) -> None:
        cfg, c = self.config, self.counters
        if c["transitions"] < cfg.learning_starts:
            return
        for _ in range(cfg.train_every):
            self.loss = self.learner.update(self.replay.sample(cfg.batch_size, self.rng))
            c["updates"] += 1
            if c["updates"] % cfg.target_update_every == 0:
                self.learner.sync_target()
        if c["updates"] - self.last_candidate >= cfg.swap_every and self.watch.ready_for_swap:
            self._try_swap()

    # -- swaps and rollbacks -------------------------------------------------------------

    def _try_swap(self) -> None:
        c = self.counters
        self.last_candidate = c["updates"]
        weights = _copy(self.learner.online)
        candidate, why = try_candidate(weights, self.deployed, self.base.metadata, self.contract, c["updates"],
                                       self.shadow.batch(), self.config.learner.gamma, self.max_abs_q,
                                       self.config.swap, self.config.policy, self.log)
        if candidate is None:
            c["refused"] += 1
            self._say(logging.WARNING, why)
            return
        self.candidate, self.candidate_weights, self.candidate_at = candidate, weights, c["updates"]
        c["swaps"] += 1
        self.watch.swapped()
        self._say(logging.INFO, f"swapped in {why}; on trial against {self.good.model_id}")
        self.offer(candidate, self.reason)

    def observe(self, r: float, vetoed: bool, collision: bool, arm: int | None) -> None:
        """One transition for the trial, driven by `arm`: the next turn, or the verdict, when due."""
        turn_ended = self.watch.record(r, vetoed, collision, arm)
        verdict = self.watch.verdict()
        if verdict is not None:
            self._judge_trial(*verdict)
        elif turn_ended:
            self.offer(self.deployed, self.reason)

    def _judge_trial(self, outcome: str, why: str) -> None:
        assert self.candidate is not None
        candidate, weights, built_at = self.candidate, self.candidate_weights, self.candidate_at
        self.candidate, self.candidate_weights, self.candidate_at = None, [], -1
        if outcome == "keep":
            self.good, self.good_weights, self.good_at = candidate, weights, built_at
            self._say(logging.INFO, f"model {candidate.model_id} kept: {why}")
            self.offer(self.good, self.reason)
            return
        self.counters["rollbacks"] += 1
        self.last_candidate = self.counters["updates"]   # the next candidate gets swap_every updates from here
        # Back to the good weights; Adam's moments stay: zeroing them without restarting the bias
        # correction would make the next steps about 3x larger, not smaller.
        for group in (self.learner.online, self.learner.target):
            for (w, b), (gw, gb) in zip(group, self.good_weights, strict=False):
                w[...], b[...] = gw, gb
        self._say(logging.WARNING, f"rolled back {candidate.model_id} -> {self.good.model_id}: {why}")
        self.offer(self.good, self.reason)

    def _say(self, level: int, text: str) -> None:
        self.reason = text
        self.log.log(level, "online learning: %s", text)

    # -- checkpoint state ----------------------------------------------------------------

    def get_state(self) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
        online = self.shadow.get_state()
        watch_arrays, watch_meta = self.watch.get_state()
        online.update(watch_arrays)
        for name, weights in (("good", self.good_weights), ("candidate", self.candidate_weights)):
            for i, (w, b) in enumerate(weights):     # no candidate weights outside a trial
                online[f"{name}.fc{i}.weight"], online[f"{name}.fc{i}.bias"] = w.copy(), b.copy()
        if self.prev_state is not None:
            online["prev_state"] = self.prev_state.copy()
        meta = {"version": STATE_VERSION, "counters": dict(self.counters), "last_candidate": self.last_candidate,
                "rng": self.rng.bit_generator.state, "prev_action": self.prev_action,
                "prev_vetoed": self.prev_vetoed, "prev_model": self.prev_model, "good_at": self.good_at,
                "candidate_at": None if self.candidate is None else self.candidate_at, "watch": watch_meta,
                "reason": self.reason}
        return {"learner": self.learner.get_state(), "replay": self.replay.get_state(), "online": online}, meta

    def set_state(self, groups: dict[str, dict[str, np.ndarray]], meta: dict[str, Any], exact: bool) -> None:
        """All or nothing: everything is rebuilt aside, then adopted. exact=False (a real restart)
        starts a new episode: the transition pending at the save never got its outcome."""
        if meta.get("version") != STATE_VERSION:
            raise ValueError(f"online state version: expected {STATE_VERSION}, found {meta.get('version')!r}")
        replay = FrameReplay(self.replay.capacity, self.contract.memory_frames, self.replay.columns,
                             extra_width=self.replay.extra_width)
        replay.set_state(groups["replay"])
        learner = NumpyDQN(_copy(self.learner.online), self.config.learner)
        learner.set_state(groups["learner"])
        online = groups["online"]
        shadow = ShadowRing(len(self.shadow.actions), self.shadow.states.shape[1])
        shadow.set_state(online)
        watch = PerformanceWatch(self.config.swap)
        watch.set_state(online, meta["watch"])
        good = self._rebuilt("good", online, int(meta["good_at"]))
        on_trial = meta["candidate_at"] is not None
        if on_trial != watch.on_trial:
            raise ValueError(f"candidate_at = {meta['candidate_at']!r} with a trial {'' if watch.on_trial else 'not '}"
                             "running: expected a candidate exactly while a trial runs")
        candidate = self._rebuilt("candidate", online, int(meta["candidate_at"])) if on_trial else None
        rng = np.random.default_rng()
        rng.bit_generator.state = meta["rng"]
        counters = {k: int(meta["counters"][k]) for k in self.counters}
        self.replay, self.learner, self.shadow, self.watch, self.rng = replay, learner, shadow, watch, rng
        (self.good, self.good_weights), self.good_at = good, int(meta["good_at"])
        self.candidate, self.candidate_weights = (None, []) if candidate is None else candidate
        self.candidate_at = -1 if candidate is None else int(meta["candidate_at"])
        self.counters, self.last_candidate, self.reason = counters, int(meta["last_candidate"]), str(meta["reason"])
        if exact:
            self.prev_action = None if meta["prev_action"] is None else int(meta["prev_action"])
            self.prev_vetoed = bool(meta["prev_vetoed"])
            self.prev_model = None if meta["prev_model"] is None else str(meta["prev_model"])
            self.prev_state = online["prev_state"].copy() if "prev_state" in online else None
        else:
            self.prev_action, self.prev_state = None, None

    def _rebuilt(self, name: str, online: dict[str, np.ndarray], built_at: int) -> tuple[QPolicy, Weights]:
        weights = [(np.asarray(online[f"{name}.fc{i}.weight"], np.float32).copy(),
                    np.asarray(online[f"{name}.fc{i}.bias"], np.float32).copy())
                   for i in range(len(self.learner.online))]
        for (w, b), (ref_w, ref_b) in zip(weights, self.learner.online, strict=False):
            if w.shape != ref_w.shape or b.shape != ref_b.shape:
                raise ValueError(f"{name} weights: expected shapes {ref_w.shape}/{ref_b.shape}, found "
                                 f"{w.shape}/{b.shape}")
        if built_at < 0:
            return self.base, weights
        return build_candidate(weights, self.base.metadata, self.contract, built_at, self.config.policy,
                               self.log), weights
