"""simulate() at the boundary: argument validation, divergence, results and files."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import flexsync as fs
from flexsync import metrics
from flexsync.result import VARIABLES


def test_public_contract_of_the_readme_example():
    sc = fs.paper_scenario(delay=0.5)
    res = fs.simulate(sc, t_end=2.0, dt=1e-3)
    assert res.t.shape == (2001,) and res.q1.shape == (2001, 3, 1)
    assert res.scenario is sc and res.ok
    ds = res.to_xarray()
    assert ds["q1"].dims == ("time", "agent", "joint")
    assert ds["q1"].attrs["units"] == "rad" and ds["time"].attrs["units"] == "s"
    with pytest.raises(ValueError, match="read-only"):
        res.q1[0, 0, 0] = 1.0


def test_a_result_copies_what_it_is_given_unless_told_otherwise():
    res = fs.simulate(fs.paper_scenario(0.5), t_end=0.2, dt=1e-3)
    fields = {name: np.array(getattr(res, name)) for name in ("t", "q1", "dq1", "q2", "dq2",
              "q2d", "u", "e1", "eps", "controller_state", "identity")}  # fmt: skip
    copied = fs.Result(**fields)
    assert not np.shares_memory(copied.q1, fields["q1"]) and fields["q1"].flags.writeable
    taken = fs.Result(**fields, copy=False)
    assert taken.q1 is fields["q1"] and not fields["q1"].flags.writeable
    strided = fs.Result(**{**fields, "u": np.asfortranarray(fields["u"])}, copy=False)
    assert strided.u.flags.c_contiguous and np.array_equal(strided.u, fields["u"])
    for solver in ("rk4", "bs32"):  # the solvers hand over contiguous read-only records
        out = fs.simulate(fs.paper_scenario(0.5), t_end=0.2, dt=1e-3, solver=solver)
        for name in fields:
            arr = getattr(out, name)
            assert arr.flags.c_contiguous and not arr.flags.writeable, (solver, name)


def test_netcdf_and_csv_round_trip(tmp_path):
    res = fs.simulate(fs.paper_scenario(0.5), t_end=1.0, save_every=10)
    path = res.to_netcdf(tmp_path / "run.nc")
    back = fs.load_result(path)
    for name in ("t", "q1", "dq1", "q2", "dq2", "q2d", "u", "e1", "eps", "identity"):
        assert np.array_equal(getattr(back, name), getattr(res, name)), name
    assert back.stats["solver"] == "rk4"
    csv = res.to_csv(tmp_path / "run.csv")
    table = np.genfromtxt(csv, delimiter=",", names=True)
    assert table.size == res.t.size * 3
    assert {"time", "agent", "joint", "q1", "u", "eps_link", "eps_motor"} <= set(table.dtype.names)
    assert not list(tmp_path.glob("*.part"))
    with xr.open_dataset(path, engine="netcdf4") as ds:  # a plain NetCDF reader sees it too
        assert ds["q1"].dims == ("time", "agent", "joint")
        assert np.array_equal(ds["q1"].values, res.q1) and ds["q1"].attrs["units"] == "rad"


def test_load_result_refuses_files_that_are_not_results(tmp_path):
    res = fs.simulate(fs.paper_scenario(0.5), t_end=0.5, save_every=10)
    ds = res.to_xarray()
    other = tmp_path / "other.nc"
    xr.Dataset({"x": ("time", np.arange(3.0))}).to_netcdf(other)
    with pytest.raises(ValueError, match="not a flexsync result .* it lacks time, q1"):
        fs.load_result(other)
    swapped = tmp_path / "swapped.nc"
    ds.assign(q1=ds["q1"].transpose("agent", "time", "joint")).to_netcdf(swapped)
    with pytest.raises(ValueError, match=r"variable q1 has dims \('agent', 'time', 'joint'\)"):
        fs.load_result(swapped)


def test_result_checks_shapes_and_status():
    res = fs.simulate(fs.paper_scenario(0.5), t_end=0.5, save_every=10)
    arrays = {name: getattr(res, name) for name in ("t", *(v[0] for v in VARIABLES))}
    with pytest.raises(ValueError, match=r"Result.q1 must have dims \(time, agent, joint\)"):
        fs.Result(**{**arrays, "q1": res.q1[:2]})
    with pytest.raises(ValueError, match=r"Result.eps must have dims \(time, agent, side"):
        fs.Result(**{**arrays, "eps": res.eps[:, :2]})
    with pytest.raises(ValueError, match="Result.status must be one of"):
        fs.Result(**arrays, status="weird")


def test_output_decimation_keeps_every_kth_sample():
    sc = fs.paper_scenario(0.5)
    full = fs.simulate(sc, t_end=2.0)
    every = fs.simulate(sc, t_end=2.0, save_every=50)
    assert np.array_equal(every.t, full.t[::50])
    assert np.array_equal(every.q1, full.q1[::50])


def test_output_times_are_landed_on_or_interpolated():
    sc = fs.paper_scenario(0.5)
    full = fs.simulate(sc, t_end=4.0)
    on_grid = [0.0, 0.25, 1.0, 2.5, 4.0]  # nodes of the uniform grid: the same steps
    res = fs.simulate(sc, t_end=4.0, times=on_grid)
    assert np.array_equal(res.t, on_grid) and res.stats["t_end"] == 4.0
    idx = np.searchsorted(full.t, on_grid)
    assert np.array_equal(res.q1, full.q1[idx]) and np.array_equal(res.u, full.u[idx])
    off_grid = [0.0123, 0.5, 1.7071, 3.14159]  # extra nodes: RK4 lands on them
    res = fs.simulate(sc, t_end=4.0, times=off_grid)
    assert np.array_equal(res.t, off_grid) and res.stats["n_steps"] == 4000 + 3
    fine = fs.simulate(sc, t_end=4.0, dt=1e-4)
    q = np.array([np.interp(off_grid, fine.t, fine.q1[:, i, 0]) for i in range(3)]).T
    assert np.abs(res.q1[:, :, 0] - q).max() < 1e-7  # interpolation of the fine run
    ref = fs.simulate(sc, t_end=2.0, times=off_grid[:3], solver="rk4-reference")
    assert np.abs(ref.q1 - res.q1[:3]).max() < 1e-12
    # the adaptive solvers fill given times from the dense output of the same steps
    uniform = fs.simulate(sc, t_end=4.0, dt=0.25, solver="dp54")
    given = fs.simulate(sc, t_end=4.0, times=uniform.t[::2], solver="dp54")
    assert np.array_equal(given.q1, uniform.q1[::2])
    assert given.stats["n_steps"] == uniform.stats["n_steps"]


@pytest.mark.parametrize(
    "times, message",
    [
        ([0.5, 0.2], r"times must increase strictly: times\[1\] = 0.2 s follows 0.5 s"),
        ([0.1, 5.0], r"times\[1\] must be within \[0, t_end = 2\] s, got 5.0"),
        ([np.nan], r"times\[0\] must be within"),
        ([], "times must be a non-empty 1-D list"),
        ("soon", "times must be a list of numbers"),
    ],
)
@pytest.mark.parametrize("solver", ["rk4", "bs32"])
def test_bad_output_times_are_named(times, message, solver):
    with pytest.raises((ValueError, TypeError), match=message):
        fs.simulate(fs.paper_scenario(0.5), t_end=2.0, times=times, solver=solver)
    with pytest.raises(ValueError, match="not both"):
        fs.simulate(fs.paper_scenario(0.5), t_end=2.0, times=[1.0], save_every=2, solver=solver)


def test_divergence_names_time_and_agent():
    # dt = 0.05 s is beyond RK4's stability for the stiffest joint (spring mode 93.5 rad/s).
    sc = fs.paper_scenario(0.0)
    with pytest.raises(fs.SimulationError, match=r"diverged at t = [\d.]+ s: robot \d, joint 1"):
        fs.simulate(sc, t_end=10.0, dt=0.05)
    res = fs.simulate(sc, t_end=10.0, dt=0.05, throw=False)
    assert res.status == "diverged" and not res.ok
    assert res.t[-1] < 10.0 and np.all(np.isfinite(res.q1))
    assert "sqrt(K (1/I + 1/J)) is up to 93.5 rad/s" in res.message
    # the steps taken up to the failure, not the grid's 200
    assert res.stats["n_steps"] == round(float(res.message.split("t = ")[1].split(" s")[0]) / 0.05)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(t_end=0.0), ValueError, "t_end must be a finite number > 0, got 0"),
        (dict(t_end=1.0, dt=0.1), ValueError, r"dt must be <= the smallest nonzero delay"),
        (dict(t_end=1.0, dt=-1e-3), ValueError, "dt must be a finite number > 0"),
        (dict(t_end=1.0, solver="euler"), ValueError, "solver must be one of"),
        (dict(t_end=1.0, save_every=0), ValueError, "save_every must be an integer >= 1"),
        (dict(t_end=np.nan), ValueError, "t_end must be a finite number"),
        (dict(t_end="1"), TypeError, "t_end must be a number, got '1'"),
        (dict(t_end=True), TypeError, "t_end must be a number, got True"),
        (dict(t_end=1.0, save_every=True), TypeError, "save_every must be an integer >= 1"),
        (dict(t_end=1.0, blowup=-1.0), ValueError, "blowup must be a finite number > 0"),
        (dict(t_end=1.0, blowup=np.nan), ValueError, "blowup must be a finite number > 0"),
        (dict(t_end=1.0, blowup="big"), TypeError, "blowup must be a number, got 'big'"),
        (dict(t_end=1.0, dt=1e-12), ValueError, r"1e\+12 steps, more than 1e\+08"),
        (dict(t_end=1.0, dt=1e-12, solver="dp54"), ValueError, r"1e\+12 steps, more than"),
        (
            dict(t_end=1.0, solver="dp54", discontinuity_order=-1),
            ValueError,
            "discontinuity_order must be an integer >= 0, got -1",
        ),
        (
            dict(t_end=1.0, solver="bs32", discontinuity_order=1.5),
            TypeError,
            "discontinuity_order must be an integer >= 0, got 1.5",
        ),
    ],
)
def test_simulate_validates_its_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        fs.simulate(fs.paper_scenario(0.05), **kwargs)


def test_simulate_rejects_non_scenarios():
    with pytest.raises(TypeError, match="scenario must be a Scenario, got dict"):
        fs.simulate({}, t_end=1.0)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: fs.paper_scenario(0.5, proposition=1), "Proposition 1 assumes no delays"),
        (lambda: fs.paper_scenario(0.5, graph=fs.Graph.path(3)), "node 0 cannot be reached"),
        (lambda: fs.paper_scenario(0.5, graph=fs.Graph.cycle(4)), "graph has 4 nodes"),
        (lambda: fs.paper_scenario(0.5, q1_0=[0.1, 0.2]), "q1_0 must be a scalar, a per-agent"),
        (lambda: fs.paper_scenario(0.5, q1_0=[0.1, np.nan, 0.2]), "q1_0 must be finite"),
        (lambda: fs.paper_scenario(0.5, lam1=-1.0), "controller.lam1 must be > 0"),
        (lambda: fs.paper_scenario(0.5, kd2=[0.5, -0.5, 0.5]), "controller.kd2 must be >= 0"),
        (lambda: fs.paper_scenario(0.0, b1=0.5), "b1 must be 0 for Proposition 1"),
        (lambda: fs.paper_scenario(0.5, delays=-1.0), "delays must be >= 0"),
        (lambda: fs.paper_scenario(0.5, colour="red"), "unknown overrides \\['colour'\\]"),
        (lambda: fs.PaperController(realisation="three"), "realisation must be one of"),
        (lambda: fs.PaperController(motor_damping="x"), "motor_damping must be one of"),
        (
            lambda: fs.Robots.from_values(
                n_agents=2, inertia=[0.1, -0.1], gravity=1.0, motor_inertia=0.01, stiffness=10
            ),
            r"Robots.inertia\[agent 1, joint 0\] must be > 0, got -0.1",
        ),
        (
            lambda: fs.Robots.from_values(
                n_agents=2, inertia=[0.1, 0.2, 0.3], gravity=1, motor_inertia=1, stiffness=1
            ),
            "Robots.inertia must be a scalar, a per-agent array of length 2",
        ),
    ],
)
def test_scenario_validation_errors(build, message):
    with pytest.raises((ValueError, TypeError), match=message):
        build()


def test_proposition1_accepts_a_graph_with_only_a_spanning_tree():
    sc = fs.paper_scenario(0.0, graph=fs.Graph.path(3))
    assert sc.controller.b1 == 0 and fs.proposition1(lam1=1.5).connectivity == "spanning_tree"
    res = fs.simulate(sc, t_end=30.0, save_every=100)
    assert metrics.disagreement(res)[-1] < 1e-6


def test_metrics_on_a_known_run():
    res = fs.simulate(fs.paper_scenario(0.05), t_end=20.0, save_every=10)
    d = metrics.disagreement(res)
    ts = metrics.settling_time(res, 0.02)
    assert d[res.t >= ts].max() <= 0.02 * d[0]
    assert d[np.searchsorted(res.t, ts) - 1] > 0.02 * d[0]
    assert metrics.peak_effort(res).shape == (3,)
    assert np.all(metrics.rms_effort(res) <= metrics.peak_effort(res))
    summary = metrics.summary(res)
    assert summary["final_disagreement_rad"] == pytest.approx(d[-1])
    json.dumps(summary)
    long = fs.simulate(fs.paper_scenario(2.5), t_end=20.0, save_every=100)
    assert np.isnan(metrics.settling_time(long, 0.001))


def test_reproduce_command_writes_figures_and_summaries(tmp_path):
    out = tmp_path / "paper"
    done = subprocess.run(
        [sys.executable, "-m", "flexsync.cli", "reproduce", "--out", str(out), "--t-end", "6"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert str(out) in done.stdout
    for k in range(2, 7):
        assert len(list(out.glob(f"fig{k}_*.png"))) == 1
        assert len(list(out.glob(f"fig{k}_*.pdf"))) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"0", "0.05", "0.5", "2.5"}
    assert "| 0.5 |" in (out / "summary.md").read_text()


@pytest.mark.parametrize(
    "build, error, message",
    [
        (lambda: fs.ring_scenario(3, q1_range=(1,)), ValueError, r"q1_range must be a pair"),
        (lambda: fs.ring_scenario(3.0), TypeError, "n_agents must be an integer >= 1, got 3.0"),
        (lambda: fs.arm_scenario(3, delay_range=(1, 0.1)), ValueError, "low <= high"),
        (lambda: fs.paper_scenario("x"), TypeError, "delay must be a number, got 'x'"),
        (lambda: fs.paper_scenario(0.5, foo=1), TypeError, r"unknown overrides \['foo'\]"),
        (lambda: fs.paper_scenario(0.5, channels=5), TypeError, "channels must be a Channel"),
    ],
)
def test_presets_and_scenarios_name_the_bad_argument(build, error, message):
    with pytest.raises(error, match=message):
        build()


def test_a_zero_delay_channel_says_to_use_the_plain_delay():
    sc = fs.paper_scenario(0.5).replace(channels=fs.ConstantDelay(0.0))
    with pytest.raises(ValueError, match=r"channels\[0\] has a zero delay .* plain delay 0"):
        fs.simulate(sc, t_end=0.5)


def test_metrics_take_results_only():
    with pytest.raises(TypeError, match="metrics.summary takes a flexsync Result, got dict"):
        metrics.summary({})


def test_writing_into_a_missing_folder_names_the_folder(tmp_path):
    res = fs.simulate(fs.paper_scenario(0.5), t_end=0.1)
    with pytest.raises(FileNotFoundError, match="the folder .*missing does not exist"):
        res.to_netcdf(tmp_path / "missing" / "run.nc")


def test_disagreement_is_the_largest_spread_over_joints():
    # two joints whose spreads differ (joint 1 spreads 3x joint 0); independent value: ptp
    res = fs.simulate(fs.paper_scenario(0.5), t_end=0.1)
    twice = {name: np.concatenate([getattr(res, name)] * 2, axis=-1) for name, *_ in VARIABLES}
    twice["q1"] = np.concatenate([res.q1, 3.0 * res.q1], axis=-1)
    two = fs.Result(t=res.t, **twice)
    expected = np.ptp(twice["q1"], axis=1).max(axis=-1)
    np.testing.assert_array_equal(metrics.disagreement(two), expected)
    np.testing.assert_allclose(metrics.disagreement(two), 3 * metrics.disagreement(res))


def test_the_api_and_scenario_files_share_one_step_limit():
    """1.5e8 steps: refused by simulate and by file validation, each naming 1e+08."""
    from flexsync import files

    with pytest.raises(ValueError, match=r"1\.5e\+08 steps, more than 1e\+08"):
        fs.simulate(fs.paper_scenario(0.5), t_end=1.5e5, dt=1e-3)
    with pytest.raises(files.ScenarioFileError, match=r"1\.5e\+08 steps; at most 1e\+08"):
        files.load(Path(fs.__file__).parent / "examples" / "paper.toml",
                   overrides=["simulation.t_end=1.5e5"])  # fmt: skip


def test_absurd_magnitudes_are_refused():
    """blowup above 1e15 would let a diverging run end as 'success' (a loop grew to
    6e179 rad under blowup = 1e308); an initial state beyond blowup cannot start."""
    from flexsync import files

    with pytest.raises(ValueError, match=r"blowup must be <= 1e\+15 .* got 1e\+308"):
        fs.simulate(fs.paper_scenario(0.5), t_end=1.0, blowup=1e308)
    with pytest.raises(ValueError, match=r"scenario\.q1_0: 1e\+300 lies beyond blowup = 1e\+06"):
        fs.simulate(fs.paper_scenario(0.5, q1_0=[1e300, 0.0, 0.0]), t_end=1.0)
    paper = Path(fs.__file__).parent / "examples" / "paper.toml"
    with pytest.raises(files.ScenarioFileError, match="simulation.blowup"):
        files.load(paper, overrides=["simulation.blowup=1e308"])
