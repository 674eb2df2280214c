"""Time keeping of the HIL stand-in, pure of ROS: the sim clock, the lockstep gate, the
driver's command hold and the sensor rate schedule.

Sim time is kept in integer nanoseconds so that every `/clock` value is an exact multiple
of the control period: the controller's timer (on the ROS clock, use_sim_time) fires when
`/clock` crosses a multiple of its period, and a float sum of 0.2 s steps drifts off them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

NS = 1_000_000_000


class ClockMode(str, Enum):
    """How sim time advances."""

    LOCKSTEP = "lockstep"   # only after the controller answered (or a wall-clock timeout)
    REALTIME = "realtime"   # with wall time; sensors at their real rates


def to_ns(seconds: float) -> int:
    return round(seconds * NS)


def to_s(ns: int) -> float:
    return ns / NS


@dataclass(frozen=True)
class SimClock:
    """Sim time as `start + ticks * period`, in nanoseconds.

    Start is non-zero because ROS time 0 means "not set": a controller on use_sim_time
    ignores its timer until the clock is set.
    """

    start_ns: int
    period_ns: int
    ticks: int = 0

    def __post_init__(self) -> None:
        if self.start_ns <= 0 or self.period_ns <= 0 or self.ticks < 0:
            raise ValueError(f"SimClock({self.start_ns}, {self.period_ns}, {self.ticks}): "
                             "expected start > 0, period > 0, ticks >= 0")
        if self.start_ns % self.period_ns:
            raise ValueError(f"SimClock start {self.start_ns} ns: expected a multiple of the period "
                             f"({self.period_ns} ns), so the controller's timer fires on every tick")

    @property
    def now_ns(self) -> int:
        return self.start_ns + self.ticks * self.period_ns

    @property
    def now(self) -> float:
        return to_s(self.now_ns)

    @property
    def elapsed(self) -> float:
        """Sim seconds since the start."""
        return to_s(self.ticks * self.period_ns)

    def advanced(self, ticks: int = 1) -> SimClock:
        return SimClock(self.start_ns, self.period_ns, self.ticks + ticks)


class LockstepGate:
    """Whether the controller has answered the last `/clock` tick.

    A command counts as the answer only if it arrived after that tick was published: one
    sent for an earlier tick (late, or a duplicate) must not release the next step.
    """

    def __init__(self, timeout_s: float) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"lockstep timeout {timeout_s!r}: expected seconds > 0")
        self.timeout_s = timeout_s
        self.timeouts = 0
        self._tick_wall = -math.inf
        self._answered = True

    def published(self, wall: float) -> None:
        """The tick went out at wall time `wall`; wait for an answer from now on."""
        self._tick_wall = wall
        self._answered = False

    def command(self, wall: float) -> None:
        if wall >= self._tick_wall:
            self._answered = True

    @property
    def answered(self) -> bool:
        return self._answered

    def expired(self, wall: float) -> bool:
        """True once the wait has lasted the timeout (counted once per tick)."""
        if self._answered or wall - self._tick_wall < self.timeout_s:
            return False
        self.timeouts += 1
        self._answered = True  # released: the step goes ahead on the held (or stopped) command
        return True

    def remaining(self, wall: float) -> float:
        return max(0.0, self.timeout_s - (wall - self._tick_wall))


@dataclass(frozen=True)
class Velocity:
    linear: float = 0.0
    angular: float = 0.0


STOP = Velocity()


@dataclass(frozen=True)
class DriverHold:
    """The base driver's command watchdog: the last cmd_vel holds for `timeout_s` of sim
    time after it arrived, then the base stops (Kobuki's driver uses 0.6 s)."""

    timeout_s: float = 0.6
    command: Velocity = STOP
    received_at: float = -math.inf

    def receive(self, command: Velocity, now: float) -> DriverHold:
        if not (math.isfinite(command.linear) and math.isfinite(command.angular)):
            return DriverHold(self.timeout_s)  # a real base refuses a non-finite command: stop
        return DriverHold(self.timeout_s, command, now)

    def velocity(self, now: float) -> Velocity:
        return self.command if now - self.received_at <= self.timeout_s + 1e-9 else STOP


@dataclass(frozen=True)
class StreamRate:
    name: str
    hz: float


# The real drivers' rates: a Kinect/Astra at 30 Hz, Sharp IR rangers polled at 20 Hz, the
# Kobuki's odometry at 50 Hz (its core sensors are 50 Hz), battery at 1 Hz.
REAL_RATES = (
    StreamRate("depth", 30.0), StreamRate("ir", 20.0), StreamRate("bumper", 20.0),
    StreamRate("odom", 50.0), StreamRate("dock", 10.0), StreamRate("battery", 1.0),
)


class RateSchedule:
    """Which streams are due at a given time, each at its own rate.

    A stream that fell behind (a slow render) publishes once and skips the missed slots
    rather than bursting, as a driver does.
    """

    def __init__(self, rates: tuple[StreamRate, ...], start: float, scale: float = 1.0) -> None:
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"rate scale {scale!r}: expected a number > 0")
        self.periods = {r.name: 1.0 / (r.hz * scale) for r in rates}
        self._next = {name: start for name in self.periods}

    def due(self, now: float) -> list[str]:
        out = []
        for name, period in self.periods.items():
            nxt = self._next[name]
            if now + 1e-9 >= nxt:
                out.append(name)
                missed = math.floor((now + 1e-9 - nxt) / period)
                self._next[name] = nxt + (missed + 1) * period
        return out

    def next_due(self) -> float:
        return min(self._next.values())
