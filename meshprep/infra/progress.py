"""Progress bars for long work (rich), and a silent stand-in for library use and tests."""

import contextlib
import sys


class Silent:
    """Progress that shows nothing."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @contextlib.contextmanager
    def task(self, description, total=None):
        yield lambda n=1: None


class Bars(Silent):
    """rich progress bars on stderr; one bar per task."""

    def __init__(self):
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self._progress = Progress(TextColumn("{task.description:<28}"), BarColumn(), MofNCompleteColumn(),
                                  TimeElapsedColumn(), console=Console(stderr=True),
                                  disable=not sys.stderr.isatty())

    def __enter__(self):
        self._progress.__enter__()
        return self

    def __exit__(self, *exc):
        return self._progress.__exit__(*exc)

    @contextlib.contextmanager
    def task(self, description, total=None):
        tid = self._progress.add_task(description, total=total)
        yield lambda n=1: self._progress.advance(tid, n)
        self._progress.update(tid, completed=total if total is not None else 1, total=total or 1)
