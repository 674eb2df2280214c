"""The short-term memory stack, including property tests against a plain list model."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.perception.stack import MEMORY_SIZES, StateStack, stack_frames


def frame(value: float, columns: int = 80) -> np.ndarray:
    return np.full(columns, value, dtype=np.float32)


@pytest.mark.parametrize("n", MEMORY_SIZES)
def test_width_and_reset_fill(n):
    s = StateStack(n)
    assert s.width == 80 * max(n, 1)
    state = s.reset(frame(2.0))
    assert state.shape == (s.width,) and np.all(state == 2.0)


def test_oldest_first_order():
    s = StateStack(3, columns=2)
    s.reset(np.array([0.0, 0.0]))
    for k in (1.0, 2.0, 3.0, 4.0):
        state = s.push(np.array([k, k]))
    np.testing.assert_array_equal(state, [2, 2, 3, 3, 4, 4])


def test_memory_zero_is_the_current_frame():
    s = StateStack(0, columns=3)
    s.push(np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(s.push(np.array([4.0, 5.0, 6.0])), [4, 5, 6])


def test_first_push_resets_and_state_is_read_only():
    s = StateStack(5, columns=4)
    state = s.push(frame(1.5, 4))
    assert np.all(state == 1.5)
    with pytest.raises(ValueError):
        state[0] = 9.0


def test_bad_frames_and_sizes_are_refused():
    with pytest.raises(ValueError, match="memory_frames = 4"):
        stack_frames(4)
    s = StateStack(3)
    with pytest.raises(ValueError, match=r"\(79,\)"):
        s.push(np.zeros(79))
    with pytest.raises(ValueError, match="non-finite"):
        s.push(np.full(80, np.nan))


def test_checkpoint_round_trip_continues_identically():
    a = StateStack(5, columns=3)
    rng = np.random.default_rng(0)
    for _ in range(7):
        a.push(rng.random(3))
    b = StateStack(5, columns=3)
    b.set_state(a.get_state())
    for _ in range(4):
        f = rng.random(3)
        np.testing.assert_array_equal(a.push(f), b.push(f))


@settings(max_examples=200, deadline=None)
@given(n=st.sampled_from(MEMORY_SIZES),
       values=st.lists(st.floats(0.0, 5.0, width=32), min_size=1, max_size=40))
def test_matches_a_list_model(n, values):
    s = StateStack(n, columns=2)
    model: list[float] = []
    for v in values:
        state = s.push(np.array([v, -v], dtype=np.float32))
        model = [v] * max(n, 1) if not model else model[1:] + [v]
        expected = np.array([[x, -x] for x in model], dtype=np.float32).reshape(-1)
        np.testing.assert_array_equal(state, expected)
