"""Measure the jitcdde peer and write the paper reference trajectories.

Run from the repository root::

    python -m benchmarks.peers.run_peer_benchmarks [--quick]

Writes (next to this file)

* ``paper_reference_q1.csv`` -- q1 of the 3 robots, every 0.5 s on [0, 40],
  for T = 0, 0.05, 0.5, 2.5 (jitcdde at rtol = atol = 1e-11 for T > 0,
  SciPy DOP853 at 1e-12 for T = 0);
* ``results.json`` -- timings, convergence and cross-check numbers.

Timings: ``compile_s`` is the first (cold) build of the model, ``integrate_s``
the best of ``--repeat`` runs of the compiled model.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

import numpy as np

from .jitcdde_closedloop import JitcddeClosedLoop
from .problems import PAPER_DELAYS, paper_problem, ring_problem
from .scipy_steps import simulate_scipy

HERE = Path(__file__).resolve().parent
GRID = np.linspace(0.0, 40.0, 4001)  # 0.01 s, for error measurements
REF_GRID = np.linspace(0.0, 40.0, 81)  # 0.5 s, for the reference file


def _best_run(model, problem, repeat, **kw):
    best = None
    for _ in range(repeat):
        r = model.run(problem["q0"], problem["t_end"], **kw)
        if best is None or r["integrate_s"] < best["integrate_s"]:
            best = r
    return best


def _maxdiff(a, b, key="q1"):
    return float(np.max(np.abs(a[key] - b[key])))


def paper_study(repeat: int) -> dict:
    """T = 0.5: compile, tolerances 1e-6 / 1e-9 / 1e-11, errors, cross-check."""
    pb = paper_problem(0.5)
    model = JitcddeClosedLoop(pb["params"], pb["senders"], pb["delay"], pb["gains"])
    out = {"compile_s": model.compile_s, "runs": {}}
    runs = {}
    for tol in (1e-6, 1e-9, 1e-11):
        runs[tol] = _best_run(model, pb, repeat, times=GRID, rtol=tol, atol=tol)
    ref = simulate_scipy(**pb, times=GRID, rtol=1e-12, atol=1e-12)
    for tol, r in runs.items():
        out["runs"][f"{tol:g}"] = {
            "integrate_s": r["integrate_s"],
            "n_steps": r["n_steps"],
            "n_rejected": r["n_rejected"],
            "err_q1_vs_jitcdde_1e-11": _maxdiff(r, runs[1e-11]),
            "err_q1_vs_scipy_dop853_1e-12": _maxdiff(r, ref),
            "disagreement_40s": float(np.ptp(r["q1"][-1])),
        }
    out["convergence_max_abs_q1"] = {
        "1e-6_vs_1e-9": _maxdiff(runs[1e-6], runs[1e-9]),
        "1e-9_vs_1e-11": _maxdiff(runs[1e-9], runs[1e-11]),
        "1e-6_vs_1e-11": _maxdiff(runs[1e-6], runs[1e-11]),
    }
    out["scipy_dop853_1e-12_s"] = ref["integrate_s"]
    return out


def ring_study(n: int, repeat: int, ref_tol: float) -> dict:
    pb = ring_problem(n)
    grid = np.linspace(0.0, pb["t_end"], 2001)
    model = JitcddeClosedLoop(pb["params"], pb["senders"], pb["delay"], pb["gains"])
    r = _best_run(model, pb, repeat, times=grid, rtol=1e-6, atol=1e-6)
    tight = model.run(pb["q0"], pb["t_end"], times=grid, rtol=ref_tol, atol=ref_tol)
    res = {
        "compile_s": model.compile_s,
        "n_helpers": model.n_helpers,
        "integrate_s": r["integrate_s"],
        "n_steps": r["n_steps"],
        "n_rejected": r["n_rejected"],
        f"err_q1_vs_jitcdde_{ref_tol:g}": _maxdiff(r, tight),
        f"jitcdde_{ref_tol:g}_integrate_s": tight["integrate_s"],
        "disagreement_t_end": float(np.ptp(r["q1"][-1])),
    }
    if n <= 10:
        sc = simulate_scipy(**pb, times=grid, rtol=1e-12, atol=1e-12)
        res["err_q1_vs_scipy_dop853_1e-12"] = _maxdiff(r, sc)
        res[f"jitcdde_{ref_tol:g}_vs_scipy_dop853_1e-12"] = _maxdiff(tight, sc)
    return res


def reference(write: bool) -> dict:
    """Reference trajectories of the four paper cases, plus their cross-checks."""
    cols, info = [REF_GRID], {}
    for delay in PAPER_DELAYS:
        pb = paper_problem(delay)
        if delay == 0.0:
            r = simulate_scipy(**pb, times=GRID, rtol=1e-12, atol=1e-12)
            chk = simulate_scipy(**pb, times=GRID, rtol=1e-13, atol=1e-13)
            info[f"{delay:g}"] = {
                "solver": "scipy DOP853 rtol=atol=1e-12",
                "max_abs_q1_vs_dop853_1e-13": _maxdiff(r, chk),
            }
        else:
            model = JitcddeClosedLoop(pb["params"], pb["senders"], pb["delay"], pb["gains"])
            r = model.run(pb["q0"], 40.0, times=GRID, rtol=1e-11, atol=1e-11)
            chk = simulate_scipy(**pb, times=GRID, rtol=1e-12, atol=1e-12)
            info[f"{delay:g}"] = {
                "solver": "jitcdde rtol=atol=1e-11",
                "max_abs_q1_vs_scipy_steps_dop853_1e-12": _maxdiff(r, chk),
            }
        info[f"{delay:g}"]["disagreement_40s"] = float(np.ptp(r["q1"][-1]))
        info[f"{delay:g}"]["disagreement_40s_crosscheck"] = float(np.ptp(chk["q1"][-1]))
        info[f"{delay:g}"]["q1_40s"] = r["q1"][-1].tolist()
        sel = np.searchsorted(GRID, REF_GRID)
        assert np.allclose(GRID[sel], REF_GRID)
        cols += [r["q1"][sel, i] for i in range(3)]
    if write:
        header = [
            "q1 (rad) of robots 1..3 in the paper experiment (Sec. V), flexsync peer reference",
            "directed cycle 1->2->3->1, same delay T on every channel, constant past,",
            "transmitted jet before t=0 is (q1(0),0,0,0); plant I,B; controller D (Table I)",
            "T>0: jitcdde rtol=atol=1e-11 (landing on kT); T=0: scipy DOP853 rtol=atol=1e-12",
            "max |q1 - independent solver| on [0,40]: "
            + ", ".join(
                f"T={k}: {max(v[m] for m in v if m.startswith('max_abs')):.1e}"
                for k, v in info.items()
            ),
        ]
        names = ["t"] + [f"q1_{i + 1}_T{d:g}" for d in PAPER_DELAYS for i in range(3)]
        np.savetxt(
            HERE / "paper_reference_q1.csv",
            np.column_stack(cols),
            delimiter=",",
            header="\n".join(header) + "\n" + ",".join(names),
            fmt="%.15e",
        )
    return info


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="skip N=100 and the reference file")
    args = ap.parse_args(argv)
    results = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
        },
        "paper_T0.5": paper_study(args.repeat),
        "ring_N10": ring_study(10, args.repeat, 1e-10),
    }
    if not args.quick:
        results["ring_N100"] = ring_study(100, max(1, args.repeat // 2), 1e-9)
    results["reference"] = reference(write=not args.quick)
    text = json.dumps(results, indent=2)
    print(text)
    if not args.quick:
        (HERE / "results.json").write_text(text + "\n")


if __name__ == "__main__":
    main()
