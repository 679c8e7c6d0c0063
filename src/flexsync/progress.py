"""A transient progress display for the command line: stages, a bar, elapsed time.

The simulation is one compiled call, so the display counts *stages* (simulate, write
the result, draw the figures) rather than time steps; it appears only when a run has
lasted ``delay`` seconds, only on a terminal, and vanishes when done. A first run that
compiles the kernels says so on it (:class:`CompileNotice`).
"""

from __future__ import annotations

import logging
import sys
import threading

__all__ = ["Stages", "CompileNotice", "active"]

_active: list[Stages] = []


def active() -> Stages | None:
    """The innermost display now shown or pending, if any."""
    return _active[-1] if _active else None


class Stages:
    """Context manager showing ``[spinner] description [bar] k/n elapsed`` on stdout.

    Parameters
    ----------
    total : int
        Number of stages.
    enabled : bool
        Show anything at all (the caller passes ``not quiet and stdout is a terminal``).
    delay : float
        Seconds before the display appears, so that short runs stay silent [s].
    console : rich.console.Console, optional
        Where to draw it (default: standard output).
    description : str
        What the first stage is doing.
    """

    def __init__(
        self,
        total: int,
        *,
        enabled: bool = True,
        delay: float = 1.0,
        console=None,
        description: str = "starting",
    ):
        self.total = total
        self.enabled = enabled
        self.delay = delay
        self.console = console
        self._progress = None
        self._task = None
        self._timer = None
        self._lock = threading.Lock()
        self._shown = False
        self._description = description
        self._aside = None

    def __enter__(self) -> Stages:
        if not self.enabled:
            return self
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            SpinnerColumn,
            TextColumn,
            TimeElapsedColumn,
        )

        self._progress = Progress(
            SpinnerColumn(),
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=self.console or Console(file=sys.stdout),
            transient=True,
        )
        self._task = self._progress.add_task(self._description, total=self.total)
        self._timer = threading.Timer(self.delay, self._show)
        self._timer.daemon = True
        self._timer.start()
        _active.append(self)
        return self

    def _show(self) -> None:
        with self._lock:
            if self._progress is not None and not self._shown:
                self._progress.start()
                self._shown = True

    def stage(self, description: str, *, done: int | None = None, total: int | None = None) -> None:
        """Name the stage now running; ``done`` of ``total`` stages are complete (each
        default: as before)."""
        if self._progress is None:
            return
        with self._lock:
            self._description = description
            self._progress.update(self._task, description=self._text(), completed=done, total=total)

    def aside(self, note: str | None) -> None:
        """Show ``note`` beside the stage's description at once (``None``: remove it):
        what a long wait inside the stage is spent on."""
        if self._progress is None:
            return
        self._aside = note
        with self._lock:
            self._progress.update(self._task, description=self._text())
        if note is not None:
            self._show()

    def _text(self) -> str:
        return self._description if self._aside is None else f"{self._description} ({self._aside})"

    def advance(self) -> None:
        """Mark one more stage as complete."""
        if self._progress is not None:
            with self._lock:
                self._progress.advance(self._task)

    def __exit__(self, *exc) -> None:
        if self in _active:
            _active.remove(self)
        if self._timer is not None:
            self._timer.cancel()
        with self._lock:
            if self._shown:
                self._progress.stop()
            self._progress = None


class CompileNotice(logging.Handler):
    """Shows the ``flexsync.compile`` records of a first run on the terminal: beside the
    stage of the display now shown, or on a display of their own."""

    def __init__(self):
        super().__init__(logging.INFO)
        self._own = None

    def emit(self, record: logging.LogRecord) -> None:
        what = getattr(record, "flexsync_compile", None)
        shown = active()
        if what == "start":
            if shown is not None:
                shown.aside(record.getMessage())
            else:
                self._own = Stages(1, delay=0.0, description=record.getMessage()).__enter__()
        elif what == "done":
            if self._own is not None:
                own, self._own = self._own, None
                own.__exit__(None, None, None)
            elif shown is not None:
                shown.aside(None)
