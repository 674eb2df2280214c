"""Band minimum and fusion: against a naive reference, and property tests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from controller.perception.fusion import PerceptionConfig, band_minimum, fuse, perceive

CFG = PerceptionConfig()


def naive_band_minimum(depth: np.ndarray, cfg: PerceptionConfig) -> np.ndarray:
    """Pixel by pixel: which 80 x 60 cell it belongs to, min over valid band pixels."""
    h, w = depth.shape
    out = np.full(cfg.columns, np.inf)
    for i in range(h):
        row_cell = (i * cfg.rows) // h
        if not cfg.band_rows[0] <= row_cell < cfg.band_rows[1]:
            continue
        for j in range(w):
            v = float(depth[i, j]) * (0.001 if depth.dtype.kind == "u" else 1.0)
            if cfg.min_range <= v <= cfg.max_range:
                col = (j * cfg.columns) // w
                out[col] = min(out[col], v)
    return np.where(np.isfinite(out), out, np.nan)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from([(60, 80), (120, 160), (240, 424), (61, 83), (480, 640)]), st.integers(0, 2**32 - 1))
def test_band_minimum_matches_the_naive_reference(shape, seed):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.0, 6.0, size=shape).astype(np.float32)
    depth[rng.random(shape) < 0.2] = np.nan
    depth[rng.random(shape) < 0.05] = np.inf
    np.testing.assert_allclose(band_minimum(depth, CFG), naive_band_minimum(depth, CFG), rtol=1e-6)


def test_uint16_millimetres():
    depth = np.full((480, 640), 2500, dtype=np.uint16)
    depth[:, :8] = 0  # REP 118: 0 = no return
    band = band_minimum(depth, CFG)
    assert np.isnan(band[0]) and np.allclose(band[1:], 2.5)


def test_rows_outside_the_band_are_ignored():
    depth = np.full((60, 80), 3.0, dtype=np.float32)
    depth[:40] = 0.6  # above the band
    assert np.allclose(band_minimum(depth, CFG), 3.0)


@pytest.mark.parametrize("shape,dtype", [((60,), np.float32), ((59, 80), np.float32), ((60, 80), np.int32)])
def test_bad_images_are_refused(shape, dtype):
    with pytest.raises(ValueError):
        band_minimum(np.zeros(shape, dtype=dtype), CFG)


def test_ir_override_rep117():
    band = np.full(80, 2.0, dtype=np.float32)
    p = fuse(band, np.array([-np.inf, 0.3, np.inf], dtype=np.float32), CFG)
    assert np.all(p.ranges[0:20] == 0.0), "-Inf is closer than the sensor minimum"
    assert np.all(p.ranges[20:60] == pytest.approx(0.3))
    assert np.all(p.ranges[60:80] == 2.0), "+Inf never overrides"
    p = fuse(band, np.array([np.nan, 0.6, 0.49], dtype=np.float32), CFG)
    assert np.all(p.ranges[0:60] == 2.0) and np.all(p.ranges[60:80] == pytest.approx(0.49))


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=300, deadline=None)
@given(depth=arrays(np.float32, (60, 80), elements=finite_or_not),
       ir=arrays(np.float32, (3,), elements=finite_or_not))
def test_fusion_is_always_finite_and_in_range(depth, ir):
    p = perceive(depth, ir, CFG)
    assert p.ranges.shape == (80,) and p.ranges.dtype == np.float32
    assert np.all(np.isfinite(p.ranges))
    assert np.all((p.ranges >= 0.0) & (p.ranges <= CFG.max_range))
    # unknown columns hold the depth maximum, and an IR override is never unknown
    assert np.all(p.ranges[p.unknown] == CFG.max_range)
    for (c0, c1), r in zip(CFG.ir_sections, ir.tolist(), strict=False):
        if r == -np.inf or (np.isfinite(r) and r < CFG.ir_threshold):
            assert not p.unknown[c0:c1].any()
            assert np.all(p.ranges[c0:c1] == max(0.0 if r == -np.inf else r, 0.0))
