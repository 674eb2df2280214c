"""Fault injection: each fault kind does what it says, seeded."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim.world.config import ConfigError, SensorFaults
from hil_sim.world.faults import FaultInjector, nan_array


def run(faults: SensorFaults, n: int = 2000, dt: float = 0.1, seed: int = 0):
    inj = FaultInjector(faults, np.random.default_rng(seed), nan_array)
    return [inj.push(k * dt, np.array([float(k)])) for k in range(n)]


def test_no_faults_passes_everything_through():
    out = run(SensorFaults(), n=10)
    assert [d.value[0] for d in out] == list(range(10))


def test_dropout_rate():
    out = run(SensorFaults(dropout=0.3))
    assert sum(d is None for d in out) / len(out) == pytest.approx(0.3, abs=0.04)


def test_latency_delays_by_the_configured_time():
    out = run(SensorFaults(latency_s=0.3), n=20)
    assert out[0] is None and out[1] is None and out[2] is None
    for k in range(3, 20):
        assert out[k].value[0] == k - 3 and out[k].stamp == pytest.approx((k - 3) * 0.1)


def test_frozen_frames_repeat_the_last_reading():
    out = run(SensorFaults(frozen=0.05, frozen_steps=4))
    values = [d.value[0] for d in out if d is not None]
    repeats = sum(1 for a, b in zip(values, values[1:], strict=False) if a == b)
    assert repeats > 50


def test_nan_frames():
    out = run(SensorFaults(nan_frame=0.1))
    assert sum(np.isnan(d.value).all() for d in out) / len(out) == pytest.approx(0.1, abs=0.03)


def test_seeded_replay():
    a = run(SensorFaults(dropout=0.2, nan_frame=0.1, frozen=0.02), seed=5)
    b = run(SensorFaults(dropout=0.2, nan_frame=0.1, frozen=0.02), seed=5)
    assert [None if d is None else np.nan_to_num(d.value, nan=-1).tolist() for d in a] == [
        None if d is None else np.nan_to_num(d.value, nan=-1).tolist() for d in b]


def test_bad_fault_values():
    with pytest.raises(ConfigError, match="dropout"):
        SensorFaults(dropout=1.5)
    with pytest.raises(ConfigError, match="latency_s"):
        SensorFaults(latency_s=-1.0)
