"""The env's raw observations through the robot's own perception: one code path.

Filtered fusion (`controller.perception.perceiver.Perceiver`) and the short-term memory
(`controller.perception.stack.StateStack`), exactly as `controller.core.controller.Controller` runs them, so a
policy trained here sees on the robot the states it was trained on.
"""

from __future__ import annotations

import numpy as np

from controller.core.config import ControllerConfig
from controller.perception.perceiver import Perceiver
from controller.perception.stack import StateStack
from hil_sim.world.env import decode_ir


class ObservationPipeline:
    def __init__(self, memory_frames: int, controller: ControllerConfig, ir_max_range: float) -> None:
        self.controller = controller
        self.perceiver = Perceiver(controller.perception, controller.column_filter, controller.range_filter,
                                   controller.control_period_s)
        self.stack = StateStack(memory_frames, controller.perception.columns)
        self.scale = np.float32(1.0 / controller.perception.max_range)  # the exported observation_scale
        self._ir_max = ir_max_range
        self._t = 0.0

    def _frame(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.perceiver.update_depth(np.asarray(obs["depth"]), self._t)
        self.perceiver.update_ir(decode_ir(np.asarray(obs["ir"]), self._ir_max), self._t)
        return self.perceiver.perception().ranges

    def reset(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """First observation of an episode: filters and stack start afresh. Returns its frame."""
        self.perceiver.reset()
        self._t = 0.0
        frame = self._frame(obs)
        self.stack.reset(frame)
        return frame

    def step(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self._t += self.controller.control_period_s
        frame = self._frame(obs)
        self.stack.push(frame)
        return frame

    @property
    def state(self) -> np.ndarray:
        """The network input: the stack in metres times observation_scale."""
        return self.stack.state * self.scale
