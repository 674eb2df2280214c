"""Learning on the robot (docs/online_learning.md): `OnlineRuntime` wraps `Controller.step` and learns beside it.

    runtime = OnlineRuntime(OnlineConfig(), controller_config, policy, weights, store=store)
    runtime.attach(controller)           # then, on the control thread, every period:
    command = runtime.step(readings, now)

The control thread only adopts a finished policy between steps, records what the step saw
(`Controller.sample`) and puts it on a queue: it never waits for an update, a candidate
model or a checkpoint write. A worker thread (asynchronous mode, the robot's) turns the
samples into transitions, updates the numpy DQN, builds and checks candidate ONNX models
(controller/learning/model_swap.py) and writes checkpoints. Inference always goes through
onnxruntime. `synchronous=True` does the same work inline, in order: the update for a
transition is applied before the next step and swaps happen at fixed update counts, so a run
is a deterministic function of its seed and inputs. Exact resume is defined (and tested) on
that mode; asynchronous timing depends on the machine's load.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np

from controller.checkpoint.store import (
    CheckpointError,
    CheckpointStore,
    LoadedCheckpoint,
)
from controller.core.config import ControllerConfig
from controller.core.controller import Command, Controller
from controller.learning.learner import Weights
from controller.learning.learning_core import LearningCore, OnlineConfig
from controller.mission.modes import Event
from controller.perception.readings import Readings
from controller.policy.onnx_policy import QPolicy

FORMAT = 1
_STOP = object()


class OnlineRuntime:
    def __init__(self, config: OnlineConfig, controller_config: ControllerConfig, policy: QPolicy,
                 weights: Weights, *, store: CheckpointStore | None = None, synchronous: bool = False,
                 checkpoint_period_s: float = 300.0, logger: logging.Logger | None = None) -> None:
        self.config = config
        self.synchronous = synchronous
        self.store = store
        self.checkpoint_period_s = checkpoint_period_s
        self.log = logger or logging.getLogger("mmqn.online")
        self._initial_weights = [(np.array(w, np.float32), np.array(b, np.float32)) for w, b in weights]
        self.core = LearningCore(config, controller_config, policy, self._initial_weights, self._offer, self.log)
        self.controller: Controller | None = None
        self._scale = np.float32(policy.metadata.observation_scale)
        self._offered: tuple[QPolicy, str] | None = None
        self._offer_lock = threading.Lock()
        self._saves: list[tuple[Future, str]] = []
        self._saves_lock = threading.Lock()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._worker: threading.Thread | None = None
        self._was_learning = False
        self._learned = False             # learning was on at some step: "paused", not "off", when it stops
        self._last_periodic: float | None = None
        self.status: dict[str, Any] = {"last_checkpoint": "", "checkpoint_error": "", "restored_from": "",
                                       "skipped_checkpoints": 0, "failed": ""}

    # -- set-up ------------------------------------------------------------------------

    def attach(self, controller: Controller) -> None:
        """The controller it learns for; starts the worker (asynchronous mode)."""
        if controller.policy.model_id != self.core.base.model_id:
            raise ValueError(f"controller policy {controller.policy.model_id}: expected the runtime's base "
                             f"model {self.core.base.model_id}")
        self.controller = controller
        controller.epsilon_schedule = self.config.epsilon
        self._was_learning = controller.learning
        if not self.synchronous and self._worker is None:
            self._worker = threading.Thread(target=self._work, name="mmqn-online", daemon=True)
            self._worker.start()

    def load_latest(self) -> LoadedCheckpoint | None:
        """The newest intact checkpoint of the store (the store logs which, and every skipped one)."""
        if self.store is None:
            return None
        loaded = self.store.load_latest()
        skipped = () if loaded is None else loaded.skipped
        self.status["skipped_checkpoints"] = len(skipped)
        return loaded

    def restore(self, loaded: LoadedCheckpoint, exact: bool) -> bool:
        """Continue from a checkpoint; call after attach, before the first step. exact=True for a
        run whose inputs continue where the save stopped; False for a real restart. A checkpoint
        that cannot be restored is logged and ignored: the robot drives with the model given."""
        assert self.controller is not None, "attach() before restore()"
        meta = loaded.meta
        try:
            if meta.get("format") != FORMAT:
                raise ValueError(f"runtime format: expected {FORMAT}, found {meta.get('format')!r}")
            self.core.set_state({k: loaded.groups[k] for k in ("learner", "replay", "online")}, meta["online"],
                                exact)
            self.controller.set_state(loaded.groups["controller"], meta["controller"], exact)
        except (KeyError, ValueError, TypeError) as error:
            self.log.error("checkpoint %s not restored (%s); driving with model %s as given", loaded.path, error,
                           self.core.base.model_id)
            self.status["failed"] = f"checkpoint {loaded.path.name} not restored: {error}"
            self.core = LearningCore(self.config, self.controller.config, self.core.base, self._initial_weights,
                                     self._offer, self.log)
            return False
        self.controller.policy = self.core.deployed
        self._last_periodic = float(meta["runtime"]["last_periodic"]) if exact else None
        self._was_learning = self.controller.learning
        self.status["restored_from"] = str(loaded.path)
        self.log.info("resumed from checkpoint %s: step %d, %d transitions, %d updates, model %s%s", loaded.path,
                      self.controller.steps, self.core.counters["transitions"], self.core.counters["updates"],
                      self.core.deployed.model_id, "" if exact else " (new episode)")
        return True

    # -- the control thread ----------------------------------------------------------------

    def step(self, readings: Readings, now: float) -> Command:
        controller = self.controller
        assert controller is not None, "attach() before step()"
        if self._offered is not None:     # a checked model from the worker: adopted between steps
            with self._offer_lock:
                policy, self._offered = self._offered[0], None
            controller.policy = policy
        command = controller.step(readings, now)
        sample = controller.sample
        assert sample is not None
        if sample.learning or self._was_learning:
            state = None if sample.frame is None else controller.stack.state * self._scale
            if state is not None and sample.place is not None:   # as the network was fed: the crop after it
                state = np.concatenate([state, sample.place])
            self._submit(("sample", sample, state, controller.policy.model_id))   # the model that drove
        if self._last_periodic is None:
            self._last_periodic = now
        if self.store is not None:
            if Event.SAVE_CHECKPOINT in command.events or (self._was_learning and not sample.learning):
                if not self._saves:   # one asked for already (~/pause_learning) is taken at this step too
                    self.request_checkpoint("learning paused")
            elif sample.learning and now - self._last_periodic >= self.checkpoint_period_s:
                self._last_periodic = now
                self.request_checkpoint("periodic")
        self._was_learning = sample.learning
        self._learned = self._learned or sample.learning
        if self._saves:
            with self._saves_lock:
                saves, self._saves = self._saves, []
            for future, reason in saves:
                self._submit(("save", self._snapshot(reason), future))
        return command

    def request_checkpoint(self, reason: str) -> Future:
        """A Future of the checkpoint's path (or its CheckpointError). Asynchronous mode: the
        controller's state is taken at the next step and written by the worker; synchronous
        mode: now, in the caller's thread (which must be the control thread)."""
        future: Future = Future()
        if self.store is None:
            future.set_exception(CheckpointError(Path(""), "no checkpoint store is configured"))
        elif self.synchronous:
            self._save(self._snapshot(reason), future)
        else:
            with self._saves_lock:
                self._saves.append((future, reason))
        return future

    def _snapshot(self, reason: str) -> dict[str, Any]:
        assert self.controller is not None
        arrays, meta = self.controller.get_state()
        return {"controller": arrays, "controller_meta": meta, "reason": reason,
                "last_periodic": self._last_periodic if self._last_periodic is not None else 0.0}

    def _offer(self, policy: QPolicy, reason: str) -> None:
        if self.synchronous:
            assert self.controller is not None
            self.controller.policy = policy
            return
        with self._offer_lock:
            self._offered = (policy, reason)

    def _submit(self, item: tuple) -> None:
        if self.synchronous:
            self._handle(item, backlog=0)
        else:
            self._queue.put(item)

    # -- the worker ------------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            self._handle(item, backlog=self._queue.qsize())

    def _handle(self, item: tuple, backlog: int) -> None:
        kind = item[0]
        if kind == "save":
            self._save(item[1], item[2])
            return
        _, sample, state, model_id = item
        if self.status["failed"].startswith("learner"):
            return
        try:
            self.core.on_sample(sample, state, update=backlog <= self.config.max_backlog, model_id=model_id)
        except Exception as error:
            self.status["failed"] = f"learner stopped: {type(error).__name__}: {error}"
            self.log.exception("online learning stopped; driving on with model %s", self.core.deployed.model_id)

    def _save(self, snapshot: dict[str, Any], future: Future) -> None:
        assert self.store is not None
        groups, online_meta = self.core.get_state()
        groups["controller"] = snapshot["controller"]
        meta = {"format": FORMAT, "online": online_meta, "controller": snapshot["controller_meta"],
                "runtime": {"last_periodic": snapshot["last_periodic"], "reason": snapshot["reason"]}}
        try:
            path = self.store.save(groups, meta)
        except (CheckpointError, OSError, TypeError, ValueError) as error:
            self.status["checkpoint_error"] = str(error)
            self.log.error("checkpoint (%s) not saved: %s; the robot keeps driving, earlier checkpoints are "
                           "intact", snapshot["reason"], error)
            future.set_exception(error)
            return
        self.status["last_checkpoint"], self.status["checkpoint_error"] = str(path), ""
        self.log.info("checkpoint %s saved (%s)", path, snapshot["reason"])
        future.set_result(path)

    # -- reporting and shutdown --------------------------------------------------------------

    def diagnostics(self, now: float) -> dict[str, Any]:
        """The controller's diagnostics with a `learner` section."""
        assert self.controller is not None
        values = self.controller.diagnostics(now)
        c = self.core.counters
        if self.status["failed"].startswith("learner"):
            state = "failed"
        elif not self.controller.learning:
            state = "paused" if self._learned else "off"
        elif c["transitions"] < self.config.learning_starts:
            state = f"warming up ({c['transitions']}/{self.config.learning_starts} transitions)"
        else:
            state = "learning"
        values["model_id"] = self.controller.policy.model_id
        values["learner"] = {"state": state, **c, "base_model_id": self.core.base.model_id,
                             "loss": None if math.isnan(self.core.loss) else round(self.core.loss, 5),
                             "reason": self.core.reason, "backlog": self._queue.qsize(), **self.status}
        return values

    def close(self, save: bool, timeout: float = 60.0) -> Path | None:
        """Stop the worker, after a last checkpoint if asked (the control loop has stopped: the
        controller's state is taken here). Returns the checkpoint's path, None if none."""
        path = None
        if save and self.store is not None and self.controller is not None:
            future: Future = Future()
            self._submit(("save", self._snapshot("shutdown"), future))
            try:
                path = future.result(timeout=timeout)
            except Exception:  # noqa: BLE001 - already logged by _save
                path = None
        if self._worker is not None:
            self._queue.put(_STOP)
            self._worker.join(timeout=timeout)
            self._worker = None
        return path
