"""Sweeps and Monte Carlo studies of scenario files, run on Dask.

A *sweep* is a base scenario (a scenario file, or a document inline) and a list of
*axes*; every axis sets one or more scenario fields by their dotted path
(``controller.lam1``, ``delays``, ``network``). The runs are the Cartesian product of
the axes:

* a **grid** axis gives one field a list of values (``values``, ``linspace`` or
  ``geomspace``);
* a **zip** axis gives several fields lists of the same length, varied together;
* a **samples** axis draws ``samples`` random members; each member sets any number of
  fields from seeded distributions (uniform, log-uniform, normal, integers, choice,
  seeds), random strongly connected digraphs and random per-channel delays.

Randomness comes from :class:`numpy.random.SeedSequence`: field ``f`` of sample ``s``
of axis ``a`` draws from ``SeedSequence(seed).spawn(n_axes)[a].spawn(samples)[s]
.spawn(n_fields)[f]``, so what a run simulates depends only on the sweep's definition
and the run's place in it, never on which worker ran it or when. A samples axis
crossed with a grid axis repeats the same draws at every grid point (common random
numbers).

Runs are batched into Dask tasks (:mod:`dask.distributed`: a ``LocalCluster`` with one
single-threaded process per core by default, or any cluster by its scheduler address).
The driver writes each finished batch as one Parquet *part* (temporary file, then
rename), so the output folder holds complete batches only; re-running the same sweep on
it skips the runs it holds. See ``docs/sweeps.md``.

The front door is :func:`sweep`; :func:`load_sweep` reads a sweep file, :func:`run`
executes a :class:`Sweep` into a folder, :func:`read_rows`, :func:`read_trajectories`
and :func:`to_dataset` read the folder back.

The package, one module a concept: :mod:`~flexsync.sweeps.spec` (the file format as
pydantic models; the row's columns), :mod:`~flexsync.sweeps.definition` (reading and
normalising a definition into a :class:`Sweep`), :mod:`~flexsync.sweeps.worker` (one run,
one batch), :mod:`~flexsync.sweeps.store` (the output folder),
:mod:`~flexsync.sweeps.execution` (the cluster, the scheduling, :func:`sweep`) and
:mod:`~flexsync.sweeps.errors`.
"""

from flexsync.sweeps.definition import Sweep, from_document, load_sweep
from flexsync.sweeps.errors import SweepError, SweepExecutionError, SweepFileError
from flexsync.sweeps.execution import ProgressBar, SweepStats, local_cluster, run, sweep
from flexsync.sweeps.spec import FORMAT_VERSION, METRICS, STATUSES
from flexsync.sweeps.store import read_manifest, read_rows, read_trajectories, to_dataset

__all__ = [
    "FORMAT_VERSION",
    "METRICS",
    "ProgressBar",
    "STATUSES",
    "Sweep",
    "SweepError",
    "SweepExecutionError",
    "SweepFileError",
    "SweepStats",
    "from_document",
    "load_sweep",
    "local_cluster",
    "read_manifest",
    "read_rows",
    "read_trajectories",
    "run",
    "sweep",
    "to_dataset",
]
