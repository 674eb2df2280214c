"""The env's raw observations through the robot's own perception: one code path.

Filtered fusion (`controller.perception.perceiver.Perceiver`) and the short-term memory
(`controller.perception.stack.StateStack`), exactly as `controller.core.controller.Controller` runs them, so a
policy trained here sees on the robot the states it was trained on.

With a place input (`ControllerConfig.place_input`), the pipeline also keeps the robot's visit
memory (`controller.navigation.visits.VisitMemory`) and feeds it the odometry a Kobuki-class
driver would report (`hil_sim.world.odometry.OdomDrift`, drawn afresh each episode from the
seed given to `reset`), never the true pose: the policy learns from the errors the robot will
have. Each step it visits the odom pose, then crops around it, as the controller does; the
crop follows the scaled stack in `state`, and `visit_weight` is the visited cell's weight
before the visit, the visit reward's input (controller/learning/reward.py).
"""

from __future__ import annotations

import math

import numpy as np

from controller.core.config import ControllerConfig
from controller.navigation.odometry import Pose
from controller.navigation.visits import VisitConfig, VisitMemory
from controller.perception.perceiver import Perceiver
from controller.perception.stack import StateStack
from hil_sim.world.env import decode_ir
from hil_sim.world.odometry import OdomDrift, OdomDriftConfig


class ObservationPipeline:
    def __init__(self, memory_frames: int, controller: ControllerConfig, ir_max_range: float,
                 odom_drift: OdomDriftConfig | None = None) -> None:
        self.controller = controller
        self.perceiver = Perceiver(controller.perception, controller.column_filter, controller.range_filter,
                                   controller.control_period_s)
        self.stack = StateStack(memory_frames, controller.perception.columns)
        self.scale = np.float32(1.0 / controller.perception.max_range)  # the exported observation_scale
        self._ir_max = ir_max_range
        self._t = 0.0
        place = controller.place_input
        self.visits = VisitMemory(VisitConfig.from_place_input(place)) if place is not None else None
        self._drift_config = odom_drift if odom_drift is not None else OdomDriftConfig()
        self._odom: OdomDrift | None = None
        self._driven = 0.0
        self._crop = np.zeros(0 if place is None else place.width, dtype=np.float32)
        self.visit_weight: float | None = None   # the cell's weight before this step's visit

    def _frame(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.perceiver.update_depth(np.asarray(obs["depth"]), self._t)
        self.perceiver.update_ir(decode_ir(np.asarray(obs["ir"]), self._ir_max), self._t)
        return self.perceiver.perception().ranges

    def reset(self, obs: dict[str, np.ndarray], pose: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
        """First observation of an episode: filters and stack start afresh, and with a place
        input the odometry (its drift drawn from `seed`) starts at the true `pose`. Returns its frame."""
        self.perceiver.reset()
        self._t = 0.0
        frame = self._frame(obs)
        self.stack.reset(frame)
        if self.visits is not None:
            start = self._true_pose(pose)
            self._odom = OdomDrift(self._drift_config, start, 0.0, np.random.default_rng(seed))
            self.visits.reset()
            self._driven = 0.0
            self._visit()
        return frame

    def step(self, obs: dict[str, np.ndarray], pose: np.ndarray | None = None) -> np.ndarray:
        """The next observation, and with a place input the true pose it was made at."""
        self._t += self.controller.control_period_s
        frame = self._frame(obs)
        self.stack.push(frame)
        if self.visits is not None:
            if self._odom is None:
                raise RuntimeError("step() before reset()")
            before = self._odom.pose
            after = self._odom.advance(self._t, self._true_pose(pose))
            self._driven += math.hypot(after[0] - before[0], after[1] - before[1])
            self._visit()
        return frame

    def _true_pose(self, pose: np.ndarray | None) -> tuple[float, float, float]:
        if pose is None or np.shape(pose) != (3,):
            raise ValueError(f"pose = {pose!r}: a pipeline with a place input needs the env's true pose "
                             "(info['pose'], x y yaw) at every reset and step")
        x, y, yaw = (float(v) for v in pose)
        return x, y, yaw

    def _visit(self) -> None:
        assert self.visits is not None and self._odom is not None
        odom = Pose(*self._odom.pose)
        self.visit_weight, self._crop = self.visits.step(odom, self._t, self._driven)

    @property
    def place(self) -> np.ndarray | None:
        """The place input this step (a copy), None without one."""
        return None if self.visits is None else self._crop.copy()

    @property
    def odom_pose(self) -> tuple[float, float, float] | None:
        """The drifted odom-frame pose the visits were kept at (None without a place input)."""
        return None if self._odom is None else self._odom.pose

    @property
    def state(self) -> np.ndarray:
        """The network input: the stack in metres times observation_scale, then the place input."""
        stack = self.stack.state * self.scale
        if self.visits is None:
            return stack
        return np.concatenate([stack, self._crop])
