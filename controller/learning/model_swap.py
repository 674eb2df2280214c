"""Safe swap of learned weights (docs/online_learning.md): candidate ONNX model, checks, the trial's settings.

A candidate is the learner's weights as an ONNX graph with the metadata of docs/design.md §6 (a new
model id, the base model's contract and speeds, a fresh probe), loaded through the same
`QPolicy.from_model` checks as a model file. Then a shadow evaluation on recent transitions:
the candidate's Q-values must be finite and within a bound, and its TD error on them not far
above the deployed model's. Only then is it offered to the control thread, for a trial
(controller/learning/trial.py) that keeps it only if it is clearly no worse than the last good model.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controller.learning.replay import Batch
from controller.policy.contract import ExpectedContract, ModelError, ModelMetadata
from controller.policy.model_file import build_metadata, build_q_network
from controller.policy.onnx_policy import PolicyConfig, QPolicy

Weights = list[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class SwapConfig:
    """Bounds of the shadow evaluation and the trial of a swapped-in model (docs/online_learning.md)."""
    shadow_size: int = 256              # recent transitions the candidate is evaluated on
    max_abs_q: float | None = None      # None: 1.5 x the largest |reward| / (1 - gamma), the return's bound
    td_ratio: float = 2.0               # candidate's mean |TD error| <= td_ratio x the deployed one's ...
    td_floor: float = 0.25              # ... or this, whichever is larger (a near-zero TD error is no bar)
    # The trial (controller/learning/trial.py): candidate and last good model take turns at driving.
    block: int = 10                     # transitions per turn (2 s at 5 Hz)
    washout: int = 0                    # transitions at the start of each turn that are not scored
    trial: int = 3000                   # transitions of the whole trial, both models (10 min at 5 Hz)
    margin: float = 0.05                # reward per step: a candidate worse by this much is to be rolled back
    keep_z: float = 1.28                # kept only if mean difference - keep_z x its standard error > -margin
    early_after: int = 600              # transitions before the early rollback may fire ...
    early_z: float = 3.0                # ... when mean difference + early_z x its standard error < 0
    veto_rise: float = 0.10             # share of steps vetoed by the shield: rollback when it rises by more
    collision_rise: int = 2             # contacts in the trial: rollback when the candidate has more than this
                                        # many more than the last good model

    def __post_init__(self) -> None:
        for name in ("shadow_size", "block", "washout", "trial", "early_after", "collision_rise"):
            value = getattr(self, name)
            low = 0 if name in ("washout", "collision_rise") else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"SwapConfig.{name} = {value!r}: expected an integer >= {low}")
        for name in ("td_ratio", "td_floor", "margin", "keep_z", "early_z", "veto_rise"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value)
                                                                                      and value > 0):
                raise ValueError(f"SwapConfig.{name} = {value!r}: expected a finite number > 0")
        if self.max_abs_q is not None and not (math.isfinite(self.max_abs_q) and self.max_abs_q > 0):
            raise ValueError(f"SwapConfig.max_abs_q = {self.max_abs_q!r}: expected None or a finite number > 0")
        if self.trial % (2 * self.block) or self.trial < 4 * self.block:
            raise ValueError(f"SwapConfig.trial = {self.trial}: expected a multiple of 2 x block "
                             f"({2 * self.block}), at least two pairs of turns ({4 * self.block})")
        if self.washout >= self.block:
            raise ValueError(f"SwapConfig.washout = {self.washout}: expected < block ({self.block})")
        if self.early_after > self.trial:
            raise ValueError(f"SwapConfig.early_after = {self.early_after}: expected <= trial ({self.trial})")

    @property
    def pairs(self) -> int:
        """Turns of the candidate in a trial, each followed by one of the last good model."""
        return self.trial // (2 * self.block)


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
