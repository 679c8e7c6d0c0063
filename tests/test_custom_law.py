"""A user's controller, compiled: CustomController.law on every solver and in the
stability analysis, against the built-in laws it rewrites."""

import json
import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import flexsync as fs
from flexsync import metrics, stability
from flexsync.channels import SineDelay
from flexsync.controllers import CustomController
from flexsync.controllers.paper import motor_torque, reference_torque_jet
from flexsync.robots import link_acceleration, link_jerk

EXAMPLE = Path(__file__).parents[1] / "examples" / "custom_controller.py"
LAWS = runpy.run_path(str(EXAMPLE))
MyMotorPD, MyPaperLaw = LAWS["MyMotorPD"], LAWS["MyPaperLaw"]


class TwoStatePaperLaw(CustomController):
    """The paper's law in its two-state form (zeta, z), as a user's law of two states."""

    n_states = 2
    connectivity = "strong"
    gain_names = MyPaperLaw.gain_names

    def __init__(self, paper):
        for g in self.gain_names:
            setattr(self, g, getattr(paper, g))

    @staticmethod
    def law(x, c, e, model, g):
        zeta, z = c
        D, Bn, Mgl, J, K, B2n = model
        a1 = link_acceleration(x.q1, x.dq1, x.q2, D, Bn, Mgl, K)
        j1 = link_jerk(x.q1, x.dq1, a1, x.dq2, D, Bn, Mgl, K)
        ur, dur, ddur = reference_torque_jet(
            x.q1, x.dq1, a1, j1, e[0], e[1], e[2], e[3], D, Bn, Mgl, g.lam1, g.kd1, g.b1
        )
        dzeta = g.lam1 * e[0] - g.lam2 * x.q2
        q2d = ur / K - zeta + g.c_hat - g.lam2 * z
        dq2d = dur / K - dzeta - g.lam2 * q2d
        ddq2d = ddur / K - (g.lam1 * e[1] - g.lam2 * x.dq2) - g.lam2 * dq2d
        u, _ = motor_torque(x.q2, x.dq2, q2d, dq2d, ddq2d, ur, J, B2n, g.lam2, g.kd2, g.b2, False)
        return u, (dzeta, q2d)


def _twins(sc):
    paper = sc.controller
    return {
        "pd": (MyMotorPD(), fs.MotorPD()),
        "paper": (MyPaperLaw(**{g: getattr(paper, g) for g in MyPaperLaw.gain_names}), paper),
    }


def test_the_user_laws_equal_the_builtin_ones_bit_for_bit_on_compiled_rk4():
    sc = fs.paper_scenario(0.5)
    for mine, builtin in _twins(sc).values():
        a = fs.simulate(sc.replace(controller=mine), t_end=40.0)
        b = fs.simulate(sc.replace(controller=builtin), t_end=40.0)
        assert np.array_equal(a.q1, b.q1) and np.array_equal(a.q2, b.q2)
        assert np.array_equal(a.u, b.u) and np.array_equal(a.dq2, b.dq2)
        assert np.isnan(a.eps).all()  # signals the law does not define


def test_a_law_with_two_states_equals_the_builtin_two_state_realisation():
    import dataclasses

    sc = fs.paper_scenario(0.5)
    builtin = dataclasses.replace(sc.controller, realisation="two_state")
    a = fs.simulate(sc.replace(controller=TwoStatePaperLaw(sc.controller)), t_end=40.0)
    b = fs.simulate(sc.replace(controller=builtin), t_end=40.0)
    assert np.array_equal(a.q1, b.q1) and np.array_equal(a.u, b.u)
    assert np.array_equal(a.controller_state, b.controller_state)
    assert metrics.disagreement(a)[-1] < 1e-3


def test_the_compiled_law_agrees_with_the_reference_path():
    sc = fs.paper_scenario(0.5).replace(controller=_twins(fs.paper_scenario(0.5))["paper"][0])
    ref = fs.simulate(sc, t_end=2.0, solver="rk4-reference")
    fast = fs.simulate(sc, t_end=2.0)
    for name in ("q1", "dq1", "q2", "dq2", "u", "controller_state"):
        want, got = getattr(ref, name), getattr(fast, name)
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max(), name


@pytest.mark.parametrize("solver", ["dp54", "ros34pw2"])
def test_a_user_law_runs_on_the_adaptive_and_stiff_solvers(solver):
    sc = fs.paper_scenario(0.5)
    mine, builtin = _twins(sc)["pd"]
    a = fs.simulate(sc.replace(controller=mine), t_end=20.0, solver=solver)
    b = fs.simulate(sc.replace(controller=builtin), t_end=20.0, solver=solver)
    assert a.stats["n_rhs"] == b.stats["n_rhs"] and np.array_equal(a.q1, b.q1)


@pytest.mark.parametrize("solver", ["bs32", "dp54", "ros34pw2"])
def test_a_law_with_its_own_state_runs_on_the_adaptive_solvers(solver):
    """The paper's law as a user's law: its steps differ from the built-in's (the
    built-in also integrates eps1, eps2 for the identity check, and those rows enter
    the error norm), so the two agree to the tolerance, not bit for bit."""
    sc = fs.paper_scenario(0.5)
    mine, builtin = _twins(sc)["paper"]
    options = dict(t_end=20.0, solver=solver, rtol=1e-8, atol=1e-8)
    a = fs.simulate(sc.replace(controller=mine), **options)
    b = fs.simulate(sc.replace(controller=builtin), **options)
    assert np.abs(a.q1 - b.q1).max() < 1e-8  # measured: 1.8e-10 (bs32, ros34pw2)
    assert metrics.disagreement(a)[-1] < 1e-3


def test_a_user_law_runs_over_time_varying_channels():
    sine = [SineDelay(mean=0.5, amplitude=0.2, frequency=0.3)] + [None] * 2
    sc = fs.paper_scenario(0.5, channels=sine)
    mine, builtin = _twins(sc)["pd"]
    a = fs.simulate(sc.replace(controller=mine), t_end=10.0)
    b = fs.simulate(sc.replace(controller=builtin), t_end=10.0)
    assert np.array_equal(a.q1, b.q1)


@pytest.mark.slow
def test_a_user_law_runs_in_the_parallel_build():
    from flexsync.closedloop import ClosedLoop
    from flexsync.solvers import rk4
    from flexsync.solvers.grid import make_grid

    sc = fs.ring_scenario(40, delay=0.5)
    grid = make_grid(5.0, 1e-3, sc.delays)
    runs = [
        rk4.integrate(
            ClosedLoop.from_scenario(sc.replace(controller=c)), grid, blowup=1e6, parallel=True
        )  # fmt: skip
        for c in (MyMotorPD(), fs.MotorPD())
    ]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


@pytest.mark.parametrize("kind", ["pd", "paper"])
def test_the_certificate_of_a_user_law_equals_the_builtin_one(kind):
    sc = fs.paper_scenario(0.5)
    mine, builtin = _twins(sc)[kind]
    a = stability.analyse(sc.replace(controller=mine))
    b = stability.analyse(sc.replace(controller=builtin))
    assert a.rate == pytest.approx(b.rate, rel=1e-10)
    # and it is the rate a long simulation shows
    run = fs.simulate(sc.replace(controller=mine), t_end=60.0, save_every=10)
    assert metrics.decay_rate(run) == pytest.approx(a.rate, rel=0.01)


def test_a_realisation_without_a_unique_equilibrium_is_refused_clearly():
    sc = fs.paper_scenario(0.5)
    with pytest.raises(ValueError, match=r"\('c0', 'c1'\) .* is not unique"):
        stability.analyse(sc.replace(controller=TwoStatePaperLaw(sc.controller)))


def test_a_compiled_law_loads_from_the_cache_in_a_new_process(tmp_path):
    code = (
        "import logging, runpy, flexsync as fs\n"
        "logging.basicConfig(level=logging.INFO)\n"
        f"law = runpy.run_path({str(EXAMPLE)!r})['MyMotorPD']\n"
        "fs.simulate(fs.paper_scenario(0.5).replace(controller=law()), t_end=1.0)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    runs = [
        subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        for _ in range(2)
    ]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr
    assert "compiling the rk4-law-MyMotorPD-" in runs[0].stderr
    assert "compiling" not in runs[1].stderr


def _law(n_states=0, gain_names=(), law=None, static=True, **attrs):
    body = {"n_states": n_states, "gain_names": gain_names, **attrs}
    body["law"] = staticmethod(law) if static else law
    return type("Mine", (CustomController,), body)


_EIGHT = dict.fromkeys("abcdefgh", 1.0)


@pytest.mark.parametrize(
    "cls, error, message",
    [
        (_law(law=lambda x, c, e, m, g: 0.0), TypeError, r"Mine.law must return \(u, rates\)"),
        (_law(law=lambda x, c, e, m, g: (0.0, (1.0,))), ValueError, "returned 1 state rates"),
        (_law(law=lambda x, c, e, m, g: (np.nan, ())), ValueError, "u = nan"),
        (_law(3, law=lambda x, c, e, m, g: (0.0, c)), ValueError, "at most 2 states"),
        (_law(gain_names=("kp",), law=lambda x, c, e, m, g: (0.0, ())), AttributeError, "kp"),
        (_law(gain_names=tuple(_EIGHT), law=lambda *a: (0.0, ()), **_EIGHT), ValueError, "7"),
        (_law(law=lambda self, *a: (0.0, ()), static=False), TypeError, "must be a static method"),
        (_law(law=(lambda k: lambda *a: (k, ()))(1.0)), TypeError, "closes over k"),
    ],
)
def test_a_law_is_checked_where_it_is_declared(cls, error, message):
    with pytest.raises(error, match=message):
        fs.paper_scenario(0.5).replace(controller=cls())


def test_a_torque_only_controller_names_the_reference_solver():
    class Zero(CustomController):
        def torque(self, state, e, model, gains):
            return np.zeros_like(state["q1"]), None

    sc = fs.paper_scenario(0.5).replace(controller=Zero())
    with pytest.raises(ValueError, match="Zero writes torque .* solver='rk4-reference' only"):
        fs.simulate(sc, t_end=1.0)
    assert fs.simulate(sc, t_end=0.1, solver="rk4-reference").status == "success"


# ---------------------------------------------------------------------------
# Scenario files, compare and sweeps


def _law_file(folder: Path, name: str = "my_laws") -> Path:
    """A scenario file of the paper's network under ``MyMotorPD`` from ``name.py``."""
    (folder / f"{name}.py").write_text(EXAMPLE.read_text())
    text = (EXAMPLE.parent / "paper.toml").read_text()
    start, end = text.index("[controller]"), text.index("[initial]")
    table = (
        f'[controller]\ntype = "custom"\nmodule = "{name}"\nname = "MyMotorPD"\n'
        "kp = 2.0\nkd = [0.5, 0.6, 0.7]\n\n"
    )
    path = folder / "mine.toml"
    path.write_text(text[:start] + table + text[end:])
    return path


def test_a_scenario_file_names_a_law_in_its_folder_and_writes_it_back(tmp_path, monkeypatch):
    from flexsync import files

    path = _law_file(tmp_path)
    monkeypatch.chdir(tmp_path.parent)  # the module is found beside the file, not in the cwd
    run = files.load(path)
    ctrl = run.scenario.controller
    assert type(ctrl).__name__ == "MyMotorPD" and run.scenario.gains["kd"][:, 0].tolist() == [
        0.5,
        0.6,
        0.7,
    ]
    direct = fs.simulate(
        fs.paper_scenario(0.5).replace(controller=MyMotorPD(2.0, [0.5, 0.6, 0.7])), t_end=5.0
    )
    assert np.array_equal(run.simulate(t_end=5.0).q1, direct.q1)
    # written back with the module's file, it reruns from anywhere
    (tmp_path / "elsewhere").mkdir()
    again = tmp_path / "elsewhere" / "again.toml"
    again.write_text(run.to_toml())
    assert f'module = "{(tmp_path / "my_laws.py").resolve()}"' in again.read_text()
    assert np.array_equal(files.load(again).simulate(t_end=5.0).q1, direct.q1)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"module": "no_such_module"}, "cannot import 'no_such_module'"),
        ({"name": "Nothing"}, "has no 'Nothing'"),
        ({"name": "np"}, "must be a subclass of flexsync.controllers.CustomController"),
        ({"kq": 1.0}, "unexpected keyword argument 'kq'"),
        ({"kp": "stiff"}, "controller.kp"),
    ],
)
def test_a_scenario_files_law_is_checked_with_the_field_named(tmp_path, change, message):
    import tomllib

    from flexsync import files

    doc = tomllib.loads(_law_file(tmp_path).read_text())
    doc["controller"].update(change)
    with pytest.raises(files.ScenarioFileError, match=message):
        files.from_document(doc, source=str(tmp_path / "mine.toml"))


def test_compare_runs_a_files_law_under_its_class_name(tmp_path):
    from flexsync import cli, compare, files

    path = _law_file(tmp_path)
    assert cli.main(["compare", str(path), "--t-end", "5", "--out", str(tmp_path / "cmp")]) == 0
    rows = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert [r["controller"] for r in rows] == ["MyMotorPD", "paper", "rigid", "pd"]
    own = files.load(path).simulate(t_end=5.0)
    assert rows[0]["final_disagreement_rad"] == float(metrics.disagreement(own)[-1])
    assert list(compare.default_controllers(fs.paper_scenario(0.5))) == ["paper", "rigid", "pd"]


def test_a_sweep_of_a_files_law_runs_on_a_local_dask_cluster(tmp_path):
    pytest.importorskip("distributed")
    from flexsync import files
    from flexsync.sweeps import load_sweep, read_rows, run

    _law_file(tmp_path)
    (tmp_path / "sweep.toml").write_text(
        'format_version = 1\nname = "kp sweep"\nbase = "mine.toml"\n\n'
        '[overrides]\n"simulation.t_end" = 5.0\n"output.figures" = []\n\n'
        '[[axes]]\npath = "controller.kp"\nvalues = [1.0, 2.0]\n'
    )
    stats = run(load_sweep(tmp_path / "sweep.toml"), tmp_path / "out", workers=2)
    assert stats.complete and stats.statuses == {"success": 2}
    rows = read_rows(tmp_path / "out").sort_values("run")
    for kp, got in zip((1.0, 2.0), rows["final_disagreement_rad"], strict=True):
        res = files.load(tmp_path / "mine.toml", overrides={"controller.kp": kp}).simulate(
            t_end=5.0
        )
        assert got == float(metrics.disagreement(res)[-1])


def test_tune_designs_a_user_laws_gains_with_their_certificate():
    sc = fs.paper_scenario(0.5).replace(controller=MyMotorPD())
    delays = [0.25, 0.5, 1.0]
    result = fs.tune(sc, gains=("kp", "kd"), delays=delays,
                     bounds={"kp": (0.1, 5.0), "kd": (0.05, 5.0)}, simulation=False)  # fmt: skip
    assert result.worst_after > 2 * result.worst_before
    tuned = result.scenario
    assert type(tuned.controller) is MyMotorPD and tuned.controller.kp == result.gains["kp"]
    rates = [stability.analyse(tuned.replace(delays=t)).rate for t in delays]
    assert min(rates) == pytest.approx(result.worst_after, rel=1e-6)


class KinkedPD(MyMotorPD):
    """``MotorPD`` to first order at rest, written with ``abs``: the damping is
    ``kd (|q2' + 1| - 1)``, whose complex step is wrong (``abs`` of a complex number
    is its modulus)."""

    @staticmethod
    def law(x, c, e, model, gains):
        damping = gains.kd * (np.abs(x.dq2 + 1.0) - 1.0)
        return model.gravity * np.sin(x.q1) - gains.kp * e[0] - damping, ()


def test_a_law_that_is_not_complex_step_safe_is_caught_and_differenced():
    sc = fs.paper_scenario(0.5)
    with pytest.raises(ValueError, match="KinkedPD.law is not complex-step safe"):
        stability.analyse(sc.replace(controller=KinkedPD()))
    kinked = type("KinkedPD", (KinkedPD,), {"complex_step": False})
    rate = stability.analyse(sc.replace(controller=kinked())).rate
    exact = stability.analyse(sc.replace(controller=fs.MotorPD())).rate
    assert rate == pytest.approx(exact, rel=1e-9)  # measured: 6e-12


def test_a_torque_only_controller_has_its_certificate_too():
    from flexsync._validation import as_agent_joint_array

    class TorquePD(CustomController):
        packet = "motor"

        def resolve(self, n_agents, n_joints):
            shape = (n_agents, n_joints)
            return {
                g: as_agent_joint_array(v, g, shape=shape) for g, v in (("kp", 1.0), ("kd", 0.5))
            }

        def torque(self, state, e, model, gains):
            u = model.gravity_torque(state["q1"]) - gains["kp"] * e[0] - gains["kd"] * state["dq2"]
            return u, None

    sc = fs.paper_scenario(0.5)
    rate = stability.analyse(sc.replace(controller=TorquePD())).rate
    assert rate == pytest.approx(
        stability.analyse(sc.replace(controller=fs.MotorPD())).rate, rel=1e-10
    )
