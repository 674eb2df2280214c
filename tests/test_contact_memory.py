"""The shield's contact memory (controller/safety/contact.py, NearField.touch): a bumper contact is
kept as an arc of rim points, carried with the motion, and vetoes forward until turned clear."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.actions import LEFT, RIGHT
from controller.core.config import ControllerConfig, ControllerConfigError
from controller.safety.contact import touched_arc
from controller.safety.near_field import CONTACT_REASON, NearField

CONFIG = ControllerConfig()
NEAR = CONFIG.near_field_config()
SECTIONS = ((0, 20), (60, 80))
CLEAR = np.array([np.inf, np.inf, np.inf])
NONE_SEEN = np.empty((0, 3))
R = CONFIG.robot_radius
ARC = math.radians(CONFIG.contact_arc_deg)
TURN_STEP = CONFIG.angular_speed * CONFIG.control_period_s


def arc(linear=0.25, angular=0.0, seen=NONE_SEEN, ir=CLEAR, ranges=None):
    return touched_arc(linear, angular, seen, ir, ranges, SECTIONS, R, CONFIG.contact_touch_range, ARC)


def test_nothing_seen_driving_forward_is_the_whole_front_half_cleared_toward_the_freer_side():
    even = arc(ranges=np.full(80, 3.0))
    assert "leading half" in even.why
    assert np.degrees(even.bearings).min() == pytest.approx(-80.0)
    assert np.degrees(even.bearings).max() == pytest.approx(80.0)
    assert arc(ranges=np.r_[np.full(20, 2.9), np.full(60, 3.0)]).turn == RIGHT      # toward the freer right
    # The issue's loop: IR left 0.56 m, centre 0.99, right clear. A nearer side says nothing of where
    # the body touched (the evaluation found contacts on the clear side as often), so: the front half.
    issue = arc(ir=np.array([0.56, 0.99, np.inf]))
    assert "leading half" in issue.why and issue.turn == RIGHT
    assert arc(ir=np.array([np.inf, np.inf, -np.inf])).turn == LEFT                  # REP 117 -Inf: closest


def test_a_return_kept_at_the_rim_is_what_was_hit():
    seen = np.array([[R * math.cos(1.2), R * math.sin(1.2) + 0.02, 0.4],   # 69 deg left, 2 cm off the rim
                     [1.0, -0.3, 0.2]])                                   # far: not it
    a = arc(seen=seen, ir=np.array([np.inf, np.inf, 0.3]))               # the right IR would say right
    assert "seen" in a.why and a.turn == RIGHT
    assert np.degrees(a.bearings).mean() == pytest.approx(math.degrees(math.atan2(seen[0, 1], seen[0, 0])))
    assert np.ptp(np.degrees(a.bearings)) == pytest.approx(60.0)


def test_reversing_puts_the_contact_behind_where_forward_never_meets_it():
    a = arc(linear=-0.1)
    assert np.all(np.cos(a.bearings) < 0)
    near = NearField(NEAR)
    near.touch(a.bearings, a.turn)
    assert near.blocking() is None


def test_a_contact_blocks_forward_through_the_back_off_until_turned_clear():
    near = NearField(NEAR)
    a = arc()
    near.touch(a.bearings, a.turn)
    assert near.blocking() == (a.turn, CONTACT_REASON)
    for _ in range(5):                      # the back-off: 1 s at 0.1 m/s
        near.move(-0.02, 0.0, 0.2)
    assert near.blocking() == (a.turn, CONTACT_REASON), "backing off 0.1 m does not clear the place"
    sign = 1.0 if a.turn == LEFT else -1.0
    turns = 0
    while near.blocking() is not None:
        near.move(0.0, sign * TURN_STEP, 0.2)
        turns += 1
        assert turns < 30
    assert 90.0 <= math.degrees(turns * TURN_STEP) <= 180.0, math.degrees(turns * TURN_STEP)


def test_a_contact_is_forgotten_after_contact_memory_s_or_when_far_and_off_at_zero():
    short = NearField(replace(NEAR, contact_memory_s=1.0))
    short.touch(arc().bearings, LEFT)
    for _ in range(5):
        short.move(0.0, 0.0, 0.2)
    assert short.blocking() is not None
    short.move(0.0, 0.0, 0.2)
    assert len(short.contacts) == 0 and short.blocking() is None
    far = NearField(NEAR)
    far.touch(arc().bearings, LEFT)
    far.move(-2.0, 0.0, 1.0)
    assert len(far.contacts) == 0
    off = NearField(replace(NEAR, contact_memory_s=0.0))
    off.touch(arc().bearings, LEFT)
    assert len(off.contacts) == 0 and off.blocking() is None


def test_the_state_round_trips_and_a_bad_one_is_refused_whole():
    near = NearField(NEAR)
    near.observe(np.array([0.05, np.inf, np.inf]))
    near.touch(arc().bearings, RIGHT)
    other = NearField(NEAR)
    other.set_state(near.get_state())
    assert np.array_equal(other.points, near.points) and np.array_equal(other.contacts, near.contacts)
    assert other.blocking() == near.blocking()
    bad = dict(near.get_state(), cy=np.zeros(1))
    with pytest.raises(ValueError, match="near-field state"):
        other.set_state(bad)
    assert np.array_equal(other.contacts, near.contacts)


@pytest.mark.parametrize("kwargs, needle", [({"contact_memory_s": -1.0}, "contact_memory_s"),
                                            ({"contact_memory_s": 1e9}, "contact_memory_s"),
                                            ({"contact_arc_deg": 120.0}, "contact_arc_deg"),
                                            ({"contact_ahead": 0.0}, "contact_ahead"),
                                            ({"contact_range": float("nan")}, "contact_range")])
def test_bad_contact_settings_are_named(kwargs, needle):
    with pytest.raises(ControllerConfigError, match=needle):
        ControllerConfig(**kwargs)


def test_the_contact_memory_works_with_the_near_field_memory_off(forward_model):
    """near_field_memory_s 0 turns off the kept returns, not the contacts: the step-to-step carry
    of what is kept must not wipe them."""
    from tests.test_core import drive, make

    c = make(forward_model, ControllerConfig(near_field_memory_s=0.0, backoff_s=0.5))
    drive(c, 2)
    drive(c, 3, start=0.4, bumper=True)
    later = drive(c, 3, start=1.2, bumper=False)
    assert later[0].vetoed and "bumper memory" in later[0].reason
