"""Sweeps on real Dask clusters: definitions, seeds, storage, resume after kill -9,
lost workers, failure isolation, determinism, and the report."""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import flexsync
import flexsync as fs
from flexsync import cli, files, metrics
from flexsync.sweeps import (
    SweepError,
    SweepFileError,
    from_document,
    load_sweep,
    local_cluster,
    read_manifest,
    read_rows,
    read_trajectories,
    run,
    sweep,
    to_dataset,
)

distributed = pytest.importorskip("distributed")

EXAMPLES = Path(flexsync.__file__).parent / "examples"
PAPER = EXAMPLES / "paper.toml"
#: Columns that depend on the machine and the moment, not on the sweep.
TIMING = ["wall_s", "sim_wall_s", "worker"]

#: 24 runs of about 0.3 s each: long enough to kill a sweep part-way.
KILL_SWEEP = f"""
name = "kill test"
seed = 5
base = "{PAPER}"

[overrides]
"simulation.t_end" = 150.0
"simulation.save_every" = 10

[[axes]]
path = "delays"
linspace = [0.0, 2.0, 12]

[[axes]]
path = "controller.b1"
values = [0.5, 1.0]

[options]
batch_size = 2
"""

#: Six runs: one success, one divergence (dt beyond RK4's stability in practice),
#: four rejected by the scenario checks (dt too large for RK4, a negative gain).
FAILING_AXES = [
    {"path": "simulation.dt", "values": [0.001, 0.03, 0.05]},
    {"path": "controller.lam1", "values": [1.5, -1.0]},
]


def monte_carlo_document(samples: int = 8, t_end: float = 3.0) -> dict:
    doc = tomllib.loads((EXAMPLES / "monte-carlo.toml").read_text())
    doc["axes"][0]["samples"] = samples
    doc["base"]["simulation"]["t_end"] = t_end
    return doc


def same_results(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """Row by row, every column but the timings, bit for bit (NaN equal to NaN)."""
    a = a.drop(columns=TIMING).reset_index(drop=True)
    b = b.drop(columns=TIMING).reset_index(drop=True)
    assert list(a.columns) == list(b.columns)
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def no_temporaries(out: Path) -> None:
    hidden = [p for p in out.rglob(".*") if p.name != ".lock"]
    assert not hidden, hidden


@pytest.fixture(scope="module")
def client():
    """A real two-worker LocalCluster on loopback (processes, one thread each)."""
    from distributed import Client

    cluster = local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def kill_sweep(tmp_path_factory):
    path = tmp_path_factory.mktemp("kill") / "kill.toml"
    path.write_text(KILL_SWEEP)
    return path


@pytest.fixture(scope="module")
def reference(client, kill_sweep, tmp_path_factory):
    """The uninterrupted result of the kill sweep."""
    out = tmp_path_factory.mktemp("reference")
    stats = run(load_sweep(kill_sweep), out, client=client)
    assert stats.complete and stats.statuses == {"success": 24}
    return read_rows(out)


@pytest.fixture(scope="module")
def failing(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("failing")
    ds = sweep(
        PAPER,
        FAILING_AXES,
        overrides={"delays": 0.0},
        simulation={"t_end": 10.0},
        out=out,
        client=client,
    )
    return out, ds


def flexsync(*args, timeout=120, **kwargs):
    cmd = [sys.executable, "-m", "flexsync.cli", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)


def wait_for_parts(out: Path, n: int, proc, limit: float = 90.0) -> None:
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if len(list((out / "parts").glob("part-*.parquet"))) >= n if out.exists() else False:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended early: {proc.communicate()}")
        time.sleep(0.02)
    raise AssertionError(f"no {n} parts in {limit} s")


# ---------------------------------------------------------------------------
# Definitions and seeds (no cluster)


def test_axes_form_a_product_with_the_last_fastest():
    plan = from_document(
        {
            "base": str(PAPER),
            "axes": [
                {"path": "delays", "linspace": [0.0, 1.0, 3]},
                {"zip": [
                    {"path": "controller.lam1", "values": [1.0, 2.0]},
                    {"path": "controller.kd1", "geomspace": [0.1, 1.0, 2]},
                ]},
            ],
        }
    )  # fmt: skip
    assert plan.shape == (3, 2) and plan.n_runs == 6
    assert plan.dims == ("delays", "controller.lam1")
    _, pairs = plan.assignments(3)
    assert pairs == [("delays", 0.5), ("controller.lam1", 2.0), ("controller.kd1", 1.0)]
    sc = plan.derive(3).scenario
    assert sc.max_delay == 0.5 and sc.gains["lam1"][0, 0] == 2.0


def test_draws_come_from_spawned_seed_sequences():
    doc = monte_carlo_document(samples=5)
    plan = from_document(doc, root=EXAMPLES)
    root = np.random.SeedSequence(doc["seed"])
    samples = root.spawn(1)[0].spawn(5)
    for s, seq in enumerate(samples):
        fields = seq.spawn(4)
        _, pairs = plan.assignments(s)
        n = int(np.random.default_rng(fields[0]).integers(3, 20, endpoint=True))
        assert pairs[0] == ("robots.n_agents", n)
        q1 = np.random.default_rng(fields[3]).uniform(-0.5, 0.5, n)
        assert pairs[3] == ("initial.q1_0", q1.tolist())
        edges = pairs[1][1]["edges"]
        delays = pairs[2][1]["per_edge"]
        assert [d[:2] for d in delays] == edges
        assert all(0.05 <= d[2] <= 1.5 for d in delays)
        sc = plan.derive(s).scenario
        assert sc.n_agents == n and sc.graph.n_edges == len(edges) >= n
    # the same definition gives the same draws, a different seed others
    assert from_document(doc, root=EXAMPLES).assignments(2) == plan.assignments(2)
    other = from_document({**doc, "seed": 1}, root=EXAMPLES)
    assert other.assignments(2) != plan.assignments(2) and other.hash != plan.hash


def test_bundled_sweeps_are_valid():
    delay = load_sweep(EXAMPLES / "delay-sweep.toml")
    assert delay.shape == (51, 4) and delay.parameters == ("delays", "controller.b1")
    assert delay.axes[0].values[0][0] == 0.0 and delay.axes[0].values[0][-1] == 5.0
    mc = load_sweep(EXAMPLES / "monte-carlo.toml")
    assert mc.n_runs == 500
    sizes = {mc.derive(k).scenario.n_agents for k in range(60)}
    assert min(sizes) >= 3 and max(sizes) <= 20 and len(sizes) > 8


@pytest.mark.parametrize(
    ("change", "path", "text"),
    [
        ({"axes": [{"path": "controller.lamda1", "values": [1]}]}, "axes[0]", "mean 'lam1'"),
        ({"axes": [{"path": "delays"}]}, "axes[0]", "exactly one of values, linspace"),
        (
            {"axes": [{"zip": [{"path": "delays", "values": [1]},
                               {"path": "controller.b1", "values": [1, 2]}]}]},
            "axes[0].zip",
            "one length",
        ),
        (
            {"axes": [{"samples": 2, "draw": [{"path": "delays", "distribution": "unifrom"}]}]},
            "axes[0].draw[0].distribution",
            "did you mean 'uniform'",
        ),
        (
            {"axes": [{"samples": 2, "draw": [
                {"path": "delays", "distribution": "uniform", "low": 1.0, "high": 0.0}]}]},
            "axes[0].draw[0].high",
            "must be >= low",
        ),
        ({"axes": [{"path": "delays", "values": [1]}, {"path": "delays", "values": [2]}]},
         "axes[1]", "already set"),
        ({"bogus": 1}, "bogus", "unknown key"),
        ({"overrides": {"simulation.t_end": -1.0}}, "overrides", "not valid on its own"),
    ],
)  # fmt: skip
def test_definition_errors_name_the_field(change, path, text):
    doc = {"base": str(PAPER), "axes": [{"path": "delays", "values": [0.5]}]} | change
    with pytest.raises(SweepFileError) as info:
        from_document(doc)
    assert any(i.path == path and text in i.message for i in info.value.issues), info.value
    assert info.value.report().startswith("invalid sweep")


# ---------------------------------------------------------------------------
# A real LocalCluster


def test_rows_equal_a_serial_loop_and_failures_are_isolated(failing):
    out, ds = failing
    assert ds.sizes == {"simulation.dt": 3, "controller.lam1": 2}
    status = ds["status"].values
    assert status.tolist() == [
        ["success", "invalid"],
        ["diverged", "invalid"],
        ["invalid", "invalid"],
    ]
    assert "outside RK4's stability region" in ds["message"].sel({"simulation.dt": 0.05}).values[0]
    assert "controller.lam1" in ds["message"].values[0, 1]
    assert "diverged at t = " in ds["message"].values[1, 0]
    assert 0 < ds["t_reached_s"].values[1, 0] < 10.0
    assert np.isnan(ds["settling_time_s"].values[1, 0])
    # the successful run equals flexsync.simulate + metrics.summary, bit for bit
    direct = files.derive(
        PAPER, {"delays": 0.0, "simulation.t_end": 10.0, "simulation.dt": 0.001}
    ).simulate()
    s = metrics.summary(direct)
    assert ds["final_disagreement_rad"].values[0, 0] == s["final_disagreement_rad"]
    assert ds["settling_time_s"].values[0, 0] == s["settling_time_2pct_s"]
    assert ds["peak_effort_Nm"].values[0, 0] == max(s["peak_effort_Nm"])
    stats = json.loads(ds.attrs["stats"])
    assert stats["done"] == 6 and stats["n_workers"] == 2 and stats["statuses"]["invalid"] == 4
    manifest = read_manifest(out)
    assert manifest["hash"] == ds.attrs["hash"] and manifest["n_runs"] == 6
    assert manifest["definition"]["axes"][0]["values"] == [[0.001, 0.03, 0.05]]


def test_local_cluster_workers_keep_the_adaptive_malloc(client):
    # Dask's default MALLOC_TRIM_THRESHOLD_ makes every run's arrays page-fault anew.
    env = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
    assert len(env) == 2 and set(env.values()) == {None}
    env = client.run(lambda: os.environ.get("OMP_NUM_THREADS"))
    assert set(env.values()) == {"1"}  # Dask's other settings stay


def test_same_sweep_twice_and_one_worker_against_two_give_identical_results(client, tmp_path):
    plan = from_document(monte_carlo_document(samples=8), root=EXAMPLES)
    a = run(plan, tmp_path / "a", client=client, batch_size=3)
    b = run(plan, tmp_path / "b", client=client, batch_size=2)
    c = run(plan, tmp_path / "c", workers=1)
    assert a.complete and b.complete and c.complete and c.n_workers == 1
    rows = [read_rows(tmp_path / k) for k in "abc"]
    assert rows[0]["worker"].nunique() == 2
    same_results(rows[0], rows[1])
    same_results(rows[0], rows[2])
    assert rows[0]["n_agents"].between(3, 20).all()
    assert (rows[0]["status"] == "success").all()


def test_resume_skips_finished_runs_and_refuses_another_definition(client, reference, kill_sweep,
                                                                   tmp_path):  # fmt: skip
    plan = load_sweep(kill_sweep)
    out = tmp_path / "s"
    run(plan, out, client=client)
    parts = sorted((out / "parts").glob("part-*.parquet"))
    assert len(parts) == 12
    for p in parts[3:6]:
        p.unlink()
    (out / "parts" / ".part-00000010-00000011.parquet.999.tmp").write_bytes(b"half a file")
    again = run(plan, out, client=client)
    assert (again.skipped, again.done) == (18, 6)
    same_results(read_rows(out), reference)
    no_temporaries(out)
    assert run(plan, out, client=client).done == 0
    log = [json.loads(line) for line in (out / "sessions.jsonl").read_text().splitlines()]
    assert [e["done"] for e in log] == [24, 6, 0]
    # another definition on the same folder is refused, naming what differs
    other = from_document(tomllib.loads(KILL_SWEEP.replace("seed = 5", "seed = 6")))
    with pytest.raises(SweepError, match=r"holds a different sweep.*seed: 5 -> 6"):
        run(other, out, client=client)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x.txt").write_text("x")
    with pytest.raises(SweepError, match="holds no sweep"):
        run(plan, tmp_path / "junk", client=client)


def test_trajectories_are_decimated_and_committed_with_their_rows(client, tmp_path):
    ds = sweep(
        PAPER,
        {"delays": [0.5, 1.0]},
        simulation={"t_end": 2.0},
        trajectories={"every": 0.5, "signals": ["q1", "u"]},
        out=tmp_path,
        client=client,
    )
    assert ds["status"].values.tolist() == ["success", "success"]
    tr = read_trajectories(tmp_path)
    assert sorted(tr["run"].unique()) == [0, 1]
    one = tr[tr["run"] == 1]
    assert np.allclose(np.unique(one["t"]), [0.0, 0.5, 1.0, 1.5, 2.0])
    direct = files.derive(PAPER, {"delays": 1.0, "simulation.t_end": 2.0}).simulate()
    at = one[one["t"] == 1.5].sort_values("agent")
    k = int(np.argmin(np.abs(direct.t - 1.5)))
    assert np.array_equal(at["q1"].to_numpy(), direct.q1[k, :, 0])
    assert np.array_equal(at["u"].to_numpy(), direct.u[k, :, 0])
    uneven = sweep(
        PAPER,
        {"delays": [0.5]},
        simulation={"t_end": 2.2, "times": [0.0, 0.2, 0.45, 0.6, 1.3, 1.9, 2.0]},
        trajectories={"every": 0.5, "signals": ["q1"]},
        out=tmp_path / "uneven",
        client=client,
    )
    assert uneven["status"].values.tolist() == ["success"]
    assert uneven["t_reached_s"].values.tolist() == [2.2]  # t_end, not the last output
    tr = read_trajectories(tmp_path / "uneven")
    assert np.array_equal(np.unique(tr["t"]), [0.0, 0.6, 1.3, 1.9, 2.0])  # first at or after k/2


def test_sweep_report_writes_tables_and_figures(failing, tmp_path):
    out, _ = failing
    assert cli.main(["sweep-report", str(out), "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    for stem in ("heatmap_settling", "failures"):
        assert {f"{stem}.png", f"{stem}.pdf"} <= names
    text = (tmp_path / "summary.txt").read_text()
    assert "success 1" in text and "invalid 4" in text and "diverged 1" in text


def test_report_of_a_delay_grid_has_the_delay_figure(reference, kill_sweep, tmp_path, client):
    out = tmp_path / "s"
    run(load_sweep(kill_sweep), out, client=client)
    from flexsync.sweep_report import report

    written, text = report(out, formats=["png"])
    assert {p.name for p in written} >= {"delay.png", "heatmap_settling.png", "failures.png"}
    assert "by delays:" in text and "by controller.b1:" in text
    ds = to_dataset(read_rows(out), read_manifest(out))
    assert ds["settling_time_s"].dims == ("delays", "controller.b1")


# ---------------------------------------------------------------------------
# The command, kill -9, and a cluster of separate processes


def test_cli_refuses_bad_files_and_other_definitions(tmp_path, capsys, kill_sweep):
    bad = tmp_path / "bad.toml"
    bad.write_text(KILL_SWEEP.replace('path = "delays"', 'path = "delay"'))
    assert cli.main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "invalid sweep" in err and "axes[0]: path 'delay': unknown key" in err
    out = tmp_path / "o"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"hash": "0" * 64, "definition": {}}))
    assert cli.main(["sweep", str(kill_sweep), "--out", str(out)]) == 2
    assert "holds a different sweep" in capsys.readouterr().err
    assert cli.main(["sweep", str(kill_sweep), "--workers", "0"]) == 2


def test_kill_9_of_the_driver_then_resume_gives_the_uninterrupted_result(
    reference, kill_sweep, tmp_path
):
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "flexsync.cli", "sweep", str(kill_sweep), "--out", str(out)]
    proc = subprocess.Popen([*cmd, "--workers", "2"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)  # fmt: skip
    try:
        wait_for_parts(out, 3, proc)
        # Frozen at once, so that the parts counted are those it had when it was killed,
        # however fast this machine stores the next ones.
        os.kill(proc.pid, signal.SIGSTOP)
        n_before = len(list((out / "parts").glob("part-*.parquet")))
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert 3 <= n_before < 12, "the kill came too late to test anything"
    p = flexsync("sweep", kill_sweep, "--out", out, "--workers", "2", "--json")
    assert p.returncode == 0, p.stderr
    stats = json.loads(p.stdout)
    assert stats["skipped"] >= 6 and stats["skipped"] + stats["done"] == 24
    same_results(read_rows(out), reference)
    no_temporaries(out)


@contextlib.contextmanager
def external_cluster(tmp_path):
    """A ``dask scheduler`` and a ``dask worker`` of two processes on loopback, each in
    its own process: yields ``(address, processes)``; every process in the list
    (callers add theirs) is stopped after."""
    procs = []
    sched_file = tmp_path / "scheduler.json"
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(sched_file)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        ))  # fmt: skip
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "dask", "worker", address, "--nworkers", "2", "--nthreads",
             "1", "--host", "127.0.0.1", "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        ))  # fmt: skip
        yield address, procs
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_external_scheduler_and_a_worker_killed_mid_sweep(reference, kill_sweep, tmp_path):
    from distributed import Client

    with external_cluster(tmp_path) as (address, procs):
        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
            out = tmp_path / "s"
            sweep_proc = subprocess.Popen(
                [sys.executable, "-m", "flexsync.cli", "sweep", str(kill_sweep), "--out",
                 str(out), "--scheduler", address, "--json"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            )  # fmt: skip
            procs.append(sweep_proc)
            wait_for_parts(out, 2, sweep_proc)
            # A worker that is running a batch now (the nanny starts a new one).
            busy = []
            while not busy and sweep_proc.poll() is None:
                busy = [w for w, tasks in c.processing().items() if tasks]
            assert busy, "the sweep ended before a busy worker was seen"
            os.kill(c.run(os.getpid, workers=busy[:1])[busy[0]], signal.SIGKILL)
            stdout, stderr = sweep_proc.communicate(timeout=120)
    assert sweep_proc.returncode == 0, stderr
    stats = json.loads(stdout)
    assert stats["complete"] and stats["rescheduled_tasks"] >= 1
    same_results(read_rows(out), reference)


def test_ctrl_c_stops_a_sweep_with_one_line_and_the_same_command_resumes(
    reference, kill_sweep, tmp_path
):
    """Ctrl-C on a terminal reaches the whole process group, the Dask workers too: each
    printed a traceback before "interrupted"."""
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "flexsync.cli", "sweep", str(kill_sweep), "--out", str(out),
           "--workers", "2"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as a terminal has it
    )  # fmt: skip
    try:
        wait_for_parts(out, 2, proc)
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    last = stderr.strip().splitlines()[-1]
    stored = int(last.split()[1])
    assert last == (
        f"interrupted: {stored} of 24 runs are stored in {out}; the same command resumes from there"
    )
    assert stored == len(read_rows(out)) and 4 <= stored < 24
    p = flexsync(*cmd[3:], "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["skipped"] == stored
    same_results(read_rows(out), reference)


def _interrupt_before_the_coroutine_starts(client) -> None:
    """Ctrl-C while ``client.sync`` waits for a coroutine that its busy event loop has not
    started yet, then let the loop run its callbacks."""
    import threading

    async def nothing():
        return None

    client.loop.add_callback(time.sleep, 1.0)  # the loop is busy for a second
    threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT)).start()
    with pytest.raises(KeyboardInterrupt):
        client.sync(nothing)
    time.sleep(1.5)  # the loop starts the coroutine, then runs sync's cancel


@pytest.mark.filterwarnings("ignore:Port .* is already in use")  # its HTTP server moves
def test_ctrl_c_before_a_coroutine_starts_is_not_reported(caplog):
    """distributed's ``sync``, interrupted before its coroutine started, cancels a future
    it has not made (a ``NameError`` that tornado logs with its traceback). The sweep's
    connection drops that one report; without it the report is there."""
    import logging

    from distributed import Client

    from flexsync.sweeps.execution import _connect

    def reports():
        return [r for r in caplog.records if r.name == "tornado.application" and r.exc_info]

    with Client(processes=False, n_workers=1, dashboard_address=None) as client:
        with caplog.at_level(logging.ERROR, logger="tornado.application"):
            _interrupt_before_the_coroutine_starts(client)
            if not any(isinstance(r.exc_info[1], NameError) for r in reports()):
                pytest.skip("this distributed cancels an unstarted coroutine cleanly")
            caplog.clear()
            with _connect(client) as c:
                _interrupt_before_the_coroutine_starts(c)
            assert reports() == []


def test_a_lost_scheduler_is_one_message_and_the_sweep_resumes(reference, kill_sweep, tmp_path):
    with external_cluster(tmp_path) as (address, procs):
        out = tmp_path / "s"
        sweep_proc = subprocess.Popen(
            [sys.executable, "-m", "flexsync.cli", "sweep", str(kill_sweep), "--out", str(out),
             "--scheduler", address],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        procs.append(sweep_proc)
        wait_for_parts(out, 2, sweep_proc)
        procs[0].kill()  # the scheduler
        _, stderr = sweep_proc.communicate(timeout=120)
    assert sweep_proc.returncode == 1
    assert "Traceback" not in stderr and "ERROR" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("error: lost the connection to the Dask scheduler after "), stderr
    assert last.endswith("runs were stored; the finished batches are kept: run the same "
                         "command again to resume")  # fmt: skip
    p = flexsync("sweep", kill_sweep, "--out", out, "--workers", "2", "--json")
    assert p.returncode == 0, p.stderr
    same_results(read_rows(out), reference)


@pytest.mark.slow
def test_bundled_delay_sweep_settles_slower_with_longer_delays(tmp_path):
    p = flexsync("sweep", EXAMPLES / "delay-sweep.toml", "--out", tmp_path, timeout=900)
    assert p.returncode == 0, p.stderr
    ds = to_dataset(read_rows(tmp_path), read_manifest(tmp_path))
    assert (ds["status"] == "success").all()
    settle = ds["settling_time_s"].sel({"controller.b1": 1.0}).values
    finite = settle[~np.isnan(settle)]
    assert finite[-1] > 10 * finite[0] and not math.isnan(settle[20])


@pytest.mark.parametrize(
    "base, axes, kwargs, error, message",
    [
        ("scenario", {"delays": [0.1]}, dict(seed="x"), TypeError, "seed must be an integer"),
        ("scenario", 5, {}, TypeError, "axes must be a mapping"),
        (5, {"delays": [0.1]}, {}, TypeError, "base must be a Scenario"),
        ("scenario", {"delays": [0.1]}, dict(batch_size=0), ValueError, "batch_size must be"),
        ("scenario", {"delays": [0.1]}, dict(simulation={"tend": 0.1}), ValueError, "['tend']"),
        (
            "scenario",
            {"delays": [0.1]},
            dict(simulation={"t_end": -1.0}),
            ValueError,
            "simulation.t_end: expected a number > 0, got -1",
        ),
    ],
)
def test_sweep_arguments_are_checked_before_any_run(base, axes, kwargs, error, message):
    base = fs.paper_scenario(0.5) if base == "scenario" else base
    kwargs.setdefault("simulation", {"t_end": 0.1})
    with pytest.raises(error, match=re.escape(message)):
        fs.sweep(base, axes, **kwargs)


def test_sweep_report_axes_and_formats(failing, tmp_path, monkeypatch):
    """--x and --y choose the heatmap's columns (the default would be the axes in order),
    --formats the files written."""
    from matplotlib.figure import Figure

    from flexsync import sweep_report

    labels = []
    save = Figure.savefig

    def record(fig, path, *args, **kwargs):  # written atomically: .NAME.svg.PID, renamed
        name = Path(path).name.lstrip(".").split(".")[0]
        labels.extend((name, ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes[:1])
        return save(fig, path, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", record)
    out, _ = failing
    args = ["sweep-report", str(out), "--out", str(tmp_path), "--x", "controller.lam1",
            "--y", "simulation.dt", "--formats", "svg"]  # fmt: skip
    assert cli.main(args) == 0
    figures = [p.name for p in tmp_path.iterdir() if p.suffix in (".png", ".pdf", ".svg")]
    assert figures and all(name.endswith(".svg") for name in figures)
    expected = (sweep_report._label("controller.lam1"), sweep_report._label("simulation.dt"))
    assert ("heatmap_settling", *expected) in labels, labels


def test_sweep_batch_size_sets_the_runs_per_part(tmp_path):
    path = tmp_path / "four.toml"
    path.write_text(
        f'name = "four"\nbase = "{PAPER}"\n[overrides]\n"simulation.t_end" = 0.5\n'
        '[[axes]]\npath = "delays"\nvalues = [0.1, 0.2, 0.3, 0.4]\n'
    )
    for size, parts in ((1, 4), (2, 2)):
        out = tmp_path / f"b{size}"
        p = flexsync("sweep", path, "--out", out, "--workers", "1", "--batch-size", size, "--json")
        assert p.returncode == 0, p.stderr
        assert json.loads(p.stdout)["done"] == 4
        assert len(list((out / "parts").glob("part-*.parquet"))) == parts


@pytest.mark.parametrize(
    "address, message",
    [
        ("not a url", "scheduler 'not a url': expected an address like tcp://HOST:PORT"),
        ("tcp://127.0.0.1:1", "cannot reach the Dask scheduler at tcp://127.0.0.1:1"),
    ],
)
def test_a_bad_scheduler_is_refused_before_anything_is_written(
    kill_sweep, tmp_path, capsys, address, message
):
    out = tmp_path / "s"
    assert cli.main(["sweep", str(kill_sweep), "--out", str(out), "--scheduler", address]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_damaged_part_is_named_with_the_remedy(failing, tmp_path, capsys):
    """sweep-report (like sweep) on a folder with a truncated part: exit 2, one message
    naming the part and what to do."""
    out, _ = failing
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    part = sorted((copy / "parts").glob("part-*.parquet"))[0]
    part.write_bytes(part.read_bytes()[:50])
    assert cli.main(["sweep-report", str(copy), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert f"{part}: unreadable part" in err and "delete it to redo its runs" in err


def test_settling_medians_count_unsettled_runs_as_longer():
    """Three of five runs settled at 150, 180 and 190 s, two never within 200 s: the
    median is 190 s (the runs that did not settle are longer), not 180 s; with three of
    five unsettled it is 'not settled'."""
    from flexsync.sweeps.table import censored_median

    nan = float("nan")
    assert censored_median([150.0, nan, 180.0, nan, 190.0]) == 190.0
    assert censored_median([150.0, nan, nan, nan, 190.0]) == float("inf")
    assert np.isnan(censored_median([]))


def test_the_sweep_table_summarises_plots_and_displays_itself(failing):
    _, ds = failing
    table = ds.flexsync
    assert table.status_counts() == {"diverged": 1, "invalid": 4, "success": 1}
    summary = table.summary()
    assert list(summary.index) == ["settling_time_s", "final_disagreement_rad",
                                   "peak_effort_Nm", "wall_s"]  # fmt: skip
    assert summary.loc["settling_time_s", "runs"] == 1  # the one success settles
    ok = ds["status"].values == "success"
    assert summary.loc["settling_time_s", "median"] == float(ds["settling_time_s"].values[ok][0])
    fig = table.plot("final_disagreement_rad")
    (ax,) = fig.axes
    assert ax.get_xlabel() == "simulation.dt" and len(ax.lines) == 2  # a line per lam1
    with pytest.raises(ValueError, match="metric must be one of"):
        table.plot("no such metric")
    html = table._repr_html_()
    assert "diverged 1" in html and "invalid 4" in html and "<svg" in html
