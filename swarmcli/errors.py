"""Errors the CLI reports as one line and exit code 2 (bad input, never a traceback)."""


class UserError(Exception):
    """Bad input from the user: a file, an argument or a value. Its text is the whole message."""
