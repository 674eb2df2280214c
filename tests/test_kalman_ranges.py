"""The IR Kalman filter: filterpy parity, the safety gate, REP 117."""

from __future__ import annotations

import math

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.perception.kalman import (
    RangeFilter,
    RangeFilterConfig,
)

# Every test here must also run without numpy warnings: the filter runs inside the control loop.
pytestmark = pytest.mark.filterwarnings("error")


def scalar_filter() -> KalmanFilter:
    kf = KalmanFilter(dim_x=1, dim_z=1)
    kf.H = np.eye(1)
    return kf

special = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, -1.0, 1e300, -1e300, 5.0, 5.0001])
depth_value = st.one_of(special, st.floats(0.4, 5.5), st.floats(allow_nan=True, allow_infinity=True))

dt_value = st.floats(1e-3, 10.0)


def ir(left: float, centre: float, right: float) -> np.ndarray:
    return np.array([left, centre, right], dtype=np.float32)


def test_range_filter_too_close_is_never_smoothed():
    f = RangeFilter()
    for _ in range(10):
        f.update(ir(1.0, 1.0, 1.0), 0.2)
    out = f.update(ir(-np.inf, 1.0, 0.05), 0.2)
    assert out[0] == -np.inf and out[2] == -np.inf, "a finite reading under min_range is too close too"
    assert out[1] == pytest.approx(1.0, abs=1e-2)
    # One far reading after "too close" is a spike: the filter stays at min_range.
    out = f.update(ir(1.0, 1.0, 1.0), 0.2)
    assert out[0] == pytest.approx(0.1) and out[2] == pytest.approx(0.1)
    out = f.update(ir(0.12, 1.0, 1.0), 0.2)
    assert 0.1 <= out[0] <= 0.12


def test_range_filter_too_close_clears_after_three_far_readings():
    f = RangeFilter()
    f.update(ir(-np.inf, -np.inf, -np.inf), 0.2)
    for _ in range(2):
        assert np.all(f.update(ir(1.0, 1.0, 1.0), 0.2) == np.float32(0.1))
    assert np.all(f.update(ir(1.0, 1.0, 1.0), 0.2) == np.float32(1.0))


def test_range_filter_nothing_in_range_clears_and_the_next_reading_initialises():
    f = RangeFilter()
    for _ in range(5):
        f.update(ir(0.4, 0.4, 0.4), 0.2)
    out = f.update(ir(np.inf, 2.0, 0.4), 0.2)
    assert out[0] == np.inf and out[1] == np.inf, "a finite reading over max_range is nothing in range"
    out = f.update(ir(1.2, np.nan, 0.4), 0.2)
    assert out[0] == np.float32(1.2), "the first reading after a clear initialises the filter"
    assert math.isnan(out[1]), "no estimate after a clear: an invalid reading stays invalid"


def test_range_filter_invalid_reading_holds_the_estimate_then_gives_up():
    cfg = RangeFilterConfig()
    f = RangeFilter(cfg)
    assert np.all(np.isnan(f.update(ir(np.nan, np.nan, np.nan), 0.2))), "no estimate yet"
    for _ in range(5):
        f.update(ir(0.8, 0.8, 0.8), 0.2)
    held = f.update(ir(np.nan, 0.8, 0.8), 0.2)[0]
    assert held == pytest.approx(0.8, abs=1e-2)
    dt, out = 0.1, None
    for _ in range(math.ceil(cfg.unknown_variance / (cfg.process_noise * dt)) + 1):
        out = f.update(ir(np.nan, 0.8, 0.8), dt)
    assert math.isnan(out[0]) and out[1] == pytest.approx(0.8, abs=1e-2)


def test_range_filter_gate_is_asymmetric():
    # At 20 Hz the gate stays narrower than the jump while two rejections widen it.
    f = RangeFilter()
    for _ in range(10):
        f.update(ir(1.0, 1.0, 1.0), 0.05)
    out = f.update(ir(1.45, 0.3, 1.0), 0.05)
    assert out[0] == pytest.approx(1.0, abs=1e-2), "one far spike is rejected"
    assert out[1] == np.float32(0.3), "a near jump re-initialises"
    out = f.update(ir(1.45, 0.3, 1.0), 0.05)
    assert out[0] == pytest.approx(1.0, abs=1e-2), "the second is rejected too"
    out = f.update(ir(1.45, 0.3, 1.0), 0.05)
    assert out[0] == np.float32(1.45), "the third far reading re-initialises"


def test_range_filter_matches_filterpy():
    cfg = RangeFilterConfig(gate_sigma=1e6, unknown_variance=1e6)
    rng = np.random.default_rng(3)
    steps = 200
    truth = np.where(np.arange(steps)[:, None] < 100, [0.3, 0.8, 1.2], [0.5, 0.6, 1.0])
    z = np.clip(truth + rng.standard_normal((steps, 3)) * (cfg.noise_sigma + cfg.noise_relative * truth),
                cfg.min_range, cfg.max_range)
    dts = rng.uniform(0.02, 0.3, steps)
    f = RangeFilter(cfg)
    ref = [scalar_filter() for _ in range(3)]
    for k in range(steps):
        out = f.update(z[k], dts[k])
        for j, kf in enumerate(ref):
            r = (cfg.noise_sigma + cfg.noise_relative * z[k, j]) ** 2
            if k == 0:
                kf.x, kf.P = np.array([[z[k, j]]]), np.array([[r]])
            else:
                kf.predict(Q=cfg.process_noise * dts[k])
                kf.update(z[k, j], R=r)
        state = f.get_state()
        np.testing.assert_allclose(state["x"], [kf.x[0, 0] for kf in ref], rtol=0, atol=1e-9)
        np.testing.assert_allclose(state["P"], [kf.P[0, 0] for kf in ref], rtol=0, atol=1e-9)
        np.testing.assert_allclose(out, state["x"], rtol=0, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(hnp.arrays(np.float64, 3, elements=depth_value), dt_value), min_size=1, max_size=12))
def test_range_filter_any_input_gives_rep117_values(steps):
    cfg = RangeFilterConfig()
    f = RangeFilter(cfg)
    for z, dt in steps:
        out = f.update(z, dt)
        assert out.shape == (3,) and out.dtype == np.float32
        finite = np.isfinite(out)
        assert np.all((out[finite] >= np.float32(cfg.min_range)) & (out[finite] <= np.float32(cfg.max_range)))


# -- bad input and checkpoints ------------------------------------------------------------
