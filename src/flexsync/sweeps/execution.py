"""Running a sweep: the cluster, batches and their scheduling, the front door
:func:`sweep`, progress."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import sys
import time
import uuid
import warnings
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flexsync import files
from flexsync._validation import int_at_least, seed_value
from flexsync.sweeps.definition import Sweep, as_plain, from_document
from flexsync.sweeps.errors import SweepError, SweepExecutionError
from flexsync.sweeps.store import PARTS, Store, read_manifest, read_rows, to_dataset
from flexsync.sweeps.worker import run_batch

#: Target duration of one task when the batch size is chosen automatically [s].
TARGET_TASK_SECONDS = 2.0
#: Rough cost of one RK4 step of one agent-joint in the compiled kernel [s].
STEP_COST_S = 1e-6

# ---------------------------------------------------------------------------
# Execution


@dataclass
class SweepStats:
    """What one execution of a sweep did.

    Attributes
    ----------
    n_runs : int
        Runs of the sweep.
    skipped : int
        Runs already in the folder when it started.
    done : int
        Runs finished by this execution.
    statuses : dict
        Runs in the folder by status, after this execution.
    rescheduled_tasks : int
        Tasks Dask moved to another worker because theirs was lost.
    lost_runs : int
        Runs not finished because the workers running them died repeatedly (run
        again to retry them).
    n_workers : int
        Workers at the start.
    batch_size : int
    elapsed_s : float
        Wall time from the first submission to the last part written [s].
    run_wall_s : float
        Time spent inside the runs themselves, summed over workers [s].
    warmup_s : float
        Time the workers spent loading the compiled kernel [s].
    """

    n_runs: int
    skipped: int = 0
    done: int = 0
    statuses: dict = field(default_factory=dict)
    rescheduled_tasks: int = 0
    lost_runs: int = 0
    n_workers: int = 0
    batch_size: int = 0
    n_tasks: int = 0
    elapsed_s: float = 0.0
    run_wall_s: float = 0.0
    warmup_s: float = 0.0

    @property
    def complete(self) -> bool:
        return self.skipped + self.done == self.n_runs

    @property
    def failed(self) -> int:
        return sum(v for k, v in self.statuses.items() if k != "success")

    @property
    def runs_per_minute(self) -> float:
        return 60.0 * self.done / self.elapsed_s if self.elapsed_s > 0 else math.nan

    @property
    def overhead_per_run_s(self) -> float:
        """Worker time not spent inside runs, per run: scheduling, transfers, writing,
        warm-up and idle workers at the end [s]."""
        if not self.done:
            return math.nan
        return (self.elapsed_s * self.n_workers - self.run_wall_s) / self.done

    @property
    def efficiency(self) -> float:
        """Fraction of the workers' time spent inside runs."""
        busy = self.elapsed_s * self.n_workers
        return self.run_wall_s / busy if busy > 0 else math.nan

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ("complete", "failed", "runs_per_minute", "overhead_per_run_s", "efficiency"):
            out[k] = getattr(self, k)
        return out

    def text(self) -> str:
        st = ", ".join(f"{v} {k}" for k, v in sorted(self.statuses.items()))
        lines = [
            f"{self.skipped + self.done}/{self.n_runs} runs stored ({st or 'none'}); "
            f"{self.done} done now, {self.skipped} were already done",
        ]
        if self.done:
            lines.append(
                f"{self.done} runs in {self.elapsed_s:.1f} s on {self.n_workers} worker(s): "
                f"{self.runs_per_minute:.0f} runs/min, {self.n_tasks} tasks of up to "
                f"{self.batch_size} runs; overhead {1e3 * self.overhead_per_run_s:.1f} ms "
                f"per run ({100 * self.efficiency:.0f} % of worker time inside runs)"
            )
        lines.append(
            f"tasks rescheduled after a lost worker: {self.rescheduled_tasks}"
            + (f"; {self.lost_runs} runs lost (run again to retry them)" if self.lost_runs else "")
        )
        return "\n".join(lines)


def _batch_size(plan: Sweep, n_pending: int, n_workers: int) -> int:
    if plan.options.batch_size is not None:
        return plan.options.batch_size
    try:
        first = plan.derive(0)
        sim = first.simulation
        cost = sim["t_end"] / sim["dt"] * first.scenario.n_agents * first.scenario.n_joints
        cost *= STEP_COST_S
    except Exception:  # noqa: BLE001 - an invalid first run: cheap
        cost = 1e-3
    by_time = max(1, int(TARGET_TASK_SECONDS / max(cost, 1e-4)))
    by_balance = max(1, math.ceil(n_pending / (4 * max(n_workers, 1))))
    return max(1, min(by_time, by_balance, 1000))


def local_cluster(n_workers: int | None = None):
    """A Dask ``LocalCluster`` for sweeps: ``n_workers`` single-threaded processes
    (default: one per core) on loopback, no dashboard.

    Unlike Dask's default, the workers keep glibc's adaptive ``malloc``: Dask sets
    ``MALLOC_TRIM_THRESHOLD_``, which freezes the threshold above which ``malloc`` maps
    fresh pages, so every run's output arrays page-fault anew (20 % fewer runs per
    minute on the paper scenario, ``benchmarks/sweep_throughput.py``).
    """
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        return LocalCluster(
            n_workers=n_workers or len(os.sched_getaffinity(0)),
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
            preload=["flexsync.sweeps.worker"],  # its dask_setup: Ctrl-C is the client's
        )


class _UnstartedCancel(logging.Filter):
    """Drops tornado's report of distributed's ``sync`` cancelling, on Ctrl-C, a
    coroutine that had not started: its ``cancel`` callback then fails with a
    ``NameError`` for the future it was to cancel (distributed 2026.11), and tornado
    prints the traceback. Nothing is lost: the run stops as it does otherwise."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if not isinstance(exc, NameError):
            return True
        tb = exc.__traceback__
        if tb is None:
            return True
        while tb.tb_next is not None:
            tb = tb.tb_next
        code = tb.tb_frame.f_code
        return not (code.co_name == "cancel" and "distributed" in Path(code.co_filename).parts)


@contextlib.contextmanager
def _connect(client=None, scheduler=None, workers=None):
    """The client to run on, with tornado's report of :class:`_UnstartedCancel` off."""
    tornado_log = logging.getLogger("tornado.application")
    race = _UnstartedCancel()
    tornado_log.addFilter(race)
    try:
        with _client(client, scheduler, workers) as c:
            yield c
    finally:
        tornado_log.removeFilter(race)


@contextlib.contextmanager
def _client(client=None, scheduler=None, workers=None):
    if client is not None:
        yield client
        return
    from distributed import Client

    if scheduler is not None:
        try:
            c = Client(scheduler, timeout="20s")
        except ValueError as exc:
            raise SweepError(
                f"scheduler {scheduler!r}: expected an address like tcp://HOST:PORT ({exc})"
            ) from exc
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc
        quiet = logging.getLogger("distributed.client")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)  # a lost scheduler is reported once, by _execute
        try:
            yield c
        finally:
            c.close()
            quiet.setLevel(level)
        return
    with warnings.catch_warnings():  # its HTTP server moves off a busy port 8787: fine
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = local_cluster(workers)
    c = Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def run(
    plan: Sweep,
    out: str | os.PathLike,
    *,
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    batch_size: int | None = None,
    progress=None,
) -> SweepStats:
    """Execute ``plan`` into the folder ``out``, skipping the runs already there.

    Parameters
    ----------
    plan : Sweep
    out : path
        The sweep folder (created; refused if it holds a different sweep).
    client : distributed.Client, optional
        Use this client's cluster.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://127.0.0.1:8786``).
    workers : int, optional
        Workers of the local cluster started otherwise (default: one per core).
    batch_size : int, optional
        Runs per task (default: the sweep's option, or about two seconds of work).
    progress : callable, optional
        ``progress(done, total, failed)`` after every finished batch.

    Returns
    -------
    SweepStats
    """
    if workers is not None:
        int_at_least(workers, "workers")
    if batch_size is not None:
        int_at_least(batch_size, "batch_size")
    with contextlib.ExitStack() as connection:
        if client is None and scheduler is not None:  # reached before anything is written
            client = connection.enter_context(_connect(scheduler=scheduler))
        return _run_into(plan, Path(out), client, workers, batch_size, progress)


def _run_into(plan, out: Path, client, workers, batch_size, progress) -> SweepStats:
    store = Store(out, plan)
    done_before = store.open()
    stats = SweepStats(n_runs=plan.n_runs, skipped=int(done_before.size))
    started = time.time()
    try:
        pending = np.setdiff1d(np.arange(plan.n_runs), done_before)
        if pending.size:
            with _connect(client, None, workers) as c:
                _execute(plan, store, c, pending, stats, batch_size, progress)
    finally:
        try:
            stats.statuses = _status_counts(store.out)
            store.log(
                {
                    "started": started,
                    "ended": time.time(),
                    "argv": sys.argv,
                    **stats.to_dict(),
                }
            )
        finally:
            store.close()
    return stats


def _status_counts(out: Path) -> dict:
    import pyarrow.parquet as pq

    counts: Counter = Counter()
    for p in (out / PARTS).glob("part-*.parquet"):
        counts.update(pq.read_table(p, columns=["status"]).column("status").to_pylist())
    return dict(counts)


def _execute(plan, store, client, pending, stats, batch_size, progress) -> None:
    from distributed import as_completed
    from distributed.comm.core import CommClosedError
    from distributed.scheduler import KilledWorker

    n_workers = len(client.scheduler_info().get("workers", {})) or 1
    size = batch_size or _batch_size(plan, pending.size, n_workers)
    stats.n_workers, stats.batch_size = n_workers, size
    session = uuid.uuid4().hex[:12]
    prefix = f"flexsync-sweep-{session}-"
    t0 = time.perf_counter()
    since = time.time()

    def submit(runs):
        key = f"{prefix}{runs[0]:08d}-{len(runs)}"
        return client.submit(run_batch, plan, list(map(int, runs)), session, key=key, pure=False)

    batches = [pending[i : i + size] for i in range(0, pending.size, size)]
    futures = [submit(b) for b in batches]
    stats.n_tasks = len(futures)
    failed_now = 0
    if progress is not None:
        progress(stats.skipped, stats.n_runs, 0)
    todo = as_completed(futures)
    try:
        for fut in todo:
            if fut.status == "cancelled":  # by the scheduler: it went away
                for f in futures:
                    f.cancel()
                raise _lost_scheduler(stats)
            if fut.status == "error":
                exc = fut.exception()
                runs = _runs_of(fut.key)
                if isinstance(exc, KilledWorker):
                    if len(runs) > 1:  # isolate the run that kills its workers
                        half = len(runs) // 2
                        for part in (runs[:half], runs[half:]):
                            new = submit(np.asarray(part))
                            todo.add(new)
                            stats.n_tasks += 1
                    else:
                        stats.lost_runs += 1
                    fut.release()
                    continue
                for f in futures:
                    f.cancel()
                raise SweepExecutionError(
                    f"a task failed outside the runs ({type(exc).__name__}: {exc}); is flexsync "
                    "installed on the workers? Finished batches are kept: run again to resume"
                ) from exc
            out = fut.result()
            fut.release()
            store.write(out["rows"], out["trajectories"])
            stats.done += len(out["rows"])
            failed_now += sum(r["status"] != "success" for r in out["rows"])
            stats.run_wall_s += sum(r["wall_s"] for r in out["rows"])
            stats.warmup_s += out["warmup_s"]
            stats.elapsed_s = time.perf_counter() - t0
            if progress is not None:
                progress(stats.skipped + stats.done, stats.n_runs, failed_now)
    except CommClosedError as exc:  # the scheduler went away mid-transfer
        raise _lost_scheduler(stats) from exc
    stats.elapsed_s = time.perf_counter() - t0
    stats.rescheduled_tasks = _rescheduled(client, prefix, since)


def _lost_scheduler(stats: SweepStats) -> SweepExecutionError:
    return SweepExecutionError(
        f"lost the connection to the Dask scheduler after {stats.skipped + stats.done} of "
        f"{stats.n_runs} runs were stored; the finished batches are kept: run the same "
        "command again to resume"
    )


def _runs_of(key: str) -> list[int]:
    first, n = key.rsplit("-", 2)[-2:]
    return list(range(int(first), int(first) + int(n)))


def _rescheduled(client, prefix: str, since: float) -> int:
    """Tasks of this session that were on a worker when it was lost (scheduler events)."""
    try:
        events = client.get_events("all")
    except Exception:  # noqa: BLE001 - counting is best effort on foreign clusters
        return 0
    count = 0
    for stamp, msg in events:
        if stamp < since - 1 or not isinstance(msg, dict) or msg.get("action") != "remove-worker":
            continue
        keys = set(msg.get("processing-tasks", ())) | set(msg.get("lost-computed-tasks", ()))
        count += sum(str(k).startswith(prefix) for k in keys)
    return count


# ---------------------------------------------------------------------------
# The front door


def sweep(
    base,
    axes,
    *,
    out: str | os.PathLike | None = None,
    seed: int = 0,
    overrides: Mapping | None = None,
    simulation: Mapping | None = None,
    settling_tol: float = 0.02,
    trajectories: Mapping | None = None,
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    batch_size: int | None = None,
    as_frame: bool = False,
):
    """Run a sweep or Monte Carlo study of a scenario on Dask.

    Parameters
    ----------
    base : path, dict, ScenarioRun or Scenario
        The base scenario: a scenario file, its plain document, a loaded file, or a
        :class:`~flexsync.Scenario` (then ``simulation`` must give ``t_end``).
    axes : mapping or list
        ``{"delays": [0.0, 0.5, 1.0], "controller.b1": [0.5, 1.0]}`` (a grid axis per
        path, the last varying fastest), or a list of axis tables as in a sweep file:
        ``{"path": ..., "values": [...]}``, ``{"zip": [...]}``,
        ``{"samples": 100, "draw": [{"path": ..., "distribution": ...}, ...]}``.
    out : path, optional
        Keep the results in this folder (resumable); default a temporary folder.
    seed : int
        Root of every random draw.
    overrides : mapping, optional
        Dotted-path changes for every run.
    simulation : mapping, optional
        Arguments of :func:`flexsync.simulate` for every run (``t_end`` [s], ``dt`` [s],
        ``save_every``), as ``simulation.*`` overrides.
    settling_tol : float
        Settling tolerance, a fraction of the initial disagreement.
    trajectories : mapping, optional
        ``{"every": 0.1, "signals": ["q1"]}``: keep decimated trajectories in ``out``.
    client, scheduler, workers, batch_size
        Where and how to run (see :func:`run`).
    as_frame : bool
        Return the rows as a :class:`pandas.DataFrame` instead of a Dataset.

    Returns
    -------
    xarray.Dataset
        One dimension per axis; the metrics, ``status``, ``message``, the drawn
        parameters and the wall times as variables; ``attrs["stats"]`` (JSON text of
        :class:`SweepStats`) says how it ran.
    """
    from flexsync.scenario import Scenario

    seed = seed_value(seed)
    if not isinstance(base, Scenario | files.ScenarioRun | str | os.PathLike | Mapping):
        raise TypeError(
            "base must be a Scenario, a ScenarioRun, a scenario file's path or its document, "
            f"got {type(base).__name__}"
        )
    if not isinstance(axes, Mapping | list | tuple):
        raise TypeError(
            "axes must be a mapping {path: values} or a list of axis tables, "
            f"got {type(axes).__name__}"
        )
    overrides = dict(overrides or {})
    if isinstance(base, Scenario):
        sim = dict(simulation or {})
        base = files.scenario_document(base, simulation=sim, seed=seed)
        simulation = None
    elif isinstance(base, files.ScenarioRun):
        base = base.document
    elif isinstance(base, str | os.PathLike):
        base = files.load_document(base)
    for k, v in (simulation or {}).items():
        overrides[f"simulation.{k}"] = v
    if isinstance(axes, Mapping):
        axes = [{"path": p, "values": as_plain(v)} for p, v in axes.items()]
    document = {
        "seed": seed,
        "base": base,
        "overrides": overrides,
        "axes": as_plain(list(axes)),
        "options": {"settling_tol": settling_tol}
        | ({"trajectories": dict(trajectories)} if trajectories else {}),
    }
    plan = from_document(document)
    with contextlib.ExitStack() as stack:
        if out is None:
            import tempfile

            out = stack.enter_context(tempfile.TemporaryDirectory(prefix="flexsync-sweep-"))
        stats = run(
            plan, out, client=client, scheduler=scheduler, workers=workers, batch_size=batch_size
        )
        rows = read_rows(out)
        result = rows if as_frame else to_dataset(rows, read_manifest(out))
    result.attrs["stats"] = json.dumps(stats.to_dict())
    return result


class ProgressBar:
    """``progress(done, total, failed)`` for :func:`run`: a bar with the count, the
    failures and the ETA on a terminal; elsewhere a line on stderr every tenth.

    Use as a context manager.
    """

    def __init__(self, total: int, done: int = 0, *, tty: bool | None = None, stream=None):
        self.total, self.start_done = total, done
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self._bar = self._task = None
        self._t0: float | None = None
        self._tenth = 0

    def __enter__(self) -> ProgressBar:
        if self.tty:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} failed"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
                transient=True,
            )
            self._task = self._bar.add_task(
                "sweep", total=self.total, completed=self.start_done, failed=0
            )
            self._bar.start()
        return self

    def __call__(self, done: int, total: int, failed: int) -> None:
        if self._t0 is None:  # the first call: the runs were just submitted
            self._t0, self.start_done = time.perf_counter(), done
        if self._bar is not None:
            self._bar.update(self._task, completed=done, failed=failed)
            return
        frac = (done - self.start_done) / max(total - self.start_done, 1)
        tenth = math.floor(10 * frac + 1e-9)
        if frac == 0 or (tenth <= self._tenth and done < total):
            return
        self._tenth = tenth
        elapsed = time.perf_counter() - self._t0
        eta = elapsed * (1 - frac) / frac if frac > 0 else math.nan
        print(
            f"sweep: {done}/{total} runs, {failed} failed, {elapsed:.0f} s elapsed, "
            f"ETA {eta:.0f} s",
            file=self.stream,
            flush=True,
        )

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
