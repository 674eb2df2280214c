"""Kalman filters for the noisy real-robot sensors (the paper's "Implementation in a real robot").

Two filters, both 1-D random walks per channel (x_k = x_{k-1} + w, w ~ N(0, q dt); z = x + v):

- `ColumnFilter` smooths the 80 per-column band minima of the depth camera, vectorised in
  numpy (one update is a few dozen ufunc calls on 80-element arrays, no per-column loop).
- `RangeFilter` smooths the three IR rangers, one scalar filter per sensor, and keeps REP
  117's -Inf / +Inf / NaN meanings. It runs filterpy's `KalmanFilter` equations (H = 1,
  Joseph-form covariance) on Python floats, and the tests hold it to filterpy to 1e-9:
  three filterpy objects cost about 35 us a step (a tenth of the step budget, docs/design.md §8) for
  six 1 x 1 matrix products, and importing filterpy pulls in scipy, about 96 MB of the
  controller's 250 MB memory budget.

The filter is a safety component before it is a smoother, so its gate is asymmetric:

- An innovation *farther* than the estimate by more than `gate_sigma` standard deviations of
  the innovation (sqrt(P + R)) is rejected: a single far spike (a dropout-like outlier, a
  multipath return) must not make an obstacle vanish. `far_confirmations` (3) consecutive
  far rejections mean the obstacle really left, and the column re-initialises at the 3rd.
  Steps without a measurement neither extend nor break that run.
- An innovation *nearer* than the estimate beyond the gate re-initialises at the
  measurement at once: a possible obstacle that just appeared is never smoothed away.
- Inside the gate the usual update applies; after it the estimate is never more than
  3 sqrt(R) farther than the measurement (the residual (1 - K) y <= 3 R / sqrt(P + R)), so
  the lag towards an approaching obstacle is bounded by the measurement noise, whatever q is.

Tuning of the defaults, measured in the pybullet world (rooms, cluttered, corridors, dead
ends; reactive policy with random turns; 6,000 steps at 5 Hz and 12,000 at 20 Hz):

- R(z) = (r_base + r_quadratic z^2)^2. Kinect-class axial noise grows with z^2 (Khoshelham &
  Elberink 2012); r_quadratic = 0.0025 /m is the simulator's per-pixel sigma and r_base = 5 mm
  a floor for calibration and edge pixels. The band minimum over 20 noisy rows is less noisy
  than one pixel but biased low (sim: std 4 / 16 / 37 mm and bias 0 / -6 / -31 mm at 1 / 2.5 /
  4.5 m, against a model sigma of 8 / 21 / 56 mm). The model is kept 1.3-2x wide because a
  real Kinect adds disparity quantisation and flying pixels, and a too-small R makes noise trip
  the gate while a too-large one only widens it.
- q = 0.5 m^2/s. The filter does not know the action, so q must cover the fastest honest
  change of a column's range: turning at 0.8 rad/s a column sweeps about 64 columns a second
  and a wall near the edge of the view changes range by 1-2 m/s. Smaller q buys nothing here:
  the median error while moving is about 3 mm, raw and filtered alike, for any q in
  [0.02, 2], while the share of readings gated out grows (5 Hz: 3% at q = 0.5, 7% at
  q = 0.02), each held for up to two steps. A static scene would reward a small q; a moving
  robot never has one.
- unknown_variance = 4 m^2: a column with no return holds its estimate for unknown_variance / q
  = 8 s. Most no-returns are not open space: the Kinect sees nothing closer than 0.5 m, and in
  the sim 24-36% of column-steps have the true band minimum under 0.5 m against 2% beyond
  5 m. Holding for 8 s cuts the column-steps that are under 0.5 m yet reported beyond 1 m from
  35% of all (raw) to 15% at 5 Hz (2 s hold: 28%, 1 s: 31%), and from 21% to 3.5% at 20 Hz;
  the price is 1.5% (5 Hz) and 0.2% (20 Hz) of column-steps holding a stale value under 1 m
  where the truth is beyond 2 m. Reporting a column over 10 cm farther than a true 0.5-1 m:
  under 1e-4 of column-steps for every setting tried.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from controller.errors import UserInputError

IR_SENSORS = 3  # left, centre, right (docs/design.md §1)


def _check_config(owner: object) -> None:
    """Every float field finite and > 0, every int field an int >= 1, naming the bad one."""
    for f in fields(owner):  # type: ignore[arg-type]  # owner is one of this module's dataclass configs
        value = getattr(owner, f.name)
        name = f"{type(owner).__name__}.{f.name} = {value!r}"
        if f.type in ("int", int):
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise UserInputError(f"{name}: expected an integer >= 1")
        elif f.type in ("float", float):
            ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
            if not ok or not math.isfinite(value) or value <= 0:
                raise UserInputError(f"{name}: expected a finite number > 0")


def _check_dt(dt: float) -> float:
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f"dt = {dt!r}: expected a finite number of seconds > 0") from None
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"dt = {dt!r}: expected a finite number of seconds > 0")
    return value


def _check_shape(name: str, array: np.ndarray, shape: tuple[int, ...]) -> None:
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, found {array.shape}")


def _state_array(state: dict[str, np.ndarray], key: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
    if key not in state:
        raise ValueError(f"state: missing {key!r} (expected keys x, P, seen, far_count)")
    array = np.asarray(state[key])
    _check_shape(f"state[{key!r}]", array, shape)
    return array.astype(dtype, copy=True)


def _validated_state(state: dict[str, np.ndarray], n: int) -> tuple[np.ndarray, ...]:
    """x, P, seen, far_count of a saved filter, all checked before anything is touched,
    so a bad checkpoint changes nothing."""
    shape = (n,)
    x = _state_array(state, "x", shape, np.float64)
    p = _state_array(state, "P", shape, np.float64)
    seen = _state_array(state, "seen", shape, bool)
    far_count = _state_array(state, "far_count", shape, np.int64)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(p)) and np.all(p > 0)):
        raise ValueError("state: x must be finite and P finite and > 0")
    return x, p, seen, far_count


# -- depth columns -----------------------------------------------------------------------


@dataclass(frozen=True)
class ColumnFilterConfig:
    columns: int = 80
    process_noise: float = 0.5       # q, m^2/s: covers a turning robot (module docstring)
    r_base: float = 0.005            # m
    r_quadratic: float = 0.0025      # 1/m; sigma(z) = r_base + r_quadratic z^2
    initial_variance: float = 1.0    # m^2, the variance of a column never measured yet
    gate_sigma: float = 3.0          # innovation gate, in standard deviations of the innovation
    max_range: float = 5.0           # reported for an unknown column; farther readings clip to it
    unknown_variance: float = 4.0    # m^2: a column whose variance exceeds this is unknown
    far_confirmations: int = 3       # consecutive far rejections that re-initialise a column

    def __post_init__(self) -> None:
        _check_config(self)


@dataclass(frozen=True)
class ColumnEstimate:
    ranges: np.ndarray    # (columns,) float32 metres; unknown columns = max_range
    variance: np.ndarray  # (columns,) float64 m^2
    unknown: np.ndarray   # (columns,) bool: never measured, or variance > unknown_variance
    rejected: np.ndarray  # (columns,) bool: this step's measurement was gated out (far spike)


class ColumnFilter:
    """The 80 depth columns as independent 1-D Kalman filters, updated together."""

    def __init__(self, config: ColumnFilterConfig = ColumnFilterConfig()) -> None:
        self.config = config
        n = config.columns
        self._x = np.empty(n)
        self._p = np.empty(n)
        self._unseen = np.empty(n, dtype=bool)   # never measured (the state saves its negation)
        self._far_count = np.empty(n, dtype=np.int64)
        # Scratch buffers: the update reuses them so that only its outputs allocate.
        self._r = np.empty(n)
        self._s = np.empty(n)
        self._y = np.empty(n)
        self._k = np.empty(n)
        self.reset()

    def reset(self) -> None:
        c = self.config
        self._x.fill(c.max_range)
        self._p.fill(c.initial_variance)
        self._unseen.fill(True)
        self._far_count.fill(0)

    def update(self, z: np.ndarray, dt: float) -> ColumnEstimate:
        """One control step: predict by dt, then fold in the per-column band minima z (metres).

        NaN, +-Inf, zero and negative entries are no measurement for that column; readings
        beyond max_range count as max_range (the camera cannot tell them apart).
        """
        dt = _check_dt(dt)
        z = np.asarray(z)
        c = self.config
        _check_shape("z", z, (c.columns,))
        x, p, r, s, y, k = self._x, self._p, self._r, self._s, self._y, self._k

        # NaN compares False both ways, so this needs no errstate (which costs microseconds).
        # Every array op here costs about half a microsecond on 80 elements: the masks are
        # written to need as few as the logic allows (the step budget, docs/design.md §8).
        valid = z > 0.0
        valid &= z < np.inf
        invalid = ~valid
        zc = np.minimum(z, c.max_range, dtype=np.float64)
        np.copyto(zc, 0.0, where=invalid)  # invalid entries become harmless numbers

        p += c.process_noise * dt
        unknown_before = p > c.unknown_variance
        unknown_before |= self._unseen

        np.multiply(zc, zc, out=r)
        r *= c.r_quadratic
        r += c.r_base
        np.square(r, out=r)
        np.add(p, r, out=s)
        np.subtract(zc, x, out=y)

        # |y| > gate sigma(innovation), as y^2 > gate^2 S: no square root. A far outlier
        # (y > 0, outside, on a known column) is rejected until its far_confirmations-th time.
        outside = np.square(y) > (c.gate_sigma * c.gate_sigma) * s
        rejected = y > 0.0
        rejected &= outside
        rejected &= valid
        rejected &= self._far_count < c.far_confirmations - 1
        restart = outside | unknown_before      # valid there: initialise, unless rejected
        accept = valid > restart                # valid and not restart: the Kalman update proper
        np.greater(rejected, unknown_before, out=rejected)   # (bools: a > b is a and not b)
        init = restart & valid
        np.greater(init, rejected, out=init)

        np.divide(p, s, out=k)
        np.multiply(k, y, out=y)
        np.add(x, y, out=x, where=accept)
        np.multiply(k, r, out=k)          # K R = P R / (P + R), the posterior variance
        np.copyto(p, k, where=accept)
        np.copyto(x, zc, where=init)
        np.copyto(p, r, where=init)

        far_count = self._far_count
        far_count += rejected             # +1 on a rejection, reset by any other valid reading
        np.copyto(far_count, 0, where=valid > rejected)
        self._unseen &= invalid

        unknown = p > c.unknown_variance
        unknown |= self._unseen
        ranges = x.astype(np.float32)
        np.copyto(ranges, np.float32(c.max_range), where=unknown)
        return ColumnEstimate(ranges=ranges, variance=p.copy(), unknown=unknown, rejected=rejected)

    def get_state(self) -> dict[str, np.ndarray]:
        """Plain arrays for a checkpoint (.npz, allow_pickle=False); an exact round trip."""
        return {
            "x": self._x.copy(),
            "P": self._p.copy(),
            "seen": ~self._unseen,
            "far_count": self._far_count.copy(),
        }

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        x, p, seen, far_count = _validated_state(state, self.config.columns)
        self._x[:], self._p[:], self._unseen[:], self._far_count[:] = x, p, ~seen, far_count


# -- IR rangers --------------------------------------------------------------------------


@dataclass(frozen=True)
class RangeFilterConfig:
    min_range: float = 0.1
    max_range: float = 1.5
    process_noise: float = 0.1       # q, m^2/s (class docstring)
    noise_sigma: float = 0.01        # m; R = (noise_sigma + noise_relative z)^2
    noise_relative: float = 0.02
    gate_sigma: float = 3.0
    unknown_variance: float = 0.1    # m^2: hold an estimate through invalid readings for 1 s
    far_confirmations: int = 3

    def __post_init__(self) -> None:
        _check_config(self)
        if self.max_range <= self.min_range:
            raise UserInputError(
                f"RangeFilterConfig.max_range = {self.max_range!r}: expected > min_range ({self.min_range!r})"
            )


class RangeFilter:
    """Three IR rangers (left, centre, right), each a scalar Kalman filter, REP 117 in and out.

    - -Inf (or a finite reading under min_range): output -Inf at once and re-initialise the
      filter at min_range, so "too close" is never smoothed and a later far reading is gated
      like any far jump (a one-step far spike does not clear it).
    - +Inf (or a finite reading over max_range): output +Inf and mark the filter clear; the
      next finite reading initialises it.
    - NaN: predict only; output the estimate while its variance is within unknown_variance,
      else (or with no estimate) NaN.
    - Finite: predict and update, with the same near/far gate as the depth columns.

    q = 0.1 m^2/s, not the columns' 0.5: the rangers span only 0.1-1.5 m, and at 5 Hz q = 0.5
    makes the 3-sigma gate about 0.95 m wide, so a far spike passes. With 2% far spikes
    injected into the simulator's IR (1,500 steps in each of four maps, 5 Hz), the share of
    steps with the true range under 0.5 m whose fused override is lost is 2.6% raw, 0.97% at
    q = 0.5, 0.52% at q = 0.1 (0.47% without spikes); the price is a stale "close" held for up
    to two steps after an obstacle leaves (2.1% of steps with the truth beyond 0.8 m, 0.5% at
    q = 0.5; 0.4% for every q at 20 Hz). Honest change is 0.25-0.5 m/s (driving, turning
    past a wall), sqrt(q) = 0.32 m/sqrt(s).
    """

    def __init__(self, config: RangeFilterConfig = RangeFilterConfig()) -> None:
        self.config = config
        self._x = [config.max_range] * IR_SENSORS
        self._p = [1.0] * IR_SENSORS
        self._has_estimate = [False] * IR_SENSORS
        self._far_count = [0] * IR_SENSORS
        self.reset()

    def reset(self) -> None:
        for i in range(IR_SENSORS):
            self._x[i] = self.config.max_range
            self._p[i] = 1.0
            self._has_estimate[i] = False
            self._far_count[i] = 0

    def _noise(self, z: float) -> float:
        c = self.config
        return (c.noise_sigma + c.noise_relative * z) ** 2

    def _initialise(self, i: int, z: float) -> None:
        self._x[i] = z
        self._p[i] = self._noise(z)
        self._has_estimate[i] = True
        self._far_count[i] = 0

    def _step(self, i: int, z: float, dt: float) -> float:
        c = self.config
        self._p[i] += c.process_noise * dt          # predict: x_k = x_{k-1} + w, w ~ N(0, q dt)
        x, p = self._x[i], self._p[i]
        if math.isnan(z):
            known = self._has_estimate[i] and p <= c.unknown_variance
            return x if known else math.nan
        if z < c.min_range:  # includes -Inf
            self._initialise(i, c.min_range)
            return -math.inf
        if z > c.max_range:  # includes +Inf
            self._has_estimate[i] = False
            self._far_count[i] = 0
            return math.inf
        if not self._has_estimate[i] or p > c.unknown_variance:
            self._initialise(i, z)
            return z
        r = self._noise(z)
        y = z - x
        outside = y * y > c.gate_sigma * c.gate_sigma * (p + r)
        if outside and y < 0.0:
            self._initialise(i, z)
            return z
        if outside:
            self._far_count[i] += 1
            if self._far_count[i] >= c.far_confirmations:
                self._initialise(i, z)
                return z
            return x
        gain = p / (p + r)                           # update, as filterpy's KalmanFilter with H = 1
        self._x[i] = x + gain * y
        self._p[i] = (1.0 - gain) ** 2 * p + gain * gain * r   # Joseph form, as filterpy
        self._far_count[i] = 0
        return self._x[i]

    def update(self, ranges: np.ndarray, dt: float) -> np.ndarray:
        """(3,) REP 117 readings in, (3,) float32 REP 117 values out."""
        dt = _check_dt(dt)
        ranges = np.asarray(ranges, dtype=np.float64)
        _check_shape("ranges", ranges, (IR_SENSORS,))
        out = [self._step(i, z, dt) for i, z in enumerate(ranges.tolist())]
        return np.array(out, dtype=np.float32)

    def get_state(self) -> dict[str, np.ndarray]:
        return {
            "x": np.array(self._x, dtype=np.float64),
            "P": np.array(self._p, dtype=np.float64),
            "seen": np.array(self._has_estimate, dtype=bool),
            "far_count": np.array(self._far_count, dtype=np.int64),
        }

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        x, p, seen, far_count = _validated_state(state, IR_SENSORS)
        for i in range(IR_SENSORS):
            self._x[i] = float(x[i])
            self._p[i] = float(p[i])
            self._has_estimate[i] = bool(seen[i])
            self._far_count[i] = int(far_count[i])
