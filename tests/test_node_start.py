"""What `mmqn run` checks and says at start, and services that keep their word: the Fast DDS
profile it applies, unknown parameters (warned, with the nearest real name), a checkpoint_dir
it cannot write (refused, exit 2), Ctrl-C at any moment of start-up (one line, no
traceback), and `~/pause_learning` then `~/resume_learning` within one tick (the promised
checkpoint is written).

The checks without DDS run everywhere (also `pytest --jetson`); those that start the node
(marker `ros`) import the ROS helpers inside the test.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from controller.checkpoint.store import check_store_directory
from controller.errors import UserInputError
from controller.ros.dds_profile import FASTDDS_PROFILE, PROFILE_VARIABLE, choose_profile
from controller.ros.parameters import NODE_NAME

REPO = Path(__file__).resolve().parent.parent
NODE = f"/{NODE_NAME}"


# -- the Fast DDS profile ----------------------------------------------------------------------


def test_the_shipped_profile_applies_unless_the_user_chose_one(tmp_path):
    chosen = choose_profile({}, tmp_path)
    assert chosen.variables == {PROFILE_VARIABLE: str(FASTDDS_PROFILE)} and "the shipped one" in chosen.message
    mine = tmp_path / "mine.xml"
    mine.write_text("<profiles/>")
    for name in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        choice = choose_profile({name: str(mine)}, tmp_path)
        assert choice.variables == {} and str(mine) in choice.message and name in choice.message
    assert "no such file" in choose_profile({PROFILE_VARIABLE: str(tmp_path / "gone.xml")}, tmp_path).message
    cyclone = choose_profile({"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}, tmp_path)
    assert cyclone.variables == {} and "not Fast DDS" in cyclone.message
    assert choose_profile({"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}, tmp_path).variables
    (tmp_path / "DEFAULT_FASTRTPS_PROFILES.xml").write_text("<profiles/>")
    assert choose_profile({}, tmp_path).variables == {}
    assert choose_profile({"SKIP_DEFAULT_XML_FILE": "1"}, tmp_path).variables   # Fast DDS skips that file then


def test_the_profile_is_package_data_where_both_commands_find_it():
    text = (REPO / "pyproject.toml").read_text()
    assert '"controller.ros" = ["fastdds_shm.xml"]' in text
    assert FASTDDS_PROFILE.parent == REPO / "controller" / "ros" and "<segment_size>" in FASTDDS_PROFILE.read_text()
    assert not list((REPO / "hil_sim").rglob("*.xml")), "a second copy of the profile"


# -- checkpoint_dir: checked at start ----------------------------------------------------------


def test_the_checkpoint_directory_is_checked_at_start(tmp_path):
    a_file = tmp_path / "f"
    a_file.write_text("x")
    with pytest.raises(UserInputError, match="found a file"):
        check_store_directory(a_file)
    with pytest.raises(UserInputError, match="cannot be created"):
        check_store_directory(a_file / "sub")
    with pytest.raises(UserInputError, match="cannot be created"):
        check_store_directory("/proc/mmqn-no-such/ckpt")
    made = check_store_directory(tmp_path / "new" / "ckpt")
    assert made.is_dir() and list(made.iterdir()) == [], "the write probe was left behind"
    if os.geteuid() != 0:      # root writes anywhere: the probe, not os.access, says so
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(UserInputError, match="not writable"):
            check_store_directory(locked)


@pytest.mark.ros
@pytest.mark.parametrize("how", ["flag", "param"])
def test_a_checkpoint_dir_it_cannot_use_is_refused_at_start(tmp_path, how):
    from tests.ros_helpers import node_process, unique_domain_id

    a_file = tmp_path / "not-a-dir"
    a_file.write_text("x")
    for target, why in ((a_file, "found a file"), (Path("/proc/mmqn-no-such/ckpt"), "cannot be created")):
        given = (["--checkpoint-dir", str(target)] if how == "flag"
                 else ["--ros-args", "-p", f"checkpoint_dir:={target}"])
        with node_process(["run", "--learning", *given], unique_domain_id()) as process:
            assert process.wait(timeout=30) == 2, process.output()
            out = process.output()
        errors = [line for line in out.splitlines() if line.startswith("mmqn run: error:")]
        assert "Traceback" not in out and len(errors) == 1, out
        assert f"checkpoint_dir = '{target}'" in errors[0] and why in errors[0], errors[0]
        assert a_file.read_text() == "x"
