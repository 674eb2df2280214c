"""The trial of a swapped-in model (docs/online_learning.md, "Swap and rollback").

After a swap the candidate and the last good model take turns at driving, `block` transitions
each, the candidate first, until `trial` transitions are in. Turn k of the candidate and the
good model's turn k after it are neighbours in time and place, so the difference of their mean
rewards per step cancels most of what the map does to the reward. That is what decides: the
shipped model's reward per step changes with where the robot is, over minutes (measured in the
docs), and two 300-step windows of one model, before and after a swap, differ by 0.13 per step
(one standard deviation): a 0.05 loss is far inside that. The paired difference of a trial of
3,000 transitions in turns of 10 spreads by 0.017.

The verdict, on d, the mean over the pairs of (candidate - good) mean reward per step, and s,
its standard error from the spread of the pairs (conservative: neighbouring pairs are
negatively correlated, measured):
- early, from `early_after` transitions on, at the end of each pair: rollback when d + early_z s
  < 0 (clearly worse); at any transition, rollback when the candidate has more than
  `collision_rise` contacts more than the good model;
- at the end: kept only if d - keep_z s > -margin (clearly no worse than the margin), and the
  shield's veto share did not rise by more than `veto_rise` and the contacts by more than
  `collision_rise`. Otherwise rolled back.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from controller.learning.model_swap import SwapConfig

GOOD, CANDIDATE = 0, 1


class Paired(NamedTuple):
    difference: float     # mean over complete pairs of (candidate - good) mean reward per step
    error: float          # its standard error; inf with fewer than two pairs
    pairs: int
    candidate: float      # the two models' mean reward per step over those pairs
    good: float


def paired(sums: np.ndarray, counts: np.ndarray) -> Paired:
    """The paired difference of per-turn mean rewards; `sums` and `counts` are (pairs, 2): good, candidate."""
    full = np.all(counts > 0, axis=1)
    n = int(full.sum())
    if n == 0:
        return Paired(0.0, math.inf, 0, 0.0, 0.0)
    means = sums[full] / counts[full]
    d = means[:, CANDIDATE] - means[:, GOOD]
    error = float(d.std(ddof=1) / math.sqrt(n)) if n > 1 else math.inf
    return Paired(float(d.mean()), error, n, float(means[:, CANDIDATE].mean()), float(means[:, GOOD].mean()))


class PerformanceWatch:
    """Which model drives during a trial, what each one earned in its turns, and the verdict."""

    def __init__(self, cfg: SwapConfig) -> None:
        self.cfg = cfg
        self.on_trial = False
        self._reset()

    def _reset(self) -> None:
        self.sums = np.zeros((self.cfg.pairs, 2), np.float64)     # reward per pair and model
        self.counts = np.zeros((self.cfg.pairs, 2), np.int64)     # transitions per pair and model
        self.vetoes = np.zeros(2, np.int64)
        self.contacts = np.zeros(2, np.int64)
        self.turn = 0          # the current turn of the trial: the candidate's when even
        self.in_turn = 0       # transitions of the driving model in it so far

    @property
    def driving(self) -> int:
        """GOOD or CANDIDATE: the model that should drive now (the good one outside a trial)."""
        return CANDIDATE if self.on_trial and self.turn % 2 == 0 else GOOD

    @property
    def ready_for_swap(self) -> bool:
        return not self.on_trial

    @property
    def done(self) -> bool:
        return self.turn >= 2 * self.cfg.pairs

    def swapped(self) -> None:
        """A candidate was swapped in: a trial starts, the candidate drives first."""
        self._reset()
        self.on_trial = True

    def record(self, reward: float, vetoed: bool, collision: bool, arm: int | None) -> bool:
        """One transition driven by `arm` (None: by neither model of the trial). True when a turn
        ended with it: the other model should drive now."""
        if not self.on_trial or arm is None or self.done:
            return False
        # A transition of the model that does not drive now (one that was queued as the turn
        # ended, asynchronous mode) counts in that model's last turn.
        turn = self.turn if arm == self.driving else self.turn - 1
        if turn < 0:
            return False
        # The first `washout` transitions of a turn are scored for neither model: what happens in
        # them is still mostly the previous model's doing (where it left the robot).
        if arm != self.driving or self.in_turn >= self.cfg.washout:
            self.sums[turn // 2, arm] += reward
            self.counts[turn // 2, arm] += 1
        self.vetoes[arm] += bool(vetoed)
        self.contacts[arm] += bool(collision)
        if arm != self.driving:
            return False
        self.in_turn += 1
        if self.in_turn < self.cfg.block:
            return False
        self.turn, self.in_turn = self.turn + 1, 0
        return True

    def verdict(self) -> tuple[str, str] | None:
        """("keep", why) or ("rollback", why) when the trial is decided, which ends it; None before."""
        if not self.on_trial:
            return None
        cfg = self.cfg
        good_contacts, candidate_contacts = (int(c) for c in self.contacts)
        if candidate_contacts - good_contacts > cfg.collision_rise:
            return self._end("rollback", f"contacts on trial: {candidate_contacts} driven by the candidate, "
                                         f"{good_contacts} by the last good model")
        pair_ended = self.in_turn == 0 and self.turn % 2 == 0 and self.turn > 0
        if not pair_ended:
            return None
        p = paired(self.sums, self.counts)
        versus = (f"reward per step {p.difference:+.3f} ± {p.error:.3f} against the last good model "
                  f"({p.candidate:.3f} vs {p.good:.3f}, {p.pairs} pairs of {cfg.block}-step turns)")
        if not self.done:
            if self.turn * cfg.block >= cfg.early_after and p.difference + cfg.early_z * p.error < 0:
                return self._end("rollback", f"{versus}: clearly worse")
            return None
        low = p.difference - cfg.keep_z * p.error
        if low <= -cfg.margin:
            return self._end("rollback", f"{versus}: its lower bound {low:+.3f} is not above -{cfg.margin:g}")
        good_share, candidate_share = (float(v) / max(1, int(n)) for v, n in zip(self.vetoes, self.counts.sum(axis=0),
                                                                                 strict=True))
        if candidate_share - good_share > cfg.veto_rise:
            return self._end("rollback", f"shield vetoes rose {good_share:.1%} -> {candidate_share:.1%} of steps")
        return self._end("keep", versus)

    def _end(self, outcome: str, why: str) -> tuple[str, str]:
        self.on_trial = False
        return outcome, why

    # -- checkpoint state ----------------------------------------------------------------

    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = {"watch.sums": self.sums.copy(), "watch.counts": self.counts.copy(),
                  "watch.vetoes": self.vetoes.copy(), "watch.contacts": self.contacts.copy()}
        return arrays, {"on_trial": self.on_trial, "turn": self.turn, "in_turn": self.in_turn,
                        "block": self.cfg.block, "trial": self.cfg.trial}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """A trial saved with another `block` or `trial` starts over: its turns are not these."""
        self._reset()
        self.on_trial = bool(meta["on_trial"])
        if (int(meta["block"]), int(meta["trial"])) != (self.cfg.block, self.cfg.trial):
            return
        for name in ("sums", "counts", "vetoes", "contacts"):
            value = np.asarray(arrays[f"watch.{name}"])
            if value.shape != getattr(self, name).shape:
                raise ValueError(f"watch.{name}: expected shape {getattr(self, name).shape}, found {value.shape}")
            getattr(self, name)[...] = value
        self.turn, self.in_turn = int(meta["turn"]), int(meta["in_turn"])


def replay_stream(stream: np.ndarray, loss: float, cfg: SwapConfig) -> tuple[str, int, str]:
    """(outcome, transitions until the verdict, why) of one trial replayed on a recorded reward
    stream from its start, the candidate's turns paid `loss` less per step (no vetoes, no contacts):
    how the gate was measured (training/gate_study.py, tests/test_swap_trial.py)."""
    watch = PerformanceWatch(cfg)
    watch.swapped()
    for k, r in enumerate(stream[: cfg.trial]):
        arm = watch.driving
        watch.record(float(r) - (loss if arm == CANDIDATE else 0.0), False, False, arm)
        verdict = watch.verdict()
        if verdict is not None:
            return verdict[0], k + 1, verdict[1]
    raise ValueError(f"a stream of {len(stream)} steps: expected at least trial = {cfg.trial}")
