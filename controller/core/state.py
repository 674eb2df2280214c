"""A Controller's state for checkpoints (controller/learning/runtime.py): arrays for a .npz
(non-finite times such as -inf stay exact there) and JSON for the rest. `self` is the
controller.core.controller.Controller (not imported: it imports this module).

The place input's visit memory and odometer (controller/core/place_feed.py) go under
PLACE_INPUT_PREFIX, and are restored on a real restart too, as the place memory is; a
checkpoint without them (from before the place input, or of a frames-only model) restores the
rest and keeps the fresh feed."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np

from controller.core.place import PlaceKeeper
from controller.core.place_feed import PlaceFeed
from controller.mission.modes import Mode, ModeState
from controller.perception.perceiver import Perceiver
from controller.perception.readings import restored_track
from controller.perception.stack import StateStack
from controller.safety.near_field import NearField
from controller.state_keys import under_prefix, with_prefix

MODE_TIMES = ("entered_at", "started_at", "last_dock_seen", "last_charging")
PLACE_INPUT_PREFIX = "place_input."


def controller_state(self: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    arrays = with_prefix("perceiver.", self.perceiver.get_state())
    arrays.update(with_prefix("stack.", self.stack.get_state()))
    arrays.update(with_prefix("near.", self._near.get_state()))
    place_arrays, place_meta = self.place.get_state()
    arrays.update(with_prefix("place.", place_arrays))
    arrays["mode_times"] = np.array([getattr(self.mode_state, n) for n in MODE_TIMES], dtype=np.float64)
    arrays["backoff_until"] = np.array(self._backoff_until, dtype=np.float64)
    tracks = {}
    for name, track in self._tracks.items():
        arrays[f"track.{name}.stamp"] = np.array(track.stamp, dtype=np.float64)
        if track.latest is not None:
            arrays.update({f"track.{name}.{f.name}": np.array(getattr(track.latest, f.name))
                           for f in fields(track.latest)})
        tracks[name] = {"present": track.latest is not None, "refused": track.refused}
    meta = {"steps": self.steps, "vetoes": self.vetoes, "collisions": self.collisions,
            "learning": self.learning, "rng": self.rng.bit_generator.state,
            "mode": self.mode_state.mode.value, "resume_mode": self.mode_state.resume_mode.value,
            "driven": self._driven, "pressed": self._pressed, "fault": self._fault, "tracks": tracks,
            "place": place_meta}
    if self.place_feed is not None:
        feed_arrays, meta["place_input"] = self.place_feed.get_state()
        arrays.update(with_prefix(PLACE_INPUT_PREFIX, feed_arrays))
    return arrays, meta


def restore_controller_state(self: Any, arrays: dict[str, np.ndarray], meta: dict[str, Any],
                             exact: bool = True) -> None:
    try:
        rng = np.random.default_rng()
        rng.bit_generator.state = meta["rng"]
        counters = [int(meta[k]) for k in ("steps", "vetoes", "collisions")]
        place = None
        if "place" in meta:        # a checkpoint from before the place memory has none: keep a fresh one
            place = PlaceKeeper(self.config)
            place.set_state(under_prefix(arrays, "place."), meta["place"], exact)
        feed = None
        if self.place_feed is not None and "place_input" in meta:
            feed = PlaceFeed(self.place_feed.place)
            feed.set_state(under_prefix(arrays, PLACE_INPUT_PREFIX), meta["place_input"], exact,
                           (place or self.place).odom.breaks)
        if exact:
            perceiver = Perceiver(self.config.perception, self.config.column_filter, self.config.range_filter,
                                  self.config.control_period_s)
            perceiver.set_state(under_prefix(arrays, "perceiver."))
            stack = StateStack(self.config.memory_frames, self.config.perception.columns)
            stack.set_state(under_prefix(arrays, "stack."))
            near = NearField(self._near.cfg)
            near.set_state(under_prefix(arrays, "near."))
            times = [float(v) for v in arrays["mode_times"]]
            mode_state = ModeState(Mode(meta["mode"]), times[0], times[1], Mode(meta["resume_mode"]),
                                   times[2], times[3])
            tracks = {name: restored_track(name, arrays, meta["tracks"][name]) for name in self._tracks}
    except (KeyError, ValueError, TypeError, IndexError) as error:
        raise ValueError(f"controller state: expected a state saved by this controller, found an error: "
                         f"{type(error).__name__}: {error}") from None
    self.steps, self.vetoes, self.collisions = counters
    self.rng.bit_generator.state = rng.bit_generator.state
    if place is not None:
        self.place = place
    if feed is not None:
        self.place_feed = feed
    if exact:
        self.perceiver, self.stack, self.mode_state, self._tracks = perceiver, stack, mode_state, tracks
        self._near = near
        self.learning = bool(meta["learning"])
        self._backoff_until = float(arrays["backoff_until"])
        self._driven = None if meta["driven"] is None else int(meta["driven"])
        self._pressed, self._fault = bool(meta["pressed"]), meta["fault"]
