"""The DQN update of training, in numpy, for learning on the robot (no torch there).

The same loss, target and optimiser as `training.dqn.dqn_update` (torch): Huber loss on
Q(s, a) against r + discount * max_a' Q_target(s', a') (Double DQN optional), gradients
clipped to a global L2 norm as `torch.nn.utils.clip_grad_norm_`, then torch's Adam, step
for step. Weights use the layout of the ONNX initializers and of torch.nn.Linear
(fc{i}.weight [out, in], fc{i}.bias [out]), so they are read from the loaded model and
written back into a candidate model without a transpose. A test holds gradients and
several optimiser steps to torch's to 1e-5 relative.

Speed: the matrix products run on one BLAS thread. OpenBLAS's default of one thread per
core fights the control loop and the env for the cores: on this 2-core machine with other
work running, a batch-32 update took 14 ms with two BLAS threads and 2.1 ms with one.
Float32 throughout (float64 on request), and every Adam pass is an in-place ufunc over preallocated
buffers, since Adam over the paper network's 337,000 parameters, not the matrix
products, is what a batch-32 update spends its time on (docs/design.md §9).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from threadpoolctl import ThreadpoolController

from controller.learning.replay import Batch

Weights = list[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class LearnerConfig:
    """The defaults are training.config.TrainConfig's, so a robot continues as it was trained."""
    gamma: float = 0.99
    learning_rate: float = 2.5e-4
    huber_delta: float = 1.0
    grad_clip: float = 10.0
    double_dqn: bool = False
    beta1: float = 0.9          # torch.optim.Adam's defaults
    beta2: float = 0.999
    eps: float = 1e-8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gamma) and 0.0 <= self.gamma < 1.0):
            raise ValueError(f"LearnerConfig.gamma = {self.gamma!r}: expected a discount in [0, 1)")
        for name in ("learning_rate", "huber_delta", "grad_clip", "eps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"LearnerConfig.{name} = {value!r}: expected a finite number > 0")
        for name in ("beta1", "beta2"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"LearnerConfig.{name} = {value!r}: expected a value in [0, 1)")


def _copy(weights: Weights, dtype: np.dtype) -> Weights:
    return [(np.array(w, dtype=dtype, order="C"), np.array(b, dtype=dtype)) for w, b in weights]


def forward(weights: Weights, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Q-values, and the input of every layer (post-ReLU) for the backward pass."""
    inputs = [x]
    h = x
    for i, (w, b) in enumerate(weights):
        h = h @ w.T + b
        if i < len(weights) - 1:
            np.maximum(h, 0.0, out=h)
            inputs.append(h)
    return h, inputs


def q_values(weights: Weights, x: np.ndarray) -> np.ndarray:
    return forward(weights, x)[0]


def td_targets(online: Weights, target: Weights, batch: Batch, cfg: LearnerConfig) -> np.ndarray:
    """r + discount * Q_target(s', a'), a' the target's argmax (or the online net's, Double DQN)."""
    next_q = q_values(target, batch.next_states)
    choice = q_values(online, batch.next_states).argmax(axis=1) if cfg.double_dqn else next_q.argmax(axis=1)
    best = next_q[np.arange(len(choice)), choice]
    discounts = cfg.gamma * (1.0 - batch.terminated) if batch.discounts is None else batch.discounts
    return (batch.rewards + discounts * best).astype(next_q.dtype)


def loss_and_gradients(online: Weights, target: Weights, batch: Batch,
                       cfg: LearnerConfig) -> tuple[float, Weights]:
    """Mean Huber loss and its gradient for every weight and bias."""
    y = td_targets(online, target, batch, cfg)
    q, inputs = forward(online, batch.states)
    n = len(y)
    rows = np.arange(n)
    d = q[rows, batch.actions] - y
    delta = q.dtype.type(cfg.huber_delta)
    small = np.abs(d) <= delta
    loss = float(np.mean(np.where(small, 0.5 * d * d, delta * (np.abs(d) - 0.5 * delta))))
    grad_out = np.zeros_like(q)
    grad_out[rows, batch.actions] = np.clip(d, -delta, delta) / q.dtype.type(n)
    grads: Weights = []
    g = grad_out
    for i in range(len(online) - 1, -1, -1):
        w = online[i][0]
        grads.append((g.T @ inputs[i], g.sum(axis=0)))
        if i > 0:
            g = g @ w
            g *= inputs[i] > 0.0          # ReLU: the layer's output was positive
    grads.reverse()
    return loss, grads


def clip_global_norm(grads: Weights, max_norm: float) -> float:
    """As torch.nn.utils.clip_grad_norm_: scale all by max_norm / (norm + 1e-6) when above."""
    total = math.sqrt(sum(float(np.dot(a.ravel(), a.ravel())) for pair in grads for a in pair))
    coef = max_norm / (total + 1e-6)
    if coef < 1.0:
        for pair in grads:
            for a in pair:
                a *= a.dtype.type(coef)
    return total


class NumpyDQN:
    """Online and target weights, Adam's moments, and the step count: an online learner."""

    def __init__(self, weights: Weights, cfg: LearnerConfig = LearnerConfig(),
                 dtype: type = np.float32) -> None:
        """float32 on the robot, as the model runs; float64 lets a test compare the
        algorithm with torch's exactly (in float32, Adam's step for a gradient near its eps,
        1e-8, amplifies the products' rounding)."""
        self.config = cfg
        self.dtype = np.dtype(dtype)
        self.online = _copy(weights, self.dtype)
        self.target = _copy(weights, self.dtype)
        self.m = [tuple(np.zeros_like(a) for a in pair) for pair in self.online]
        self.v = [tuple(np.zeros_like(a) for a in pair) for pair in self.online]
        self.steps = 0
        self._scratch = [tuple(np.empty_like(a) for a in pair) for pair in self.online]
        self._blas = ThreadpoolController()

    def update(self, batch: Batch) -> float:
        """One DQN update on a batch; returns the loss before the step."""
        with self._blas.limit(limits=1, user_api="blas"):
            loss, grads = loss_and_gradients(self.online, self.target, batch, self.config)
            clip_global_norm(grads, self.config.grad_clip)
            self._adam(grads)
        return loss

    def sync_target(self) -> None:
        for (tw, tb), (w, b) in zip(self.target, self.online, strict=False):
            tw[...] = w
            tb[...] = b

    def _adam(self, grads: Weights) -> None:
        """torch.optim.Adam (no weight decay, no amsgrad), in place."""
        c = self.config
        self.steps += 1
        bias1 = 1.0 - c.beta1 ** self.steps
        bias2_sqrt = math.sqrt(1.0 - c.beta2 ** self.steps)
        f = self.dtype.type
        step_size = f(c.learning_rate / bias1)
        b1, b2 = f(c.beta1), f(c.beta2)
        for params, grad, m, v, tmp in zip(self.online, grads, self.m, self.v, self._scratch, strict=False):
            for p, g, mk, vk, t in zip(params, grad, m, v, tmp, strict=False):
                mk *= b1                                  # m = b1 m + (1 - b1) g  (torch's lerp)
                np.multiply(g, f(1.0 - c.beta1), out=t)
                mk += t
                vk *= b2                                  # v = b2 v + (1 - b2) g^2
                np.multiply(g, g, out=t)
                t *= f(1.0 - c.beta2)
                vk += t
                np.sqrt(vk, out=t)                        # denom = sqrt(v) / sqrt(1 - b2^t) + eps
                t /= f(bias2_sqrt)
                t += f(c.eps)
                np.divide(mk, t, out=t)                   # p -= lr / (1 - b1^t) * m / denom
                t *= step_size
                p -= t

    # -- checkpointing: plain arrays (allow_pickle=False) --------------------------

    def get_state(self) -> dict[str, np.ndarray]:
        state: dict[str, np.ndarray] = {"steps": np.array(self.steps, dtype=np.int64)}
        for name, group in (("online", self.online), ("target", self.target), ("m", self.m), ("v", self.v)):
            for i, (w, b) in enumerate(group):
                state[f"{name}.fc{i}.weight"] = w.copy()
                state[f"{name}.fc{i}.bias"] = b.copy()
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Checked whole before anything changes: a bad checkpoint leaves the learner as it was."""
        loaded = {}
        for name, group in (("online", self.online), ("target", self.target), ("m", self.m), ("v", self.v)):
            for i, (w, b) in enumerate(group):
                for suffix, ref in (("weight", w), ("bias", b)):
                    key = f"{name}.fc{i}.{suffix}"
                    if key not in state:
                        raise ValueError(f"learner state: missing {key!r}")
                    value = np.asarray(state[key])
                    if value.shape != ref.shape or not np.all(np.isfinite(value)):
                        raise ValueError(f"learner state {key!r}: expected finite {ref.shape}, "
                                         f"found {value.shape}")
                    loaded[key] = (ref, value)
        if "steps" not in state or int(state["steps"]) < 0:
            raise ValueError("learner state: expected a step count >= 0")
        for ref, value in loaded.values():
            ref[...] = value
        self.steps = int(state["steps"])
