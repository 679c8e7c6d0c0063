"""A transient progress display for the command line: stages, a bar, elapsed time.

The simulation is one compiled call, so the display counts *stages* (simulate, write
the result, draw the figures) rather than time steps; it appears only when a run has
lasted ``delay`` seconds, only on a terminal, and vanishes when done.
"""

from __future__ import annotations

import sys
import threading

__all__ = ["Stages"]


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
    """

    def __init__(self, total: int, *, enabled: bool = True, delay: float = 1.0):
        self.total = total
        self.enabled = enabled
        self.delay = delay
        self._progress = None
        self._task = None
        self._timer = None
        self._lock = threading.Lock()
        self._shown = False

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
            console=Console(file=sys.stdout),
            transient=True,
        )
        self._task = self._progress.add_task("starting", total=self.total)
        self._timer = threading.Timer(self.delay, self._show)
        self._timer.daemon = True
        self._timer.start()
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
            self._progress.update(self._task, description=description, completed=done, total=total)

    def advance(self) -> None:
        """Mark one more stage as complete."""
        if self._progress is not None:
            with self._lock:
                self._progress.advance(self._task)

    def __exit__(self, *exc) -> None:
        if self._timer is not None:
            self._timer.cancel()
        with self._lock:
            if self._shown:
                self._progress.stop()
            self._progress = None
