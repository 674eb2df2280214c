"""Where the robot has been, as a small egocentric grid the Q-network can be fed (issue 16, item 2).

`VisitMemory` keeps a visit weight per odom-frame cell of `cell_m` squares. Each control step
`visit` adds 1 to the robot's cell after fading what was there; `crop` reads a cells x cells
window of those weights centred on the robot and turned into its frame, squashed to [0, 1),
which a model declaring `mmqn.place_input` {"kind": "visits-v1", ...} takes after the stack
(controller/policy/place_input.py; the contract checks the parameters and the width).

A weight fades two ways. With time: halved every `half_life_s`, so the robot forgets a room it
left long ago. With distance driven since the visit: by exp(-metres / drift_m), because wheel
odometry drifts with distance (docs/docking.md, Odometry) and a cell remembered 100 m of driving
ago is no longer where the odom frame says it is. The two multiply: stored weight w at (t, d)
reads w * exp(-ln2 * (now - t) / half_life_s) * exp(-(driven - d) / drift_m) now. Both fades
are one exponential of the stamp ln2 * t / half_life_s + d / drift_m, and the memory's stamp
never steps back: a clock or odometer behind the latest visit reads as that visit's, so weights
never grow without a visit. Each slot holds its weight scaled to a reference stamp, so a crop
fades every sample with one scalar; the reference moves up (every weight scaled down) when the
stamp passes it by REBASE, long before a scale could overflow.

Storage is bounded: a toroidal ring of n x n slots, n the power of two at or above
ring_factor * cells (64 for 9 cells: 32 m at 0.5 m, 128 kB), cell (i, j) kept at slot
(i mod n, j mod n) with its index, so a slot last written by a cell n cells away reads as
unvisited and is overwritten by the next visit there. Any n >= 2 * cells keeps a rotated crop's
footprint (at most sqrt(2) * (cells - 1) + 2 cells across) from aliasing itself. The weights
seen depend on n only through such overwrites, so training and the robot must use the same
ring_factor (both take VisitConfig's default today; it is not in the model contract).

A crop reads a dense window of the ring, not the ring itself (the control step's cost, docs/design.md
§8): m x m cells in the odom frame (m = min(n, 4h + 4), h the crop's reach in cells, 32 for 9
cells), holding each cell's slot value where the slot's key is that cell and 0 where it is not.
Visits write through to it; it is rebuilt from the ring (vectorised, about every 4.5 m driven at
9 cells) when the robot's cell comes within h of its edge, and after reset() or set_state(). The
crop is then one gather with no key check, and the same numbers as the ring's: m <= n, so no two
window cells share a slot, and a visit that overwrites a slot writes the robot's cell, while the
cell it displaces lies n cells away, outside the window.

Where it is fed:

- Controller.step (controller/core/place_feed.py): when the model declares a place input
  (ControllerConfig.place_input, which the node reads from the model file), one VisitMemory; each
  step that runs the network, with the fresh pose from PlaceKeeper's OdomTracker and the
  odometer (metres summed from consecutive poses fed), step() (visit() then crop()), the crop
  appended after the scaled stack (unscaled: it is already in [0, 1)). Without a fresh pose: zeros, said in
  diagnostics; reset() on a break of the odom frame (reset, jump, silence, freeze). Its state is in
  the controller's checkpoint (get_state()/set_state() under place_input.).
- Training: training.pipeline.ObservationPipeline owns a VisitMemory too and feeds it the env's
  drifted odometry (hil_sim's odom with its drift model, never the true pose), so the policy
  learns from the errors the robot will have; reset() with each episode.
- The learner and replay (controller/learning/): states are columns * frames + cells * cells wide
  (input_width), the replay stores each step's crop beside its frame, the visit reward takes
  visit()'s return, and candidates declare the place input through ExpectedContract.place_input.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import astuple, dataclass

import numpy as np

from controller.navigation.odometry import Pose
from controller.policy.place_input import PlaceInput, check_place_parameters

LN2 = math.log(2.0)
MAX_COORD_M = 1.0e6        # odometry beyond 1000 km is a fault, not a place
MAX_COORD_CELLS = 2 ** 29  # and so is a coordinate this many cells out: keys stay exact
_EMPTY = np.iinfo(np.int64).min   # the key of a slot never visited (no cell encodes to it)
_KEY_SHIFT = 2 ** 32       # key = i * 2**32 + j of the shifted (non-negative) cell indices
_STATE_KEYS = ("config", "key", "value", "clock")
REBASE = 256.0             # exp(256) ~ 1e111: far inside float64, rare (every ~12 h at 120 s)


@dataclass(frozen=True)
class VisitConfig:
    cells: int = 9              # the crop is cells x cells, the robot's cell at its centre
    cell_m: float = 0.5
    half_life_s: float = 120.0  # a weight halves in this long
    drift_m: float = 50.0       # and fades by 1/e per this many metres driven since the visit
    ring_factor: int = 4        # the ring is ring_factor * cells slots on a side

    def __post_init__(self) -> None:
        check_place_parameters(self.cells, self.cell_m, self.half_life_s, self.drift_m, "VisitConfig.")
        if not isinstance(self.ring_factor, int) or isinstance(self.ring_factor, bool) or self.ring_factor < 2:
            raise ValueError(f"VisitConfig.ring_factor = {self.ring_factor!r}: expected an integer >= 2 "
                             "(a smaller ring would alias cells inside one crop)")

    @property
    def ring(self) -> int:
        """Slots on a side: a power of two, so a slot is a bit mask away from a cell index."""
        return 1 << (self.ring_factor * self.cells - 1).bit_length()

    def place_input(self) -> PlaceInput:
        """What a model fed by this memory declares (mmqn.place_input)."""
        return PlaceInput("visits-v1", self.cells, self.cell_m, self.half_life_s, self.drift_m)

    @classmethod
    def from_place_input(cls, place: PlaceInput) -> VisitConfig:
        return cls(place.cells, place.cell_m, place.half_life_s, place.drift_m)


def crop_offsets(cells: int) -> np.ndarray:
    """(3, cells * cells): each sample's (forward, left) offset from the robot in cells, and a 1.
    Row-major over the crop: row 0 farthest ahead, column 0 leftmost (REP 103: x forward, y left)."""
    c = (cells - 1) / 2.0
    rows, cols = np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij")
    return np.stack([(c - rows).ravel(), (c - cols).ravel(), np.ones(cells * cells)]).astype(np.float64)


def squash(weight: np.ndarray) -> np.ndarray:
    """[0, inf) -> [0, 1): one visit reads 0.5, many approach 1."""
    return weight / (1.0 + weight)


class VisitMemory:
    """Visit weights on a bounded toroidal grid of odom-frame cells; see the module docstring."""

    def __init__(self, config: VisitConfig) -> None:
        self.config = config
        n = config.ring
        self._n = n
        self._a = LN2 / config.half_life_s   # fade per second
        self._b = 1.0 / config.drift_m       # fade per metre driven
        self._limit = min(MAX_COORD_M, MAX_COORD_CELLS * config.cell_m)
        # Cell indices are taken shifted by a multiple of n past the farthest allowed coordinate and
        # crop offset: non-negative, so truncation is floor and a mask is mod, in visit and crop alike.
        reach = math.ceil(self._limit / config.cell_m) + config.cells
        self._shift = float(n * (reach // n + 1))
        self._offsets = crop_offsets(config.cells)
        self._key = np.empty(n * n, dtype=np.int64)
        self._value = np.empty(n * n, dtype=np.float64)   # weight * exp(its stamp - self._ref)
        self._ref = -math.inf      # the reference stamp of the values
        self._latest = -math.inf   # the latest visit's stamp
        # The crop's window (module docstring): m x m cells from cell (oi, oj), row-major.
        self._reach = math.ceil(math.sqrt(2.0) * (config.cells - 1) / 2.0) + 1
        m = self._m = min(n, 4 * self._reach + 4)
        rows, cols = np.meshgrid(np.arange(m, dtype=np.int64), np.arange(m, dtype=np.int64), indexing="ij")
        self._window_cells = (rows.ravel(), cols.ravel())
        self._window = np.zeros(m * m, dtype=np.float64)
        self._origin: tuple[int, int] | None = None   # None: rebuild the window at the next crop
        self._index = np.zeros(3)                     # (m, 1, -(oi * m + oj)): a floored cell -> its index
        self._transform = np.zeros((3, 3))            # robot-frame cells -> odom-frame cells, and a 1
        self._transform[2, 2] = 1.0
        self.reset()

    def reset(self) -> None:
        """Forget every visit (a new episode, or a break of the odom frame)."""
        self._key.fill(_EMPTY)
        self._value.fill(0.0)
        self._ref = self._latest = -math.inf
        self._origin = None

    # -- the step ---------------------------------------------------------------------------------

    def _cell(self, pose: Pose, now: float, driven_m: float) -> tuple[float, float, float]:
        """The pose in shifted cell units and the stamp, after the checks both calls need."""
        x, y = float(pose.x), float(pose.y)
        if not (abs(x) <= self._limit and abs(y) <= self._limit and math.isfinite(pose.yaw)):
            raise ValueError(f"pose {tuple(pose)}: expected finite x, y within {self._limit:g} m and a finite yaw")
        if not (math.isfinite(now) and math.isfinite(driven_m)):
            raise ValueError(f"now = {now!r}, driven_m = {driven_m!r}: expected finite seconds and metres")
        stamp = max(self._a * now + self._b * driven_m, self._latest)
        return x / self.config.cell_m + self._shift, y / self.config.cell_m + self._shift, stamp

    def visit(self, pose: Pose, now: float, driven_m: float) -> float:
        """One control step at `pose`: the robot's cell, faded to now, gains 1. Returns the cell's
        faded weight before this visit (0 for ground new to the memory): the visit reward's input
        (controller/learning/reward.py, visit_bonus)."""
        return self._visit(*self._cell(pose, now, driven_m))

    def crop(self, pose: Pose, now: float, driven_m: float) -> np.ndarray:
        """(cells * cells,) float32 in [0, 1): the faded weights at the centres of a cells x cells
        grid of cell_m squares centred on the robot, in its frame (row 0 ahead, column 0 left)."""
        return self._crop(*self._cell(pose, now, driven_m), pose.yaw)

    def step(self, pose: Pose, now: float, driven_m: float) -> tuple[float, np.ndarray]:
        """visit() then crop() at the same pose, as each control step and training step does, with
        the input checked once: (the weight before the visit, the crop after it)."""
        x, y, stamp = self._cell(pose, now, driven_m)
        weight = self._visit(x, y, stamp)
        return weight, self._crop(x, y, stamp, pose.yaw)

    def _visit(self, x: float, y: float, stamp: float) -> float:
        if stamp - self._ref > REBASE:
            factor = math.exp(self._ref - stamp)   # 0 from -inf: nothing was stored
            self._value *= factor
            self._window *= factor
            self._ref = stamp
        scale = math.exp(stamp - self._ref)
        i, j = int(x), int(y)   # crop's centre sample is this same sum, truncated the same way
        slot, key = (i & (self._n - 1)) * self._n + (j & (self._n - 1)), i * _KEY_SHIFT + j
        weight = float(self._value[slot]) / scale if self._key[slot] == key else 0.0
        value = (weight + 1.0) * scale
        self._key[slot], self._value[slot] = key, value
        if self._origin is not None:   # write through to the crop's window
            a, b = i - self._origin[0], j - self._origin[1]
            if 0 <= a < self._m and 0 <= b < self._m:
                self._window[a * self._m + b] = value
        self._latest = stamp
        return weight

    def _crop(self, x: float, y: float, stamp: float, yaw: float) -> np.ndarray:
        i, j, origin = int(x), int(y), self._origin
        if origin is None or not (origin[0] + self._reach <= i < origin[0] + self._m - self._reach and
                                  origin[1] + self._reach <= j < origin[1] + self._m - self._reach):
            self._rebuild(i, j)
        c, s = math.cos(yaw), math.sin(yaw)
        t = self._transform
        t[0, 0], t[0, 1], t[0, 2], t[1, 0], t[1, 1], t[1, 2] = c, -s, x, s, c, y
        cell = np.floor(np.dot(t, self._offsets))   # (3, cells * cells): i, j (>= 0, exact), 1
        value = self._window.take(np.dot(self._index, cell).astype(np.intp))
        # w / (1 + w) with w = value * exp(ref - stamp), one scalar for every sample
        return np.divide(value, value + math.exp(stamp - self._ref), dtype=np.float32)

    def _rebuild(self, i: int, j: int) -> None:
        """Centre the crop's window on cell (i, j), read from the ring (module docstring)."""
        m, n = self._m, self._n
        oi, oj = i - m // 2, j - m // 2
        rows, cols = self._window_cells[0] + oi, self._window_cells[1] + oj
        slot = (rows & (n - 1)) * n + (cols & (n - 1))
        np.copyto(self._window, np.where(self._key[slot] == rows * _KEY_SHIFT + cols, self._value[slot], 0.0))
        self._origin = (oi, oj)
        self._index[:] = (m, 1.0, -float(oi * m + oj))

    # -- checkpoint state (exact resume) ------------------------------------------------------------

    def _config_array(self) -> np.ndarray:
        return np.array(astuple(self.config), dtype=np.float64)

    def get_state(self) -> dict[str, np.ndarray]:
        return {"config": self._config_array(), "key": self._key.copy(), "value": self._value.copy(),
                "clock": np.array([self._ref, self._latest], dtype=np.float64)}

    def set_state(self, saved: Mapping[str, np.ndarray]) -> None:
        """Resume from get_state()'s arrays; a ValueError (nothing changed) for any that could not
        have come from a memory of this config."""
        key, value, (ref, latest) = _checked_state(saved, self._config_array(), self._n)
        self._key[:], self._value[:] = key, value
        self._ref, self._latest = ref, latest
        self._origin = None


def _checked_state(saved: Mapping[str, np.ndarray], config: np.ndarray,
                   n: int) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    missing = [k for k in _STATE_KEYS if k not in saved]
    if missing:
        raise ValueError(f"visit memory state: expected the arrays {list(_STATE_KEYS)}, missing {missing}")
    saved_config = np.asarray(saved["config"])
    if saved_config.shape != config.shape or not np.array_equal(saved_config, config):
        raise ValueError(f"visit memory state: config: expected {config.tolist()} (cells, cell_m, half_life_s, "
                         f"drift_m, ring_factor), found {saved_config.tolist()}")
    key, value, clock = (np.asarray(saved[k]) for k in ("key", "value", "clock"))
    if key.shape != (n * n,) or key.dtype.kind not in "iu":
        raise ValueError(f"visit memory state: key: expected int64 of shape ({n * n},), "
                         f"found {key.dtype} of shape {key.shape}")
    if value.shape != (n * n,) or value.dtype.kind != "f" or not np.all(np.isfinite(value)) or np.any(value < 0):
        raise ValueError(f"visit memory state: value: expected finite floats >= 0 of shape ({n * n},), "
                         f"found {value.dtype} of shape {value.shape}")
    if clock.shape != (2,) or clock.dtype.kind != "f" or np.any(np.isnan(clock)) or np.any(clock == math.inf) \
            or not clock[0] <= clock[1] or (math.isinf(clock[0]) != math.isinf(clock[1])):
        raise ValueError(f"visit memory state: clock: expected [reference, latest] stamps, both finite with "
                         f"reference <= latest or both -inf, found {clock.tolist()}")
    key = key.astype(np.int64)
    used = key != _EMPTY
    i, j = key[used] // _KEY_SHIFT, key[used] % _KEY_SHIFT   # the key's (shifted) cell, decoded
    misplaced = (i % n) * n + j % n != np.flatnonzero(used)
    if np.any(key[used] < 0) or np.any(misplaced) or np.any(value[~used] != 0.0) or \
            (np.any(used) and math.isinf(clock[0])):
        raise ValueError("visit memory state: expected each used slot to hold a cell that maps to it, each unused "
                         "slot a value of 0 and finite stamps once a cell is used, found otherwise")
    return key, value.astype(np.float64), (float(clock[0]), float(clock[1]))
