"""`export(run_dir, out)`: the trained Q-network as the ONNX file the controller checks.

Opset 17, dynamic batch, input `state`, output `q_values`, the metadata of docs/design.md §6 with
a probe, `onnx.checker` clean, and torch against onnxruntime within 1e-5 (times the largest
|Q| where that is over 1) on random and
on recorded states (drawn from the run's own replay) before the file is written. A model trained
with a place input declares it (mmqn.place_input), and its state is that much wider.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from controller.errors import UserInputError
from controller.learning.replay import FrameReplay
from controller.policy.contract import INPUT_NAME, OUTPUT_NAME
from controller.policy.model_file import build_metadata, build_q_network, save_model
from controller.policy.onnx_policy import QPolicy
from controller.state_keys import under_prefix
from training.checkpoint import load_checkpoint
from training.config import TrainConfig
from training.dqn import QNetwork

PARITY_TOLERANCE = 1e-5   # max abs difference per unit of Q scale (the largest |Q|, at least 1)


@dataclass(frozen=True)
class ExportReport:
    path: Path
    model_id: str
    random_max_abs: float
    recorded_max_abs: float
    states_checked: int
    limit: float = PARITY_TOLERANCE   # the bound the differences were held to


def load_run(run_dir: Path) -> tuple[TrainConfig, QNetwork, FrameReplay]:
    weights, _, replay_state, state = load_checkpoint(Path(run_dir) / "checkpoint")
    config = TrainConfig.from_json(state["config"])
    controller = config.controller_config()
    width = controller.expected_contract().width
    q = QNetwork(width, config.hidden)
    q.load_state_dict({k: torch.from_numpy(v) for k, v in under_prefix(weights, "q.").items()})
    place = config.place_input
    replay = FrameReplay(config.replay_size, config.memory_frames, controller.perception.columns,
                         0 if place is None else place.width)
    replay.set_state(replay_state)
    return config, q.eval(), replay


def differences(q: QNetwork, session: ort.InferenceSession, states: np.ndarray) -> tuple[float, float]:
    """(max abs difference torch vs onnxruntime, the largest |Q| torch gave)."""
    with torch.no_grad():
        expected = q(torch.from_numpy(states)).numpy()
    found = session.run([OUTPUT_NAME], {INPUT_NAME: states})[0]
    return float(np.max(np.abs(expected - found))), float(np.max(np.abs(expected)))


def export(run_dir: Path, out: Path, seed: int = 0) -> ExportReport:
    out = Path(out)
    if out.is_dir():
        raise UserInputError(f"--out {out}: expected a file path for the .onnx model, found a directory")
    if not out.parent.is_dir():
        raise UserInputError(f"--out {out}: the directory {out.parent} does not exist")
    config, q, replay = load_run(run_dir)
    controller = config.controller_config()
    contract = controller.expected_contract()
    weights = q.numpy_weights()
    rng = np.random.default_rng(seed)
    metadata = build_metadata(weights, contract, training_config=config.to_json(),
                              action_velocities=controller.action_velocities(), rng=rng)
    model = build_q_network(weights, metadata)
    onnx.checker.check_model(model, full_check=True)
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    random_states = rng.uniform(0.0, 1.0, size=(1024, contract.width)).astype(np.float32)
    recorded = replay.sample(min(1024, max(len(replay), 1)), rng).states if len(replay) else random_states[:0]
    random_diff, random_scale = differences(q, session, random_states)
    recorded_diff, recorded_scale = differences(q, session, recorded) if len(recorded) else (0.0, 0.0)
    # float32 rounding grows with the values: a model paid more per step has larger Q-values, and
    # 1e-5 absolute was 5e-7 of a visit-rewarded model's |Q| of 22 (its export was refused).
    worst, limit = max(random_diff, recorded_diff), PARITY_TOLERANCE * max(1.0, random_scale, recorded_scale)
    if worst > limit:
        raise RuntimeError(f"export parity: torch vs onnxruntime differ by {worst:.3g} > {limit:.3g} "
                           f"({PARITY_TOLERANCE:g} x the largest |Q|, at least 1)")
    save_model(model, out)
    QPolicy.load(out, contract)  # the controller's own check, probe included, before anyone ships it
    return ExportReport(out, metadata.model_id, random_diff, recorded_diff, len(random_states) + len(recorded),
                        limit)
