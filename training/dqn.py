"""DQN as the paper gives it (cleanrl's dqn.py shape): the Q-network and one update.

Layers are named fc0, fc1, ... like the ONNX initializers (controller/policy/contract.py), with
torch.nn.Linear's [out, in] weights, so weights cross between torch, ONNX and the
robot's numpy learner without a transpose.
"""

from __future__ import annotations

import contextlib
from collections import OrderedDict
from collections.abc import Iterator

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from controller.learning.replay import Batch


class QNetwork(nn.Module):
    def __init__(self, width: int, hidden: tuple[int, ...], n_actions: int = 3) -> None:
        super().__init__()
        sizes = (width, *hidden, n_actions)
        self.layers = nn.ModuleDict(OrderedDict(
            (f"fc{i}", nn.Linear(a, b)) for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=False))
        ))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        layers = list(self.layers.values())
        for layer in layers[:-1]:
            x = F.relu(layer(x))
        return layers[-1](x)

    def numpy_weights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(layer.weight.detach().cpu().numpy().astype(np.float32).copy(),
                 layer.bias.detach().cpu().numpy().astype(np.float32).copy()) for layer in self.layers.values()]

    def load_numpy_weights(self, weights: list[tuple[np.ndarray, np.ndarray]]) -> None:
        with torch.no_grad():
            for layer, (w, b) in zip(self.layers.values(), weights, strict=False):
                layer.weight.copy_(torch.from_numpy(np.asarray(w, dtype=np.float32)))
                layer.bias.copy_(torch.from_numpy(np.asarray(b, dtype=np.float32)))


def td_loss(q: QNetwork, target: QNetwork, batch: Batch, gamma: float, huber_delta: float,
            double: bool = False, device: torch.device | None = None,
            best_next: torch.Tensor | None = None) -> torch.Tensor:
    """Huber loss between Q(s, a) and r + gamma * max_a' Q_target(s', a') (no bootstrap at a terminal);
    with `double`, a' = argmax Q(s', .) of the online network (van Hasselt et al. 2016). The
    batch goes to `device` (the networks' own; None: where numpy's arrays are, the CPU).
    `best_next`: max_a' Q_target(s', a') already computed for this batch (best_next_values), not
    with `double`."""
    def tensor(array: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(array)
        return t if device is None else t.to(device, non_blocking=True)

    states = tensor(batch.states)
    actions, rewards, terminated = tensor(batch.actions), tensor(batch.rewards), tensor(batch.terminated)
    with torch.no_grad():
        if best_next is not None:
            if double:
                raise ValueError("best_next: a precomputed target maximum cannot serve double DQN")
        elif double:
            next_states = tensor(batch.next_states)
            choice = q(next_states).argmax(dim=1, keepdim=True)
            best_next = target(next_states).gather(1, choice).squeeze(1)
        else:
            best_next = target(tensor(batch.next_states)).max(dim=1).values
        # n-step samples carry gamma^k, 0 after a terminal
        discounts = gamma * (1.0 - terminated) if batch.discounts is None else tensor(batch.discounts)
        td_target = rewards + discounts * best_next
    predicted = q(states).gather(1, actions.unsqueeze(1)).squeeze(1)
    return F.huber_loss(predicted, td_target, delta=huber_delta)


def best_next_values(target: QNetwork, next_states: np.ndarray, device: torch.device | None = None) -> torch.Tensor:
    """max_a' Q_target(s', a') for many next states in one pass (the pipelined loop computes a
    whole chunk's batches at once: the target network does not change between its copies)."""
    with torch.no_grad():
        x = torch.from_numpy(next_states)
        return target(x if device is None else x.to(device)).max(dim=1).values


@contextlib.contextmanager
def flushing_denormals() -> Iterator[None]:
    """Floats below 1.2e-38 read and written as 0 inside (torch.set_flush_denormal: the x86 FTZ and
    DAZ bits of this thread), and the default, off, again after. Adam's moments of weights whose
    gradients are near 0 decay into that range: after 100,000 steps 36% of the first layer's first
    moments and 58% of the second's were denormal, and each denormal operand costs the CPU a
    microcode assist. Flushed, an update of that run took about 10% less (Adam's step 220 against
    314 us), measured in alternating processes here. Learning is unchanged: the values flushed are
    38 orders of magnitude below the weights."""
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


def clip_gradients(parameters: list[nn.Parameter], max_norm: float) -> None:
    """torch's clip_grad_norm_, bit for bit, without its pass over every gradient when the scale
    would be 1 (most updates): the clip coefficient max_norm / (norm + 1e-6) is clamped at 1.
    The norm is get_total_norm's two calls for gradients on one device and of one dtype (the
    network's), without its grouping by device and dtype (a third of its time at batch 32)."""
    grads = [p.grad for p in parameters if p.grad is not None]
    if grads and all(g.device == grads[0].device and g.dtype == grads[0].dtype for g in grads):
        norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads, 2.0)), 2.0)
    else:
        norm = nn.utils.get_total_norm(grads)
    if max_norm / (float(norm) + 1e-6) < 1.0:
        nn.utils.clip_grads_with_norm_(parameters, max_norm, norm)


def adam_step(optimizer: torch.optim.Optimizer) -> None:
    """optimizer.step(), bit for bit, for the learner's own Adam(fused=True): one parameter group
    whose state every parameter has (after the first step) and whose gradients are all there, on
    one device, of one dtype. Then it makes the two calls torch's fused Adam makes, without the
    Optimizer wrapper's per-step bookkeeping (hooks, profiler records, grouping by device), about
    100 us of an update of about 2.3 ms at batch 32 on this 2-core machine. Anything else, the
    first step included, goes through optimizer.step()."""
    group = optimizer.param_groups[0] if len(optimizer.param_groups) == 1 else {}
    params = group.get("params", [])
    states = [optimizer.state.get(p) for p in params]
    plain = (isinstance(optimizer, torch.optim.Adam) and group.get("fused") and not group["amsgrad"]
             and not group["maximize"] and not group["capturable"] and not group["differentiable"]
             and not group.get("decoupled_weight_decay", False) and isinstance(group["lr"], float))
    if not plain or not params or any(s is None or "step" not in s for s in states) or any(
            p.grad is None or p.grad.device != params[0].device or p.grad.dtype != params[0].dtype for p in params):
        optimizer.step()
        return
    steps = [s["step"] for s in states]   # type: ignore[index]
    beta1, beta2 = group["betas"]
    torch._foreach_add_(steps, 1)
    torch._fused_adam_(params, [p.grad for p in params], [s["exp_avg"] for s in states],   # type: ignore[index]
                       [s["exp_avg_sq"] for s in states], [], steps,   # type: ignore[index]
                       amsgrad=False, lr=group["lr"], beta1=float(beta1), beta2=float(beta2),
                       weight_decay=group["weight_decay"], eps=group["eps"], maximize=False,
                       grad_scale=None, found_inf=None)


def dqn_update(q: QNetwork, target: QNetwork, optimizer: torch.optim.Optimizer, batch: Batch, gamma: float,
               huber_delta: float, grad_clip: float, double: bool = False,
               device: torch.device | None = None, best_next: torch.Tensor | None = None) -> float:
    loss = td_loss(q, target, batch, gamma, huber_delta, double, device, best_next)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    clip_gradients(list(q.parameters()), grad_clip)
    adam_step(optimizer)
    return float(loss.detach())


def optimizer_state_arrays(optimizer: torch.optim.Adam) -> dict[str, np.ndarray]:
    """Adam's moments and step counts as plain arrays (checkpoints never pickle)."""
    out: dict[str, np.ndarray] = {}
    for k, state in optimizer.state_dict()["state"].items():
        for name, value in state.items():
            out[f"{k}.{name}"] = value.detach().cpu().numpy() if torch.is_tensor(value) else np.array(value)
    return out


def load_optimizer_state_arrays(optimizer: torch.optim.Adam, arrays: dict[str, np.ndarray],
                                device: torch.device | None = None) -> None:
    """Adam's state from optimizer_state_arrays(), onto `device` (the parameters'; a fused Adam
    needs its step counts there too)."""
    state_dict = optimizer.state_dict()
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in arrays.items():
        index, name = key.split(".", 1)
        tensor = torch.from_numpy(np.array(value))
        state.setdefault(int(index), {})[name] = tensor if device is None else tensor.to(device)
    state_dict["state"] = state
    optimizer.load_state_dict(state_dict)
