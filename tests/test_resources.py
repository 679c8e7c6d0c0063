"""Scenarios that ask for a lot: they run within bounded memory, or are refused up front
(exit 2) with the count and the estimate, never after minutes or with a MemoryError."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import flexsync as fs
from flexsync import metrics
from flexsync.solvers.grid import capped_breakpoints

GiB = 2**30
pytestmark = pytest.mark.skipif(
    not Path("/proc/self/status").exists(), reason="reads peak memory from /proc (Linux)"
)

#: Runs the CLI and prints its peak resident memory [bytes] on the last line of stderr
#: (VmHWM, the process's own: ru_maxrss keeps the parent's across fork and exec).
_MEASURED = textwrap.dedent(
    """
    import sys
    from flexsync import cli
    try:
        code = cli.main(sys.argv[1:])
    finally:
        peak = next(line for line in open("/proc/self/status") if line.startswith("VmHWM"))
        print(int(peak.split()[1]) * 1024, file=sys.stderr)
    sys.exit(code)
    """
)


def measured(*args) -> tuple[subprocess.CompletedProcess, int]:
    """``flexsync ARGS`` in a fresh process: the process and its peak memory [bytes]."""
    cmd = [sys.executable, "-c", _MEASURED, *map(str, args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    return proc, int(proc.stderr.strip().splitlines()[-1])


def complete_network(tmp_path, n_agents: int, t_end: float = 10.0, solver: str = "rk4"):
    """A complete digraph of identical robots, each channel with its own random delay
    in [0.05, 1.5] s: ``N (N - 1)`` distinct delays."""
    path = tmp_path / f"complete{n_agents}.toml"
    path.write_text(
        textwrap.dedent(
            f"""
            format_version = 1
            seed = 3
            [robots]
            n_agents = {n_agents}
            [robots.plant]
            inertia = 0.05
            link_damping = 0.0105
            gravity = 1.2
            motor_inertia = 0.006
            stiffness = 46.5
            [network]
            generator = "complete"
            [delays.random]
            distribution = "uniform"
            low = 0.05
            high = 1.5
            [controller]
            proposition = 2
            lam1 = 1.0
            lam2 = 3.0
            kd1 = 0.25
            kd2 = 0.5
            b1 = 0.5
            [initial]
            q1_0 = {{ distribution = "uniform", low = -0.5, high = 0.5 }}
            [simulation]
            t_end = {t_end}
            dt = 0.001
            save_every = 10
            solver = "{solver}"
            """
        )
    )
    return path


def test_breakpoints_of_many_delays_stop_at_the_budget_without_forming_the_sums():
    """9,900 distinct delays have 4.9e7 sums of two and 1.6e11 of three: with a budget
    of 10^4 points the order falls to 1 (the delays) at once, not after the sums."""
    lags = np.random.default_rng(0).uniform(0.05, 1.5, 9900)
    points, order = capped_breakpoints(lags, 10.0, 3, 1e4)
    assert order == 1 and points.size == 9900
    # A budget that takes the pairs but not the triples: order 2, every pair found.
    few = np.array([0.3, 0.5, 0.7])
    points, order = capped_breakpoints(few, 1.2, 3, 8)
    assert order == 2 and np.allclose(points, [0.3, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2])


def test_a_complete_digraph_of_100_with_per_edge_delays_validates_in_bounded_memory(tmp_path):
    """Used to raise MemoryError (3.5 TiB for the sums of three of 9,900 delays)."""
    proc, peak = measured("validate", complete_network(tmp_path, 100))
    assert proc.returncode == 0, proc.stderr
    assert "9900 channels" in proc.stdout
    assert peak < 1 * GiB


@pytest.mark.parametrize("solver", ["rk4", "dp54"])
def test_a_complete_digraph_of_30_with_per_edge_delays_runs_in_bounded_memory(tmp_path, solver):
    """870 distinct delays, 10 s: took 144 s and 6.4 GiB on RK4 before (the sums of
    three of every delay were landed on)."""
    path = complete_network(tmp_path, 30, solver=solver)
    proc, peak = measured("run", path, "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert peak < 1 * GiB


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["rk4", "dp54"])
def test_a_complete_digraph_of_100_with_per_edge_delays_runs_within_2_gib(tmp_path, solver):
    path = complete_network(tmp_path, 100, solver=solver)
    proc, peak = measured("run", path, "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert peak < 2 * GiB


def test_a_network_beyond_the_channel_limit_is_refused_before_it_is_built(tmp_path):
    """A complete digraph of 10^4 robots (99,990,000 channels) validated as 'valid'
    after 25 s at 5.7 GiB."""
    proc, peak = measured("validate", complete_network(tmp_path, 10_000))
    assert proc.returncode == 2
    assert "network: a complete digraph of 10000 robots has 99,990,000 channels" in proc.stderr
    assert "37 GiB" in proc.stderr
    assert peak < 1 * GiB
    with pytest.raises(ValueError, match="99,990,000 channels, more than 20,000,000"):
        fs.Graph.complete(10_000)
    with pytest.raises(ValueError, match="a random digraph of 10000 robots with p = 0.5"):
        fs.Graph.random_strongly_connected(10_000, 0.5)


def test_a_history_beyond_the_machine_is_refused_with_its_estimate(tmp_path):
    """3,998,000 distinct delays within the longest one: every one is a node of the
    history that every robot keeps."""
    proc, peak = measured("validate", complete_network(tmp_path, 2000))
    assert proc.returncode == 2
    assert "delays: 3,998,000 distinct delays up to 1.5 s" in proc.stderr
    assert "616.2 GiB (at most 8 GiB)" in proc.stderr
    assert peak < 1 * GiB


# ---------------------------------------------------------------------------
# Recording: what a run keeps


@pytest.mark.parametrize("solver", ["rk4", "rk4-reference", "dp54", "ros34pw2"])
def test_recorded_variables_are_those_of_the_full_run_and_the_rest_is_none(solver):
    sc = fs.paper_scenario(0.5)
    full = fs.simulate(sc, t_end=3.0, solver=solver, save_every=10)
    some = fs.simulate(sc, t_end=3.0, solver=solver, save_every=10,
                       record=("dq2", "controller_state", "identity"))  # fmt: skip
    assert some.recorded == ("q1", "dq2", "controller_state", "identity")
    for name in some.recorded:
        assert np.array_equal(getattr(some, name), getattr(full, name)), name
    assert some.u is None and some.eps is None and some.q2 is None
    states = fs.simulate(sc, t_end=3.0, solver=solver, save_every=10, record=("q1", "q2"))
    assert np.array_equal(states.q2, full.q2)
    if solver in ("dp54", "ros34pw2"):  # outputs of states only cost no evaluation
        outputs = full.t.size - 1
        assert states.stats["n_rhs"] == full.stats["n_rhs"] - outputs


def test_arms_record_what_is_asked():
    sc = fs.arm_scenario()
    full = fs.simulate(sc, t_end=0.5)
    some = fs.simulate(sc, t_end=0.5, record=("q2", "u"))
    assert some.recorded == ("q1", "q2", "u")
    assert np.array_equal(some.q2, full.q2) and np.array_equal(some.u, full.u)


def test_a_measure_of_a_variable_left_out_says_so():
    r = fs.simulate(fs.paper_scenario(0.5), t_end=2.0, record=["q1"])
    with pytest.raises(ValueError, match=r"metrics.peak_effort needs u, which this result did "
                       r"not record \(it holds q1\)"):  # fmt: skip
        metrics.peak_effort(r)
    s = metrics.summary(r)
    assert s["peak_effort_Nm"] is None and s["final_eps_norm"] is None
    assert s["final_disagreement_rad"] > 0
    with pytest.raises(ValueError, match="record: 'x' is not a recorded variable"):
        fs.simulate(fs.paper_scenario(0.5), t_end=2.0, record=["q1", "x"])


def test_recording_q1_only_holds_a_tenth_of_the_records():
    """Every output held every variable of every robot: 3.8 GB for a ring of 10^4
    over 20 s at 10 ms outputs (benchmarks/recording.py: 0.38 GB with q1 only)."""
    sc = fs.ring_scenario(500)
    full = fs.simulate(sc, t_end=5.0, dt=0.01, solver="dp54", rtol=3e-6, atol=3e-6)
    q1 = fs.simulate(sc, t_end=5.0, dt=0.01, solver="dp54", rtol=3e-6, atol=3e-6,
                     record=["q1"])  # fmt: skip

    def held(r):
        return sum(getattr(r, v).nbytes for v in r.recorded)

    assert held(q1) == q1.q1.nbytes and held(full) > 10 * held(q1)
    assert np.array_equal(q1.q1, full.q1)


def test_record_and_float32_in_files(tmp_path):
    from flexsync import cli

    path = tmp_path / "paper.toml"
    path.write_text(
        (Path(fs.__file__).parent / "examples" / "paper.toml").read_text()
        .replace('figures = ["standard", "q1", "e1", "tracking"]', 'figures = ["q1", "u"]')
        + 'record = ["q1", "u"]\nprecision = "float32"\n'
    )  # fmt: skip
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    r = fs.load_result(tmp_path / "out" / "result.nc")
    assert r.recorded == ("q1", "u")
    full = fs.simulate(fs.paper_scenario(0.5), t_end=40.0)
    assert np.allclose(r.q1, full.q1, rtol=6e-8, atol=0) and not np.array_equal(r.q1, full.q1)
    bad = path.read_text().replace('figures = ["q1", "u"]', 'figures = ["standard"]')
    path.write_text(bad)
    proc, _ = measured("validate", path)
    assert proc.returncode == 2
    assert ("output.figures[0]: the 'standard' figure needs e1, which output.record leaves "
            "out") in proc.stderr  # fmt: skip


_ANON = textwrap.dedent(
    """
    import sys, tempfile
    import numpy as np
    import flexsync as fs

    def anon():  # resident anonymous memory [bytes]: what is held in memory, not on disk
        for line in open("/proc/self/status"):
            if line.startswith("RssAnon"):
                return int(line.split()[1]) * 1024

    sc = fs.ring_scenario(1000)
    fs.simulate(sc, t_end=0.01, solver=sys.argv[1])  # the kernels loaded
    before = anon()
    with tempfile.TemporaryDirectory() as folder:
        spill = folder if sys.argv[2] == "1" else None
        r = fs.simulate(sc, t_end=3.0, solver=sys.argv[1], spill=spill)
        held = sum(getattr(r, v).nbytes for v in r.recorded)
        np.save(sys.argv[3], r.q1[-1])
        print(anon() - before, held)
    """
)


@pytest.mark.parametrize("solver", ["rk4", "dp54"])
def test_spilled_records_are_not_held_in_memory(tmp_path, solver):
    """Every record was held in memory: a run larger than memory could not be run."""
    grown = {}
    for spill in ("0", "1"):
        out = tmp_path / f"q1-{spill}.npy"
        proc = subprocess.run([sys.executable, "-c", _ANON, solver, spill, str(out)],
                              capture_output=True, text=True, timeout=300)  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        grown[spill], held = map(int, proc.stdout.split())
    assert held > 200e6  # the records of the run
    assert grown["0"] > 0.9 * held and grown["1"] < 0.1 * held
    assert np.array_equal(np.load(tmp_path / "q1-0.npy"), np.load(tmp_path / "q1-1.npy"))


def test_a_spilled_run_writes_the_same_result_and_leaves_no_records(tmp_path):
    from flexsync import cli

    paper = Path(fs.__file__).parent / "examples" / "paper.toml"
    for name, extra in (("memory", []), ("disk", ["--set", "output.spill=true"])):
        args = ["run", str(paper), "--out", str(tmp_path / name), "--quiet", *extra]
        assert cli.main([*args, "--set", "output.figures=[]"]) == 0
    a, b = (fs.load_result(tmp_path / n / "result.nc") for n in ("memory", "disk"))
    for v in a.recorded:
        assert np.array_equal(getattr(a, v), getattr(b, v)), v
    assert not (tmp_path / "disk" / ".flexsync-records").exists()
    with pytest.raises(ValueError, match="spill must be an existing folder"):
        fs.simulate(fs.paper_scenario(0.5), t_end=1.0, spill=tmp_path / "nowhere")
    with pytest.raises(ValueError, match="the reference solver keeps its records in memory"):
        fs.simulate(fs.paper_scenario(0.5), t_end=1.0, solver="rk4-reference", spill=tmp_path)
