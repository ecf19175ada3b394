"""Per-stage timings and rich progress display (on stderr, only on a terminal)."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator

from rich.console import Console
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn


class Stages:
    """Records wall time per named stage; shows a spinner per stage on an interactive stderr."""

    def __init__(self, show: bool = True) -> None:
        self.timings: dict[str, float] = {}
        self.started = time.perf_counter()
        self._console = Console(stderr=True)
        self._show = show and sys.stderr.isatty()
        self._progress: Progress | None = None

    def __enter__(self) -> Stages:
        if self._show:
            self._progress = Progress(
                SpinnerColumn(),
                TextColumn("{task.description}"),
                TimeElapsedColumn(),
                console=self._console,
                transient=True,
            )
            self._progress.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.stop()

    @property
    def elapsed(self) -> float:
        """Wall time since these stages were made (the command's total)."""
        return time.perf_counter() - self.started

    def report_timings(self) -> dict[str, float]:
        """The stage timings and ``total``, the command's wall time (nested ``a.b`` stages are
        parts of ``a``: adding every value would count them twice)."""
        return {**self.timings, "total": self.elapsed}

    @contextlib.contextmanager
    def stage(self, name: str, description: str | None = None) -> Iterator[None]:
        """Time the block under ``name``; shows ``description`` while it runs."""
        task = None
        if self._progress is not None:
            task = self._progress.add_task(description or name, total=None)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start
            if task is not None:
                self._progress.remove_task(task)
