"""One run and one batch of runs, as a Dask worker executes them."""

from __future__ import annotations

import contextlib
import math
import signal
import time
import warnings
from typing import Any

import numpy as np

from flexsync import files
from flexsync.sweeps.definition import Sweep, canonical_json
from flexsync.sweeps.spec import METRICS, SCENARIO_COLUMNS, Trajectories

_WARM: dict[str, float] = {}


def dask_setup(worker) -> None:
    """Preload hook of the local cluster's workers (Dask calls it at their start):
    Ctrl-C on a terminal reaches the whole process group, and the client, not each
    worker, stops the sweep, so a worker ignores it (else each prints a traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _warm_up() -> float:
    """Load the compiled kernel once per process (the numba cache); seconds it took."""
    if "s" in _WARM:
        return 0.0
    start = time.perf_counter()
    from flexsync.presets import paper_scenario
    from flexsync.simulate import simulate

    simulate(paper_scenario(0.5), t_end=0.01, throw=False)
    _WARM["s"] = time.perf_counter() - start
    return _WARM["s"]


def _run_one(plan: Sweep, k: int) -> tuple[dict, dict | None]:
    """The row of run ``k`` and its decimated trajectory (or None)."""
    from flexsync import metrics

    start = time.perf_counter()
    types = plan.column_types()
    row: dict[str, Any] = {"run": k}
    row.update({c: None for c in types})
    row.update({m: math.nan for m in METRICS})
    row.update({c: None for c, _ in SCENARIO_COLUMNS})
    row.update(status="error", message="", t_reached_s=math.nan, n_steps=None, sim_wall_s=math.nan)
    traj = None
    try:
        doc, pairs = plan.assignments(k)
        for path, value in pairs:
            row[path] = _cell(value, types[path])
        run_ = files.from_document(doc, source=plan.source, default_name=plan.name)
        sc = run_.scenario
        delays = np.asarray(sc.delays, float)
        row.update(
            n_agents=sc.n_agents,
            n_joints=sc.n_joints,
            n_channels=sc.graph.n_edges,
            max_delay_s=float(delays.max(initial=0.0)),
            mean_delay_s=float(delays.mean()) if delays.size else 0.0,
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run_.simulate(throw=False)
            summary = metrics.summary(result, tol=plan.options.settling_tol) if result.ok else {}
        row.update(
            status=result.status,
            message=result.message,
            t_reached_s=float(result.stats["t_end"] if result.ok else result.t[-1]),
            n_steps=int(result.stats.get("n_steps", 0)),
            sim_wall_s=float(result.stats.get("wall_s", math.nan)),
        )
        if caught:
            texts = sorted({str(w.message) for w in caught})
            row["message"] += " (warnings: " + "; ".join(texts) + ")"
        if summary:
            settle = next(v for key, v in summary.items() if key.startswith("settling_time_"))
            row.update(
                settling_time_s=float(settle),
                initial_disagreement_rad=summary["initial_disagreement_rad"],
                final_disagreement_rad=summary["final_disagreement_rad"],
                consensus_value_rad=float(np.mean(summary["consensus_value_rad"])),
                peak_effort_Nm=float(np.max(summary["peak_effort_Nm"])),
                final_eps_norm=summary["final_eps_norm"],
                final_link_speed_rad_s=summary["final_link_speed_rad_s"],
            )
        if plan.options.trajectories is not None:
            traj = _trajectory(result, k, plan.options.trajectories)
    except files.ScenarioFileError as exc:
        row.update(
            status="invalid",
            message="; ".join(f"{i.path + ': ' if i.path else ''}{i.message}" for i in exc.issues),
        )
    except (ValueError, TypeError) as exc:
        row.update(status="invalid", message=str(exc))
    except Exception as exc:  # noqa: BLE001 - any failure of one run is recorded, not raised
        row.update(status="error", message=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - start
    return row, traj


def _cell(value, kind: str):
    if kind == "json":
        return canonical_json(value)
    if kind == "float64":
        return float(value)
    return value


def _trajectory(result, k: int, spec: Trajectories) -> dict:
    t = np.asarray(result.t)
    # the first output at or after each multiple of `every` (outputs may be uneven)
    marks = np.arange(t[0], t[-1] + 0.5 * spec.every, spec.every)
    idx = np.unique(np.minimum(np.searchsorted(t, marks - 1e-9 * spec.every), t.size - 1))
    T, N, n = result.q1[idx].shape
    out = {
        "run": np.full(T * N * n, k, np.int64),
        "t": np.repeat(t[idx], N * n),
        "agent": np.tile(np.repeat(np.arange(N), n), T),
        "joint": np.tile(np.arange(n), T * N),
    }
    for s in spec.signals:
        out[s] = np.asarray(getattr(result, s))[idx].reshape(-1)
    return out


def run_batch(plan: Sweep, runs: list[int], session: str) -> dict:
    """A Dask task: the rows of ``runs`` (and their trajectories)."""
    worker = "local"
    with contextlib.suppress(ImportError, ValueError):
        from distributed import get_worker

        worker = get_worker().address
    start = time.perf_counter()
    warm = _warm_up()
    rows, trajs = [], []
    for k in runs:
        row, traj = _run_one(plan, k)
        row["worker"] = worker
        rows.append(row)
        if traj is not None:
            trajs.append(traj)
    traj = {c: np.concatenate([t[c] for t in trajs]) for c in trajs[0]} if trajs else None
    return {
        "rows": rows,
        "trajectories": traj,
        "worker": worker,
        "warmup_s": warm,
        "wall_s": time.perf_counter() - start,
        "session": session,
    }
