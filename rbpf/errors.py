"""The package's exceptions. The library raises these; only the CLI prints them and exits."""


class RbpfError(Exception):
    """Base class of every error rbpf reports to a user as one line."""

    exit_code = 2


class LogFormatError(RbpfError):
    """A log line that cannot be read. The message starts with ``FILE:LINE:``."""

    def __init__(self, path, line: int, what: str, reason: str = "malformed"):
        self.path = str(path)
        self.line = line
        self.what = what
        self.reason = reason
        super().__init__(f"{self.path}:{line}: {what}")


class InputError(RbpfError):
    """A file that cannot be opened or has nothing to use in it."""


class NoOdometryError(InputError):
    """A log (a bag) with no odometry at all, read for a run that needs it."""


class ConfigError(RbpfError):
    """A bad configuration key or value."""


class OutputError(RbpfError):
    """An output that cannot be written."""


class UsageError(RbpfError):
    """Options that do not go together, or a value of the wrong form."""
