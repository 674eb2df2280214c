"""The error every user mistake raises: a message naming the input and what was expected.

The CLI prints it in one line (no traceback) and exits with status 2.
"""


class UserInputError(ValueError):
    """Bad input from a user: a config value, a file, a path, a command-line argument."""
