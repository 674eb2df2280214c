"""The Fast DDS profile `mmqn run` and `mmqn hil` start with (docs/ros.md, Fast DDS and large frames).

Fast DDS's default shared-memory segment (0.5 MB) is smaller than one 640 x 480 16UC1 depth
image (600 kB), so such frames go over fragmented UDP, and a best-effort reader loses whole
frames when the socket buffer overflows on a busy machine (`depth stale` stops). The shipped
profile, `fastdds_shm.xml` beside this module, adds an 8 MB shared-memory transport and keeps
the built-in ones. Fast DDS reads FASTRTPS_DEFAULT_PROFILES_FILE once, when rclpy creates the
first participant, so it is set in this process's environment before rclpy.init (or in a
child's environment before it starts).

A choice the user made wins: a profile file named in the environment (Fast DDS 2's
FASTRTPS_DEFAULT_PROFILES_FILE, Fast DDS 3's FASTDDS_DEFAULT_PROFILES_FILE), a
DEFAULT_FASTRTPS_PROFILES.xml in the working directory (Fast DDS loads it by itself), or an
RMW that is not Fast DDS. Free of rclpy: it runs before rclpy is imported.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, MutableMapping
from dataclasses import dataclass
from pathlib import Path

FASTDDS_PROFILE = Path(__file__).with_name("fastdds_shm.xml")
PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"          # what Fast DDS 2 (Humble, Jazzy) reads
USER_VARIABLES = (PROFILE_VARIABLE, "FASTDDS_DEFAULT_PROFILES_FILE")
WORKING_DIRECTORY_PROFILE = "DEFAULT_FASTRTPS_PROFILES.xml"   # loaded by Fast DDS unless SKIP_DEFAULT_XML_FILE=1


@dataclass(frozen=True)
class ProfileChoice:
    variables: dict[str, str]   # to set in the environment (empty: leave it as it is)
    message: str                # one log line: which profile, and why


def choose_profile(env: Mapping[str, str], cwd: Path, shipped: Path = FASTDDS_PROFILE) -> ProfileChoice:
    """Which Fast DDS profile a process started with `env` in `cwd` should use."""
    rmw = env.get("RMW_IMPLEMENTATION", "")
    if rmw and not rmw.startswith("rmw_fastrtps"):
        return ProfileChoice({}, f"Fast DDS profile: none (RMW_IMPLEMENTATION={rmw} is not Fast DDS; large frames "
                                 "need that RMW's own shared-memory set-up)")
    for name in USER_VARIABLES:
        if env.get(name):
            path = Path(env[name])
            shipped_note = " (the shipped one)" if path.resolve() == shipped.resolve() else ""
            missing = "" if path.is_file() else "; no such file: Fast DDS ignores it"
            return ProfileChoice({}, f"Fast DDS profile: {path}{shipped_note}, from {name} in the environment"
                                     f"{missing}")
    local = cwd / WORKING_DIRECTORY_PROFILE
    if env.get("SKIP_DEFAULT_XML_FILE") != "1" and local.is_file():
        return ProfileChoice({}, f"Fast DDS profile: {local}, Fast DDS's default file in the working directory "
                                 f"(the shipped {shipped.name} is not applied)")
    if not shipped.is_file():
        return ProfileChoice({}, f"Fast DDS profile: none ({shipped} is missing from the installed package; "
                                 f"large frames may go over fragmented UDP)")
    return ProfileChoice({PROFILE_VARIABLE: str(shipped)},
                         f"Fast DDS profile: {shipped}, the shipped one (8 MB shared memory for large frames; "
                         f"{PROFILE_VARIABLE} was not set, a set one wins)")


def apply_profile(env: MutableMapping[str, str] | None = None, cwd: Path | None = None) -> str:
    """Set the chosen profile in `env` (this process's environment by default: call it before
    rclpy.init) and return the log line that says which and why."""
    target = os.environ if env is None else env
    choice = choose_profile(target, Path.cwd() if cwd is None else cwd)
    target.update(choice.variables)
    return choice.message
