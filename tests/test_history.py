"""What the robots did before t = 0: the readings of the past, in the API and in files,
against exact and independent solutions."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from test_time_varying_order import OUTPUTS, T_END, reference_solution

import flexsync as fs
from flexsync import files, provenance
from flexsync.closedloop import ClosedLoop
from flexsync.solvers import reference
from flexsync.solvers.grid import make_grid


def _method_of_steps(history, y0, t_end: int):
    """y' = -y(t - 1) with y = history(t) for t < 0 and y(0) = y0, exactly: one
    antiderivative per unit interval."""
    t = sp.symbols("t")
    piece, start = history, sp.nsimplify(y0)
    pieces = []
    for k in range(t_end):
        prev = piece.subs(t, t - 1)  # y(t - 1) on [k, k + 1]
        new = start - sp.integrate(prev, (t, k, t))
        pieces.append(sp.lambdify(t, new, "numpy"))
        piece, start = new, new.subs(t, k + 1)
    return lambda x: np.array([pieces[min(int(v), t_end - 1)](v) for v in x], dtype=float)


@pytest.mark.parametrize("y0", [1.0, 2.0])  # continuous at 0, and a jump there
def test_a_history_that_is_not_constant_is_exact_to_fourth_order(y0):
    """y' = -y(t - 1), y = cos t before 0: the delayed solver reads the past from the
    history function; with y(0) = 2 the solution jumps at 0, a breakpoint like any."""
    t = sp.symbols("t")
    exact = _method_of_steps(sp.cos(t), y0, 4)
    lags = reference.Lags(delays=np.array([1.0]), components=np.array([[0]]))
    errors = []
    dts = (0.1, 0.05, 0.025)
    for dt in dts:
        grid = make_grid(4.0, dt, [1.0])
        traj = reference.integrate(lambda s, x, z: (-z[:, 0], None), np.array([y0]), grid,
                                   lags, lambda s, c: np.cos(s) * np.ones(c.shape))  # fmt: skip
        errors.append(np.abs(traj.states[:, 0] - exact(traj.times)).max())
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert slope > 3.8 and errors[-1] < 1e-8, errors


READINGS = {
    "rest": "rest",
    "model": "model",
    "a past state in motion": fs.PastState(q1=[0.3, 0.2, 0.1], dq1=0.05, q2=[0.32, 0.2, 0.1]),
}


Q1_0 = np.array([0.4363, 0.2618, 0.0873])  # the paper's initial angles


def _swinging(t):
    """A past in motion that ends 0.1 rad from the initial angles and 0.1 rad/s from
    rest (a jump at 0)."""
    return Q1_0 + 0.1 * np.cos(2 * t) + 0.05 * t, -0.2 * np.sin(2 * t) + 0.05


#: A past that varies in time (Python only).
SWINGING = fs.PastFunction(_swinging)


@functools.cache
def _reference(reading: str) -> np.ndarray:
    history = SWINGING if reading == "a past function of time" else READINGS[reading]
    return reference_solution(fs.paper_scenario(0.5, delays=[0.5, 0.4, 0.7], history=history))


@pytest.mark.parametrize("reading", [*READINGS, "a past function of time"])
@pytest.mark.parametrize("solver", ["rk4", "dp54", "ros34pw2"])
def test_the_closed_loop_under_each_reading_matches_an_independent_solution(reading, solver):
    """The compiled solvers read a past function from its samples (every dt, or every
    output spacing for the adaptive ones): measured 2.5e-11 (rk4, dt = 0.5 ms), 4.8e-12
    (dp54) and 1.1e-11 rad (ros34pw2, both at 1e-10) for the swinging past."""
    history = SWINGING if reading == "a past function of time" else READINGS[reading]
    sc = fs.paper_scenario(0.5, delays=[0.5, 0.4, 0.7], history=history)
    r = fs.simulate(sc, t_end=T_END, dt=5e-4, times=OUTPUTS, solver=solver, rtol=1e-10,
                    atol=1e-10)  # fmt: skip
    assert np.abs(r.q1[:, :, 0] - _reference(reading)).max() < 2e-9


def test_a_past_function_keeps_rk4_fourth_order_and_the_reference_agrees():
    """Measured 7.0e-9, 4.1e-10, 2.5e-11 rad at dt = 2, 1, 0.5 ms; the NumPy reference,
    which evaluates the function itself, 1.6e-15 rad from the compiled kernel, which
    interpolates its samples."""
    sc = fs.paper_scenario(0.5, delays=[0.5, 0.4, 0.7], history=SWINGING)
    dts = (2e-3, 1e-3, 5e-4)
    errors = []
    for dt in dts:
        r = fs.simulate(sc, t_end=T_END, dt=dt, times=OUTPUTS)
        errors.append(np.abs(r.q1[:, :, 0] - _reference("a past function of time")).max())
    assert np.polyfit(np.log(dts), np.log(errors), 1)[0] >= 3.8, errors
    short = dict(t_end=1.5, dt=1e-3)
    compiled = fs.simulate(sc, **short)
    ref = fs.simulate(sc, solver="rk4-reference", **short)
    assert np.abs(compiled.q1 - ref.q1).max() < 1e-12
    assert np.abs(compiled.q1 - fs.simulate(sc.replace(history="rest"), **short).q1).max() > 1e-3


def test_a_past_function_is_checked_and_stays_in_python():
    base = fs.paper_scenario(0.5)
    with pytest.raises(ValueError, match=r"history.q1"):
        fs.paper_scenario(0.5, history=fs.PastFunction(lambda t: (np.zeros(4), 0.0)))
    with pytest.raises(ValueError, match=r"must return \(q1, dq1\) or \(q1, dq1, q2, dq2\)"):
        fs.paper_scenario(0.5, history=fs.PastFunction(lambda t: (0.1, 0.0, 0.0)))
    with pytest.raises(TypeError, match="must be callable"):
        fs.paper_scenario(0.5, history=fs.PastFunction(0.3))
    still = base.replace(history=fs.PastFunction(lambda t: (Q1_0, 0.05)))  # but moving
    with pytest.raises(ValueError, match="rate is not the derivative of its angle: at t = "):
        fs.simulate(still, t_end=1.0)
    sc = base.replace(history=SWINGING)
    with pytest.raises(TypeError, match="PastFunction"):
        files.dumps(sc, simulation={"t_end": 1.0})
    attrs = fs.simulate(sc, t_end=0.5).to_xarray().attrs
    with pytest.raises(ValueError, match="a scenario file cannot describe .*PastFunction"):
        provenance.rerun_text(attrs, "swinging.nc")
    arms = fs.arm_scenario().replace(history=fs.PastFunction(lambda t: (0.1, 0.0)))
    moved = fs.simulate(arms, t_end=0.05, dt=1e-3)  # on the compiled arm kernel
    reference = fs.simulate(arms, t_end=0.05, dt=1e-3, solver="rk4-reference")
    still = fs.simulate(arms.replace(history="rest"), t_end=0.05, dt=1e-3)
    assert moved.ok and np.abs(moved.q1 - reference.q1).max() < 5e-12
    assert np.abs(moved.q1 - still.q1).max() > 1e-6


def test_the_readings_send_different_pasts_and_give_different_runs():
    runs = {}
    for name, h in READINGS.items():
        sc = fs.paper_scenario(0.5, history=h)
        runs[name] = fs.simulate(sc, t_end=5.0)
        jet = ClosedLoop.from_scenario(sc).past_jet[:, :, 0]
        if name == "rest":
            assert np.array_equal(jet[:, 0], sc.q1_0[:, 0]) and not jet[:, 1:].any()
        elif name == "model":  # gravity pulls the resting links: the model's acceleration
            assert np.array_equal(jet[:, :2], np.c_[sc.q1_0[:, 0], np.zeros(3)])
            assert np.all(jet[:, 2] < 0)
        else:
            assert np.allclose(jet[:, :2], [[0.3, 0.05], [0.2, 0.05], [0.1, 0.05]])
    assert not np.allclose(runs["rest"].q1, runs["model"].q1, atol=1e-6)
    assert np.array_equal(runs["rest"].q1, fs.simulate(fs.paper_scenario(0.5), t_end=5.0).q1)


def test_history_in_files_round_trips_and_bad_input_names_the_field():
    text = (Path(fs.__file__).parent / "examples" / "paper.toml").read_text()
    line = "q1_0 = [0.4363, 0.2618, 0.0873]"
    assert line in text and "[simulation]" in text
    forms = (
        text.replace(line, line + '\nhistory = "model"', 1),
        text.replace(
            "[simulation]", "[initial.history]\nq1 = [0.3, 0.2, 0.1]\ndq1 = 0.05\n\n[simulation]", 1
        ),  # fmt: skip
    )
    for doc, kind in zip(forms, (str, fs.PastState), strict=True):
        run = files.loads(doc)
        again = files.loads(run.to_toml())
        assert isinstance(run.scenario.history, kind)
        assert isinstance(again.scenario.history, kind)
        a = fs.simulate(run.scenario, t_end=2.0)
        b = fs.simulate(again.scenario, t_end=2.0)
        assert np.array_equal(a.q1, b.q1)
    bad = text.replace(line, line + '\nhistory = "past"', 1)
    with pytest.raises(files.ScenarioFileError, match='initial.history: expected "rest" or '
                       '"model", got "past"'):  # fmt: skip
        files.loads(bad)
