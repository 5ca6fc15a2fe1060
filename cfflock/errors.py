"""Exceptions shared by every entry point, defined once so `python -m cfflock.cli` catches the same classes."""


class UsageError(Exception):
    """A bad flag or option value: one line, exit code 2."""
