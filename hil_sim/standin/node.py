"""The HIL stand-in: the pybullet robot as a ROS 2 node that speaks the real robot's topics.

It publishes what the robot's drivers publish (docs/hil.md's topics: depth/image_raw, ir/left|center|
right, battery_state, detected_dock_pose, bumper, odom) plus /clock, and drives the robot
with cmd_vel under a driver watchdog. Two clocks (clock.ClockMode):

- lockstep: at sim time t every sensor message goes out stamped t, THEN /clock = t; the
  controller (use_sim_time) steps once and answers with one cmd_vel; only then (or after a
  wall-clock timeout, counted) does physics advance one control period. Fast and repeatable.
- realtime: physics steps with wall time at physics_dt, sensors at their drivers' rates.

The run ends after `duration_s` of sim time, or on SIGINT/SIGTERM, and always writes its
summary JSON, trajectory PNG and MCAP recording (each atomically).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from controller.errors import UserInputError
from hil_sim.standin.clock import (
    REAL_RATES,
    ClockMode,
    RateSchedule,
    SimClock,
    Velocity,
    to_ns,
    to_s,
)
from hil_sim.standin.config import HilConfig, Stop
from hil_sim.standin.hil_node import HilNode
from hil_sim.standin.send_home import SendHomeTrigger, charge_cycles, homing_summary
from hil_sim.standin.sensors import SensorPublisher
from hil_sim.standin.summary import (
    RunStats,
    render_run_png,
    run_title,
    write_json,
    write_trace,
)
from hil_sim.world.config import WorldConfig
from hil_sim.world.coverage import CoverageTracker
from hil_sim.world.dock_site import dock_alignment, place_dock
from hil_sim.world.maps import generate_map, split_of
from hil_sim.world.physics import World

DISCOVERY_SETTLE_S = 1.0
TRIP_HOME_MAX_S = 900.0   # --stop-after-homing follows a trip home this long at most (seek_timeout_s is 600)
ODOM_STREAM = 0x0D0   # the odometry's generator: seeded by --seed, apart from the other sensors'


class Run:
    """One HIL run: the world, its coverage and collisions, and the node driving it."""

    def __init__(self, config: HilConfig) -> None:
        self.config = config
        wc = WorldConfig(family=config.family, battery=config.battery, dock=config.dock, start_pose=config.start_pose)
        self.grid = generate_map(config.family, config.map_seed, wc.map)
        if config.dock_pose is not None:
            self.grid = place_dock(self.grid, config.dock_pose, wc.robot.radius)
        self.world = World(wc, self.grid)
        self.period_s = wc.control_period_s
        self.send_home = None if config.send_home is None else SendHomeTrigger(self.grid, wc.robot.radius,
                                                                                config.send_home)
        self.coverage = CoverageTracker(self.grid, wc.robot.radius)
        self.stats = RunStats()
        self.sensors = SensorPublisher(self.world, config.depth, config.faults,
                                       np.random.default_rng(config.seed), config.odom_drift,
                                       np.random.default_rng([config.seed, ODOM_STREAM]))
        self.recorder = None
        try:
            if config.record is not None:
                from hil_sim.standin.record import Recorder

                self.recorder = Recorder(config.record)
            self.node = HilNode(config, self.world, self.stats, self.recorder)
            self.node.odom_to_map = self.sensors.odometry.drift.in_map
        except BaseException:
            if self.recorder is not None:
                self.recorder.abort()
            self.world.close()
            raise
        self.wall_start = time.perf_counter()
        self.stop = Stop()
        self._last_preview_ns = -math.inf
        self.status = "running"
        self._observe()

    @property
    def elapsed(self) -> float:
        return to_s(self.node.sim_ns) - self.config.start_time_s

    def _observe(self) -> None:
        x, y, yaw = self.world.pose()
        self.stats.observe((x, y, yaw), self.elapsed)
        self.coverage.visit(x, y)
        if self.sensors.last_render is not None:
            self.coverage.see(self.sensors.last_render, (x, y, yaw), self.world.config.camera)
        if self.send_home is not None and self.send_home.event is None:
            self.send_home.observe(self.world, (x, y, yaw), self.elapsed)
            if self.send_home.event is not None:
                self.sensors.anchor(self.elapsed)   # `home+` faults count from now

    def _continues(self) -> bool:
        """Until --duration, or SIGINT/SIGTERM, or with --stop-after-cycles N the Nth charge cycle;
        with --stop-after-homing, until the trip home ends,
        which may run past --duration (up to TRIP_HOME_MAX_S after the event): a robot sent home
        late in the run is followed home, not cut off."""
        if self.stop.requested:
            return False
        cycles = self.config.stop_after_cycles
        if cycles is not None and charge_cycles(self.stats.transitions) >= cycles:
            return False
        home = self.send_home
        if home is not None and home.config.stop_after and home.event is not None:
            return not home.ends_run(self.stats.transitions) and self.elapsed < home.event.t + TRIP_HOME_MAX_S
        return self.elapsed < self.config.duration_s - 1e-9

    def _drive(self, duration: float) -> None:
        """Physics for `duration` s; the driver's watchdog may stop the base part-way."""
        now = to_s(self.node.sim_ns)
        hold = self.node.hold
        held_for = min(duration, max(0.0, hold.received_at + hold.timeout_s - now))
        segments = [(hold.command, held_for), (Velocity(), duration - held_for)]
        for v, seconds in segments:
            if seconds < self.world.config.physics_dt / 2:
                continue
            outcome = self.world.step(v.linear, v.angular, seconds)
            if outcome.docked and not self.stats.docking.docked:
                self.stats.docking.contact(self.elapsed, *dock_alignment(self.world.pose(), self.grid.dock))
            self.stats.docking.step(outcome.docked, seconds, self.world.battery_reading().percentage)
            if outcome.new_collision:
                x, y, _ = self.world.pose()
                self.stats.collision(x, y, self.elapsed)

    def _record_preview(self) -> None:
        if self.recorder is None or self.node.sim_ns - self._last_preview_ns < to_ns(self.period_s) - 1:
            return
        preview = self.sensors.depth_preview(to_s(self.node.sim_ns))
        if preview is not None:
            self.recorder.write("depth/image_preview", preview, self.node.sim_ns)
            self._last_preview_ns = self.node.sim_ns

    def lockstep(self) -> None:
        cfg, node = self.config, self.node
        deadline = time.perf_counter() + cfg.wait_s
        while not node.controller_present():
            if self.stop.requested:
                return
            if time.perf_counter() > deadline:
                raise UserInputError(
                    f"--clock lockstep: no controller within --wait {cfg.wait_s:g} s (expected a node publishing "
                    "cmd_vel and subscribed to /clock and depth/image_raw, found none); start `mmqn run "
                    "--ros-args -p use_sim_time:=true` in the same ROS_DOMAIN_ID, or use --clock realtime")
            node.spin(0.05)
        clock = SimClock(to_ns(cfg.start_time_s), to_ns(self.period_s))
        node.sim_ns = clock.now_ns
        first = self.sensors.all(0.0, clock.now)
        # Our side has matched the controller's endpoints, but the first large best-effort
        # messages are lost while discovery finishes on its side: send the first frame a few
        # times before the first tick (the same stamp, so the controller takes it once). Not
        # the bumper: a Bool has no stamp, the controller stamps it on arrival with its clock,
        # which is not yet set.
        stamped = [(topic, msg) for topic, msg in first if topic != "bumper"]
        settle = time.perf_counter() + DISCOVERY_SETTLE_S
        while (left := settle - time.perf_counter()) > 0:
            node.publish(stamped, record=False)
            node.spin(min(left, 0.1))
        self.wall_start = time.perf_counter()
        while self._continues():
            t = clock.elapsed
            messages = first if first is not None else self.sensors.all(t, clock.now)
            first = None
            # The bumper (a Bool) goes out after /clock: it has no stamp and the controller
            # stamps it on arrival, so before the tick's clock it would get the previous one
            # (before the first tick, an unset clock).
            node.publish([m for m in messages if m[0] != "bumper"])
            self._observe()
            self._record_preview()
            node.publish_clock()
            node.publish([m for m in messages if m[0] == "bumper"])
            node.gate.published(time.perf_counter())
            while not node.gate.answered and not self.stop.requested:
                wall = time.perf_counter()
                if node.gate.expired(wall):
                    break
                node.spin(node.gate.remaining(wall))
            node.drain()
            self._drive(self.period_s)
            clock = clock.advanced()
            node.sim_ns = clock.now_ns
        self.stats.lockstep_timeouts = node.gate.timeouts

    def realtime(self) -> None:
        """Sim time follows wall time: physics catches up in physics_dt steps, each sensor
        goes out when its own rate says (a 60 Hz camera is not held to the 50 Hz physics),
        and /clock goes out with every batch, so no message is stamped ahead of it."""
        cfg, node = self.config, self.node
        dt = self.world.config.physics_dt
        start_ns = to_ns(cfg.start_time_s)
        schedule = RateSchedule(REAL_RATES, 0.0, cfg.rate_scale)
        ticks, observed = 0, -math.inf
        self.wall_start = time.perf_counter()
        while self._continues():
            now = time.perf_counter() - self.wall_start
            while (ticks + 1) * dt <= now + 1e-9:       # physics up to the present
                self._drive(dt)
                ticks += 1
                node.sim_ns = start_ns + to_ns(ticks * dt)
            node.sim_ns = start_ns + to_ns(min(now, cfg.duration_s))
            t, stamp = self.elapsed, to_s(node.sim_ns)
            out: list[tuple[str, Any]] = []
            for name in schedule.due(t):
                out += getattr(self.sensors, name)(t, stamp)
            node.publish_clock()
            node.publish(out)
            if t - observed >= self.period_s:
                observed = t
                self._observe()
                self._record_preview()
            wake = min(schedule.next_due(), (ticks + 1) * dt)
            while (left := wake - (time.perf_counter() - self.wall_start)) > 0 and not self.stop.requested:
                node.spin(left)

    def finish(self) -> dict[str, Any]:
        cfg = self.config
        wall = time.perf_counter() - self.wall_start
        extra = {
            "map": {"family": cfg.family, "seed": cfg.map_seed, "split": split_of(cfg.map_seed)},
            "start_pose": [round(v, 4) for v in self.stats.trajectory[0]] if self.stats.trajectory else None,
            "start": "docked" if cfg.start_docked else ("map" if cfg.start_pose is None else "--start-pose"),
            "clock": cfg.clock.value,
            "status": self.status,
            "depth": {"encoding": cfg.depth.encoding, "size": [cfg.depth.width, cfg.depth.height],
                      "rendered": [cfg.depth.render_width, cfg.depth.render_height]},
            "rate_scale": cfg.rate_scale,
            "faults": list(cfg.fault_specs),
            "model_id": self.node.last_diagnostics.get("model_id"),
            "controller_notes": self.node.notes,
            "trail_home_crumbs": 0 if self.node.trail is None else len(self.node.trail),
            "docking": {**self.stats.docking.summary(), "dock_present": cfg.dock.present,
                        "dock_pose": [round(v, 3) for v in (self.grid.dock.x, self.grid.dock.y, self.grid.dock.yaw)],
                        "dock_placed": "map" if cfg.dock_pose is None else "--dock-pose",
                        "charge_cycles": charge_cycles(self.stats.transitions)},
            "odometry": self.sensors.odometry.summary(),
        }
        if self.send_home is not None:
            extra["homing"] = homing_summary(self.send_home, self.stats.trajectory_times, self.stats.trajectory,
                                             self.stats.transitions)
        summary = self.stats.summary(coverage=self.coverage.coverage, seen=self.coverage.seen_fraction,
                                     sim_seconds=self.elapsed, wall_seconds=wall, extra=extra)
        if cfg.summary is not None:
            write_json(cfg.summary, summary)
        if cfg.png is not None:
            render_run_png(self.grid, cfg.png, trajectory=self.stats.trajectory, collisions=self.stats.collisions,
                           visited=self.coverage.visited, title=run_title(summary), modes=self.stats.trajectory_modes,
                           dock_present=cfg.dock.present,
                           dock_label="dock" if cfg.dock_pose is None else "dock (--dock-pose)",
                           odometry=self.sensors.odometry.track.map_segments(),
                           odometry_label="odometry (exact)" if cfg.odom_drift.exact else "odometry (drifted)",
                           sent_home=extra.get("homing", {}).get("sent_home_pose"),
                           trail=self.node.trail,
                           start=cfg.start_pose)
        if cfg.trace is not None:
            write_trace(cfg.trace, self.stats.trace)
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        return summary

    def close(self) -> None:
        self.stop.restore()
        if self.recorder is not None:
            self.recorder.abort()   # an error before finish(): no half-written recording
        self.node.close()
        self.world.close()


def run(config: HilConfig) -> dict[str, Any]:
    hil = Run(config)
    try:
        if config.clock is ClockMode.LOCKSTEP:
            hil.lockstep()
        else:
            hil.realtime()
        hil.status = "interrupted" if hil.stop.requested else "completed"
        return hil.finish()
    finally:
        hil.close()
