"""Q-values from a checked model file on the best execution provider, and ε-greedy.

The provider is chosen at load, and the probe stored in the model is run on it: a GPU
provider that computes different numbers (reduced precision, a broken driver) is refused
at start-up rather than discovered as odd driving.
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass

import numpy as np
import onnx
import onnxruntime as ort

from controller.actions import FORWARD
from controller.errors import UserInputError
from controller.policy.contract import (
    IN_MEMORY,
    INPUT_NAME,
    OUTPUT_NAME,
    ExpectedContract,
    ModelError,
    ModelMetadata,
    check_model,
    check_model_file,
)

DEFAULT_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
CPU_PROVIDER = "CPUExecutionProvider"
PROBE_TOLERANCE = 1e-4
DEPLOY_EPSILON = 0.0
# TF32 matrix products (the CUDA provider's default on Ampere, a Jetson Orin's GPU) keep
# 10 mantissa bits, enough over a 400-wide layer to fail the 1e-4 probe (not measured here).
PROVIDER_OPTIONS: dict[str, dict[str, str]] = {"CUDAExecutionProvider": {"use_tf32": "0"}}


@dataclass(frozen=True)
class PolicyConfig:
    providers: tuple[str, ...] = DEFAULT_PROVIDERS   # preference order; CPU is always the last resort
    threads: int = 1   # intra-op threads: one keeps the control loop's latency steady on 2 cores

    def __post_init__(self) -> None:
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1:
            raise UserInputError(f"policy threads: expected an integer >= 1, found {self.threads!r}")
        if not self.providers or not all(isinstance(p, str) and p for p in self.providers):
            raise UserInputError(f"policy providers: expected a non-empty list of execution "
                                 f"provider names, found {self.providers!r}")


def session_options(threads: int) -> ort.SessionOptions:
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Worker threads that spin while idle steal the control loop's core on a 2-core board.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    return options


def provider_chain(preferred: tuple[str, ...], available: list[str]) -> list[str]:
    """The preferred providers this onnxruntime build has, in order, then CPU."""
    chain = [p for p in preferred if p in available and p != CPU_PROVIDER]
    return chain + [CPU_PROVIDER]


def create_session(model_bytes: bytes, config: PolicyConfig, source: str,
                   logger: logging.Logger) -> tuple[ort.InferenceSession, str]:
    """The first provider in the chain whose session can be created; CPU last."""
    available = ort.get_available_providers()
    skipped = [p for p in config.providers if p not in available]
    if skipped:
        logger.info("%s: execution providers not in this onnxruntime build, skipped: %s",
                    source, ", ".join(skipped))
    for name in provider_chain(config.providers, available):
        providers = [(name, PROVIDER_OPTIONS.get(name, {}))]
        if name != CPU_PROVIDER:
            providers.append((CPU_PROVIDER, {}))   # for any node the provider cannot run
        try:
            session = ort.InferenceSession(model_bytes, session_options(config.threads),
                                           providers=providers)
        # onnxruntime's Fail, EPFail and kin derive from Exception alone.
        except Exception as error:  # noqa: BLE001 - a provider that fails to start: try the next
            logger.warning("%s: could not start %s (%s); trying the next provider",
                           source, name, error)
            continue
        # onnxruntime may fall back to CPU by itself when a provider library fails to
        # load; what runs is what the session reports, not what was asked for.
        running = session.get_providers()[0]
        if running != name:
            logger.warning("%s: asked onnxruntime for %s, it runs %s", source, name, running)
        # An error in run() must reach the caller (the safety layer stops the robot),
        # not silently switch to a provider the probe has not checked.
        session.disable_fallback()
        logger.info("%s: Q-network runs on %s", source, running)
        return session, running
    raise ModelError(f"{source}: execution provider: expected one that starts, "
                     f"found none of {provider_chain(config.providers, available)}")


class QPolicy:
    """Q-values for scaled states; the model's metadata says how to scale them."""

    def __init__(self, session: ort.InferenceSession, provider: str, metadata: ModelMetadata,
                 source: str) -> None:
        self._session = session
        self._run = session.run          # pre-bound: the batch-1 path is benchmarked
        self._outputs = [OUTPUT_NAME]
        self.provider = provider
        self.metadata = metadata
        self.model_id = metadata.model_id
        self.width = metadata.probe_input.shape[1]
        place = metadata.place
        self.place_width = 0 if place is None else place.width   # values after the stack (place_input.py)
        self.source = source
        # The control loop's batch-1 path: input and output bound once to buffers of ours
        # (onnxruntime reads and writes them in place), which saves the per-call argument
        # conversion of run(), about a fifth of a batch-1 inference. The lock keeps a second
        # thread (a shadow evaluation) from overwriting the buffers mid-call.
        self._x1 = np.zeros((1, self.width), dtype=np.float32)
        self._q1 = np.zeros((1, metadata.probe_output.shape[1]), dtype=np.float32)
        self._binding = session.io_binding()
        self._binding.bind_ortvalue_input(INPUT_NAME, ort.OrtValue.ortvalue_from_numpy(self._x1))
        self._binding.bind_ortvalue_output(OUTPUT_NAME, ort.OrtValue.ortvalue_from_numpy(self._q1))
        self._bound_lock = threading.Lock()

    @classmethod
    def load(cls, path: str | os.PathLike[str], expected: ExpectedContract,
             config: PolicyConfig = PolicyConfig(),
             logger: logging.Logger | None = None) -> QPolicy:
        model, metadata = check_model_file(path, expected)
        return cls._start(model, metadata, config, str(path), logger)

    @classmethod
    def from_model(cls, model: onnx.ModelProto, metadata: ModelMetadata,
                   expected: ExpectedContract, config: PolicyConfig = PolicyConfig(),
                   logger: logging.Logger | None = None, source: str = IN_MEMORY) -> QPolicy:
        """For online learning: the same checks as load, on a model built in memory with
        build_q_network(weights, metadata)."""
        if check_model(model, expected, source) != metadata:
            raise ModelError(f"{source}: metadata: expected the model's metadata_props to equal "
                             f"the metadata given, found different values")
        return cls._start(model, metadata, config, source, logger)

    @classmethod
    def _start(cls, model: onnx.ModelProto, metadata: ModelMetadata, config: PolicyConfig,
               source: str, logger: logging.Logger | None) -> QPolicy:
        logger = logger or logging.getLogger(__name__)
        session, provider = create_session(model.SerializeToString(), config, source, logger)
        policy = cls(session, provider, metadata, source)
        # Both inference paths: the batch one, and the bound batch-1 one the control step uses
        # (with a place input, as the step feeds it: the stack, then the place values).
        n, one = policy.width - policy.place_width, np.float32(1.0)
        got = np.concatenate([policy.q_values(metadata.probe_input)]
                             + [(policy.scaled_q_values(row, one) if policy.place_width == 0
                                 else policy.scaled_q_values(row[:n], one, row[n:]))[None]
                                for row in metadata.probe_input])
        expected = np.concatenate([metadata.probe_output, metadata.probe_output])
        diff = float(np.max(np.abs(got - expected))) if np.all(np.isfinite(got)) else float("inf")
        if not diff <= PROBE_TOLERANCE:
            raise ModelError(
                f"{source}: probe on {provider}: expected max abs difference <= "
                f"{PROBE_TOLERANCE:g}, found {diff:.3g}; if the provider is at fault, drop it "
                "from the policy's providers")
        return policy

    def scaled_q_values(self, state: np.ndarray, scale: np.float32,
                        place: np.ndarray | None = None) -> np.ndarray:
        """One state [width] of unscaled metres -> its [n_actions] Q-values (a new array):
        the control step's path, the same network as q_values(state * scale). With `place`, the
        place input [place_width] of a model that declares one (controller/policy/place_input.py):
        `state` is then the stack alone, [width - place_width], and the network is fed
        concat(state * scale, place), the place values unscaled (a crop is already in [0, 1))."""
        if place is None:
            if state.shape != (self.width,):
                raise ValueError(f"state shape: expected [{self.width}] ({self.source}), found {list(state.shape)}")
            with self._bound_lock:
                np.multiply(state, scale, out=self._x1[0])
                self._session.run_with_iobinding(self._binding)
                return self._q1[0].copy()
        n = self.width - self.place_width
        if self.place_width == 0 or state.shape != (n,) or place.shape != (self.place_width,):
            raise ValueError(f"state and place shapes: expected [{n}] and [{self.place_width}] ({self.source}), "
                             f"found {list(state.shape)} and {list(place.shape)}")
        with self._bound_lock:
            np.multiply(state, scale, out=self._x1[0, :n])
            self._x1[0, n:] = place
            self._session.run_with_iobinding(self._binding)
            return self._q1[0].copy()

    def q_values(self, state: np.ndarray) -> np.ndarray:
        """state [width] -> [n_actions], or [batch, width] -> [batch, n_actions]; float32,
        already scaled. No copy when the state is float32 and C-contiguous. onnxruntime
        errors propagate: the caller's safety layer turns them into a stop."""
        x = np.ascontiguousarray(state, dtype=np.float32)   # the same object when it already is
        if x.ndim == 1 and x.shape[0] == self.width:
            return self._run(self._outputs, {INPUT_NAME: x.reshape(1, -1)})[0][0]
        if x.ndim == 2 and x.shape[1] == self.width:
            return self._run(self._outputs, {INPUT_NAME: x})[0]
        raise ValueError(f"state shape: expected [{self.width}] or [batch, {self.width}] "
                         f"({self.source}), found {list(x.shape)}")


@dataclass(frozen=True)
class EpsilonSchedule:
    """The paper's: 1.0 -> 0.1 linearly over the first 5,000 steps, then 0.1."""
    start: float = 1.0
    end: float = 0.1
    anneal_steps: int = 5000

    def __post_init__(self) -> None:
        if not (0.0 <= self.end <= 1.0 and 0.0 <= self.start <= 1.0 and self.anneal_steps >= 0):
            raise UserInputError(
                f"epsilon schedule: expected start and end in [0, 1] and anneal_steps >= 0, "
                f"found start {self.start}, end {self.end}, anneal_steps {self.anneal_steps}")

    def value(self, step: int) -> float:
        if step < 0:
            raise ValueError(f"epsilon step: expected >= 0, found {step}")
        if step >= self.anneal_steps:
            return self.end
        return self.start + (self.end - self.start) * (step / self.anneal_steps)


def epsilon_greedy(q: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
    """One rng.random() draw always, and rng.integers only when exploring, so a seeded run
    consumes the generator the same way whatever the Q-values. Ties go to the lowest index
    (np.argmax). Non-finite Q-values are the caller's to catch (docs/design.md §4: they stop the
    robot), not something to choose an action from."""
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon: expected a value in [0, 1], found {epsilon}")
    if rng.random() < epsilon:
        return int(rng.integers(len(q)))
    values = q.tolist()             # three floats: a list beats np.argmax's call overhead
    return values.index(max(values))


def commit_turn(chosen: int, previous: int | None) -> int:
    """A turn in progress keeps its direction until the policy picks forward.

    The greedy Q-network, like a reactive rule re-decided every step, dithers left-right in
    front of a wall when the two turns' Q-values are nearly equal: in the held-out maps the
    shipped model switched turn direction 1,028 times in one 1,500-step cluttered episode and
    never left the spot (docs/design.md §9). `previous` is the action driven last step (after the
    shield), None at the start or after a command that was not the policy's.
    """
    if chosen != FORWARD and previous is not None and previous != FORWARD:
        return previous
    return chosen

