"""`export(run_dir, out)`: the trained Q-network as the ONNX file the controller checks.

Opset 17, dynamic batch, input `state`, output `q_values`, the metadata of docs/design.md §6 with
a probe, `onnx.checker` clean, and torch against onnxruntime within 1e-5 on random and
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

PARITY_TOLERANCE = 1e-5


@dataclass(frozen=True)
class ExportReport:
    path: Path
    model_id: str
    random_max_abs: float
    recorded_max_abs: float
    states_checked: int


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


def max_abs_difference(q: QNetwork, session: ort.InferenceSession, states: np.ndarray) -> float:
    with torch.no_grad():
        expected = q(torch.from_numpy(states)).numpy()
    found = session.run([OUTPUT_NAME], {INPUT_NAME: states})[0]
    return float(np.max(np.abs(expected - found)))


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
    random_diff = max_abs_difference(q, session, random_states)
    recorded_diff = max_abs_difference(q, session, recorded) if len(recorded) else 0.0
    worst = max(random_diff, recorded_diff)
    if worst > PARITY_TOLERANCE:
        raise RuntimeError(f"export parity: torch vs onnxruntime differ by {worst:.3g} > {PARITY_TOLERANCE}")
    save_model(model, out)
    QPolicy.load(out, contract)  # the controller's own check, probe included, before anyone ships it
    return ExportReport(out, metadata.model_id, random_diff, recorded_diff, len(random_states) + len(recorded))
