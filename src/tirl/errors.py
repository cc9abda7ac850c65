"""User-facing errors: the CLI prints their message as one line and exits with code 2."""


class UsageError(Exception):
    """Bad input from the user (flag, file, environment); never a bug in tirl."""


class NonFiniteObservation(UsageError):
    """The environment returned NaN or inf; training stops and keeps the last good checkpoint."""
