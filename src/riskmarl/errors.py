"""The errors a user can cause, which the command line reports in one line with exit code 2
(``cli.EXIT_USAGE``), a diverged run (exit code 3) and a stop by a signal (128 + its number).
Any other exception is a bug and keeps its traceback."""


class UsageError(ValueError):
    """Bad input from the user: the message says what and how to fix it."""


class ConfigError(UsageError):
    """A configuration value is of the wrong type or out of range; the message says which and why."""


class CheckpointError(RuntimeError):
    """A run directory, checkpoint or result file is missing, unreadable, or does not fit the configuration."""


class TrainingDiverged(RuntimeError):
    """A loss became NaN or inf; the message names the seed and step."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the work; the message says what was saved. Exit code 128 + signal."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum
