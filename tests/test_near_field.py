"""The shield's near-field memory: close returns kept after they leave every sensor's view."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.actions import FORWARD, LEFT, RIGHT
from controller.core.config import ControllerConfig, ControllerConfigError
from controller.safety.near_field import RETURN_REASON, NearField
from tests.test_core import PERIOD, make, readings

NEAR = ControllerConfig().near_field_config()    # NearFieldConfig has no defaults
CLEAR = np.array([np.inf, np.inf, np.inf])
FAR = np.full(80, 3.0)


def right_ir(value: float) -> np.ndarray:
    return np.array([np.inf, np.inf, value])


def test_a_side_ir_return_at_the_rim_blocks_forward_and_says_which_way_to_turn():
    near = NearField(NEAR)
    near.observe(right_ir(-np.inf))            # closer than the IR's 0.1 m, 30 deg to the right
    assert near.blocking() == (LEFT, RETURN_REASON)
    left = NearField(NEAR)
    left.observe(np.array([0.05, np.inf, np.inf]))
    assert left.blocking() == (RIGHT, RETURN_REASON)


@pytest.mark.parametrize("ir", [CLEAR, np.array([np.nan] * 3), right_ir(1.0), right_ir(0.3)])
def test_no_return_an_invalid_one_or_one_further_than_near_range_keeps_nothing(ir):
    near = NearField(NEAR)
    near.observe(ir)
    assert len(near.points) == 0 and near.blocking() is None


def test_turning_away_clears_it_and_the_memory_fades():
    near = NearField(NEAR)
    near.observe(right_ir(-np.inf))
    step = 0.8 * PERIOD                        # the controller's turn rate over one period
    near.move(0.0, step, PERIOD)               # one step to the left: still beside the path
    assert near.blocking() == (LEFT, RETURN_REASON)
    for _ in range(8):                          # 8 more: about 80 deg, behind the front half
        near.move(0.0, step, PERIOD)
    assert near.blocking() is None
    fading = NearField(replace(NEAR, memory_s=1.0))
    fading.observe(right_ir(-np.inf))
    for _ in range(4):
        fading.move(0.0, 0.0, PERIOD)
    assert fading.blocking() == (LEFT, RETURN_REASON)      # 0.8 s old
    fading.move(0.0, 0.0, 0.3)
    assert len(fading.points) == 0 and fading.blocking() is None


def test_a_corner_the_camera_saw_blocks_once_it_is_too_close_to_see():
    """At the view's left edge 0.6 m out: clear. The robot turns toward it (now straight ahead,
    0.8 m) and drives 0.5 m; the camera's 0.5 m minimum range has lost it: blocked."""
    near = NearField(NEAR)
    ranges = FAR.copy()
    ranges[0] = 0.6
    near.observe(CLEAR, ranges)
    x, y = near.points[0, :2]
    assert y > 0.3 and near.blocking() is None
    near.move(0.0, math.atan2(y, x), PERIOD)
    assert near.points[0, 1] == pytest.approx(0.0, abs=1e-9) and near.blocking() is None
    near.move(0.5, 0.0, 2.0)
    assert near.blocking() is not None
    ir_override = FAR.copy()
    ir_override[0] = 0.3                        # below the camera's range: an IR value, which the IR points carry
    other = NearField(NEAR)
    other.observe(CLEAR, ir_override)
    assert len(other.points) == 0


def test_the_controller_remembers_a_graze_risk_and_can_be_told_not_to(forward_model):
    c = make(forward_model)
    assert c.step(readings(0.0), 0.0).action == FORWARD
    c.step(readings(PERIOD, ir=right_ir(-np.inf)), PERIOD)                # a wall edge at the right rim
    cmd = c.step(readings(2 * PERIOD), 2 * PERIOD)                        # gone from every beam
    assert cmd.action == LEFT and cmd.vetoed and cmd.reason == "shield: obstacle beside (near-field memory)"
    off = make(forward_model, ControllerConfig(near_field_memory_s=0.0))
    off.step(readings(0.0), 0.0)
    off.step(readings(PERIOD, ir=right_ir(-np.inf)), PERIOD)
    assert off.step(readings(2 * PERIOD), 2 * PERIOD).action == FORWARD
    later = make(forward_model)
    later.step(readings(0.0, ir=right_ir(-np.inf)), 0.0)
    assert later.step(readings(5.0), 5.0).action == FORWARD               # a 5 s gap: nothing remembered holds


@pytest.mark.parametrize("value", [-1.0, 10.5, float("nan"), True])
def test_bad_memory_is_named(value):
    with pytest.raises(ControllerConfigError, match="near_field_memory_s"):
        ControllerConfig(near_field_memory_s=value)


@pytest.mark.parametrize("kwargs,needle", [({"robot_radius": 0.0}, "robot_radius"), ({"margin": -0.1}, "margin"),
                                           ({"memory_s": float("inf")}, "memory_s"),
                                           ({"column_stride": 0}, "column_stride"),
                                           ({"camera_hfov_deg": 200.0}, "camera_hfov_deg")])
def test_bad_near_field_config_is_named(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        replace(NEAR, **kwargs)


def test_bad_ir_shape_is_named():
    with pytest.raises(ValueError, match=r"ir has shape \(2,\)"):
        NearField(NEAR).observe(np.array([1.0, 2.0]))
