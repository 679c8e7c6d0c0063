"""Cold start: the first run after installing, and run speed against an earlier commit.

    python benchmarks/cold_start.py                     # cold-start table (about 3 minutes)
    python benchmarks/cold_start.py --baseline 02f4410  # and speed against that commit
    python benchmarks/cold_start.py --baseline 02f4410 --no-cold  # speed only (~6 min)

Every measurement runs in a fresh process. Cold figures use a new, empty numba cache
(``NUMBA_CACHE_DIR`` in a temporary folder): ``flexsync reproduce`` from nothing (the
kernels compile), then in that cache the first use of each other driver, as the
seconds its first call takes beyond the same call warm. With ``--baseline REV`` the
same speed cases run on this tree and on a ``git worktree`` of ``REV`` (each with its
own cache, warmed first), in the same run, the median of many repeats, and the table
gives the ratios. Prints a Markdown table; installs nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# First call and warm call of one driver, in a process whose cache already holds RK4.
_FIRST_USE = """
import json, time, sys
sys.path.insert(0, {root!r})
import flexsync as fs
from benchmarks import cases
from flexsync.solvers import rk4
from flexsync.closedloop import ClosedLoop
from flexsync.solvers.grid import make_grid
paper = fs.paper_scenario(0.5)
def call():
    {call}
t = time.perf_counter(); call(); first = time.perf_counter() - t
t = time.perf_counter(); call(); warm = time.perf_counter() - t
print(json.dumps(dict(first=first, warm=warm)))
"""

FIRST_USE = {
    "explicit pairs (dp54)": "fs.simulate(paper, t_end=1.0, dt=0.5, solver='dp54')",
    "W-method (ros34pw2)": "fs.simulate(paper, t_end=1.0, dt=0.5, solver='ros34pw2')",
    "RK4 with channels (sine delay)": (
        "fs.simulate(fs.paper_scenario(0.5, channels=fs.SineDelay(0.5, 0.2, 0.5)), t_end=1.0)"
    ),
    "explicit pairs with channels (dp54, sine delay)": (
        "fs.simulate(fs.paper_scenario(0.5, channels=fs.SineDelay(0.5, 0.2, 0.5)), t_end=1.0, "
        "solver='dp54')"
    ),
    "W-method with channels (ros34pw2, sine delay)": (
        "fs.simulate(fs.paper_scenario(0.5, channels=fs.SineDelay(0.5, 0.2, 0.5)), t_end=1.0, "
        "solver='ros34pw2')"
    ),
    "arms (six-arm demo)": "fs.simulate(fs.arm_scenario(model_error=0.2, lam1=1.5), t_end=0.5)",
    "arms on the explicit pairs (six-arm demo, dp54)": (
        "fs.simulate(fs.arm_scenario(model_error=0.2, lam1=1.5), t_end=0.5, dt=0.1, solver='dp54')"
    ),
    "arms on the W-method (six-arm demo, ros34pw2)": (
        "fs.simulate(fs.arm_scenario(model_error=0.2, lam1=1.5), t_end=0.5, dt=0.1, "
        "solver='ros34pw2')"
    ),
    "arms with channels (six-arm demo, sine delay)": (
        "fs.simulate(fs.arm_scenario(model_error=0.2, lam1=1.5)"
        ".replace(channels=fs.SineDelay(0.5, 0.2, 0.5)), t_end=0.5)"
    ),
    "RK4 parallel (ring of 16, forced)": (
        "sc = cases.ring_scenario(16); rk4.integrate(ClosedLoop.from_scenario(sc), "
        "make_grid(0.3, 1e-3, sc.delays), blowup=1e6, parallel=True)"
    ),
}

# Speed cases: the median wall time of ``repeat`` calls after one warm-up call (on a
# shared machine the fastest of a few calls varies by 30 %, the median by a few).
_SPEED = """
import json, statistics, time, sys
sys.path.insert(0, {bench!r})
import flexsync as fs
from benchmarks import cases
sc = {scenario}
run = lambda: fs.simulate(sc, {kwargs})
run()
times = [(lambda t: (run(), time.perf_counter() - t)[1])(time.perf_counter())
         for _ in range({repeat})]
print(json.dumps(dict(median=statistics.median(times))))
"""

SPEED = {
    "paper, RK4 dt = 1 ms, 40 s": ("fs.paper_scenario(0.5)", "t_end=40.0, dt=1e-3", 41),
    "paper, ros34pw2 1e-6, 40 s": (
        "fs.paper_scenario(0.5)",
        "t_end=40.0, dt=0.5, solver='ros34pw2'",
        301,
    ),
    "ring N = 100, dp54 3e-6, 20 s": (
        "cases.ring_scenario(100)",
        "t_end=20.0, dt=1.0, solver='dp54', rtol=3e-6, atol=3e-6",
        41,
    ),
    "ring N = 10^5, dp54 1e-6, 20 s": (
        "cases.ring_scenario(100_000)",
        "t_end=20.0, dt=1.0, solver='dp54'",
        3,
    ),
}


def _python(code: str, env: dict, cwd: Path | None = None) -> tuple[dict, float]:
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True,
                         text=True, check=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1]), time.perf_counter() - start


def cold(cache: Path) -> list[tuple[str, float, float]]:
    """``(what, seconds, warm seconds)`` rows for an empty cache in ``cache``."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    rows = []
    with tempfile.TemporaryDirectory() as out:
        for label in ("first `flexsync reproduce` (empty cache)", "`flexsync reproduce` again"):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "flexsync.cli", "reproduce", "--out", out],
                           env=env, check=True, capture_output=True)  # fmt: skip
            rows.append((label, time.perf_counter() - start, float("nan")))
    for label, call in FIRST_USE.items():
        r, _ = _python(_FIRST_USE.format(root=str(ROOT), call=call), env)
        rows.append((f"first use: {label}", r["first"] - r["warm"], r["warm"]))
    return rows


def speed(src: Path, cache: Path) -> dict[str, float]:
    """Median run time [s] of each speed case with the flexsync of ``src``."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(src))
    times = {}
    for label, (scenario, kwargs, repeat) in SPEED.items():
        code = _SPEED.format(bench=str(ROOT), scenario=scenario, kwargs=kwargs, repeat=repeat)
        times[label] = _python(code, env)[0]["median"]
        print(f"  {src}: {label}: {times[label]:.4g} s", file=sys.stderr, flush=True)
    return times


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", help="a commit to compare run speed against")
    parser.add_argument("--no-cold", action="store_true", help="only the speed comparison")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.no_cold:
            print("| cold start | s | warm s |\n|---|---|---|")
            for what, s, warm in cold(tmp / "cold"):
                print(f"| {what} | {s:.1f} | {warm:.3g} |")
        if not args.baseline:
            return
        base = tmp / "baseline"
        subprocess.run(["git", "worktree", "add", "--detach", str(base), args.baseline],
                       cwd=ROOT, check=True, capture_output=True)  # fmt: skip
        try:
            new = speed(ROOT / "src", tmp / "cache-new")
            old = speed(base / "src", tmp / "cache-old")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT,
                           check=False, capture_output=True)  # fmt: skip
            shutil.rmtree(base, ignore_errors=True)
        print(f"\n| case | {args.baseline} [s] | this tree [s] | this / baseline |")
        print("|---|---|---|---|")
        for label in SPEED:
            print(
                f"| {label} | {old[label]:.4g} | {new[label]:.4g} | {new[label] / old[label]:.3f} |"
            )


if __name__ == "__main__":
    main()
