"""The errors a user can cause, which the command line reports in one line with exit code 2
(``cli.EXIT_USAGE``), and a diverged run (exit code 3). Any other exception is a bug and
keeps its traceback."""


class UsageError(ValueError):
    """Bad input from the user: the message says what and how to fix it."""


class ConfigError(UsageError):
    """A configuration value is of the wrong type or out of range; the message says which and why."""


class CheckpointError(RuntimeError):
    """A run directory, checkpoint or result file is missing, unreadable, or does not fit the configuration."""


class TrainingDiverged(RuntimeError):
    """A loss became NaN or inf; the message names the seed and step."""
