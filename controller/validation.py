"""Config checks shared by every frozen config: a bad value fails at construction with a
message naming the field, the value and what was expected. And the output-path checks every
command runs before its work, with the atomic write its results go through."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from controller.errors import UserInputError


def is_number(value: object) -> bool:
    """A finite real number (bools are not numbers here)."""
    try:
        # Any object may come in (hence the ignore): math.isfinite's TypeError below is the check.
        return not isinstance(value, bool) and math.isfinite(value)  # type: ignore[arg-type]
    except TypeError:
        return False


def fail(owner: object, name: str, expected: str, error: type[Exception] = UserInputError,
         qualified: bool = True) -> None:
    label = f"{type(owner).__name__}.{name}" if qualified else name
    raise error(f"{label} = {getattr(owner, name)!r}: expected {expected}")


def positive(owner: object, *names: str, error: type[Exception] = UserInputError, qualified: bool = True) -> None:
    for name in names:
        value = getattr(owner, name)
        if not is_number(value) or value <= 0:
            fail(owner, name, "a finite number > 0", error, qualified)


def non_negative(owner: object, *names: str, error: type[Exception] = UserInputError,
                 qualified: bool = True) -> None:
    for name in names:
        value = getattr(owner, name)
        if not is_number(value) or value < 0:
            fail(owner, name, "a finite number >= 0", error, qualified)


def probability(owner: object, *names: str, error: type[Exception] = UserInputError,
                qualified: bool = True) -> None:
    for name in names:
        value = getattr(owner, name)
        if not is_number(value) or not 0.0 <= value <= 1.0:
            fail(owner, name, "a probability in [0, 1]", error, qualified)


def integer_at_least(owner: object, minimum: int, *names: str, error: type[Exception] = UserInputError,
                     qualified: bool = True) -> None:
    for name in names:
        value = getattr(owner, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
            fail(owner, name, f"an integer >= {minimum}", error, qualified)


# Output paths: checked before any work starts, so a long run never ends in "cannot write".
# One line naming the option and the path (UserInputError); the CLI and the ROS node share them.

def _unwritable(directory: Path) -> str | None:
    """Why files cannot be created in `directory` (made, parents too, if missing), or None."""
    if directory.exists() and not directory.is_dir():
        return f"{directory} is a file, not a directory"
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return f"cannot create the directory {directory}: {err.strerror or type(err).__name__}"
    try:   # os.access is not enough: a read-only mount, or root in a container
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".write-test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        return f"the directory {directory} is not writable: {err.strerror or type(err).__name__}"
    return None


def check_output_dir(path: str | os.PathLike[str], name: str) -> Path:
    """Create the directory (and its parents) or say why not, naming the option; check that
    files can be created in it."""
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise UserInputError(f"{name} {target}: expected a directory, found a file")
    why = _unwritable(target)
    if why is not None:
        raise UserInputError(f"{name} {target}: {why}")
    return target


def check_output_file(path: str | os.PathLike[str], name: str, force: bool = False,
                      create_parent: bool = False) -> Path:
    """A file path that can be written atomically: not a directory, not an existing file
    unless `force` (the message names `--force`), in a writable directory that exists (or is
    created, with `create_parent`: for a default such as runs/, never for a path typed)."""
    target = Path(path)
    if target.is_dir():
        raise UserInputError(f"{name} {target}: expected a file path, found a directory")
    if target.exists() and not target.is_file():
        raise UserInputError(f"{name} {target}: expected a regular file path, found something else")
    if target.exists() and not force:
        raise UserInputError(f"{name} {target}: the file exists; pass --force to overwrite it, or pick another path")
    parent = target.parent
    if not create_parent and not parent.is_dir():
        state = "is a file, not a directory" if parent.exists() else "does not exist"
        raise UserInputError(f"{name} {target}: directory {parent} {state}")
    why = _unwritable(parent)
    if why is not None:
        raise UserInputError(f"{name} {target}: {why}")
    return target


def write_atomic(path: str | os.PathLike[str], data: bytes | str | Callable[[BinaryIO], object]) -> None:
    """Write to a temporary file beside `path`, fsync, rename: a reader sees the old file or
    the new one, never half of one, and a failed write leaves no temporary file. `data`: the
    bytes or text, or a function that writes them to the open binary file (a figure's savefig).
    The one atomic write of the project: results, figures, summaries, models' siblings."""
    target = Path(path)
    fd, temp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data.encode() if isinstance(data, str) else data)
            fh.flush()
            os.fchmod(fh.fileno(), 0o644)   # mkstemp's 0600 would hide the result from other users
            os.fsync(fh.fileno())
        os.replace(temp, target)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
