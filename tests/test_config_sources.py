"""ControllerConfig is the one source of every default (issue 13, item 4): the sub-configs it
builds have none of their own."""

from __future__ import annotations

import dataclasses

import pytest

from controller.core.config import ControllerConfig
from controller.mission.docking import DockingConfig
from controller.mission.modes import ModeConfig
from controller.safety.near_field import NearFieldConfig
from controller.safety.shield import ShieldConfig

SUB_CONFIGS = (ModeConfig, DockingConfig, ShieldConfig, NearFieldConfig)


@pytest.mark.parametrize("config", SUB_CONFIGS, ids=lambda c: c.__name__)
def test_the_sub_configs_have_no_defaults_of_their_own(config):
    defaulted = [f.name for f in dataclasses.fields(config)
                 if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING]
    assert defaulted == [], f"{config.__name__} defaults {defaulted}: ControllerConfig holds every default"
    with pytest.raises(TypeError):
        config()


def test_the_builders_carry_controller_configs_values():
    c = ControllerConfig(robot_radius=0.2, near_field_memory_s=1.0, dock_lost_s=4.0, dock_margin=0.1,
                         near_field_margin=0.05, safety_stop_distance=0.4)
    dock, modes, near, shield = c.docking_config(), c.mode_config(), c.near_field_config(), c.shield_config()
    assert (dock.robot_radius, near.robot_radius, near.memory_s, near.margin) == (0.2, 0.2, 1.0, 0.05)
    assert (modes.dock_lost_s, dock.dock_margin) == (4.0, 0.1)
    assert shield.stop_distance == 0.4
    assert modes.undock_s == pytest.approx(c.undock_distance / c.backoff_speed + c.undock_turn_rad / c.angular_speed)
