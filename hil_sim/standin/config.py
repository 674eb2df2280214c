"""What a HIL run is asked to do (`mmqn hil`'s options, checked in mmqn_cli/hil.py), and
the signal flag that ends it cleanly."""

from __future__ import annotations

import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_sim.standin.clock import ClockMode
from hil_sim.standin.fault_schedule import ScheduledFault
from hil_sim.standin.send_home import SendHomeConfig
from hil_sim.standin.sensors import DepthFormat
from hil_sim.world.config import BatteryConfig, DockConfig
from hil_sim.world.odometry import OdomDriftConfig


@dataclass(frozen=True)
class HilConfig:
    family: str = "rooms"
    map_seed: int = 10_000                  # held out from training
    seed: int = 0                           # sensor noise
    clock: ClockMode = ClockMode.LOCKSTEP
    duration_s: float = 180.0               # sim seconds
    depth: DepthFormat = field(default_factory=DepthFormat)
    rate_scale: float = 1.0                 # sensors at this multiple of their rates
    faults: tuple[ScheduledFault, ...] = ()
    fault_specs: tuple[str, ...] = ()
    record: Path | None = None
    summary: Path | None = None
    png: Path | None = None
    trace: Path | None = None               # CSV of every cmd_vel: sim time, command, pose
    lockstep_timeout_s: float = 2.0         # wall seconds to wait for the controller's answer
    driver_timeout_s: float = 0.6           # the Kobuki driver's cmd_vel watchdog
    start_time_s: float = 1.0               # ROS time 0 means "not set"
    wait_s: float = 60.0                    # lockstep: wall seconds to wait for a controller to appear
    controller_node: str = "mmqn_controller"  # whose ~/mode and diagnostics the summary counts
    battery: BatteryConfig = field(default_factory=BatteryConfig)   # --battery-* (drain, charge, start)
    # A detector's pose noise (1 cm, 0.01 rad per detection, an AR-tag detector's order); --no-dock: none.
    dock: DockConfig = field(default_factory=lambda: DockConfig(detect_noise_sigma=0.01))
    # --dock-pose: the dock stands here (face centre x, y and outward normal yaw, map metres)
    # instead of the map's site; None = the map's.
    dock_pose: tuple[float, float, float] | None = None
    start_pose: tuple[float, float, float] | None = None   # --start-pose; None = the map's start
    # The odometry's drift (--odom-drift scales it; 0 = exact, relative to the start pose).
    odom_drift: OdomDriftConfig = field(default_factory=OdomDriftConfig)
    start_docked: bool = False    # --start docked: start_pose is the dock's docked pose
    send_home: SendHomeConfig | None = None   # --send-home-far (send_home.py); None = no event
    stop_after_cycles: int | None = None      # --stop-after-cycles: end after N charge cycles (send_home.charge_cycles)


class Stop:
    """SIGINT/SIGTERM set a flag; the loop ends at the next step and writes its outputs."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum: int, frame: Any) -> None:
        self.requested = True

    def restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
