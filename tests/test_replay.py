"""Frame replay: rebuilt stacks equal the StateStack's, episode boundaries respected."""

from __future__ import annotations

import numpy as np
import pytest

from controller.learning.replay import FrameReplay
from controller.perception.stack import StateStack


def frame(v: float, columns: int = 4) -> np.ndarray:
    return np.full(columns, v, dtype=np.float32)


def fill(replay: FrameReplay, episodes: list[int], columns: int = 4):
    """Episodes of the given lengths; frame values are unique; returns (state, next_state) by value."""
    expected = {}
    value = 0.0
    for length in episodes:
        stack = StateStack(replay.frames_per_state if replay.frames_per_state > 1 else 0, columns)
        replay.start_episode(frame(value, columns))
        state = stack.reset(frame(value, columns)).copy()
        for step in range(length):
            value += 1.0
            nxt = stack.push(frame(value, columns)).copy()
            replay.add(step % 3, float(value), frame(value, columns), terminated=step == length - 1)
            expected[value] = (state, nxt)
            state = nxt
        value += 100.0
    return expected


@pytest.mark.parametrize("n", [0, 3, 5])
def test_sampled_stacks_equal_the_state_stack(n):
    replay = FrameReplay(1000, n, columns=4)
    expected = fill(replay, [7, 2, 12, 1, 9])
    batch = replay.sample(256, np.random.default_rng(0))
    for s, r, nxt in zip(batch.states, batch.rewards, batch.next_states, strict=False):
        want_s, want_n = expected[float(r)]
        np.testing.assert_array_equal(s, want_s)
        np.testing.assert_array_equal(nxt, want_n)


def test_never_samples_across_an_episode_boundary():
    replay = FrameReplay(100, 3, columns=1)
    fill(replay, [3, 3, 3], columns=1)
    batch = replay.sample(500, np.random.default_rng(1))
    # next state's newest frame is always its reward's value: same episode, one step later
    assert np.all(batch.next_states[:, -1] == batch.rewards)


def test_ring_overwrites_oldest_and_stays_consistent():
    replay = FrameReplay(50, 5, columns=4)
    expected = fill(replay, [30, 30, 30])
    assert len(replay) == 49
    batch = replay.sample(400, np.random.default_rng(2))
    for _s, r, nxt in zip(batch.states, batch.rewards, batch.next_states, strict=False):
        want_s, want_n = expected[float(r)]
        np.testing.assert_array_equal(nxt[-4:], want_n[-4:])


def test_terminal_flag_and_checkpoint_round_trip(tmp_path):
    replay = FrameReplay(64, 5, columns=4)
    fill(replay, [5, 8])
    path = tmp_path / "replay.npz"
    np.savez(path, **replay.get_state())
    other = FrameReplay(64, 5, columns=4)
    with np.load(path, allow_pickle=False) as data:
        other.set_state(dict(data))
    a, b = replay.sample(32, np.random.default_rng(3)), other.sample(32, np.random.default_rng(3))
    for x, y in zip(a, b, strict=False):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="expected"):
        FrameReplay(64, 3, columns=4).set_state(replay.get_state())


def test_bad_use_is_refused():
    with pytest.raises(ValueError, match="capacity"):
        FrameReplay(1, 5)
    replay = FrameReplay(10, 5)
    with pytest.raises(RuntimeError):
        replay.add(0, 0.0, frame(1.0, 80), False)
    with pytest.raises(RuntimeError):
        replay.sample(4, np.random.default_rng(0))


def _episode(replay: FrameReplay, rewards: list[float], terminal: bool, start: float) -> None:
    replay.start_episode(frame(start))
    for k, r in enumerate(rewards):
        replay.add(2, r, frame(start + k + 1), terminated=terminal and k == len(rewards) - 1)


def test_n_step_returns_by_hand():
    """Episode A: 4 steps ending in a terminal; episode B: 3 steps, truncated (no terminal)."""
    gamma = 0.5
    replay = FrameReplay(100, 0, columns=4)
    _episode(replay, [1.0, 2.0, 4.0, 8.0], terminal=True, start=0.0)
    _episode(replay, [1.0, 1.0, 1.0], terminal=False, start=100.0)
    batch = replay.sample(400, np.random.default_rng(0), n_step=3, gamma=gamma)
    want = {  # first frame value -> (return, next frame value, discount)
        0.0: (1 + 0.5 * 2 + 0.25 * 4, 3.0, 0.125),
        1.0: (2 + 0.5 * 4 + 0.25 * 8, 4.0, 0.0),   # the third reward is the terminal one
        2.0: (4 + 0.5 * 8, 4.0, 0.0),              # cut by the terminal after two
        3.0: (8.0, 4.0, 0.0),
        100.0: (1 + 0.5 + 0.25, 103.0, 0.125),
        101.0: (1 + 0.5, 103.0, 0.25),              # cut by the end of the recorded episode: bootstrap
        102.0: (1.0, 103.0, 0.5),
    }
    seen = set()
    for s, r, nxt, d in zip(batch.states, batch.rewards, batch.next_states, batch.discounts, strict=False):
        ret, next_value, discount = want[float(s[0])]
        assert r == pytest.approx(ret) and nxt[0] == next_value and d == pytest.approx(discount)
        seen.add(float(s[0]))
    assert seen == set(want)


def test_n_step_draws_the_same_transitions_as_one_step():
    replay = FrameReplay(1000, 3, columns=4)
    fill(replay, [7, 2, 12, 1, 9])
    one = replay.sample(64, np.random.default_rng(3))
    many = replay.sample(64, np.random.default_rng(3), n_step=4, gamma=0.9)
    np.testing.assert_array_equal(one.states, many.states)
    np.testing.assert_array_equal(one.actions, many.actions)
    assert one.discounts is None and many.discounts.shape == (64,)


@pytest.mark.parametrize("n_step, gamma", [(0, 0.9), (2, None), (2, 1.0), (1.5, 0.9)])
def test_n_step_refuses_bad_arguments(n_step, gamma):
    replay = FrameReplay(100, 0, columns=4)
    _episode(replay, [1.0, 2.0], terminal=True, start=0.0)
    with pytest.raises(ValueError, match="n_step|gamma"):
        replay.sample(4, np.random.default_rng(0), n_step=n_step, gamma=gamma)


def grow_randomly(replay: FrameReplay, rng: np.random.Generator, steps: int, columns: int = 4) -> None:
    """Random frames in short random episodes (stacks cut at episode starts); also tests/test_target_cache.py's."""
    for _ in range(steps):
        if replay._episode_first < 0 or rng.random() < 0.15:
            replay.start_episode(rng.random(columns, dtype=np.float32))
        else:
            replay.add(int(rng.integers(3)), float(rng.random()), rng.random(columns, dtype=np.float32),
                       terminated=bool(rng.random() < 0.05))


@pytest.mark.parametrize("n_step", [1, 3])
def test_equal_keys_are_equal_states_while_the_ring_turns(n_step):
    replay, rng = FrameReplay(40, 3, 4), np.random.default_rng(0)
    grow_randomly(replay, rng, 60)
    seen: dict[tuple[int, int], np.ndarray] = {}
    cut = 0
    for _ in range(30):   # the ring turns over several times: slots rewritten, stacks cut by the oldest frame
        batch, keys = replay.sample_keyed(64, rng, n_step, 0.9)
        np.testing.assert_array_equal(batch.next_states, replay._states(keys.newest))
        for i, first, state in zip(keys.newest, keys.first, batch.next_states, strict=True):
            key = (int(i), int(first))
            if key in seen:
                np.testing.assert_array_equal(seen[key], state)
            seen[key] = state
            cut += first > i - 2 and first == max(0, replay.next_index - replay.capacity)
        grow_randomly(replay, rng, 7)
    assert cut > 0, "the test must see stacks cut by the replay's oldest frame"
    assert len({i for i, _ in seen}) < len(seen), "the test must see one frame under two keys"
