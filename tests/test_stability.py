"""Tests of flexsync.stability: the linearisation against the nonlinear closed loop, the
predicted rates against simulated decay, the consensus mode, convergence in the degree."""

import dataclasses
import json

import numpy as np
import pytest

import flexsync
from flexsync import stability
from flexsync.robots import Robots, paper_robots
from flexsync.solvers import reference
from flexsync.solvers.grid import make_grid
from flexsync.spectrum import LinearDelaySystem, characteristic_roots
from flexsync.stability.roots import mode_disagreement

Q_C = 0.2618  # the mean initial link angle of Section V [rad]


def static_start(delay: float, offsets, **overrides):
    """The paper's network at rest near ``Q_C``: links at ``Q_C + offsets``, motors at the
    spring deflection that holds gravity, and ``c_hat = Q_C`` so that the controller
    starts (``sigma = 0``) at its equilibrium value."""
    plant, _ = paper_robots()
    q1 = Q_C + np.asarray(offsets, dtype=float)
    q2 = q1 + plant.gravity[:, 0] * np.sin(q1) / plant.stiffness[:, 0]
    return flexsync.paper_scenario(delay, proposition=2, q1_0=q1, q2_0=q2, c_hat=Q_C, **overrides)


def stacked(result) -> np.ndarray:
    """Simulated linear-state rows (q1, q1', q2, q2', sigma), shape (T, N, 5, n)."""
    return np.stack(
        [result.q1, result.dq1, result.q2, result.dq2, result.controller_state[:, :, 0]], axis=2
    )


def integrate_linear(system: LinearDelaySystem, x0: np.ndarray, t_end: float, save_every: int):
    """The linear DDE from the constant history ``x0``, by the package's reference RK4."""
    m, k = system.dim, system.delays.size
    lags = reference.Lags(delays=system.delays, components=np.tile(np.arange(m), (k, 1)))

    def f(t, x, z):
        return system.a0 @ x + sum(system.matrices[j] @ z[j] for j in range(k)), None

    grid = make_grid(t_end, 1e-3, system.delays, order=3, save_every=save_every)
    traj = reference.integrate(f, x0, grid, lags, lambda s, comps: x0[comps])
    return traj.times, traj.states


# ---------------------------------------------------------------------------
# (1) The linearisation against the nonlinear closed loop.


def test_linearisation_predicts_nonlinear_trajectory():
    """Nonlinear runs from eps-perturbations of the equilibrium against the linear DDE:
    the mismatch is second order (halves with eps); ignoring the delay is far off."""
    delay, t_end, offsets = 0.5, 6.0, np.array([1.0, 0.3, -1.0])
    system = stability.linearise(static_start(delay, 1e-3 * offsets), q_c=Q_C)
    x_eq = stability.equilibrium(static_start(delay, 1e-3 * offsets), q_c=Q_C)
    assert np.abs(x_eq[:, 4]).max() < 1e-14  # sigma(0) = 0 is the equilibrium value
    errors = []
    for eps in (1e-3, 5e-4):
        run = flexsync.simulate(static_start(delay, eps * offsets), t_end=t_end, save_every=10)
        deviation = stacked(run) - x_eq
        times, linear = integrate_linear(system, deviation[0].ravel(), t_end, 10)
        np.testing.assert_allclose(times, run.t, atol=1e-12)
        linear = linear.reshape(deviation.shape)
        assert np.ptp(linear[-1, :, 0]) < 1e-3 * np.ptp(linear[0, :, 0])  # it converges
        errors.append(np.abs(deviation - linear).max() / np.abs(linear).max())
    assert errors[0] < 3e-4
    assert 1.8 < errors[0] / errors[1] < 2.2
    # Negative check: the same Jacobians with the delay dropped do not predict the run.
    undelayed = LinearDelaySystem(
        system.a0 + system.matrices.sum(axis=0), [], np.zeros((0, system.dim, system.dim))
    )
    _, wrong = integrate_linear(undelayed, deviation[0].ravel(), t_end, 10)
    assert np.abs(deviation - wrong.reshape(deviation.shape)).max() > 0.1 * np.abs(linear).max()


def test_equilibrium_is_at_rest_and_holds_gravity():
    scenario = flexsync.paper_scenario(0.5)
    x = stability.equilibrium(scenario, q_c=0.3)
    plant, _ = paper_robots()
    np.testing.assert_allclose(x[:, 0], 0.3)
    np.testing.assert_allclose(x[:, [1, 3]], 0.0)
    spring = plant.stiffness * (x[:, 2] - x[:, 0])
    np.testing.assert_allclose(spring, plant.gravity * np.sin(0.3), rtol=1e-13)


# ---------------------------------------------------------------------------
# (2) Predicted rate against the decay of the simulated disagreement.

# delay [s] -> (run length [s], fit window of the disagreement [rad])
DECAY_RUNS = {
    0.0: (30.0, (1e-10, 1e-3)),
    0.05: (30.0, (1e-10, 1e-3)),
    0.5: (30.0, (1e-10, 1e-3)),
    2.5: (400.0, (1e-10, 1e-3)),
    5.0: (600.0, (1e-10, 1e-2)),
}


@pytest.mark.parametrize("delay", sorted(DECAY_RUNS))
def test_rate_matches_simulated_disagreement(delay):
    """Proposition 2 (b1 = 0.5) at every delay, 0 included; runs decimated to 0.01 s."""
    t_end, (low, high) = DECAY_RUNS[delay]
    scenario = flexsync.paper_scenario(delay, proposition=2)
    run = flexsync.simulate(scenario, t_end=t_end, dt=1e-3, save_every=10)
    spread = np.ptp(run.q1, axis=1).max(axis=-1)
    inside = np.flatnonzero((spread > low) & (spread < high) & (run.t > 1.0))
    window = slice(inside[0], inside[-1] + 1)
    assert run.t[window][-1] - run.t[window][0] > 10.0
    fitted = -np.polyfit(run.t[window], np.log(spread[window]), 1)[0]
    report = stability.analyse(scenario)
    # The simulation is the independent route (time stepping, not the spectrum):
    # measured within 0.08 %.
    assert report.rate == pytest.approx(fitted, rel=2e-3)
    if delay == 2.5:  # the design note's independent solver pair: "about 0.065 1/s"
        assert report.rate == pytest.approx(0.065, rel=0.01)
    assert report.settling_time == pytest.approx(np.log(50.0) / report.rate)


def test_rate_with_a_different_delay_per_channel():
    """Three distinct delays (three delayed matrices): the same check against simulation."""
    scenario = flexsync.paper_scenario(0.5, delays=[0.3, 0.8, 1.7])
    report = stability.analyse(scenario)
    assert report.delays.tolist() == [0.3, 0.8, 1.7]
    run = flexsync.simulate(scenario, t_end=45.0, dt=1e-3, save_every=10)
    spread = np.ptp(run.q1, axis=1).max(axis=-1)
    inside = np.flatnonzero((spread > 1e-10) & (spread < 1e-3))
    window = slice(inside[0], inside[-1] + 1)
    fitted = -np.polyfit(run.t[window], np.log(spread[window]), 1)[0]
    assert report.rate == pytest.approx(fitted, rel=0.01)


def test_hidden_motor_filter_modes_do_not_set_the_rate():
    """Without delay the abscissa is -min(Lambda_2) = -0.5 (the motor filter, which moves
    no link), while the disagreement converges at 1.16 1/s."""
    report = stability.analyse(flexsync.paper_scenario(0.0, proposition=2))
    np.testing.assert_allclose(np.sort(report.hidden_roots.real), [-3.0, -3.0, -0.5], atol=1e-12)
    assert report.abscissa == pytest.approx(-0.5, abs=1e-12)
    assert report.rate == pytest.approx(1.16207, abs=1e-5)
    assert report.disagreement_share[report.kind == "hidden"].max() < 1e-12


# ---------------------------------------------------------------------------
# (3) The consensus mode.


@pytest.mark.parametrize("delay", [0.0, 0.5, 2.5])
def test_consensus_zero_root_is_found_and_set_aside(delay):
    report = stability.analyse(flexsync.paper_scenario(delay, proposition=2))
    assert report.consensus_roots.size == 1
    assert abs(report.consensus_roots[0]) < 1e-12
    assert report.consensus_residual < 1e-14
    assert report.kind[0] == "consensus" and report.roots[0] == report.consensus_roots[0]
    assert report.abscissa < 0 and report.stable
    assert report.rate > 0


def test_one_consensus_mode_per_joint():
    """Two decoupled joints per robot: two zero roots, one per joint."""
    common = dict(n_agents=3, n_joints=2, inertia=[0.05, 0.031, 0.062], gravity=[1.2, 0.8, 1.6])
    robots = Robots.from_values(motor_inertia=0.006, stiffness=[46.5, 31.0, 62.0], **common)
    scenario = flexsync.Scenario(
        plant=robots,
        graph=flexsync.Graph.cycle(3),
        controller=flexsync.proposition2(lam1=1.5, lam2=3.0, kd1=0.25, kd2=0.5, b1=0.5),
        q1_0=[[0.4, -0.1], [0.2, 0.0], [0.1, 0.3]],
        delays=0.0,
    )
    report = stability.analyse(scenario)
    assert report.consensus_roots.size == 2
    assert np.abs(report.consensus_roots).max() < 1e-12
    assert report.consensus_residual < 1e-14


def test_missing_consensus_mode_warns():
    """A zero_tol smaller than the zero root's rounding sees no consensus mode: warned."""
    with pytest.warns(RuntimeWarning, match="consensus mode"):
        stability.analyse(flexsync.paper_scenario(0.0, proposition=2), zero_tol=1e-30)


# ---------------------------------------------------------------------------
# (4) Convergence in the discretisation degree.


@pytest.mark.parametrize("delay", [0.5, 5.0])
def test_roots_converge_in_degree(delay):
    """Unpolished collocation roots converge to the polished ones as the degree grows;
    at degree 30 (the base of the adaptive ladder, which solves from 45 on) the 10
    rightmost are resolved to 1e-10 before Newton."""
    scenario = flexsync.paper_scenario(delay, proposition=2)
    reference_report = stability.analyse(scenario, degree=60)
    exact = reference_report.roots[reference_report.kind != "consensus"][:10]
    system = stability.linearise(scenario)

    def error(degree):
        raw = characteristic_roots(system, degree=degree, refine=False).roots
        return max(np.min(np.abs(raw - z)) / (1 + abs(z)) for z in exact)

    errors = [error(d) for d in (8, 12, 16, 20, 30)]
    assert all(b < a for a, b in zip(errors[:3], errors[1:4], strict=True))
    assert errors[0] > 1e-3  # a coarse degree is visibly off: the test can fail
    assert errors[-1] < 1e-10
    assert stability.default_degree(delay) == 45
    for degree in (14, 20, 30):
        report = stability.analyse(scenario, degree=degree)
        assert report.rate == pytest.approx(reference_report.rate, rel=1e-10)
    report = stability.analyse(scenario)  # adaptive: 45, its roots within what 30 resolves
    assert report.degree == 45 and report.rate == pytest.approx(reference_report.rate, rel=1e-10)
    assert abs(report.dominant_root) * delay <= 1.4 * (30 - 18)


def mismatched_motor(delay: float):
    """Nominal motor inertia 0.3 J and a small K_d2: stable without delay, not for all."""
    _, model = paper_robots()
    model = model.replace(motor_inertia=0.3 * model.motor_inertia)
    return flexsync.paper_scenario(delay, proposition=2, kd2=0.11, model=model)


def motor_speed_growth(scenario, t_end: float, start: float) -> float:
    """Growth rate [1/s] of the per-second peak motor speed over ``[start, t_end]``."""
    run = flexsync.simulate(scenario, t_end=t_end, dt=1e-3, save_every=10, throw=False)
    speed = np.abs(run.dq2).max(axis=(1, 2))[:-1].reshape(-1, 100).max(axis=1)
    seconds = np.arange(speed.size)
    window = slice(int(start), int(t_end))
    return np.polyfit(seconds[window], np.log(speed[window]), 1)[0]


def test_adaptive_degree_finds_a_fast_unstable_root():
    """At 0.6 s the mismatched motor loop is unstable at 94 rad/s (|lam| T ~ 56): degree
    30 alone misses it; the adaptive default finds it at 45, beyond what 30 resolves,
    climbs until it lies within what the degree before resolves (68 -> 102), and a
    simulation grows at its rate."""
    scenario = mismatched_motor(0.6)
    assert stability.analyse(scenario, degree=30).abscissa < 0
    assert stability.analyse(scenario, degree=45).abscissa > 0
    report = stability.analyse(scenario)
    assert report.degree == 102 and 1.4 * (68 - 18) / 0.6 > 94 > 1.4 * (45 - 18) / 0.6
    assert report.abscissa == pytest.approx(0.042835, rel=1e-4)
    assert report.frequency == pytest.approx(93.82, rel=1e-3)
    assert motor_speed_growth(scenario, 120.0, 40.0) == pytest.approx(report.abscissa, rel=0.02)


def test_adaptive_ladder_warns_when_it_ends_unresolved(monkeypatch):
    """Capped at 68, the ladder cannot bring the mismatched motor's 94 rad/s pair within
    what the degree before resolves (63 rad/s at 45): the report is degree 68's, with
    a warning that gives both frequencies."""
    from flexsync.stability import report as report_module

    monkeypatch.setattr(report_module, "DEGREE_CAP", 68)
    with pytest.warns(RuntimeWarning, match=r"lie at \|lam\| = 93.8 rad/s, beyond the 63 rad/s"):
        report = stability.analyse(mismatched_motor(0.6))
    assert report.degree == 68 and report.abscissa == pytest.approx(0.042835, rel=1e-4)


def test_adaptive_ladder_stopped_at_its_base_by_the_dense_limit(monkeypatch):
    """Where the dense solver's size limit leaves only degree 30 on the ladder, the
    adaptive default solves there (no finer degree to climb to) and still gives the
    paper network's rate."""
    from flexsync.stability import report as report_module
    from flexsync.stability.roots import collocation_size

    reference = stability.analyse(flexsync.paper_scenario(2.5))
    system = stability.linearise(flexsync.paper_scenario(2.5), sparse=True)
    monkeypatch.setattr(report_module, "DENSE_MAX", collocation_size(system, 30))
    report = stability.analyse(flexsync.paper_scenario(2.5))
    assert report.degree == 30 and report.rate == pytest.approx(reference.rate, rel=1e-10)
    checked = stability.analyse(flexsync.paper_scenario(2.5), degree=30, check_degree=True)
    assert np.isnan(checked.degree_change)  # nothing finer within the limit


def test_check_degree_compares_with_one_and_a_half_times_the_degree():
    """An explicit degree with ``check_degree`` is compared with 1.5 times it: the
    paper's network agrees to rounding; the mismatched motor at 0.6 s moves (45 finds
    the unstable pair that 30 misses), with a warning that names both degrees."""
    checked = stability.analyse(flexsync.paper_scenario(2.5), degree=30, check_degree=True)
    assert checked.degree == 30 and checked.degree_change < 1e-9
    assert np.isnan(stability.analyse(flexsync.paper_scenario(2.5), degree=30).degree_change)
    with pytest.warns(RuntimeWarning, match="between collocation degrees 30 and 45"):
        moved = stability.analyse(mismatched_motor(0.6), degree=30, check_degree=True)
    assert moved.abscissa < 0 < moved.degree_change


@pytest.mark.slow
def test_root_beyond_the_adaptive_window_needs_an_explicit_degree():
    """The documented limitation: at 1 s the unstable pair (94 rad/s, |lam| T ~ 94) lies
    beyond what degree 45 finds; degree 150 finds it."""
    scenario = mismatched_motor(1.0)
    default = stability.analyse(scenario)
    assert default.abscissa < 0 and default.resolved_frequency < 94
    report = stability.analyse(scenario, degree=150, solver="dense")
    assert report.abscissa == pytest.approx(0.0326, abs=1e-3)


# ---------------------------------------------------------------------------
# Realisations, solvers, large networks, gravity.


def test_two_state_realisation_has_the_same_spectrum():
    scenario = flexsync.paper_scenario(0.5)
    two_state = dataclasses.replace(scenario.controller, realisation="two_state")
    sigma = stability.analyse(scenario, degree=30)
    two = stability.analyse(scenario.replace(controller=two_state), degree=30)
    np.testing.assert_allclose(two.roots[:20], sigma.roots[:20], atol=1e-10)


def test_sparse_solver_matches_dense():
    scenario = flexsync.ring_scenario(5, delay=0.5)
    dense = stability.analyse(scenario, solver="dense", degree=30)
    sparse = stability.analyse(scenario, solver="sparse", n_roots=12, degree=30)
    assert sparse.rate == pytest.approx(dense.rate, rel=1e-10)
    inside = sparse.roots[sparse.roots.real > dense.roots[-1].real]
    assert inside.size >= 5
    for z in inside:
        assert np.min(np.abs(dense.roots - z)) < 1e-9 * (1 + abs(z))


def test_ring_of_1000_robots_against_its_fourier_modes():
    """Sparse path on 5000 states; the rightmost roots are those of the 10 x 10 real system
    of Fourier modes k = +-1 of the circulant network (an independent dense solve)."""
    n, delay = 1000, 0.5
    scenario = flexsync.ring_scenario(n, delay=delay)
    report = stability.analyse(scenario, q_c=0.25, n_roots=8, degree=20)
    assert report.dim == 5 * n and report.consensus_roots.size == 1
    assert report.residuals.max() < 1e-12
    sys3 = stability.linearise(flexsync.ring_scenario(3, delay=delay), q_c=0.25, sparse=True)
    own = sys3.a0.toarray()[:5, :5]  # agent 0's own block (same for every agent)
    heard = sys3.matrices[0].toarray()[5:10, :5]  # agent 1 hears agent 0
    w = np.exp(-2j * np.pi / n) * heard
    a0 = np.kron(np.eye(2), own)
    a1 = np.block([[w.real, -w.imag], [w.imag, w.real]])
    modes = characteristic_roots(LinearDelaySystem(a0, [delay], [a1]), degree=30).roots
    assert report.dominant_root.real == pytest.approx(modes[0].real, rel=1e-6)
    assert report.frequency == pytest.approx(abs(modes[0].imag), rel=1e-8)
    assert report.rate == pytest.approx(1.28877e-5, rel=1e-4)


def test_spectrum_depends_on_q_c_only_through_gravity():
    plant, model = paper_robots()
    weightless = dict(
        plant=plant.replace(gravity=np.zeros((3, 1))), model=model.replace(gravity=np.zeros((3, 1)))
    )
    rates = {}
    for label, extra in (("gravity", {}), ("weightless", weightless)):
        scenario = flexsync.paper_scenario(0.5, **extra)
        a, b = (stability.analyse(scenario, q_c=q, degree=30) for q in (0.0, 1.2))
        rates[label] = abs(a.rate - b.rate) / a.rate
    assert rates["weightless"] < 1e-12
    assert rates["gravity"] > 1e-7


# ---------------------------------------------------------------------------
# Sweeps and the report folder.


def test_rate_against_delay_agrees_with_rebuilt_scenarios():
    delays = [0.0, 0.5, 2.5]
    chart = stability.rate_against_delay(flexsync.paper_scenario(0.0, proposition=2), delays)
    for t, rate in zip(delays, chart, strict=True):
        scenario = flexsync.paper_scenario(t, proposition=2)
        assert rate == pytest.approx(stability.analyse(scenario).rate, rel=1e-10)
    assert np.all(np.diff(chart[1:]) < 0)


def test_paper_network_has_no_delay_margin():
    """Proposition 2 keeps the linearised consensus for every delay up to 20 s."""
    scenario = flexsync.paper_scenario(0.5)
    assert stability.delay_margin(scenario, t_max=20.0, n_scan=4) is None
    assert stability.rate_against_delay(scenario, [20.0])[0] > 0


def test_delay_margin_is_confirmed_by_simulation():
    """The mismatched motor loop loses stability at 0.0153 s (its 94 rad/s pair crosses):
    simulations decay at 0.8 times the margin and grow, at the predicted rate, at 1.2."""
    margin = stability.delay_margin(mismatched_motor(0.0), t_max=0.05, n_scan=10, degree=20)
    assert margin == pytest.approx(0.015268, rel=1e-4)
    below, above = stability.rate_against_delay(
        mismatched_motor(0.0), [0.99 * margin, 1.01 * margin], quantity="abscissa"
    )
    assert below < 0 < above
    assert motor_speed_growth(mismatched_motor(0.8 * margin), 30.0, 15.0) < 0
    unstable = mismatched_motor(1.2 * margin)
    predicted = stability.analyse(unstable).abscissa
    assert motor_speed_growth(unstable, 30.0, 15.0) == pytest.approx(predicted, rel=0.1)


def test_gain_map_agrees_with_analyse():
    scenario = flexsync.paper_scenario(0.5)
    table = stability.gain_map(
        scenario, gain_a="lam1", values_a=[1.0, 1.5], gain_b="b1", values_b=[0.0, 0.5], degree=30
    )
    assert table.shape == (2, 2)
    assert table[1, 1] == pytest.approx(stability.analyse(scenario).rate, rel=1e-10)  # degree 45
    other = flexsync.paper_scenario(0.5, lam1=1.0, b1=0.0)
    assert table[0, 0] == pytest.approx(stability.analyse(other).rate, rel=1e-10)


def test_stability_report_writes_figures_and_summary(tmp_path):
    calls = []
    paths = stability.stability_report(
        flexsync.paper_scenario(0.5),
        delays="0:1:0.5",
        out_dir=tmp_path / "out",
        gains=("lam1", [1.0, 1.5], "b1", [0.0, 0.5]),
        degree=30,
        progress=lambda *call: calls.append(call),
    )
    # the scenario, 3 chart delays, the margin, 4 map points: in order, of 9
    assert [done for done, _, _ in calls] == list(range(9))
    assert {total for _, total, _ in calls} == {9}
    assert calls[2][2] == "chart: every delay 0.5 s (2 of 3)"
    assert calls[-1][2] == "gain map: lam1 = 1.5, b1 = 0.5"
    expected = {"spectrum", "rate", "gain_map"}
    assert set(paths) == {f"{k}_{e}" for k in expected for e in ("png", "pdf")} | {"summary_json"}
    for path in paths.values():
        assert path.exists() and path.stat().st_size > 0
    summary = json.loads(paths["summary_json"].read_text())
    assert summary["report"]["rate_per_s"] == pytest.approx(1.3938, rel=1e-4)
    assert summary["chart"]["delays_s"] == [0.0, 0.5, 1.0]
    assert summary["delay_margin_s"] is None
    assert np.shape(summary["gain_map"]["rate_per_s"]) == (2, 2)


def test_parse_delays():
    np.testing.assert_allclose(stability.parse_delays("0:5:0.05")[[0, 1, -1]], [0, 0.05, 5])
    assert stability.parse_delays("0:5:0.05").size == 101
    np.testing.assert_allclose(stability.parse_delays("0,0.5,2.5"), [0, 0.5, 2.5])
    np.testing.assert_allclose(stability.parse_delays("2.5"), [2.5])


def test_report_to_dict_is_json():
    report = stability.analyse(flexsync.paper_scenario(2.5))
    data = json.loads(json.dumps(report.to_dict()))
    assert data["rate_per_s"] == pytest.approx(0.0656253, rel=1e-6)
    assert data["settling_time_2pct_s"] == pytest.approx(np.log(50) / 0.0656253, rel=1e-6)
    assert "rate=0.0656" in repr(report)


# ---------------------------------------------------------------------------
# (5) Validation errors name the argument.

PAPER = flexsync.paper_scenario(0.5)


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda: stability.analyse(PAPER, degree=0), "degree"),
        (lambda: stability.analyse(PAPER, n_roots=-2), "n_roots"),
        (lambda: stability.analyse(PAPER, zero_tol=0.0), "zero_tol"),
        (lambda: stability.analyse(PAPER, settle=1.5), "settle"),
        (lambda: stability.analyse(PAPER, solver="qr"), "solver"),
        (lambda: stability.analyse(PAPER, q_c="median"), "q_c"),
        (lambda: stability.analyse(PAPER, q_c=[0.1, 0.2]), "q_c"),
        (lambda: stability.analyse(PAPER, q_c=float("nan")), "q_c"),
        (lambda: stability.analyse(flexsync.ring_scenario(70), degree=30), "n_roots"),
        (lambda: stability.rate_against_delay(PAPER, [0.5, -1.0]), "delays"),
        (lambda: stability.rate_against_delay(PAPER, []), "delays"),
        (lambda: stability.rate_against_delay(PAPER, [0.5], quantity="speed"), "quantity"),
        (lambda: stability.delay_margin(PAPER, t_max=0.0), "t_max"),
        (lambda: stability.delay_margin(PAPER, t_max=1.0, n_scan=0), "n_scan"),
        (lambda: stability.gain_map(PAPER, gain_a="zeta", values_a=[1], values_b=[1]), "gain_a"),
        (lambda: stability.gain_map(PAPER, gain_b="lam1", values_a=[1], values_b=[1]), "gain_b"),
        (lambda: stability.gain_map(PAPER, values_a=[1.0], values_b=[]), "values_b"),
        (lambda: stability.gain_map(PAPER, values_a=[np.inf], values_b=[0.5]), "values_a"),
        (lambda: stability.parse_delays("5:0:1"), "delays"),
        (lambda: stability.parse_delays("a,b"), "delays"),
        (lambda: stability.stability_report(PAPER, delays=[0.5], gains=("lam1",)), "gains"),
    ],
)
def test_validation_errors_name_the_argument(call, words):
    with pytest.raises(ValueError, match=words):
        call()


def test_type_errors_name_the_argument():
    with pytest.raises(TypeError, match="scenario"):
        stability.linearise("paper")
    with pytest.raises(TypeError, match="scenario"):
        stability.analyse(None)


def test_no_equilibrium_is_explained():
    """A nominal stiffness unlike the plant's: no consensus at q_c other than 0 or pi. At 0
    there is no zero root but a slow real one, unstable: the common angle drifts away (a
    simulation goes to pi), and at pi it is stable."""
    _, model = paper_robots()
    scenario = flexsync.paper_scenario(0.5, model=model.replace(stiffness=0.5 * model.stiffness))
    with pytest.raises(ValueError, match="no consensus equilibrium at q_c"):
        stability.linearise(scenario)
    with pytest.warns(RuntimeWarning, match="found 0 roots"):
        upright = stability.analyse(scenario, q_c=0.0, degree=30)
    assert 0 < upright.roots[0].real < 0.1 and upright.roots[0].imag == 0
    with pytest.warns(RuntimeWarning, match="found 0 roots"):
        hanging = stability.analyse(scenario, q_c=np.pi, degree=30)
    assert hanging.abscissa < 0
    run = flexsync.simulate(scenario, t_end=200.0, save_every=1000)
    np.testing.assert_allclose(run.q1[-1], np.pi, atol=1e-3)


def test_consensus_modes_and_common_motion_carry_no_disagreement():
    # share = |q1 - mean over agents| / |v|: the consensus root moves every link alike
    report = stability.analyse(flexsync.paper_scenario(0.5))
    assert report.disagreement_share[report.kind == "consensus"].max() < 1e-12
    v = np.zeros((3, 5, 1))
    v[:, 0], v[:, 2] = 1.0, 1.0  # all links and motors shifted together
    assert mode_disagreement(v.ravel(), v.shape) == 0.0
    v[:, 0, 0] = [1.0, -1.0, 0.0]
    assert np.isclose(mode_disagreement(v.ravel(), v.shape), np.sqrt(2.0) / np.linalg.norm(v))


def test_the_default_gain_map_is_centred_on_the_scenarios_gains():
    """Its grid holds the scenario's own lam1 and b1 (b1 = 0.5 fell on a cell border)
    and its axes read as the paper writes them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from flexsync.stability import figures

    sc = flexsync.paper_scenario(0.5)
    gain_a, values_a, gain_b, values_b = figures._resolve_gain_grid(sc, None)
    assert (gain_a, gain_b) == ("lam1", "b1") and values_a.size * values_b.size >= 30
    assert np.isclose(values_a, 1.5, rtol=0, atol=1e-12).sum() == 1
    assert np.isclose(values_b, 0.5, rtol=0, atol=1e-12).sum() == 1
    fig, ax = plt.subplots()
    figures.plot_gain_map(values_a, values_b, np.ones((6, 5)), gain_a, gain_b, ax)
    assert (ax.get_ylabel(), ax.get_xlabel()) == (r"$\lambda_1$", r"$b_1$")
    plt.close(fig)


def test_collocation_on_the_delayed_outputs_has_the_full_collocations_roots():
    """The collocation keeps the history of the delayed outputs ``y = C x`` only (two per
    agent: the link jet spans two directions), size ``m + p N``; its eigenvalues include
    the full collocation's trusted ones (:mod:`flexsync.spectrum`, size ``m (N + 1)``),
    and the roots the analysis keeps from it are those polished."""
    import scipy.linalg

    from flexsync.stability.linearisation import linearisation
    from flexsync.stability.roots import collocation, collocation_size, rightmost_roots

    scenario = flexsync.paper_scenario(0.5, delays=[0.3, 0.7, 1.1])
    system = linearisation(scenario).system()
    outputs = system.delayed_outputs
    assert outputs.shape == (6, 15)
    np.testing.assert_allclose((outputs @ outputs.T).toarray(), np.eye(6), atol=1e-14)
    for a in system.matrices:  # the delayed terms read y only
        a = a.toarray()
        assert np.abs(a - a @ outputs.T @ outputs).max() < 1e-12 * np.abs(a).max()
    for degree in (30, 45):
        history = (outputs, (outputs.T,))
        reduced = scipy.linalg.eigvals(collocation(system, degree, history).toarray())
        full = characteristic_roots(system.to_dense(), degree=degree, refine=False).roots[:30]
        gap = np.abs(full[:, None] - reduced[None, :]).min(axis=1)
        # measured: 1.2e-12 (degree 30), 2.9e-12 (45); polished: 1.6e-13, 1.4e-13
        assert gap.max() < 1e-9 * (1 + np.abs(full).max())
        polished = characteristic_roots(system.to_dense(), degree=degree).roots[:20]
        kept = rightmost_roots(system, degree, 30, "dense")[0]  # on the link jets
        gap = np.abs(polished[:, None] - kept[None, :]).min(axis=1)
        assert gap.max() < 1e-11 * (1 + np.abs(polished).max())
    assert collocation_size(system, 30) == 15 + 3 * 30  # one history per link


def test_collocation_on_the_link_jets_keeps_one_history_per_link():
    """The link angle is a flat output of a flexible joint: its jet (angle and three
    derivatives) gives the whole physical state, so the collocation keeps one history
    per link (3 for the paper's network instead of 6 delayed outputs, 12 for the six
    two-link arms instead of 36). The delayed terms read the past through it exactly,
    its eigenvalues are the full collocation's, and the polished roots are those of
    the delayed outputs' collocation."""
    import scipy.linalg

    from flexsync.stability import roots
    from flexsync.stability.linearisation import linearisation
    from flexsync.stability.roots import collocation, history, trusted_roots

    system = linearisation(flexsync.paper_scenario(0.5, delays=[0.3, 0.7, 1.1])).system()
    c, reads = history(system, 45)
    assert c.shape == (3, 15) and len(reads) == 4
    chain = [c]
    for _ in range(3):
        chain.append(chain[-1] @ system.a0)
    through = sum(r @ k for r, k in zip(reads, chain, strict=True))
    for a in system.matrices:  # A_k x = A_k sum_j R_j y^(j) for every past state x
        a = a.toarray()
        assert np.abs(a @ through.toarray() - a).max() < 1e-12 * np.abs(a).max()
    jets = scipy.linalg.eigvals(collocation(system, 45).toarray())
    full = characteristic_roots(system.to_dense(), degree=45, refine=False).roots[:30]
    # measured: 2.7e-11
    assert np.abs(full[:, None] - jets[None, :]).min(axis=1).max() < 1e-9 * np.abs(full).max()
    outputs = system.delayed_outputs

    def polished(on):
        values = roots.dense_eigenvalues(collocation(system, 45, on, dense=True))
        return trusted_roots(system.to_dense(), values, 30)[0]

    np.testing.assert_allclose(polished(None), polished((outputs, (outputs.T,))), atol=1e-11)
    arms = linearisation(flexsync.arm_scenario(model_error=0.2, lam1=1.5)).system()
    assert history(arms, 45)[0].shape == (12, 60) and arms.delayed_outputs.shape == (36, 60)


def test_link_jets_give_way_to_the_delayed_outputs_where_they_would_not_serve():
    """Short delays: the third derivative at 0.05 s weighs the node values so much that
    rounding would move the consensus root by about 5e-7 (estimated; forced onto the
    jets it moves by 7e-7, against 1e-11 on the delayed outputs), above the 1e-8 allowed:
    the delayed outputs are kept. A delayed term that reads a controller state: no link
    jets."""
    import scipy.sparse

    from flexsync.stability import roots
    from flexsync.stability.linearisation import linearisation
    from flexsync.stability.roots import collocation, history
    from flexsync.stability.system import SparseDelaySystem

    short = linearisation(flexsync.paper_scenario(0.05)).system()
    estimate = roots._jet_rounding(short, 45, short.link_jets[2])
    assert estimate > roots._JET_ROUNDING
    assert history(short, 45)[0].shape == (6, 15)

    def consensus_error(outputs):
        values = roots.dense_eigenvalues(collocation(short, 45, outputs, dense=True))
        return np.abs(values).min()

    forced = consensus_error(short.link_jets[:2])
    assert estimate / 10 < forced < 10 * estimate  # measured 7.1e-7 against 5.3e-7
    assert consensus_error(None) < 1e-10  # measured 6e-12
    long = linearisation(flexsync.paper_scenario(2.5)).system()
    assert history(long, 45)[0].shape == (3, 15)
    reads_sigma = long.matrices[0].tolil()
    reads_sigma[3, 4] = 1.0  # agent 0's motor reads agent 0's controller state, delayed
    changed = SparseDelaySystem(
        long.a0, long.delays, (scipy.sparse.csr_array(reads_sigma),), long.block, long.links
    )
    assert changed.link_jets is None and history(changed, 45)[0].shape[0] > 3


def test_arms_linearise_through_the_same_code_and_one_link_arms_are_the_one_joint_robots():
    """The analysis of arms (flexsync.armloop's closed loop, complex steps through the
    arms' dynamics): n = 1 arms hanging down are Table I's robots, so their spectrum is
    the one-joint model's."""
    from test_armloop import arm_of

    sc = flexsync.paper_scenario(0.5)
    arms = sc.replace(plant=arm_of(sc.plant), model=arm_of(sc.nominal))
    one_joint, arm = stability.analyse(sc), stability.analyse(arms)
    # measured: 2e-15 and 2e-14
    assert arm.rate == pytest.approx(one_joint.rate, rel=1e-12)
    assert arm.dominant_root == pytest.approx(one_joint.dominant_root, rel=1e-12)


def test_the_six_arm_demos_predicted_roots_are_the_simulated_modes():
    """The six-arm demo (20 % inertia errors, delays 0.1 to 1 s): its two slowest pairs,
    predicted -0.6757 +- 0.2163i and -0.7069 +- 0.2442i at the simulated consensus,
    are the modes the matrix pencil finds in 45 s of its simulated disagreement: rates
    within 1 % (measured 0.18 % and 0.01 %), frequencies within 2 % (0.8 %, 0.05 %). A
    line through log(disagreement) blends the two (0.689 1/s, 1.9 % off)."""
    from flexsync import metrics

    sc = flexsync.arm_scenario(model_error=0.2, lam1=1.5)
    run = flexsync.simulate(sc, t_end=45.0, dt=1e-3, save_every=50)
    report = stability.analyse(sc, q_c=run.q1[-1].mean(axis=0))
    predicted = report.roots[report.kind == "visible"]
    modes = metrics.decay_modes(run)
    for root in predicted[[0, 2]]:  # the upper root of each pair
        found = modes[np.argmin(np.abs(modes - root))]
        assert found.real == pytest.approx(root.real, rel=0.01)
        assert found.imag == pytest.approx(root.imag, rel=0.02)
    assert -modes[0].real == pytest.approx(report.rate, rel=0.01)


def test_a_filter_only_root_of_arms_is_told_apart():
    """Arms as one-joint robots: a motor-filter root ``-Lambda_2`` lives in the controller
    states only (the sigma realisation's filter of one joint of one arm, here set to
    0.3 1/s); it is the abscissa but not the rate, and the link-visible rate is the
    demo's."""
    sc = flexsync.arm_scenario(model_error=0.2, lam1=1.5)
    lam2 = np.array(sc.controller.lam2)
    lam2[2, 1] = 0.3
    slow = sc.replace(controller=dataclasses.replace(sc.controller, lam2=lam2))
    report = stability.analyse(slow)
    hidden = report.roots[report.kind == "hidden"]
    assert hidden.size == 1 and hidden[0] == pytest.approx(-0.3, abs=1e-10)
    assert report.disagreement_share[report.kind == "hidden"][0] < 1e-12  # measured 3e-16
    assert report.abscissa == pytest.approx(-0.3, abs=1e-10)
    assert report.rate == pytest.approx(stability.analyse(sc).rate, rel=1e-12)


def test_trusted_roots_are_the_same_polished_stacked_or_one_by_one():
    """A state too large to stack ``Delta`` for every candidate is polished root by root
    on the sparse system: the same roots (measured 2.5e-14 apart)."""
    from flexsync.stability import roots
    from flexsync.stability.linearisation import linearisation

    system = linearisation(flexsync.paper_scenario(0.5, delays=[0.3, 0.7, 1.1])).system()
    matrix = roots.collocation(system, 30, dense=True)
    values = roots.dense_eigenvalues(matrix)
    stacked = roots.trusted_roots(system.to_dense(), values, 20)
    one_by_one = roots.trusted_roots(system, values, 20)
    assert stacked[0].size == one_by_one[0].size == 20
    np.testing.assert_allclose(one_by_one[0], stacked[0], atol=1e-12)
    assert max(stacked[2].max(), one_by_one[2].max()) < 1e-14
