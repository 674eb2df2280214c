"""The paper's three discrete actions: their indices, in the Q-network's output order, and names.

One home for them: the policy, the shield, the reward, the reactive rule, training and the
model's metadata all read them from here (docs/design.md §1).
"""

from __future__ import annotations

LEFT, RIGHT, FORWARD = 0, 1, 2
ACTION_NAMES: tuple[str, ...] = ("left", "right", "forward")   # index order: the Q-network's outputs
TURNS = (LEFT, RIGHT)
