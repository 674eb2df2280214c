"""The safety shield: no forward into something close or unknown, turn to the freer side."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.actions import FORWARD, LEFT, RIGHT
from controller.core.config import ControllerConfig
from controller.safety.shield import shield

CFG = replace(ControllerConfig().shield_config(), stop_distance=0.35)
CLEAR = np.full(80, 3.0, dtype=np.float32)
KNOWN = np.zeros(80, dtype=bool)


def test_forward_in_the_open_passes():
    d = shield(FORWARD, CLEAR, KNOWN, np.inf, True, CFG)
    assert d.action == FORWARD and not d.vetoed


def test_close_ahead_is_vetoed_toward_the_freer_side():
    ranges = CLEAR.copy()
    ranges[30:40] = 0.2
    ranges[0:20] = 0.8   # left is tighter than the right
    d = shield(FORWARD, ranges, KNOWN, np.inf, True, CFG)
    assert d.vetoed and d.action == RIGHT
    ranges[0:20], ranges[60:80] = 3.0, 0.8
    assert shield(FORWARD, ranges, KNOWN, np.inf, True, CFG).action == LEFT


@pytest.mark.parametrize("ir", [-np.inf, 0.2])
def test_ir_centre_close_vetoes(ir):
    assert shield(FORWARD, CLEAR, KNOWN, ir, True, CFG).vetoed


def test_unknown_ahead_blocks_only_without_a_valid_ir():
    unknown = KNOWN.copy()
    unknown[20:60] = True
    assert shield(FORWARD, CLEAR, unknown, np.nan, False, CFG).vetoed
    assert not shield(FORWARD, CLEAR, unknown, np.inf, True, CFG).vetoed, "IR +Inf: nothing in range"


def test_turns_are_never_vetoed():
    ranges = np.full(80, 0.1, dtype=np.float32)
    for action in (LEFT, RIGHT):
        assert shield(action, ranges, KNOWN, -np.inf, True, CFG).action == action


def test_bad_stop_distance_is_named():
    with pytest.raises(ValueError, match="safety_stop_distance"):
        replace(CFG, stop_distance=-0.1)


@pytest.mark.parametrize("ir, ir_valid, vetoed", [
    (np.nan, False, True),    # NaN flood: nothing measured ahead
    (np.inf, True, True),     # Inf flood: IR "nothing in range" is no return either
    (1.0, True, False),       # the IR measures a free metre ahead
])
def test_a_frame_without_any_return_ahead_needs_an_ir_return(ir, ir_valid, vetoed):
    d = shield(FORWARD, CLEAR, KNOWN, ir, ir_valid, CFG, depth_return=False)
    assert d.vetoed is vetoed
    assert not shield(FORWARD, CLEAR, KNOWN, np.inf, True, CFG, depth_return=True).vetoed
