"""Exceptions, each with the exit code the CLI turns it into (see README, "Exit codes")."""

from __future__ import annotations

#: Exit codes of every command.
EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_INVALID_INPUT = 3


class HairtoolError(Exception):
    """Base class; ``exit_code`` is what the CLI exits with."""

    exit_code = EXIT_INTERNAL


class UsageError(HairtoolError):
    """The command line cannot be carried out as given (e.g. an ambiguous prim choice)."""

    exit_code = EXIT_USAGE


class InputError(HairtoolError):
    """The input file is unreadable or breaks a rule; nothing was written.

    The message names the file, the prim, the attribute, the value found and the rule.
    ``issues`` holds the validation findings when the error comes from validation.
    """

    exit_code = EXIT_INVALID_INPUT

    def __init__(self, message: str, issues: list | None = None) -> None:
        super().__init__(message)
        self.issues = list(issues or [])


def location(file: str, prim: str | None = None, attribute: str | None = None) -> str:
    """``file:/prim.attribute`` as every message in hairtool spells a place."""
    where = str(file)
    if prim:
        where += f":{prim}"
        if attribute:
            where += f".{attribute}"
    return where


def check_in_range(flag: str, value: float, first: float, last: float, what: str) -> None:
    """The one rule for frames and levels outside what the data has: a :class:`UsageError` (exit 2)
    naming the flag, the value and the range, e.g. ``--frame 99: the animation has frames 1 to 24``."""
    if not (first <= value <= last):
        raise UsageError(f"{flag} {value:g}: {what} {first:g} to {last:g}")
