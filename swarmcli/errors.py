"""Errors the CLI reports as one line and exit code 2 (bad input, never a traceback)."""


class UserError(Exception):
    """Bad input from the user: a file, an argument or a value. Its text is the whole message."""


class RunFailed(Exception):
    """A run that started but could not finish (e.g. the flight model diverged): one line, exit 1."""
