"""The robot's numpy DQN update against the torch trainer's, to 1e-5 relative."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from controller.learning.learner import LearnerConfig, NumpyDQN, clip_global_norm, loss_and_gradients
from controller.learning.replay import Batch
from training.dqn import QNetwork, dqn_update, td_loss

WIDTH, HIDDEN = 400, (512, 256)   # the paper's network: gradients of its real size


def batch(rng: np.random.Generator, n: int = 32, discounts: bool = False) -> Batch:
    return Batch(rng.uniform(0, 1, (n, WIDTH)).astype(np.float32), rng.integers(0, 3, n),
                 rng.normal(0, 1, n).astype(np.float32), rng.uniform(0, 1, (n, WIDTH)).astype(np.float32),
                 (rng.random(n) < 0.1).astype(np.float32),
                 rng.uniform(0, 0.99, n).astype(np.float32) if discounts else None)


def nets(seed: int = 0) -> tuple[QNetwork, QNetwork]:
    torch.manual_seed(seed)
    q, target = QNetwork(WIDTH, HIDDEN), QNetwork(WIDTH, HIDDEN)
    with torch.no_grad():   # a target that differs from the online net, as mid-training
        for p in target.parameters():
            p.mul_(0.9)
    return q, target


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-12))


@pytest.mark.parametrize("double, discounts", [(False, False), (True, False), (False, True)])
def test_gradients_match_torch(double, discounts):
    q, target = nets()
    b = batch(np.random.default_rng(1), discounts=discounts)
    cfg = LearnerConfig(gamma=0.97, huber_delta=0.5, double_dqn=double)
    loss = td_loss(q, target, b, cfg.gamma, cfg.huber_delta, double)
    loss.backward()
    ours_loss, grads = loss_and_gradients(q.numpy_weights(), target.numpy_weights(), b, cfg)
    assert ours_loss == pytest.approx(loss.item(), rel=1e-5)
    for (gw, gb), layer in zip(grads, q.layers.values(), strict=False):
        assert rel(gw, layer.weight.grad.numpy()) < 1e-5
        assert rel(gb, layer.bias.grad.numpy()) < 1e-5


def test_clipping_matches_torch():
    q, target = nets()
    b = batch(np.random.default_rng(2))
    td_loss(q, target, b, 0.99, 1.0).backward()
    _, grads = loss_and_gradients(q.numpy_weights(), target.numpy_weights(), b, LearnerConfig())
    norm = clip_global_norm(grads, 0.05)
    torch_norm = torch.nn.utils.clip_grad_norm_(q.parameters(), 0.05)
    assert norm == pytest.approx(float(torch_norm), rel=1e-5)
    for (gw, _), layer in zip(grads, q.layers.values(), strict=False):
        assert rel(gw, layer.weight.grad.numpy()) < 1e-5


def _as(b: Batch, dtype) -> Batch:
    return Batch(*(None if a is None else (a if a.dtype.kind == "i" else a.astype(dtype)) for a in b))


@pytest.mark.parametrize("dtype, tolerance", [(np.float64, 1e-9), (np.float32, 2e-4)])
def test_optimizer_steps_match_torch(dtype, tolerance):
    """float64: the algorithm, exactly. float32, as on the robot: the loss to 1e-5 every step;
    weights drift where a gradient is near Adam's eps (1e-8), since there Adam's step,
    lr g / (|g| + eps), turns the products' rounding (1% of such a tiny g) into 1e-5 of a
    weight, in torch as much as in numpy."""
    q, target = nets(3)
    if dtype == np.float64:
        q, target = q.double(), target.double()
    cfg = LearnerConfig(learning_rate=1e-3, grad_clip=1.0)
    ours = NumpyDQN(q.numpy_weights(), cfg, dtype=dtype)
    ours.target = [(w.astype(dtype), b.astype(dtype)) for w, b in
                   ((layer.weight.detach().numpy(), layer.bias.detach().numpy()) for layer in target.layers.values())]
    ours.online = [(layer.weight.detach().numpy().astype(dtype), layer.bias.detach().numpy().astype(dtype))
                   for layer in q.layers.values()]
    optimizer = torch.optim.Adam(q.parameters(), lr=cfg.learning_rate)
    rng = np.random.default_rng(4)
    for _ in range(5):
        b = _as(batch(rng), dtype)
        torch_loss = dqn_update(q, target, optimizer, b, cfg.gamma, cfg.huber_delta, cfg.grad_clip)
        assert ours.update(b) == pytest.approx(torch_loss, rel=1e-5)
    for (w, bias), layer in zip(ours.online, q.layers.values(), strict=False):
        assert rel(w, layer.weight.detach().numpy()) < tolerance
        assert rel(bias, layer.bias.detach().numpy()) < tolerance
    for (mw, _), layer in zip(ours.m, q.layers.values(), strict=False):
        assert rel(mw, optimizer.state[layer.weight]["exp_avg"].numpy()) < max(tolerance, 1e-5)


def test_state_round_trip_and_refusal():
    q, _ = nets()
    learner = NumpyDQN(q.numpy_weights())
    learner.update(batch(np.random.default_rng(5)))
    state = learner.get_state()
    other = NumpyDQN(q.numpy_weights())
    other.set_state(state)
    assert other.steps == 1
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(other.online, learner.online, strict=False))
    broken = dict(state, **{"m.fc0.weight": np.full_like(state["m.fc0.weight"], np.nan)})
    before = other.get_state()
    with pytest.raises(ValueError, match="m.fc0.weight"):
        other.set_state(broken)
    assert all(np.array_equal(before[k], v) for k, v in other.get_state().items())


@pytest.mark.parametrize("field, value", [("gamma", 1.0), ("gamma", -0.1), ("learning_rate", 0.0),
                                          ("beta2", 1.0), ("grad_clip", float("nan"))])
def test_config_refuses(field, value):
    with pytest.raises(ValueError, match=field):
        LearnerConfig(**{field: value})
