"""The user-mistake exceptions and exit codes shared by every entry point, defined once so that
`python -m cfflock.cli` and `cfflock` catch the same classes."""

#: exit codes of every command (README "Exit codes")
EXIT_OK = 0
EXIT_ABORTED = 1  # a safety rule or the operator ended the flight early
EXIT_USAGE = 2  # a user mistake: a bad mission file, a bad flag, no Crazyradio
EXIT_LOG_INCOMPLETE = 3  # the log lost records
EXIT_CRASHED = 4  # a drone fell: its motors were cut in the air (firmware watchdog, emergency stop, crash)
EXIT_LOST = 5  # a drone's fate is unknown: no word from it since it was in the air


class UsageError(Exception):
    """A user mistake (a bad flag, option value or input file): one line on stderr, exit code 2."""


class MissionError(UsageError):
    """A mistake in a mission file or a command-line override, naming the file, line and key."""


class LogError(UsageError):
    """A log file or directory that cannot be read at all (a damaged log is recovered, not refused)."""
