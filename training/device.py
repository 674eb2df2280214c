"""Where the learner's networks live: `mmqn train --device cpu|cuda|auto` (issue 17, item 3).

`cuda` uses a CUDA build of torch and a visible GPU; without one it says so in one line and
trains on the CPU, so a script written for a GPU machine still runs on a laptop. `auto` takes the
GPU when there is one. The choice is not part of the training config (its hash): a run started
on a GPU may be resumed on a CPU and the other way round; results are reproducible for a given
seed on the same device, not across devices (floating-point order differs).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import torch


class DeviceChoice(enum.Enum):
    CPU = "cpu"
    CUDA = "cuda"
    AUTO = "auto"


@dataclass(frozen=True)
class Device:
    torch: torch.device
    note: str = ""   # one line for the user when the device is not the one asked for (or empty)

    @classmethod
    def cpu(cls) -> Device:
        return cls(torch.device("cpu"))

    @property
    def name(self) -> str:
        if self.torch.type == "cuda":
            return f"cuda ({torch.cuda.get_device_name(self.torch)})"
        return "cpu"


def cuda_unavailable_reason() -> str | None:
    """Why CUDA cannot be used here, or None when it can."""
    if torch.version.cuda is None:
        return f"this torch ({torch.__version__}) is a CPU build"
    if not torch.cuda.is_available():
        return f"torch {torch.__version__} was built for CUDA {torch.version.cuda} but sees no GPU"
    return None


def resolve(choice: DeviceChoice) -> Device:
    """The device `choice` gives on this machine, with a note when it had to fall back."""
    if choice is DeviceChoice.CPU:
        return Device.cpu()
    reason = cuda_unavailable_reason()
    if reason is None:
        return Device(torch.device("cuda"))
    if choice is DeviceChoice.CUDA:
        return Device(torch.device("cpu"), f"--device cuda: {reason}; training on the CPU")
    return Device(torch.device("cpu"), f"--device auto: no CUDA ({reason}); training on the CPU")
