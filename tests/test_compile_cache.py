"""No partial, interrupted, concurrent or stale cache of the compiled kernels crashes a
run: each case in fresh processes with ``NUMBA_CACHE_DIR`` in a temporary folder.

Each ran against the code before :mod:`flexsync.solvers.compiled` (a cached serial
driver calling cached ``parallel=True`` functions): (a) crashed there with SIGSEGV on
the second run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import on_a_terminal

# The paper experiment for one second: prints the final link angles (log to stderr).
PAPER = (
    "import logging; logging.basicConfig(level=logging.INFO)\n"
    "import flexsync as fs\n"
    "r = fs.simulate(fs.paper_scenario(delay=0.5), t_end=1.0, dt=1e-3)\n"
    "print(repr(float(r.q1[-1].sum())))\n"
)

# A ring forced onto the parallel driver (one block per numba thread).
PARALLEL = (
    "import flexsync as fs\n"
    "from flexsync.closedloop import ClosedLoop\n"
    "from flexsync.solvers import rk4\n"
    "from flexsync.solvers.grid import make_grid\n"
    "sc = fs.ring_scenario(16, delay=0.1, seed=0)\n"
    "g = make_grid(0.3, 1e-3, sc.delays)\n"
    "out = rk4.integrate(ClosedLoop.from_scenario(sc), g, blowup=1e6, parallel=True)\n"
    "print(repr(float(out[1][-1, :, 0].sum())))\n"
)

# The six-arm demo for 0.2 s on ``SOLVER``: prints the final link angles.
ARMS = (
    "import logging; logging.basicConfig(level=logging.INFO)\n"
    "import flexsync as fs\n"
    "r = fs.simulate(fs.arm_scenario(model_error=0.2, lam1=1.5), t_end=0.2, dt=1e-3,\n"
    "                solver=SOLVER)\n"
    "print(repr(float(r.q1[-1].sum())))\n"
)


def arms(solver: str = "rk4") -> str:
    return ARMS.replace("SOLVER", repr(solver))


def run(code: str, cache: Path, threads: int | None = None, timeout: float = 600):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    if threads is not None:
        env["NUMBA_NUM_THREADS"] = str(threads)
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout
    )


def value(proc) -> float:
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-2000:]}"
    return float(proc.stdout.split()[-1])


def test_deleted_driver_entries_with_callees_kept(tmp_path):
    """(a) The RK4 driver's cache entries deleted, everything else kept: two more runs.
    A run that compiles says so through logging (stderr here), never on stdout."""
    cold = run(PAPER, tmp_path)
    first = value(cold)
    notice = "compiling the rk4 simulation kernel (first run only, about"
    assert notice in cold.stderr and notice not in cold.stdout
    drivers = [p for p in tmp_path.rglob("*") if p.is_file() and "run_rk4" in p.name]
    assert drivers, sorted(p.name for p in tmp_path.rglob("*"))
    for p in drivers:
        p.unlink()
    assert value(run(PAPER, tmp_path)) == first
    warm = run(PAPER, tmp_path)
    assert value(warm) == first
    assert "compiling" not in warm.stderr


def test_first_run_says_it_compiles_on_a_terminal(tmp_path):
    """On a terminal, ``flexsync run`` shows the compile beside its stage, once."""
    paper = Path(__file__).parents[1] / "examples" / "paper.toml"
    args = ["run", paper, "--out", tmp_path / "out", "--set", "simulation.t_end=1"]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), COLUMNS="160")
    status, text, err = on_a_terminal(args, env=env)
    assert status == 0, err
    assert "(compiling the rk4 simulation kernel (first run only, about" in text, text[:3000]


def test_truncated_entry_recompiles(tmp_path):
    """A cache entry cut short (a full disk, a bad copy) is removed and compiled again."""
    first = value(run(PAPER, tmp_path))
    for p in tmp_path.rglob("*.nbc"):
        p.write_bytes(p.read_bytes()[:100])
    proc = run(PAPER + "import logging\n", tmp_path)
    assert value(proc) == first
    assert value(run(PAPER, tmp_path)) == first


def test_arm_blocks_are_shared_and_recovered(tmp_path):
    """The arms' blocks (cached apart from the drivers): a driver compiled again on the
    cached blocks, and blocks cut short, are each followed by good runs."""
    from flexsync.solvers import armkernel, compiled

    driver_alone = compiled.COMPILE_SECONDS["arms-rk4"]
    cold = run(arms(), tmp_path)
    first = value(cold)
    with_blocks = driver_alone + armkernel.MODEL.block_seconds
    assert f"compiling the arms-rk4 simulation kernel (first run only, about {with_blocks} s)" in (
        cold.stderr
    )
    blocks = [p for p in tmp_path.rglob("*.nbc") if "_block_" in p.name]
    names = {p.name.split(".")[1].split("_block")[0] for p in blocks}
    assert names == {"_jets", "_dynamics", "_left_rates"}, names  # RK4's blocks
    stamps = {p: p.stat().st_mtime_ns for p in blocks}
    drivers = [p for p in tmp_path.rglob("*") if p.is_file() and "run_arms_rk4" in p.name]
    for p in drivers:
        p.unlink()
    again = run(arms(), tmp_path)  # the driver alone compiles; the blocks load
    assert value(again) == first
    assert f"compiling the arms-rk4 simulation kernel (first run only, about {driver_alone} s)" in (
        again.stderr
    )
    assert {p: p.stat().st_mtime_ns for p in blocks} == stamps
    for p in blocks:
        p.write_bytes(p.read_bytes()[:100])
    for p in tmp_path.rglob("*"):
        if p.is_file() and "run_arms_rk4" in p.name:
            p.unlink()
    recovered = run(arms(), tmp_path)
    assert value(recovered) == first
    assert "could not be loaded" in recovered.stderr
    warm = run(arms(), tmp_path)
    assert value(warm) == first
    assert "compiling" not in warm.stderr


@pytest.mark.slow
def test_arm_blocks_have_one_entry_for_every_driver(tmp_path):
    """Every arm driver (each solver, channels, the parallel build) calls the blocks
    with the same types: one cache entry each, so two processes that compile them at
    once write the same entry."""
    code = (
        "import flexsync as fs\n"
        "from flexsync.armloop import ArmLoop\n"
        "from flexsync.solvers import compiled, rk4\n"
        "from flexsync.solvers.grid import make_grid\n"
        "sc = fs.arm_scenario(model_error=0.2, lam1=1.5)\n"
        "for solver, dt in (('rk4', 1e-3), ('dp54', 0.05), ('ros34pw2', 0.05)):\n"
        "    fs.simulate(sc, t_end=0.2, dt=dt, solver=solver)\n"
        "    fs.simulate(sc.replace(channels=fs.SineDelay(0.5, 0.2, 0.5)), t_end=0.2,\n"
        "                dt=dt, solver=solver)\n"
        "rk4.integrate(ArmLoop.from_scenario(sc), make_grid(0.05, 1e-3, sc.delays),\n"
        "              blowup=1e6, parallel=True)\n"
        "print({name: len(b.signatures) for name, b in compiled.BLOCKS.items()})\n"
    )
    proc = run(code, tmp_path, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    counts = eval(proc.stdout.strip().splitlines()[-1])
    assert counts == dict.fromkeys(["arms-jets", "arms-dynamics", "arms-nodes",
                                    "arms-left-rates"], 1)  # fmt: skip


def _first_entry(cache: Path, proc, limit: float = 600.0) -> None:
    """Wait until the first cache entry is written (or ``proc`` ends)."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline and proc.poll() is None:
        if any(cache.rglob("*.nbc")):
            return
        time.sleep(0.01)


@pytest.mark.slow
@pytest.mark.parametrize("after", ["first entry", 5.0, 15.0, 30.0])
def test_killed_cold_compile(tmp_path, after):
    """(b) A cold compile killed (SIGKILL) the moment its first cache entry is written
    (where a cached caller of cached ``parallel=True`` functions left callees without
    their caller), or after ``after`` seconds; then two runs."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", PAPER + PARALLEL], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    if after == "first entry":
        _first_entry(tmp_path, proc)
    else:
        time.sleep(after)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    for _ in range(2):
        value(run(PAPER, tmp_path))
        value(run(PARALLEL, tmp_path))


def _at_once(codes: list[str], cache: Path) -> list[str]:
    """Run ``codes`` in processes started together on ``cache``; their outputs."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for code in codes
    ]
    outs = [p.communicate(timeout=900) for p in procs]
    assert [p.returncode for p in procs] == [0] * len(codes), [err[-2000:] for _, err in outs]
    return [out for out, _ in outs]


@pytest.mark.slow
def test_concurrent_cold_compiles(tmp_path):
    """(c) Two processes compile at once from an empty cache, then a third run."""
    code = PAPER + PARALLEL
    outs = _at_once([code, code], tmp_path)
    third = run(code, tmp_path)
    assert third.returncode == 0, third.stderr[-2000:]
    assert third.stdout == outs[0] == outs[1]


@pytest.mark.slow
def test_concurrent_cold_compiles_of_two_arm_drivers(tmp_path):
    """(c) for the arms: two drivers compiled at once from an empty cache, both writing
    the shared blocks; then each runs again."""
    codes = [arms("rk4"), arms("dp54")]
    outs = _at_once(codes, tmp_path)
    for code, out in zip(codes, outs, strict=True):
        again = run(code, tmp_path)
        assert again.returncode == 0, again.stderr[-2000:]
        assert again.stdout == out
        assert "compiling" not in again.stderr


@pytest.mark.slow
def test_thread_counts_change_between_runs(tmp_path):
    """(d) The cache written with one numba thread count and read with others."""
    values = [value(run(PARALLEL, tmp_path, threads=t)) for t in (2, 1, 3, 2, 1)]
    assert values == [values[0]] * len(values)


def test_every_driver_closes_over_plain_constants_only():
    """numba keys a cache entry by the pickled closure of the function; a dispatcher in
    it pickles differently in every process, so the entry would never load again."""
    from flexsync.solvers import compiled

    for name, driver in compiled._all_drivers().items():
        cells = [c.cell_contents for c in driver.py_func.__closure__ or ()]
        assert all(isinstance(c, bool | int | float | str) for c in cells), name


def test_cache_info_lists_every_driver_in_one_column(tmp_path):
    """`flexsync cache info` names every driver variant (the arms' too) and its state, the
    states aligned however long the names."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-m", "flexsync.cli", "cache", "info"], env=env,
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    lines = [line for line in out.splitlines() if line.startswith("  ")]
    names = [line.split()[0] for line in lines]
    assert {"rk4", "arms-rk4", "arms-explicit-channels", "arms-w-method-parallel"} <= set(names)
    assert {line.split(maxsplit=1)[1] for line in lines} == {"not compiled"}
    assert len({line.index("not compiled") for line in lines}) == 1
