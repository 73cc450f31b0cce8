"""The one error type that the CLI reports as a single line, without a traceback."""


class AvhError(Exception):
    """A problem with the user's input or environment, worded for the user: what file, what is wrong."""
