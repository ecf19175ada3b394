"""Output paths a user names, checked before any work: one rule for every command (exit 2)."""

from __future__ import annotations

import os
from collections.abc import Sequence

from hairtool.errors import UsageError


def check_writable(output: str | os.PathLike, flag: str, suffixes: Sequence[str], what: str) -> str:
    """The absolute path, or a :class:`UsageError` naming the flag, the path and the reason.

    The path must end in one of ``suffixes`` (``what`` says what the file is, e.g. "a USD layer"),
    must not be a folder, and its folder (or the nearest existing parent, where the folder is to
    be made) must be writable.
    """
    path = os.path.abspath(os.fspath(output))
    ext = os.path.splitext(path)[1].lower()
    if os.path.isdir(path):
        raise UsageError(f"{flag} {output}: is a folder; name the output file")
    if ext not in suffixes:
        raise UsageError(
            f"{flag} {output}: the output is {what} and must end in {', '.join(suffixes)} "
            f"(found {ext or 'no suffix'})"
        )
    existing = os.path.dirname(path)
    while not os.path.isdir(existing):
        if os.path.lexists(existing):
            raise UsageError(f"{flag} {output}: {existing} is a file, not a folder")
        existing = os.path.dirname(existing)
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {output}: cannot write in {existing} (permission denied)")
    return path
