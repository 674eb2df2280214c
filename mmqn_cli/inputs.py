"""The inputs a command reads, checked before any work starts, in one line each: a model
file with the controller's own check, a training run's checkpoint read in full, the held-out
maps an evaluation starts from."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from controller.errors import UserInputError


def require(*modules: str) -> None:
    """Say a missing optional package first, before any check or work, without importing it
    (torch takes seconds): mmqn_cli.main turns the ModuleNotFoundError into the one-line
    answer naming the extra that installs it."""
    for module in modules:
        try:
            found = importlib.util.find_spec(module) is not None
        except ValueError:   # already imported without a spec: it is there
            found = True
        if not found:
            raise ModuleNotFoundError(f"No module named {module!r}", name=module)


def check_model(path: Path, flag: str, memory_frames: int | None = 5) -> Any:
    """The controller's load-time check (controller.policy.onnx_policy.QPolicy.load: the file,
    its graph, its metadata against the contract, the probe on onnxruntime), for the contract
    of `memory_frames`, or of the model's own memory size if None, and of the model's own place
    input. Returns the metadata."""
    from controller.core.config import ControllerConfig
    from controller.policy.contract import declared_metadata
    from controller.policy.onnx_policy import QPolicy

    try:
        declared = declared_metadata(path)
        memory = declared.memory_frames if memory_frames is None else memory_frames
        # the place input is the model's own (the node takes it from the file too)
        config = ControllerConfig(memory_frames=memory, place_input=declared.place)
        return QPolicy.load(path, config.expected_contract()).metadata
    except UserInputError as error:   # ModelError names the file; say which option gave it
        message = str(error) if str(path) in str(error) else f"{path}: {error}"
        raise UserInputError(f"{flag} {message}") from None


def read_run(run: Path, flag: str) -> tuple[Any, dict]:
    """A training run's (TrainConfig, checkpoint state), every checkpoint file read in full,
    so a truncated or garbled checkpoint is one line here rather than a traceback mid-run."""
    from training.checkpoint import load_checkpoint
    from training.config import TrainConfig

    checkpoint = run / "checkpoint"
    if not checkpoint.is_dir():
        raise UserInputError(f"{flag} {run}: expected a training run directory with a checkpoint/")
    try:
        _, _, _, state = load_checkpoint(checkpoint)
    except UserInputError as error:
        raise UserInputError(f"{flag} {run}: {error}") from None
    try:
        config = TrainConfig.from_json(state["config"])
    except UserInputError as error:
        raise UserInputError(f"{flag} {run}: {checkpoint / 'state.json'}: config: {error}") from None
    except (TypeError, ValueError) as error:   # not JSON, or not an object of TrainConfig's fields
        raise UserInputError(f"{flag} {run}: {checkpoint / 'state.json'}: config: expected the run's "
                             f"TrainConfig as JSON, found a damaged value ({error})") from None
    return config, state


def train_config(**values: Any) -> Any:
    """TrainConfig(**values), its error naming `--steps` where the field is total_steps (the
    one flag name for a step count in every command)."""
    from training.config import TrainConfig, TrainConfigError

    try:
        return TrainConfig(**values)
    except TrainConfigError as error:
        message = str(error)
        raise TrainConfigError("steps" + message[len("total_steps"):] if message.startswith("total_steps")
                               else message) from None


def held_out_maps(first: int, episodes: int, flag: str) -> range:
    """The held-out map seeds from `first` on, with room for `episodes` of them (one a map; at
    least one): `flag` names the option in the error. Training maps are never evaluated."""
    from hil_sim.world.maps import HELDOUT_SEEDS

    last = HELDOUT_SEEDS.stop - max(episodes, 1)
    if not HELDOUT_SEEDS.start <= first <= last:
        raise UserInputError(f"{flag} {first}: expected a held-out seed in [{HELDOUT_SEEDS.start}, {last}] "
                             f"(training maps are never evaluated; {episodes} episodes from it)")
    return range(first, HELDOUT_SEEDS.stop)
