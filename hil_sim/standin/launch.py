"""Starting and ending the two processes of a HIL run (the stand-in and the controller node)
over DDS, from Python: there is no `ros2 launch` in a pip-installed ROS.

Each run gets a private ROS_DOMAIN_ID and localhost-only discovery, so runs side by side
(tests, a demo, another engineer's node) never see each other's topics.
"""

from __future__ import annotations

import atexit
import fcntl
import itertools
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import IO

from controller.ros.dds_profile import apply_profile

REPO_MODEL = Path(__file__).resolve().parents[2] / "models" / "mmqn.onnx"
DOMAIN_RANGE = (1, 101)   # Fast DDS's ports fit domains 0-101 on Linux; 0 is everyone's default
_COUNTER = itertools.count()
LOCK_DIR = Path(tempfile.gettempdir()) / "mmqn-ros-domains"
_HELD: list[IO[str]] = []   # domain lock files, held until this process exits


def private_domain() -> int:
    """A domain no other process on this machine holds: one lock file per id, taken with
    flock and held for the life of this process (the kernel drops it if the process dies),
    so a demo, a benchmark and parallel test runs never share a domain. Tried from a
    pid-spread start, so they rarely even contend."""
    lo, hi = DOMAIN_RANGE
    LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() * 7 + next(_COUNTER) * 13
    for offset in range(hi - lo):
        domain = lo + (start + offset) % (hi - lo)
        handle = open(LOCK_DIR / f"{domain}.lock", "a")  # noqa: SIM115 - held open on purpose
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _HELD.append(handle)
        if len(_HELD) == 1:
            atexit.register(_release_domains)
        return domain
    raise RuntimeError(f"ROS domains: all of {lo}-{hi - 1} are held by other processes (lock files in {LOCK_DIR})")


def _release_domains() -> None:
    """Close the held lock files at exit (the kernel would drop the locks anyway; this
    keeps Python from warning about files it had to close itself)."""
    while _HELD:
        _HELD.pop().close()


def ros_environment(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if env.get("ROS_DISTRO") == "humble":   # Humble predates the discovery range
        env["ROS_LOCALHOST_ONLY"] = "1"
    else:
        env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated since Iron: it would override the range
    env.pop("ROS_STATIC_PEERS", None)
    apply_profile(env)   # the shipped Fast DDS profile unless one is chosen: what `mmqn run` and `mmqn hil` apply too
    env["PYTHONUNBUFFERED"] = "1"
    return env


def mmqn_command(*args: str) -> list[str]:
    """`mmqn ARGS` with this interpreter (the venv's), whatever is on PATH."""
    return [sys.executable, "-m", "mmqn_cli.main", *args]


def controller_command(model: Path = REPO_MODEL, *ros_args: str, seed: int | None = None) -> list[str]:
    """`mmqn run` on sim time. A seed makes its random draws repeat (SEEKING_DOCK's
    seek_epsilon actions), so a demo or a trial does too."""
    seeded = () if seed is None else ("--seed", str(seed))
    return mmqn_command("run", "--model", str(model), *seeded, "--ros-args", "-p", "use_sim_time:=true", *ros_args)


class Process:
    """One child process with its output in a log file; `stop()` always reaps it."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log: Path) -> None:
        self.name = name
        self.argv = argv
        self.log = Path(log)
        self._out: IO[bytes] = open(self.log, "wb")  # noqa: SIM115 - lives as long as the child; stop() closes it
        # Its own session: a Ctrl-C at the terminal reaches us, and we end the child in order.
        self.popen = subprocess.Popen(argv, env=env, stdout=self._out, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait(self, timeout: float) -> int | None:
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def signal(self, signum: int) -> None:
        if self.alive():
            self.popen.send_signal(signum)

    def kill(self) -> None:
        """SIGKILL, no clean-up (a crash), then reap."""
        if self.alive():
            self.popen.kill()
        self.popen.wait()
        self._out.close()

    def stop(self, grace_s: float = 10.0) -> int:
        """SIGTERM (a clean shutdown), then SIGKILL after `grace_s`; returns the exit status."""
        if self.alive():
            self.popen.send_signal(signal.SIGTERM)
            if self.wait(grace_s) is None:
                self.popen.kill()
        rc = self.popen.wait()
        self._out.close()
        return rc

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])
