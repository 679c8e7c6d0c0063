"""A user's compiled law against the built-in law it rewrites, on the same solver.

    python benchmarks/custom_law.py          # about 4 minutes on 2 cores

``examples/custom_controller.py`` writes ``MotorPD`` as a user's law (``MyMotorPD``).
For the paper experiment (40 s) and a ring of 100 robots (20 s), both at T = 0.5 s,
each run is timed warm (median of repeats, compiled drivers loaded), user law and
built-in alternating run by run in one process; the table gives the ratio. Then, in fresh
processes with an empty numba cache, the seconds the user law's first RK4 run takes
(it compiles) and its first run in the next process (it loads). Prints a Markdown
table; installs nothing.
"""

from __future__ import annotations

import os
import runpy
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import flexsync as fs

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "custom_controller.py"
MyMotorPD = runpy.run_path(str(EXAMPLE))["MyMotorPD"]

#: label -> (scenario, t_end [s], repeats)
CASES = {
    "paper, 40 s": (fs.paper_scenario(0.5), 40.0, 21),
    "ring of 100, 20 s": (fs.ring_scenario(100, delay=0.5), 20.0, 7),
}
SOLVERS = ("rk4", "dp54", "ros34pw2")

_FIRST = f"""
import runpy, time, flexsync as fs
law = runpy.run_path({str(EXAMPLE)!r})["MyMotorPD"]
start = time.perf_counter()
fs.simulate(fs.paper_scenario(0.5).replace(controller=law()), t_end=1.0)
print(time.perf_counter() - start)
"""


def _median_times(scenarios, t_end: float, solver: str, repeats: int) -> list[float]:
    """Median wall time of each scenario's run, the scenarios alternating."""
    times = [[] for _ in scenarios]
    for _ in range(repeats):
        for sc, out in zip(scenarios, times, strict=True):
            start = time.perf_counter()
            fs.simulate(sc, t_end=t_end, solver=solver)
            out.append(time.perf_counter() - start)
    return [statistics.median(t) for t in times]


def speed_rows() -> list[str]:
    rows = []
    for label, (sc, t_end, repeats) in CASES.items():
        for solver in SOLVERS:
            pair = [sc.replace(controller=MyMotorPD()), sc.replace(controller=fs.MotorPD())]
            for s in pair:  # compile or load both first
                fs.simulate(s, t_end=1.0, solver=solver)
            a, b = _median_times(pair, t_end, solver, repeats)
            rows.append(f"| {label} | {solver} | {a * 1e3:.1f} | {b * 1e3:.1f} | {a / b:.2f} |")
    return rows


def compile_rows() -> list[str]:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        run = [sys.executable, "-c", _FIRST]
        first, again = (float(subprocess.check_output(run, env=env, text=True)) for _ in range(2))
    return [
        f"| first run of the user law, empty cache (compiles RK4) | {first:.1f} |",
        f"| first run in the next process (loads it) | {again:.2f} |",
    ]


if __name__ == "__main__":
    print("| case | solver | user law [ms] | built-in [ms] | ratio |")
    print("|---|---|---|---|---|")
    print("\n".join(speed_rows()))
    print()
    print("| MyMotorPD, paper network, 1 s | seconds |")
    print("|---|---|")
    print("\n".join(compile_rows()))
