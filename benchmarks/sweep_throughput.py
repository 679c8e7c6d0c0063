"""Sweep throughput: runs per minute of the paper scenario (t_end = 20 s) through
``flexsync.sweeps`` on a local Dask cluster, against a plain serial loop over
``flexsync.simulate``, and the per-run overhead of the sweep machinery.

    python benchmarks/sweep_throughput.py [--runs 200] [--workers N] [--t-end 20]

Three numbers per setting:

* serial loop: ``files.derive`` + ``simulate`` + ``metrics.summary`` in this process
  (what a user would write by hand), runs per minute;
* sweep: the same runs through ``flexsync.sweeps.run`` into a fresh folder (cluster
  start excluded, warm-up, scheduling, transfers and Parquet parts included);
* overhead per run: worker time not spent inside runs, divided by the runs, and the
  time inside a run outside the compiled integration (scenario, grid, result, metrics).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import flexsync
from flexsync import files, metrics
from flexsync.simulate import simulate
from flexsync.sweeps import from_document, local_cluster, read_rows, run

EXAMPLES = Path(flexsync.__file__).parent / "examples"


def _plan(n_runs: int, t_end: float):
    return from_document(
        {
            "name": "throughput",
            "base": str(EXAMPLES / "paper.toml"),
            "overrides": {"simulation.t_end": t_end, "output.figures": []},
            "axes": [{"path": "delays", "linspace": [0.05, 2.5, n_runs]}],
        }
    )


def serial(plan, n: int) -> tuple[float, float]:
    """Seconds for the first ``n`` runs of ``plan`` in a plain loop: with the scenario
    derived and the metrics computed as a sweep does, and ``simulate`` alone."""
    files.derive(plan.base, {"simulation.t_end": 0.01}).simulate()  # load the kernel
    start = time.perf_counter()
    for k in range(n):
        doc, _ = plan.assignments(k)
        result = files.from_document(doc).simulate(throw=False)
        metrics.summary(result)
    full = time.perf_counter() - start
    runs = [plan.derive(k) for k in range(n)]
    start = time.perf_counter()
    for r in runs:
        simulate(r.scenario, **r.simulation, throw=False)
    return full, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    parser.add_argument("--t-end", type=float, default=20.0)
    parser.add_argument("--batch-size", type=int, default=None)
    args = parser.parse_args()
    from distributed import Client

    plan = _plan(args.runs, args.t_end)
    n_serial = min(args.runs, 100)
    t_serial, t_bare = serial(plan, n_serial)
    serial_rpm = 60 * n_serial / t_serial
    print(f"machine: {len(os.sched_getaffinity(0))} cores; paper scenario, t_end = {args.t_end} s")
    print(
        f"serial loop      : {serial_rpm:8.0f} runs/min ({1e3 * t_serial / n_serial:.1f} ms/run: "
        "derive, simulate, metrics)"
    )
    print(
        f"simulate alone   : {60 * n_serial / t_bare:8.0f} runs/min "
        f"({1e3 * t_bare / n_serial:.1f} ms/run)"
    )
    cluster = local_cluster(args.workers)
    try:
        with Client(cluster) as client, tempfile.TemporaryDirectory() as tmp:
            stats = run(plan, Path(tmp) / "s", client=client, batch_size=args.batch_size)
            rows = read_rows(Path(tmp) / "s")
    finally:
        cluster.close()
    inside = (rows["wall_s"] - rows["sim_wall_s"]).mean()
    print(
        f"sweep ({stats.n_workers} workers): {stats.runs_per_minute:8.0f} runs/min "
        f"({stats.done} runs in {stats.elapsed_s:.2f} s, {stats.n_tasks} tasks of "
        f"{stats.batch_size} runs)"
    )
    print(f"speed-up         : {stats.runs_per_minute / serial_rpm:8.2f} x the serial loop")
    print(
        f"overhead per run : {1e3 * stats.overhead_per_run_s:8.1f} ms of worker time outside "
        f"runs (scheduling, transfers, parts, warm-up {stats.warmup_s:.2f} s, tail); "
        f"{100 * stats.efficiency:.0f} % of worker time inside runs"
    )
    print(
        f"inside a run     : {1e3 * inside:8.1f} ms outside the compiled integration (scenario, "
        f"grid, result, metrics) of {1e3 * rows['wall_s'].mean():.1f} ms"
    )


if __name__ == "__main__":
    main()
