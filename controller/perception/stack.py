"""The paper's short-term memory: the last n perception vectors, oldest first.

One class for training and the robot. n = 0 means the current vector alone (the
paper's "no memory"), so the state holds max(n, 1) frames.
"""

from __future__ import annotations

import numpy as np

MEMORY_SIZES = (0, 3, 5, 8, 16)


def stack_frames(memory_frames: int) -> int:
    """Frames in the state for a memory size: n, or 1 for the paper's memory 0."""
    if memory_frames not in MEMORY_SIZES:
        raise ValueError(f"memory_frames = {memory_frames!r}: expected one of {MEMORY_SIZES}")
    return max(memory_frames, 1)


class StateStack:
    """A ring of the last frames; `state` is them concatenated, oldest first.

    Reset fills every slot with the first frame, as if the robot had been standing
    still: the network never sees zeros it was not trained on. The buffer holds each
    frame twice (at k and k + n), so the state is always one contiguous slice, no copy.
    """

    def __init__(self, memory_frames: int, columns: int = 80) -> None:
        self.memory_frames = memory_frames
        self.frames = stack_frames(memory_frames)
        self.columns = columns
        self._buffer = np.zeros((2 * self.frames, columns), dtype=np.float32)
        self._next = 0          # slot the next frame goes to
        self._filled = False

    @property
    def width(self) -> int:
        return self.frames * self.columns

    @property
    def ready(self) -> bool:
        return self._filled

    def reset(self, first: np.ndarray) -> np.ndarray:
        frame = self._check(first)
        self._buffer[:] = frame
        self._next = 0
        self._filled = True
        return self.state

    def push(self, frame: np.ndarray) -> np.ndarray:
        """Add the newest frame (the first push after construction acts as reset)."""
        if not self._filled:
            return self.reset(frame)
        frame = self._check(frame)
        k = self._next
        self._buffer[k] = frame
        self._buffer[k + self.frames] = frame
        self._next = (k + 1) % self.frames
        return self.state

    @property
    def state(self) -> np.ndarray:
        """(frames * columns,) float32, oldest frame first; a read-only view."""
        k = self._next
        view = self._buffer[k:k + self.frames].reshape(-1)
        view.flags.writeable = False
        return view

    def _check(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame, dtype=np.float32)
        if frame.shape != (self.columns,):
            raise ValueError(f"perception frame of shape {frame.shape}: expected ({self.columns},)")
        if not np.isfinite(frame).all():
            raise ValueError("perception frame holds non-finite values: expected finite metres")
        return frame

    # -- checkpointing -------------------------------------------------------------

    def get_state(self) -> dict[str, np.ndarray]:
        return {"frames": self.frames_oldest_first(), "filled": np.array(self._filled)}

    def set_state(self, saved: dict[str, np.ndarray]) -> None:
        frames = np.asarray(saved["frames"], dtype=np.float32)
        if frames.shape != (self.frames, self.columns):
            raise ValueError(f"saved stack of shape {frames.shape}: expected ({self.frames}, {self.columns})")
        self._buffer[:self.frames] = frames
        self._buffer[self.frames:] = frames
        self._next = 0
        self._filled = bool(saved["filled"])

    def frames_oldest_first(self) -> np.ndarray:
        return self.state.reshape(self.frames, self.columns).copy()
