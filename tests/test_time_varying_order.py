"""Fourth order under time-varying delays: the RK4 grid lands on the breakpoints that
the channels' sender-time maps propagate, checked against an independent solution.

The reference is the method of steps with SciPy's DOP853 (rtol 1e-13): segments end
at every breakpoint (found here by root finding on each channel's ``timestamps``, up
to four channels deep, and at every switch and packet arrival) and are at most the
shortest delay long, so that what a segment receives is already solved, exactly, from
the dense output of the segments before it (its sender's jet from the state,
:func:`flexsync.closedloop.transmitted`); at a segment's end a channel is read from
the left.
"""

from __future__ import annotations

import bisect
import functools

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import flexsync as fs
from flexsync.closedloop import ClosedLoop, derivatives, transmitted
from flexsync.simulate import _grid

T_END = 6.0
DTS = (2e-3, 1e-3, 5e-4)
OUTPUTS = np.linspace(0.0, T_END, 61)


def _preimages(channel, point: float, t_end: float) -> list[float]:
    """Receiver times in (0, t_end] where ``channel``'s sender time reaches ``point``
    (a sign change of s(t) - point on a fine scan, refined by brentq)."""
    t = np.linspace(1e-9, t_end, 200_001)
    g = channel.timestamps(t) - point
    roots = []
    for k in np.flatnonzero((g[:-1] < 0) & (g[1:] >= 0)):
        gl = channel.timestamps(np.array([t[k + 1]]), left=True)[0] - point
        if gl < 0:  # s jumps over the point: it never arrives there
            continue
        roots.append(brentq(lambda x: float(channel.timestamps(np.array([x]))[0]) - point,
                            t[k], t[k + 1], xtol=1e-15))  # fmt: skip
    return roots


def reference_solution(scenario) -> np.ndarray:
    """q1 at :data:`OUTPUTS` by the method of steps (see the module's docstring)."""
    cl = ClosedLoop.from_scenario(scenario)
    given = scenario.channels or (None,) * scenario.delays.size
    channels = [c if c is not None else fs.ConstantDelay(d) for c, d in
                zip(given, scenario.delays, strict=True)]  # fmt: skip
    level = [0.0]
    for ch in channels:
        level.extend(ch.jumps(T_END))  # packets arrive: what is received jumps
        if isinstance(ch, fs.SwitchingDelay):  # s jumps or stops at a switch, and a
            for t, v in zip(ch.times[1:], ch.values[1:], strict=True):  # held s resumes
                level.append(t)  # where t - v catches up with it
                held = float(ch.timestamps(np.array([t]), left=True)[0])
                if held > t - v:
                    level.append(held + v)
    points = set(level)
    for _ in range(4):
        level = sorted({r for p in level for ch in set(channels) for r in _preimages(ch, p, T_END)})
        points.update(level)
    shortest = min(ch.min_delay(T_END) for ch in channels if ch.min_delay(T_END) > 0)
    edges = sorted(points | {T_END})
    bounds = [0.0]
    for e in edges:
        while e - bounds[-1] > shortest:
            bounds.append(bounds[-1] + shortest)
        if e > bounds[-1] + 1e-12:
            bounds.append(e)
    shape = cl.x0.shape
    starts, sols = [], []

    def state_at(s: float) -> np.ndarray:
        k = bisect.bisect_right(starts, s) - 1
        return sols[k](s).reshape(shape)

    end = [0.0]

    def rhs(t, y):
        received = np.empty((len(channels), 4, shape[2]))
        for e, ch in enumerate(channels):
            s = float(ch.timestamps(np.array([t]), left=t >= end[0])[0])
            sender = cl.senders[e]
            past = s < 0 or not sols  # s = 0 at the end of the first segment: from the left
            if past and cl.past is not None and np.isfinite(s):  # a past function
                received[e] = cl.past(s)[sender]
            else:
                received[e] = cl.past_jet[sender] if past else transmitted(cl, state_at(s))[sender]
        return derivatives(cl, y.reshape(shape), received)[0].reshape(-1)

    y = cl.x0.reshape(-1).astype(float)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        end[0] = b
        sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-13, atol=1e-14,
                        dense_output=True)  # fmt: skip
        starts.append(a)
        sols.append(sol.sol)
        y = sol.y[:, -1]
    return np.array([state_at(min(t, T_END))[:, 0, 0] for t in OUTPUTS])


def _slope(errors) -> float:
    return float(np.polyfit(np.log(DTS), np.log(errors), 1)[0])


CASES = {
    "sine delay on every channel": [fs.SineDelay(0.5, 0.2, 0.5)] * 3,
    "switches off the dt grid": [
        fs.SwitchingDelay((0.0, 1.2345678), (0.5, 0.3141592)),
        fs.SwitchingDelay((0.0, 0.9876543, 2.3456789), (0.45, 0.7, 0.35)),
        fs.SwitchingDelay((0.0, 1.7777777), (0.6, 0.4)),
    ],
    "a sine delay among constant delays": [fs.SineDelay(0.5, 0.2, 0.5), None, None],
    # Arrivals 0.1 k + 0.2 are output times too, some a rounding error apart.
    "lossy packets among constant delays": [
        fs.Sampled(rate=10.0, delay=0.2, loss=0.2, seed=1),
        None,
        fs.Sampled(rate=8.0, delay=0.3, seed=2),
    ],  # fmt: skip
}


def _scenario(case: str):
    return fs.paper_scenario(0.5, channels=CASES[case], delays=[0.5, 0.4, 0.7])


@functools.cache
def _reference(case: str) -> np.ndarray:
    return reference_solution(_scenario(case))


@pytest.mark.parametrize("case", list(CASES))
def test_rk4_keeps_fourth_order_under_time_varying_delays(case):
    """Before the propagated breakpoints were landed on: the sine delay's error at
    dt = 1 ms was 2.8e-8 rad (and its slope near 2); now 3e-10. Before a packet's
    arrival was kept over an output time a rounding error earlier: the lossy packets'
    error was 1.4e-5 rad at dt = 1 ms, first order in dt."""
    sc = _scenario(case)
    ref = _reference(case)
    errors = []
    for dt in DTS:
        r = fs.simulate(sc, t_end=T_END, dt=dt, times=OUTPUTS)
        errors.append(np.abs(r.q1[:, :, 0] - ref).max())
    assert _slope(errors) >= 3.8, errors
    assert errors[1] < 2e-9, errors


@pytest.mark.parametrize("solver", ["bs32", "dp54", "ros34pw2"])
@pytest.mark.parametrize("case", list(CASES))
def test_adaptive_solvers_meet_their_tolerance_under_time_varying_delays(case, solver):
    """The steps land on the same breakpoints as RK4's grid (switches, arrivals,
    releases, their propagations): within 1e-7 rad of the independent solution at
    tolerance 1e-8, and ten times closer at 1e-10."""
    errors = []
    for tol in (1e-8, 1e-10):
        r = fs.simulate(_scenario(case), t_end=T_END, times=OUTPUTS, solver=solver, rtol=tol,
                        atol=tol)  # fmt: skip
        errors.append(np.abs(r.q1[:, :, 0] - _reference(case)).max())
    assert errors[0] < 1e-7 and errors[1] < errors[0] / 10, errors


def test_propagated_breakpoints_are_on_the_grid():
    """The release of the sine delay (s(t*) = 0) and where t* arrives again."""
    ch = fs.SineDelay(0.5, 0.2, 0.5)
    sc = fs.paper_scenario(0.5, channels=[ch] * 3)
    grid = _grid(sc, T_END, 1e-3, 3, 1, "rk4")
    t1 = _preimages(ch, 0.0, T_END)[0]
    t2 = _preimages(ch, t1, T_END)[0]
    t3 = _preimages(ch, t2, T_END)[0]
    for t in (t1, t2, t3):
        assert np.abs(grid.times - t).min() < 1e-12
    assert np.allclose(ch.arrivals([0.0, t1, t2], T_END), [t1, t2, t3], rtol=0, atol=1e-14)
