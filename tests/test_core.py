"""Controller.step end to end on a real ONNX model: normal control, faults, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.actions import FORWARD, LEFT
from controller.core.config import ControllerConfig, ControllerConfigError
from controller.core.controller import Controller
from controller.mission.modes import Mode
from controller.perception.readings import (
    BatteryReading,
    BumperReading,
    DepthReading,
    DockReading,
    RangeReading,
    Readings,
)
from controller.policy.contract import ModelError
from tests.controller_fixtures import load_policy, write_model

PERIOD = 0.2
OPEN = np.full((60, 80), 3.0, dtype=np.float32)
CLEAR_IR = np.array([np.inf, np.inf, np.inf], dtype=np.float32)


def make(model, config=ControllerConfig(), seed=0):
    return Controller(config, load_policy(model, config), np.random.default_rng(seed), now=0.0)


def readings(t, depth=OPEN, ir=CLEAR_IR, battery=0.9, charging=False, dock=None, bumper=None):
    return Readings(
        depth=None if depth is None else DepthReading(depth, t),
        ir=None if ir is None else RangeReading(np.asarray(ir, dtype=np.float32), t),
        battery=None if battery is None else BatteryReading(battery, charging, -1.0, t),
        dock=None if dock is None else DockReading(*dock, t),
        bumper=None if bumper is None else BumperReading(bumper, t),
    )


def drive(controller, steps, start=0.0, **kwargs):
    commands = []
    for k in range(steps):
        t = start + k * PERIOD
        commands.append(controller.step(readings(t, **kwargs), t))
    return commands


def test_open_space_drives_forward_at_the_configured_speed(forward_model):
    c = make(forward_model)
    cmds = drive(c, 5)
    assert all(cmd.action == FORWARD and cmd.linear == 0.25 and cmd.angular == 0.0 for cmd in cmds)
    assert cmds[-1].mode is Mode.EXPLORING and cmds[-1].q_values.shape == (3,)
    assert c.diagnostics(0.8)["model_id"].startswith("mmqn-")


def test_wall_ahead_is_vetoed_and_counted(forward_model):
    c = make(forward_model)
    wall = OPEN.copy()
    wall[:, 20:60] = 0.6
    cmds = drive(c, 5, depth=wall, ir=[np.inf, 0.3, np.inf])
    assert all(cmd.vetoed and cmd.action != FORWARD for cmd in cmds)
    assert c.vetoes == 5 and cmds[-1].reason.startswith("shield")


def test_silence_stops_within_one_period_and_motion_resumes(forward_model):
    c = make(forward_model, ControllerConfig(sensor_timeout_s=0.5))
    drive(c, 3)
    # the depth stops at t = 0.4; by 0.4 + timeout + one period the command is zero
    t = 0.4 + 0.5 + PERIOD
    cmd = c.step(Readings(depth=DepthReading(OPEN, 0.4), ir=RangeReading(CLEAR_IR, t),
                          battery=BatteryReading(0.9, False, -1.0, t)), t)
    assert cmd.is_stop and "depth stale" in cmd.reason and cmd.mode is Mode.SAFE_STOP
    t += PERIOD
    cmd = c.step(readings(t), t)
    assert cmd.mode is Mode.EXPLORING and cmd.linear > 0, "fresh data: it drives again by itself"


def test_waiting_for_sensors_at_start(forward_model):
    c = make(forward_model)
    cmd = c.step(Readings(), 0.0)
    assert cmd.is_stop and "waiting for depth" in cmd.reason


@pytest.mark.parametrize("depth,ir", [
    (np.full((60, 80), np.nan, dtype=np.float32), [np.nan, np.nan, np.nan]),
    (np.full((60, 80), np.inf, dtype=np.float32), [np.nan, np.nan, np.nan]),
    (np.full((60, 80), -2.0, dtype=np.float32), [np.nan, np.nan, np.nan]),
    (np.zeros((480, 640), dtype=np.uint16), [np.nan, np.nan, np.nan]),
])
def test_no_return_and_invalid_ir_never_drive_forward(forward_model, depth, ir):
    c = make(forward_model)
    for cmd in drive(c, 6, depth=depth, ir=ir):
        assert math.isfinite(cmd.linear) and math.isfinite(cmd.angular)
        assert cmd.linear <= 0.0, cmd.reason


def test_uint16_millimetres_and_any_resolution(forward_model):
    c = make(forward_model)
    image = np.full((480, 640), 3000, dtype=np.uint16)
    assert drive(c, 2, depth=image)[-1].action == FORWARD
    odd = np.full((240, 424), 3.0, dtype=np.float32)
    assert drive(c, 2, start=1.0, depth=odd)[-1].action == FORWARD


def test_bad_depth_is_refused_with_a_reason_not_a_crash(forward_model):
    c = make(forward_model)
    drive(c, 2)
    t = 0.4
    c.step(readings(t, depth=np.full((60, 80), 3, dtype=np.int32)), t)
    assert "dtype int32" in c.diagnostics(t)["refused"]["depth"]
    c.step(readings(0.6, depth=np.zeros((10, 10), dtype=np.float32)), 0.6)
    assert "at least 80 x 60" in c.diagnostics(0.6)["refused"]["depth"]


def test_out_of_order_and_future_stamps_are_refused(forward_model):
    c = make(forward_model)
    drive(c, 3)
    c.step(Readings(depth=DepthReading(OPEN, 0.1), ir=RangeReading(CLEAR_IR, 0.6)), 0.6)
    assert "out of order" in c.diagnostics(0.6)["refused"]["depth"]
    c.step(Readings(depth=DepthReading(OPEN, 9.0), ir=RangeReading(CLEAR_IR, 0.8)), 0.8)
    assert "future" in c.diagnostics(0.8)["refused"]["depth"]


@pytest.mark.parametrize("bad", [1.7, -0.2])
def test_impossible_battery_is_refused_and_counts_as_unknown(forward_model, bad):
    c = make(forward_model, ControllerConfig(battery_timeout_s=1.0))
    cmds = drive(c, 8, battery=bad)
    assert "percentage" in c.diagnostics(1.6)["refused"]["battery"]
    assert any(cmd.mode is Mode.LOW_BATTERY for cmd in cmds), "unknown battery after the timeout is low"


def test_non_finite_q_values_stop(forward_model, monkeypatch):
    c = make(forward_model)
    drive(c, 2)
    monkeypatch.setattr(c.policy, "scaled_q_values",
                        lambda state, scale: np.array([np.nan, 0.0, 1.0], dtype=np.float32))
    cmd = c.step(readings(0.4), 0.4)
    assert cmd.is_stop and "non-finite Q-values" in cmd.reason


def test_bumper_backs_off_and_counts_one_collision(forward_model):
    c = make(forward_model, ControllerConfig(backoff_s=0.5))
    drive(c, 2)
    cmds = drive(c, 3, start=0.4, bumper=True)
    assert cmds[0].collision and not cmds[1].collision and c.collisions == 1
    assert all(cmd.linear < 0 for cmd in cmds[:3])
    # Open space all round, so nothing says where it touched: forward is vetoed until the robot has
    # turned the remembered contact (the front half of the rim) out of its path, then it drives on.
    later = drive(c, 30, start=1.2, bumper=False)
    assert later[0].vetoed and "bumper memory" in later[0].reason and later[0].linear == 0.0
    turned = next(k for k, cmd in enumerate(later) if cmd.linear > 0)
    assert all(cmd.angular == later[0].angular for cmd in later[:turned])   # one way round
    assert 10 <= turned <= 20, turned       # 0.16 rad a step: about 90-180 deg


def test_low_battery_pauses_and_seeks_then_docks(forward_model):
    c = make(forward_model, ControllerConfig(learning=True))
    drive(c, 2)
    cmds = drive(c, 3, start=0.4, battery=0.1)
    assert [cmd.mode for cmd in cmds] == [Mode.LOW_BATTERY, Mode.SEEKING_DOCK, Mode.SEEKING_DOCK]
    assert cmds[0].is_stop and not c.learning
    cmd = drive(c, 1, start=1.0, battery=0.1, dock=(1.0, 0.3, math.pi))[0]
    assert cmd.mode is Mode.DOCKING and cmd.angular > 0, "dock to the left: turn left"
    cmd = drive(c, 1, start=1.2, battery=0.1, charging=True, dock=(0.2, 0.0, math.pi))[0]
    assert cmd.mode is Mode.CHARGING and cmd.is_stop


def test_model_with_the_wrong_input_width_is_refused(tmp_path):
    path = write_model(tmp_path / "m3.onnx", ControllerConfig(memory_frames=3))
    with pytest.raises(ModelError) as err:
        load_policy(path, ControllerConfig(memory_frames=5))
    assert "3" in str(err.value) and "5" in str(err.value) and "m3.onnx" in str(err.value)


def test_speeds_that_differ_from_the_model_are_refused(forward_model):
    config = ControllerConfig(linear_speed=0.5)
    with pytest.raises(ControllerConfigError, match="action_velocities"):
        Controller(config, load_policy(forward_model), np.random.default_rng(0), 0.0)


@pytest.mark.parametrize("kwargs,needle", [({"memory_frames": 4}, "memory_frames"),
                                           ({"control_rate_hz": -5.0}, "control_rate_hz"),
                                           ({"battery_low": 0.96}, "battery_low"),
                                           ({"safety_stop_distance": float("nan")}, "safety_stop_distance")])
def test_bad_config_values_are_named(kwargs, needle):
    with pytest.raises(ControllerConfigError, match=needle):
        ControllerConfig(**kwargs)


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(depth_value=finite_or_not, ir=st.lists(finite_or_not, min_size=3, max_size=3),
       battery=finite_or_not, stamp_jitter=st.floats(-1.0, 1.0), bumper=st.booleans())
def test_any_readings_give_a_finite_command(forward_model, depth_value, ir, battery, stamp_jitter, bumper):
    c = make(forward_model)
    for k in range(4):
        t = k * PERIOD
        depth = np.full((60, 80), depth_value, dtype=np.float32)
        r = Readings(DepthReading(depth, t + stamp_jitter), RangeReading(np.array(ir, dtype=np.float32), t),
                     BatteryReading(battery, False, float("nan"), t), None, BumperReading(bumper, t))
        cmd = c.step(r, t)
        assert math.isfinite(cmd.linear) and math.isfinite(cmd.angular)


@pytest.mark.parametrize("commitment, driven", [(True, [0, 0, 0, 2, 1]), (False, [0, 1, 0, 2, 1])])
def test_a_turn_keeps_its_direction_until_forward(forward_model, monkeypatch, commitment, driven):
    c = make(forward_model, ControllerConfig(turn_commitment=commitment))
    choices = iter([[1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 1, 0]])   # left, right, left, forward, right
    monkeypatch.setattr(c.policy, "scaled_q_values", lambda state, scale: np.array(next(choices), dtype=np.float32))
    assert [cmd.action for cmd in drive(c, 5)] == driven


def test_reconfigure_takes_run_time_parameters_and_refuses_fixed_ones(forward_model):
    c = make(forward_model)
    c.reconfigure(ControllerConfig(safety_stop_distance=0.5, sensor_timeout_s=1.0))
    assert c.config.safety_stop_distance == 0.5 and c._shield.stop_distance == 0.5
    with pytest.raises(ControllerConfigError, match="memory_frames = 3: expected 5"):
        c.reconfigure(ControllerConfig(memory_frames=3))
    assert c.config.safety_stop_distance == 0.5


@pytest.mark.parametrize("fill, ir", [(np.nan, (np.nan,) * 3), (np.inf, (np.inf,) * 3)])
def test_floods_after_good_frames_never_drive_forward(forward_model, fill, ir):
    """The filter still holds the columns (it bridges no-returns for 8 s); the shield must not trust them."""
    c = make(forward_model)
    assert drive(c, 3)[-1].linear > 0
    flood = drive(c, 10, start=0.6, depth=np.full_like(OPEN, fill), ir=ir)
    assert all(cmd.linear <= 0 and math.isfinite(cmd.angular) for cmd in flood)
    assert all(cmd.vetoed for cmd in flood if cmd.reason.startswith("shield"))
    assert drive(c, 2, start=2.6)[-1].linear > 0, "motion resumes with valid frames"


@pytest.mark.parametrize("fill, ir", [(np.nan, (np.nan,) * 3), (np.inf, (np.inf,) * 3)])
def test_a_flood_stops_forward_at_once_even_while_the_ir_filter_holds_a_return(forward_model, fill, ir):
    """A wall 1.2 m ahead on the centre IR before the flood: the IR filter holds that finite
    estimate for about a second through NaN (and for its confirmations through +Inf); it is
    not a measurement of now (HIL flood test, sim t 10.2-10.6 s)."""
    c = make(forward_model)
    seen = (np.inf, 1.2, np.inf)
    assert drive(c, 3, ir=seen)[-1].linear > 0
    assert math.isfinite(float(c.perceiver.ir[1]))
    flood = drive(c, 5, start=0.6, depth=np.full_like(OPEN, fill), ir=ir)
    assert all(cmd.linear <= 0 for cmd in flood), [(cmd.linear, cmd.reason) for cmd in flood]


def test_seeking_turns_a_full_circle_first_and_again_every_scan_period(forward_model):
    """A dock anywhere in the room comes into view during the turn; the forward-biased model
    drives on between scans (battery 0.15: low, not yet critical)."""
    config = ControllerConfig(seek_scan_period_s=20.0, seek_epsilon=0.0)
    c = make(forward_model, config)
    drive(c, 2)
    cmds = drive(c, 150, start=0.4, battery=0.15)
    seek = [cmd for cmd in cmds if cmd.mode is Mode.SEEKING_DOCK]
    scan = [cmd for k, cmd in enumerate(seek) if (k * PERIOD) % 20.0 < config.seek_scan_s - 1e-9]
    assert scan and all(cmd.action == LEFT and cmd.linear == 0.0 and cmd.reason.startswith("seeking: turning")
                        for cmd in scan)
    assert len(scan) == 2 * math.ceil(config.seek_scan_s / PERIOD)  # at the start and again 20 s in
    between = [cmd for k, cmd in enumerate(seek) if (k * PERIOD) % 20.0 >= config.seek_scan_s + PERIOD]
    assert between and all(cmd.action == FORWARD for cmd in between), "between scans the policy drives"
    with pytest.raises(ControllerConfigError, match="seek_scan_period_s"):
        ControllerConfig(seek_scan_period_s=5.0)                  # shorter than one turn (7.85 s)
    assert not any(cmd.reason.startswith("seeking: turning")
                   for cmd in drive(make(forward_model, ControllerConfig(seek_scan_period_s=0.0)), 10, battery=0.15))
