"""The depth-column Kalman filter (and both filters' bad input and checkpoints); IR in test_kalman_ranges."""

from __future__ import annotations

import io
import math

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.perception.kalman import (
    ColumnEstimate,
    ColumnFilter,
    ColumnFilterConfig,
    RangeFilter,
    RangeFilterConfig,
)
from tests.test_kalman_ranges import ir

# Every test here must also run without numpy warnings: the filter runs inside the control loop.
pytestmark = pytest.mark.filterwarnings("error")

NO_GATE = {"gate_sigma": 1e6, "unknown_variance": 1e6}


def kinect_sigma(z: np.ndarray, cfg: ColumnFilterConfig) -> np.ndarray:
    return cfg.r_base + cfg.r_quadratic * np.square(z)


def scalar_filter() -> KalmanFilter:
    kf = KalmanFilter(dim_x=1, dim_z=1)
    kf.H = np.eye(1)
    return kf


def settle(f: ColumnFilter, value: float, steps: int = 10, dt: float = 0.2) -> ColumnEstimate:
    z = np.full(f.config.columns, value, dtype=np.float32)
    for _ in range(steps):
        est = f.update(z, dt)
    return est


def one_column(value: float, columns: int = 80, fill: float = 2.0) -> np.ndarray:
    z = np.full(columns, fill, dtype=np.float32)
    z[0] = value
    return z


# -- ColumnFilter -------------------------------------------------------------------------


def test_column_filter_matches_filterpy_column_by_column():
    cfg = ColumnFilterConfig(**NO_GATE)
    rng = np.random.default_rng(1234)
    steps, n = 300, cfg.columns
    # Piecewise-constant true ranges: each column jumps to a new surface now and then.
    truth = np.empty((steps, n))
    # Up to 4.5 m, so that the noise never carries a reading past max_range (which clips).
    truth[0] = rng.uniform(0.5, 4.5, n)
    for k in range(1, steps):
        jump = rng.random(n) < 0.03
        truth[k] = np.where(jump, rng.uniform(0.5, 4.5, n), truth[k - 1])
    z = (truth + rng.standard_normal((steps, n)) * kinect_sigma(truth, cfg)).astype(np.float32)
    z[rng.random((steps, n)) < 0.05] = np.nan
    z[0, :5] = np.nan          # a few columns start without a measurement
    dts = rng.uniform(0.01, 0.4, steps)

    f = ColumnFilter(cfg)
    ref = [scalar_filter() for _ in range(n)]
    started = np.zeros(n, dtype=bool)
    for k in range(steps):
        est = f.update(z[k], dts[k])
        for j, kf in enumerate(ref):
            zj = float(z[k, j])
            r = (cfg.r_base + cfg.r_quadratic * zj * zj) ** 2
            if started[j]:
                kf.predict(Q=cfg.process_noise * dts[k])
                if not math.isnan(zj):
                    kf.update(zj, R=r)
            elif not math.isnan(zj):
                kf.x, kf.P, started[j] = np.array([[zj]]), np.array([[r]]), True
        x_ref = np.array([kf.x[0, 0] for kf in ref])
        p_ref = np.array([kf.P[0, 0] for kf in ref])
        state = f.get_state()
        np.testing.assert_allclose(state["x"][started], x_ref[started], rtol=0, atol=1e-9)
        np.testing.assert_allclose(est.variance[started], p_ref[started], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(est.unknown, ~started)
        assert not est.rejected.any()
        np.testing.assert_allclose(est.ranges[started], x_ref[started], rtol=0, atol=1e-6)
    assert started.all()


def test_far_spike_is_rejected_and_the_estimate_kept():
    f = ColumnFilter()
    before = settle(f, 2.0)
    est = f.update(one_column(4.5), 0.2)
    assert est.rejected[0] and not est.rejected[1:].any()
    assert est.ranges[0] == before.ranges[0]
    assert est.variance[0] == pytest.approx(before.variance[0] + 0.5 * 0.2, abs=1e-12)
    assert not est.unknown[0]
    # The next ordinary reading is accepted and breaks the run of far readings.
    est = f.update(one_column(2.0), 0.2)
    assert not est.rejected[0] and est.ranges[0] == pytest.approx(2.0, abs=1e-3)
    assert f.get_state()["far_count"][0] == 0


def test_near_jump_reinitialises_at_once():
    cfg = ColumnFilterConfig()
    f = ColumnFilter(cfg)
    settle(f, 3.0)
    est = f.update(one_column(1.0), 0.2)
    assert est.ranges[0] == pytest.approx(1.0, abs=1e-7)
    assert est.variance[0] == pytest.approx((cfg.r_base + cfg.r_quadratic) ** 2, rel=1e-12)
    assert not est.rejected[0]


def test_three_consecutive_far_readings_reinitialise_on_the_third():
    f = ColumnFilter()
    settle(f, 1.0)
    for _ in range(2):
        est = f.update(one_column(4.0), 0.2)
        assert est.rejected[0] and est.ranges[0] == pytest.approx(1.0, abs=1e-3)
    est = f.update(one_column(4.0), 0.2)
    assert not est.rejected[0] and est.ranges[0] == pytest.approx(4.0, abs=1e-7)


def test_steps_without_a_return_neither_extend_nor_break_a_far_run():
    f = ColumnFilter()
    settle(f, 1.0)
    for value in (4.0, np.nan, 4.0, np.nan):
        est = f.update(one_column(value), 0.2)
        assert est.ranges[0] == pytest.approx(1.0, abs=1e-3)
    assert f.update(one_column(4.0), 0.2).ranges[0] == pytest.approx(4.0, abs=1e-7)


def test_a_reading_inside_the_gate_breaks_a_far_run():
    f = ColumnFilter()
    settle(f, 1.0)
    for value in (4.0, 4.0, 1.0, 4.0, 4.0):
        est = f.update(one_column(value), 0.2)
    assert est.rejected[0] and est.ranges[0] == pytest.approx(1.0, abs=1e-2)


def test_column_without_returns_becomes_unknown_then_recovers():
    cfg = ColumnFilterConfig()
    f = ColumnFilter(cfg)
    first = f.update(np.full(cfg.columns, np.nan, dtype=np.float32), 0.2)
    assert first.unknown.all() and np.all(first.ranges == cfg.max_range)
    settle(f, 2.0)
    dt, steps_to_unknown = 0.2, None
    for k in range(1, 100):
        est = f.update(one_column(np.nan), dt)
        if est.unknown[0]:
            steps_to_unknown = k
            break
        assert est.ranges[0] == pytest.approx(2.0, abs=1e-3), "a missing return holds the estimate"
    # Variance grows by q dt per step from about R(2 m): unknown once it passes unknown_variance.
    assert steps_to_unknown == math.ceil(cfg.unknown_variance / (cfg.process_noise * dt))
    assert est.ranges[0] == cfg.max_range and not est.unknown[1:].any()
    est = f.update(one_column(3.0), dt)
    assert not est.unknown[0] and est.ranges[0] == pytest.approx(3.0, abs=1e-7)
    assert est.variance[0] == pytest.approx((cfg.r_base + cfg.r_quadratic * 9.0) ** 2)


def test_invalid_entries_are_no_measurement():
    f = ColumnFilter()
    before = settle(f, 2.0)
    z = np.full(80, 2.0, dtype=np.float32)
    z[:5] = [np.nan, np.inf, -np.inf, -1.0, 0.0]
    est = f.update(z, 0.2)
    np.testing.assert_array_equal(est.ranges[:5], before.ranges[:5])
    np.testing.assert_allclose(est.variance[:5], before.variance[:5] + 0.1, rtol=0, atol=1e-12)
    assert not est.rejected.any() and not est.unknown.any()


def test_readings_beyond_max_range_count_as_max_range():
    f = ColumnFilter()
    est = f.update(np.full(80, 1e30), 0.2)
    assert np.all(est.ranges == 5.0) and not est.unknown.any()


def test_static_scene_noise_is_reduced():
    # A static-scene tuning (small q, 30 Hz): the default q deliberately tracks a turning robot.
    cfg = ColumnFilterConfig(process_noise=1e-4)
    rng = np.random.default_rng(7)
    truth = np.linspace(0.6, 4.8, cfg.columns)
    f = ColumnFilter(cfg)
    raw_err, filt_err = [], []
    for k in range(400):
        z = (truth + rng.standard_normal(cfg.columns) * kinect_sigma(truth, cfg)).astype(np.float32)
        est = f.update(z, 1 / 30)
        if k >= 50:
            raw_err.append(z - truth)
            filt_err.append(est.ranges - truth)
    raw_rms, filt_rms = (float(np.sqrt(np.mean(np.square(e)))) for e in (raw_err, filt_err))
    assert filt_rms < 0.4 * raw_rms, (raw_rms, filt_rms)


def test_estimates_do_not_alias_the_filter_state():
    f = ColumnFilter()
    est = settle(f, 2.0)
    kept = [a.copy() for a in (est.ranges, est.variance, est.unknown, est.rejected)]
    f.update(np.full(80, np.nan), 5.0)
    for a, b in zip((est.ranges, est.variance, est.unknown, est.rejected), kept, strict=True):
        np.testing.assert_array_equal(a, b)
    assert est.ranges.dtype == np.float32 and est.variance.dtype == np.float64
    assert est.unknown.dtype == bool and est.rejected.dtype == bool


special = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, -1.0, 1e300, -1e300, 5.0, 5.0001])
depth_value = st.one_of(special, st.floats(0.4, 5.5), st.floats(allow_nan=True, allow_infinity=True))
dt_value = st.floats(1e-3, 10.0)


def check_estimate(est: ColumnEstimate, cfg: ColumnFilterConfig) -> None:
    assert est.ranges.shape == (cfg.columns,) and est.ranges.dtype == np.float32
    assert np.all(np.isfinite(est.ranges))
    assert np.all((est.ranges >= 0.0) & (est.ranges <= cfg.max_range))
    assert np.all(np.isfinite(est.variance)) and np.all(est.variance > 0.0)
    assert np.all(est.ranges[est.unknown] == cfg.max_range)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(hnp.arrays(np.float64, 80, elements=depth_value), dt_value), min_size=1, max_size=12))
def test_any_input_gives_a_valid_estimate(steps):
    cfg = ColumnFilterConfig()
    f = ColumnFilter(cfg)
    for z, dt in steps:
        check_estimate(f.update(z, dt), cfg)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(hnp.arrays(np.float32, 80, elements=st.floats(width=32)), dt_value),
                min_size=1, max_size=12))
def test_any_float32_input_gives_a_valid_estimate(steps):
    cfg = ColumnFilterConfig()
    f = ColumnFilter(cfg)
    for z, dt in steps:
        check_estimate(f.update(z, dt), cfg)


# -- RangeFilter --------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(79,), (81,), (1, 80), ()])
def test_column_filter_rejects_a_wrong_shape(shape):
    with pytest.raises(ValueError, match=r"z: expected shape \(80,\), found"):
        ColumnFilter().update(np.zeros(shape), 0.1)


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), float("inf"), "soon", None])
def test_filters_reject_a_bad_dt(dt):
    with pytest.raises(ValueError, match="dt"):
        ColumnFilter().update(np.ones(80), dt)
    with pytest.raises(ValueError, match="dt"):
        RangeFilter().update(ir(1.0, 1.0, 1.0), dt)


def test_range_filter_rejects_a_wrong_shape():
    with pytest.raises(ValueError, match=r"ranges: expected shape \(3,\), found \(4,\)"):
        RangeFilter().update(np.ones(4), 0.1)


@pytest.mark.parametrize("field, value", [
    ("process_noise", -1.0), ("process_noise", float("nan")), ("r_base", 0.0), ("gate_sigma", float("inf")),
    ("max_range", -5.0), ("unknown_variance", 0.0), ("initial_variance", "1"), ("columns", 0),
    ("columns", 80.0), ("far_confirmations", 0),
])
def test_column_config_names_the_bad_field(field, value):
    with pytest.raises(ValueError, match=rf"ColumnFilterConfig\.{field} = "):
        ColumnFilterConfig(**{field: value})


@pytest.mark.parametrize("field, value", [
    ("min_range", 0.0), ("max_range", 0.05), ("noise_sigma", -0.01), ("noise_relative", float("nan")),
    ("process_noise", 0.0), ("gate_sigma", -3.0), ("far_confirmations", True),
])
def test_range_config_names_the_bad_field(field, value):
    with pytest.raises(ValueError, match=rf"RangeFilterConfig\.{field} = "):
        RangeFilterConfig(**{field: value})

def _sequence(rng: np.random.Generator, steps: int, n: int) -> list[tuple[np.ndarray, float]]:
    out = []
    for _ in range(steps):
        z = rng.uniform(0.5, 5.0, n).astype(np.float32)
        z[rng.random(n) < 0.2] = np.nan
        z[rng.random(n) < 0.05] = 4.9   # far spikes
        out.append((z, float(rng.uniform(0.05, 1.0))))
    return out


def _npz_round_trip(state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    buf = io.BytesIO()
    np.savez(buf, **state)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def test_column_filter_state_round_trip_gives_identical_outputs():
    rng = np.random.default_rng(11)
    a = ColumnFilter()
    for z, dt in _sequence(rng, 60, 80):
        a.update(z, dt)
    b = ColumnFilter()
    b.set_state(_npz_round_trip(a.get_state()))
    for z, dt in _sequence(rng, 60, 80):
        ea, eb = a.update(z, dt), b.update(z, dt)
        for field in ("ranges", "variance", "unknown", "rejected"):
            np.testing.assert_array_equal(getattr(ea, field), getattr(eb, field))


def test_range_filter_state_round_trip_gives_identical_outputs():
    rng = np.random.default_rng(12)
    seq = [(np.where(rng.random(3) < 0.1, rng.choice([np.nan, np.inf, -np.inf], 3), z), dt)
           for z, dt in ((rng.uniform(0.05, 1.6, 3), float(rng.uniform(0.05, 0.5))) for _ in range(120))]
    a = RangeFilter()
    for z, dt in seq[:60]:
        a.update(z, dt)
    b = RangeFilter()
    b.set_state(_npz_round_trip(a.get_state()))
    for z, dt in seq[60:]:
        np.testing.assert_array_equal(a.update(z, dt), b.update(z, dt))


def test_get_state_is_a_copy_and_set_state_validates():
    f = ColumnFilter()
    settle(f, 2.0)
    state = f.get_state()
    state["x"][:] = 0.0
    assert np.all(f.get_state()["x"] == pytest.approx(2.0, abs=1e-3))
    good = f.get_state()
    with pytest.raises(ValueError, match="far_count"):
        f.set_state({k: v for k, v in good.items() if k != "far_count"})
    with pytest.raises(ValueError, match=r"state\['P'\]: expected shape \(80,\)"):
        f.set_state({**good, "P": np.ones(3)})
    with pytest.raises(ValueError, match="P finite and > 0"):
        f.set_state({**good, "P": np.zeros(80)})
    np.testing.assert_array_equal(f.get_state()["x"], good["x"])


def test_reset_forgets_everything():
    f = ColumnFilter()
    settle(f, 2.0)
    f.reset()
    est = f.update(np.full(80, np.nan), 0.1)
    assert est.unknown.all() and np.all(est.ranges == 5.0)
    g = RangeFilter()
    g.update(ir(0.5, 0.5, 0.5), 0.1)
    g.reset()
    assert np.all(np.isnan(g.update(ir(np.nan, np.nan, np.nan), 0.1)))
