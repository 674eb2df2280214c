"""`~/place_memory`'s sender: the place memory's trail home as a nav_msgs/Path, sent only when
it changed (the node's timer calls it at most once a second, off the control tick); and how the
node reports the core's place warnings (odometry, the place input) in diagnostics and the log."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from controller.policy.place_input import PlaceInput
from controller.ros import conversions as rc


class TrailPublisher:
    """Remembers what it last sent. The frame is the odometry's as received (a tf prefix
    kept); the node sets `frame_id` from each accepted odometry message."""

    def __init__(self, publish: Callable[[Any], Any], frame_id: str = rc.ODOM_FRAME) -> None:
        self._publish = publish
        self.frame_id = frame_id
        self._sent: tuple[np.ndarray, str] = (np.empty((0, 2)), frame_id)   # nothing yet: like an empty trail

    def offer(self, trail: np.ndarray | None, stamp: float) -> bool:
        """Send `trail` ((N, 2) x, y; None: no trail) unless it is what was last sent; True if
        sent. A trail that is gone goes out once as an empty Path, so a late (transient local)
        subscriber never gets a stale one. ValueError for a trail that is not (N, 2) and finite."""
        points = np.empty((0, 2)) if trail is None else np.asarray(trail, dtype=np.float64)
        if self.frame_id == self._sent[1] and np.array_equal(points, self._sent[0]):
            return False
        self._publish(rc.trail_to_path(points, stamp, self.frame_id))
        self._sent = (points.copy(), self.frame_id)
        return True


def place_warnings(values: dict[str, Any], level: str, message: str) -> tuple[str, str]:
    """The diagnostics' level and message with the core's place warnings: odometry that cannot
    be trusted (the mission goes on without the way home) and a place input fed zeros (the
    policy drives on without knowing where it has been) make it at least WARN, and say so."""
    for key, label in (("odometry", "odometry"), ("place_input", "place input")):
        warn = values.get(key, {}).get("warn", "")
        if warn:
            level = "ERROR" if level == "ERROR" else "WARN"
            message = f"{message}; {label}: {warn}"
    return level, message


def describe_place(place: PlaceInput | None) -> str:
    """The model's place input for the start-up line; "none" for a frames-only model."""
    return "none" if place is None else place.describe()


class ZeroSpells:
    """One log line per spell of a place input fed zeros (controller/core/place_feed.py), not one a tick."""

    def __init__(self) -> None:
        self.seen = 0

    def news(self, feed: Any) -> str | None:
        """What to warn of for `feed` (a PlaceFeed, or None for a frames-only model), if it is new."""
        if feed is None or feed.spells == self.seen:
            return None
        self.seen = feed.spells
        return (f"place input ({feed.place.describe()}): {feed.state}; the policy is fed zeros for where it "
                "has been until odometry is back")
