"""Config checks shared by every frozen config: a bad value fails at construction with a
message naming the field, the value and what was expected."""

from __future__ import annotations

import math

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
