"""Safe swap of learned weights (docs/online_learning.md): candidate ONNX model, checks, and the rollback watch.

A candidate is the learner's weights as an ONNX graph with the metadata of docs/design.md §6 (a new
model id, the base model's contract and speeds, a fresh probe), loaded through the same
`QPolicy.from_model` checks as a model file. Then a shadow evaluation on recent transitions:
the candidate's Q-values must be finite and within a bound, and its TD error on them not far
above the deployed model's. Only then is it offered to the control thread. After a swap,
`PerformanceWatch` compares the running performance of the new model with the window before
it, and asks for a rollback to the last good model when it fell past a threshold.
"""

from __future__ import annotations

import json
import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from controller.learning.replay import Batch
from controller.policy.contract import ExpectedContract, ModelError, ModelMetadata
from controller.policy.model_file import build_metadata, build_q_network
from controller.policy.onnx_policy import PolicyConfig, QPolicy

Weights = list[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class SwapConfig:
    """Bounds of the shadow evaluation and the rollback thresholds (docs/online_learning.md)."""
    shadow_size: int = 256              # recent transitions the candidate is evaluated on
    max_abs_q: float | None = None      # None: 1.5 x the largest |reward| / (1 - gamma), the return's bound
    td_ratio: float = 2.0               # candidate's mean |TD error| <= td_ratio x the deployed one's ...
    td_floor: float = 0.25              # ... or this, whichever is larger (a near-zero TD error is no bar)
    window: int = 300                   # transitions (60 s at 5 Hz) before and after a swap
    reward_drop: float = 0.15           # mean reward per step: rollback when it falls by more
    veto_rise: float = 0.10             # share of steps vetoed by the shield: rollback when it rises by more
    collision_rise: int = 2             # contacts in the window: rollback when more than this many extra

    def __post_init__(self) -> None:
        for name in ("shadow_size", "window", "collision_rise"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < (0 if name == "collision_rise" else 1):
                raise ValueError(f"SwapConfig.{name} = {value!r}: expected an integer >= "
                                 f"{0 if name == 'collision_rise' else 1}")
        for name in ("td_ratio", "td_floor", "reward_drop", "veto_rise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SwapConfig.{name} = {value!r}: expected a finite number > 0")
        if self.max_abs_q is not None and not (math.isfinite(self.max_abs_q) and self.max_abs_q > 0):
            raise ValueError(f"SwapConfig.max_abs_q = {self.max_abs_q!r}: expected None or a finite number > 0")


def candidate_metadata(weights: Weights, base: ModelMetadata, contract: ExpectedContract,
                       updates: int) -> ModelMetadata:
    """The base model's contract and speeds, a new id; the probe is seeded by the update count,
    so the same weights always give the same model (exact resume rebuilds it)."""
    training = json.dumps({"online_from": base.model_id, "updates": updates,
                           "base_training_config_hash": base.training_config_hash}, sort_keys=True)
    return build_metadata(weights, contract, training_config=training,
                          action_velocities=base.action_velocities, rng=np.random.default_rng(updates),
                          action_names=base.action_names, ir_bearings_deg=base.ir_bearings_deg,
                          observation_scale=base.observation_scale)


def build_candidate(weights: Weights, base: ModelMetadata, contract: ExpectedContract, updates: int,
                    config: PolicyConfig, logger: logging.Logger) -> QPolicy:
    """A QPolicy of the weights, through the model file's checks (contract, probe, graph)."""
    metadata = candidate_metadata(weights, base, contract, updates)
    model = build_q_network(weights, metadata)
    return QPolicy.from_model(model, metadata, contract, config, logger, source=f"candidate {metadata.model_id}")


class Shadow(NamedTuple):
    ok: bool
    reason: str
    max_abs_q: float
    td_error: float              # the candidate's mean |TD error| on the shadow batch
    deployed_td_error: float


def mean_td_error(policy: QPolicy, batch: Batch, gamma: float) -> tuple[float, float]:
    """Mean |r + gamma (1 - done) max Q(s') - Q(s, a)| with the policy's own Q, and max |Q|."""
    q = policy.q_values(batch.states)
    q_next = policy.q_values(batch.next_states)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(q_next))):
        return math.inf, math.inf
    target = batch.rewards + gamma * (1.0 - batch.terminated) * q_next.max(axis=1)
    td = np.abs(target - q[np.arange(len(q)), batch.actions])
    return float(td.mean()), float(max(np.abs(q).max(), np.abs(q_next).max()))


def shadow_evaluate(candidate: QPolicy, deployed: QPolicy, batch: Batch, gamma: float, max_abs_q: float,
                    cfg: SwapConfig) -> Shadow:
    td, biggest = mean_td_error(candidate, batch, gamma)
    deployed_td, _ = mean_td_error(deployed, batch, gamma)
    limit = max(cfg.td_ratio * deployed_td, cfg.td_floor)
    if not math.isfinite(biggest):
        return Shadow(False, "non-finite Q-values on recent states", biggest, td, deployed_td)
    if biggest > max_abs_q:
        return Shadow(False, f"max |Q| {biggest:.3g} on recent states: expected <= {max_abs_q:.3g}", biggest, td,
                      deployed_td)
    if td > limit:
        return Shadow(False, f"mean |TD error| {td:.3g} on recent states: expected <= {limit:.3g} "
                             f"({cfg.td_ratio:g} x the deployed model's {deployed_td:.3g})", biggest, td, deployed_td)
    return Shadow(True, "", biggest, td, deployed_td)


def default_max_abs_q(cfg: SwapConfig, largest_reward: float, gamma: float) -> float:
    return cfg.max_abs_q if cfg.max_abs_q is not None else 1.5 * largest_reward / (1.0 - gamma)


def try_candidate(weights: Weights, deployed: QPolicy, base: ModelMetadata, contract: ExpectedContract,
                  updates: int, batch: Batch, gamma: float, max_abs_q: float, cfg: SwapConfig,
                  policy_config: PolicyConfig, logger: logging.Logger) -> tuple[QPolicy | None, str]:
    """(the candidate, "") when every check passes, else (None, why not)."""
    try:
        candidate = build_candidate(weights, base, contract, updates, policy_config, logger)
    except (ModelError, ValueError) as error:   # non-finite weights, a failed probe
        return None, f"candidate refused: {error}"
    shadow = shadow_evaluate(candidate, deployed, batch, gamma, max_abs_q, cfg)
    if not shadow.ok:
        return None, f"candidate {candidate.model_id} refused: {shadow.reason}"
    return candidate, (f"candidate {candidate.model_id}: max |Q| {shadow.max_abs_q:.3g}, TD error "
                       f"{shadow.td_error:.3g} (deployed {shadow.deployed_td_error:.3g})")


class Window(NamedTuple):
    reward: float         # mean per transition
    veto_share: float
    collisions: int


def summarise(rows: list[tuple[float, bool, bool]]) -> Window:
    rewards = [r for r, _, _ in rows]
    return Window(float(np.mean(rewards)) if rewards else 0.0,
                  float(np.mean([v for _, v, _ in rows])) if rows else 0.0, sum(c for _, _, c in rows))


def regression(before: Window, after: Window, cfg: SwapConfig) -> str | None:
    """Why the model after a swap is worse than the one before, or None."""
    if before.reward - after.reward > cfg.reward_drop:
        return f"reward per step fell {before.reward:.3f} -> {after.reward:.3f} (more than {cfg.reward_drop:g})"
    if after.veto_share - before.veto_share > cfg.veto_rise:
        return f"shield vetoes rose {before.veto_share:.1%} -> {after.veto_share:.1%} of steps"
    if after.collisions - before.collisions > cfg.collision_rise:
        return f"contacts per window rose {before.collisions} -> {after.collisions}"
    return None


class PerformanceWatch:
    """The last `window` transitions, and, after a swap, the window before it to compare with."""

    def __init__(self, cfg: SwapConfig) -> None:
        self.cfg = cfg
        self.recent: deque[tuple[float, bool, bool]] = deque(maxlen=cfg.window)
        self.baseline: Window | None = None     # set while a swapped-in model is on trial
        self.since_swap = 0

    @property
    def on_trial(self) -> bool:
        return self.baseline is not None

    @property
    def ready_for_swap(self) -> bool:
        """A full window of the current model to compare a new one against, and no trial running."""
        return not self.on_trial and len(self.recent) == self.cfg.window

    def record(self, reward: float, vetoed: bool, collision: bool) -> None:
        self.recent.append((reward, vetoed, collision))
        self.since_swap += 1

    def swapped(self) -> None:
        self.baseline = summarise(list(self.recent))
        self.recent.clear()
        self.since_swap = 0

    def verdict(self) -> tuple[str, str] | None:
        """("keep", why) or ("rollback", why) once the trial window is full; None before."""
        if self.baseline is None or len(self.recent) < self.cfg.window:
            return None
        after = summarise(list(self.recent))
        why = regression(self.baseline, after, self.cfg)
        before, self.baseline = self.baseline, None
        if why is None:
            return "keep", f"reward per step {before.reward:.3f} -> {after.reward:.3f}"
        self.recent.clear()   # the rolled-back model starts a fresh window
        return "rollback", why

    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        rows = np.array(list(self.recent), dtype=np.float64).reshape(-1, 3)
        baseline = None if self.baseline is None else list(self.baseline)
        return {"watch_recent": rows}, {"baseline": baseline, "since_swap": self.since_swap}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        rows = np.asarray(arrays["watch_recent"], dtype=np.float64).reshape(-1, 3)
        self.recent = deque(((float(r), bool(v), bool(c)) for r, v, c in rows), maxlen=self.cfg.window)
        b = meta["baseline"]
        self.baseline = None if b is None else Window(float(b[0]), float(b[1]), int(b[2]))
        self.since_swap = int(meta["since_swap"])
