"""Processes a test starts and signals: which are still there."""

from __future__ import annotations

import os
import time
from pathlib import Path


def group_gone(pgid: int, within_s: float) -> bool:
    """Every process of the group has ended within `within_s` (zombies aside: their parent has
    exited too)."""
    deadline = time.time() + within_s
    while time.time() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    return False


def children(pid: int) -> list[int]:
    """The process's children, from /proc."""
    return [int(c) for task in Path(f"/proc/{pid}/task").iterdir()
            for c in (task / "children").read_text().split()]


def alive(pid: int) -> bool:
    """Running or sleeping; a zombie has exited, only its parent's wait is missing."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False
