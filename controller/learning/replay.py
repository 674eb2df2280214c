"""The paper's long-term memory: the latest transitions, stored compactly as frames.

Each perception vector is stored once, not once per stacked state: a state of n frames
is rebuilt on sampling from the frames before it in the same episode, with the first
frame repeated where the episode is younger than n (as `StateStack.reset` fills it).
10,000 transitions of 80 float32 frames take 3.2 MB, not 16 MB for stacks of five.
A model with a place input (controller/policy/place_input.py) is fed `extra_width` more values
after the stack, one vector per step: each frame is stored with its own, and a state is the
stack of frames then the extra of its newest frame (9 x 9 visits: 3.2 MB more per 10,000).
Used by training and by the robot's online learner alike.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from controller.perception.stack import stack_frames


class Batch(NamedTuple):
    states: np.ndarray       # [batch, frames * columns + extra_width] float32
    actions: np.ndarray      # [batch] int64
    rewards: np.ndarray      # [batch] float32
    next_states: np.ndarray  # [batch, frames * columns + extra_width] float32
    terminated: np.ndarray   # [batch] float32: 1 where the episode ended in a terminal state (no bootstrap)
    # n-step samples: gamma^k (0 after a terminal) for the k steps the return spans; None for
    # one-step samples, whose discount is gamma * (1 - terminated).
    discounts: np.ndarray | None = None


class StateKeys(NamedTuple):
    """What a sampled state is made of, beside the state: its newest frame's global index and the
    oldest frame its stack reads (FrameReplay._first). Frames are never rewritten while they can be
    sampled, so two states with equal keys are equal, now or later in the run: what lets a learner
    keep a value computed from a state (training/target_cache.py) until its network changes."""
    newest: np.ndarray  # [batch] int64: the newest frame's global index
    first: np.ndarray   # [batch] int64


class FrameReplay:
    """A ring of frames with the transition that left each one.

    Frames get a global index g (0, 1, 2, ...); the slot is g % capacity. Frame g's
    transition (action, reward, terminated) leads to frame g + 1 when that frame is in the
    same episode. `start_episode` begins an episode with its first frame; `add` records
    the action taken from the newest frame and the frame it led to.
    """

    def __init__(self, capacity: int, memory_frames: int, columns: int = 80, extra_width: int = 0) -> None:
        if not isinstance(capacity, int) or capacity < 2:
            raise ValueError(f"replay capacity = {capacity!r}: expected an integer >= 2")
        if not isinstance(extra_width, int) or isinstance(extra_width, bool) or extra_width < 0:
            raise ValueError(f"replay extra_width = {extra_width!r}: expected an integer >= 0")
        self.capacity = capacity
        self.frames_per_state = stack_frames(memory_frames)
        self.columns = columns
        self.extra_width = extra_width
        self.frames = np.zeros((capacity, columns), dtype=np.float32)
        self.extras = np.zeros((capacity, extra_width), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=bool)
        self.episode_start = np.zeros(capacity, dtype=np.int64)  # global index of the episode's first frame
        self.next_index = 0       # global index the next frame gets
        self._episode_first = -1

    def __len__(self) -> int:
        """Transitions available to sample."""
        return max(0, min(self.next_index, self.capacity) - 1)

    def start_episode(self, frame: np.ndarray, extra: np.ndarray | None = None) -> None:
        self._check_extra(extra)
        self._episode_first = self.next_index
        self._write(frame, extra)

    def add(self, action: int, reward: float, next_frame: np.ndarray, terminated: bool,
            next_extra: np.ndarray | None = None) -> None:
        if self._episode_first < 0:
            raise RuntimeError("add() before start_episode()")
        self._check_extra(next_extra)
        slot = (self.next_index - 1) % self.capacity
        self.actions[slot] = action
        self.rewards[slot] = reward
        self.terminated[slot] = terminated
        self._write(next_frame, next_extra)

    def _check_extra(self, extra: np.ndarray | None) -> None:
        found = None if extra is None else np.shape(extra)
        if (self.extra_width == 0 and extra is not None) or \
                (self.extra_width > 0 and found != (self.extra_width,)):
            want = "none" if self.extra_width == 0 else f"shape ({self.extra_width},)"
            raise ValueError(f"replay extra: expected {want} (the place input's width), found {found}")

    def _write(self, frame: np.ndarray, extra: np.ndarray | None) -> None:
        slot = self.next_index % self.capacity
        self.frames[slot] = frame
        if extra is not None:
            self.extras[slot] = extra
        self.episode_start[slot] = self._episode_first
        self.next_index += 1

    def _valid(self, g: np.ndarray) -> np.ndarray:
        """Frame g has a recorded transition to frame g + 1 in the same episode."""
        nxt = g + 1
        same_episode = self.episode_start[nxt % self.capacity] == self.episode_start[g % self.capacity]
        return (nxt < self.next_index) & same_episode

    def _first(self, g: np.ndarray) -> np.ndarray:
        """The oldest frame state g's stack reads: its episode's first frame, the replay's oldest
        frame, or g - (n - 1), whichever is latest."""
        oldest = max(0, self.next_index - self.capacity)
        return np.maximum(np.maximum(self.episode_start[g % self.capacity], oldest), g - (self.frames_per_state - 1))

    def _states(self, g: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
        """The states of frames g; `first`: their _first(g), where the caller has it already."""
        n = self.frames_per_state
        idx = g[:, None] - (n - 1) + np.arange(n)[None, :]
        idx = np.maximum(idx, (self._first(g) if first is None else first)[:, None])
        stacks = self.frames[idx % self.capacity].reshape(len(g), n * self.columns)
        if self.extra_width == 0:
            return stacks
        return np.concatenate([stacks, self.extras[g % self.capacity]], axis=1)

    def sample(self, batch_size: int, rng: np.random.Generator, n_step: int = 1, gamma: float | None = None) -> Batch:
        """Uniform transitions; see sample_keyed, whose batch this is."""
        return self.sample_keyed(batch_size, rng, n_step, gamma)[0]

    def sample_keyed(self, batch_size: int, rng: np.random.Generator, n_step: int = 1,
                     gamma: float | None = None) -> tuple[Batch, StateKeys]:
        """Uniform transitions, and the key of each next state (StateKeys). With n_step > 1 each
        reward is the discounted sum of up to n rewards (cut short at a terminal or at the end of
        the recorded episode), the next
        state is the one it reached, and `discounts` holds gamma^k for the k steps taken (0
        after a terminal): the multi-step target of Rainbow (Hessel et al. 2018), uncorrected
        for the behaviour policy like theirs. The draws from rng are the same for any n."""
        if len(self) < 1:
            raise RuntimeError("the replay holds no transition yet")
        if not isinstance(n_step, int) or n_step < 1:
            raise ValueError(f"n_step = {n_step!r}: expected an integer >= 1")
        if n_step > 1 and (gamma is None or not 0.0 <= gamma < 1.0):
            raise ValueError(f"gamma = {gamma!r}: expected a discount in [0, 1) for n-step samples")
        oldest = max(0, self.next_index - self.capacity)
        g = rng.integers(oldest, self.next_index - 1, size=batch_size)
        bad = ~self._valid(g)
        while bad.any():  # the last frame of an episode has no transition: draw again
            g[bad] = rng.integers(oldest, self.next_index - 1, size=int(bad.sum()))
            bad = ~self._valid(g)
        slots = g % self.capacity
        if n_step == 1:
            nxt = g + 1
            first = self._first(nxt)
            return (Batch(self._states(g), self.actions[slots].copy(), self.rewards[slots].copy(),
                          self._states(nxt, first), self.terminated[slots].astype(np.float32)),
                    StateKeys(nxt, first))
        assert gamma is not None   # checked above for n_step > 1
        returns = self.rewards[slots].astype(np.float64)
        done = self.terminated[slots].copy()
        steps = np.ones(batch_size, dtype=np.int64)
        alive = ~done
        for j in range(1, n_step):
            # frame g + j is in g's episode (the previous step was valid); does it lead on?
            ok = alive & self._valid(g + j)
            s = (g + j) % self.capacity
            returns[ok] += gamma ** j * self.rewards[s[ok]]
            steps[ok] = j + 1
            done[ok] = self.terminated[s[ok]]
            alive = ok & ~done
        discounts = np.where(done, 0.0, np.power(gamma, steps)).astype(np.float32)
        nxt = g + steps
        first = self._first(nxt)
        return (Batch(self._states(g), self.actions[slots].copy(), returns.astype(np.float32),
                      self._states(nxt, first), done.astype(np.float32), discounts),
                StateKeys(nxt, first))

    # -- checkpointing: plain arrays, loaded with allow_pickle=False --------------------

    def get_state(self) -> dict[str, np.ndarray]:
        """Plain arrays; "extras" only with an extra width, so a frames-only replay saves as before."""
        state = {"frames": self.frames.copy(), "actions": self.actions.copy(), "rewards": self.rewards.copy(),
                 "terminated": self.terminated.copy(), "episode_start": self.episode_start.copy(),
                 "counters": np.array([self.next_index, self._episode_first, self.capacity,
                                       self.frames_per_state, self.columns], dtype=np.int64)}
        if self.extra_width:
            state["extras"] = self.extras.copy()
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        counters = np.asarray(state["counters"], dtype=np.int64)
        capacity, frames, columns = (int(v) for v in counters[2:5])
        if (capacity, frames, columns) != (self.capacity, self.frames_per_state, self.columns):
            raise ValueError(
                f"saved replay of capacity {capacity}, {frames} frames x {columns} columns: expected "
                f"{self.capacity}, {self.frames_per_state} x {self.columns}"
            )
        extras = state.get("extras")
        found = 0 if extras is None else (np.shape(extras)[1] if np.ndim(extras) == 2 else -1)
        if found != self.extra_width or (extras is not None and np.shape(extras)[0] != self.capacity):
            raise ValueError(f"saved replay with a place input {found} wide: expected {self.extra_width} "
                             "(0: none), as this model's")
        self.frames[:] = state["frames"]
        self.actions[:] = state["actions"]
        self.rewards[:] = state["rewards"]
        self.terminated[:] = state["terminated"]
        self.episode_start[:] = state["episode_start"]
        if extras is not None:
            self.extras[:] = extras
        self.next_index, self._episode_first = int(counters[0]), int(counters[1])
