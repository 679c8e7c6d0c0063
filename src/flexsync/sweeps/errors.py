"""Errors of sweeps: a bad sweep file, a sweep that could not run."""

from __future__ import annotations

from flexsync import files


class SweepFileError(files.ScenarioFileError):
    """A sweep definition that cannot be used; ``issues`` lists every problem."""

    kind = "sweep"


class SweepError(RuntimeError):
    """A sweep that cannot run: a folder that holds another sweep, a lock held, a
    cluster that cannot be reached."""


class SweepExecutionError(SweepError):
    """A task that failed outside the runs (for instance flexsync missing on a worker);
    the finished batches are kept."""
