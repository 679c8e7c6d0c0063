import numpy as np
import pytest

from flexsync.channels import ConstantDelay, Sampled, SineDelay, SwitchingDelay

T = np.linspace(0.0, 20.0, 20001)


def test_constant_in_fact_is_the_constant_delay():
    const = ConstantDelay(0.5).timestamps(T)
    assert np.array_equal(SineDelay(0.5, 0.0, 1.0).timestamps(T), const)
    assert np.array_equal(SwitchingDelay((0.0, 3.0), (0.5, 0.5)).timestamps(T), const)
    assert SwitchingDelay((0.0, 3.0), (0.5, 0.5)).jumps(20.0).size == 0


def test_sine_delay_is_bounded_and_in_order():
    ch = SineDelay(mean=0.5, amplitude=0.2, frequency=0.5)
    s = ch.timestamps(T)
    assert np.all(np.diff(s) > 0)
    assert np.all((T - s >= 0.3 - 1e-12) & (T - s <= 0.7 + 1e-12))
    with pytest.raises(ValueError, match="2 pi frequency amplitude must be < 1"):
        SineDelay(mean=1.0, amplitude=0.5, frequency=1.0)


def test_in_order_switching_never_goes_back():
    ch = SwitchingDelay((0.0, 2.0, 4.0), (0.2, 1.0, 0.1), in_order=True)
    s = ch.timestamps(T)
    assert np.all(np.diff(s) >= 0)
    # After switching to the longer delay the receiver holds the packet sent at 1.8 s
    # until t - 1.0 catches up (t = 2.8).
    hold = (T >= 2.0) & (T < 2.8)
    assert np.allclose(s[hold], 1.8)
    assert np.allclose(s[(T >= 2.8) & (T < 4.0)], T[(T >= 2.8) & (T < 4.0)] - 1.0)
    assert np.allclose(ch.jumps(20.0), [4.0])  # to a shorter delay: jumps forward
    out_of_order = SwitchingDelay(ch.times, ch.values, in_order=False)
    assert np.any(np.diff(out_of_order.timestamps(T)) < 0)
    assert np.allclose(out_of_order.jumps(20.0), [2.0, 4.0])


def test_random_sequences_are_seeded():
    a = SwitchingDelay.jitter(minimum=0.1, spread=0.3, period=0.5, t_end=20, seed=1)
    b = SwitchingDelay.jitter(minimum=0.1, spread=0.3, period=0.5, t_end=20, seed=1)
    c = SwitchingDelay.jitter(minimum=0.1, spread=0.3, period=0.5, t_end=20, seed=2)
    assert a == b and a != c
    assert min(a.values) >= 0.1 and max(a.values) <= 0.4
    walk = SwitchingDelay.random_walk(start=0.5, step=0.1, lower=0.2, upper=0.8, period=1.0,
                                      t_end=50, seed=3)  # fmt: skip
    assert 0.2 - 1e-12 <= min(walk.values) and max(walk.values) <= 0.8 + 1e-12
    assert np.allclose(np.abs(np.diff(walk.values)), 0.1)


def test_sampled_hold_without_loss_and_fast_sampling_is_the_ideal_channel():
    ch = Sampled(rate=1e5, delay=0.5)
    s = ch.timestamps(T)
    late = T >= 0.5 + 1e-5
    assert np.abs(s[late] - (T[late] - 0.5)).max() <= 1e-5 + 1e-12
    assert np.all(s[T < 0.5] == -np.inf)


def test_sampled_loss_is_seeded_and_held():
    lossy = Sampled(rate=10.0, delay=0.05, loss=0.3, seed=4)
    again = Sampled(rate=10.0, delay=0.05, loss=0.3, seed=4)
    other = Sampled(rate=10.0, delay=0.05, loss=0.3, seed=5)
    assert np.array_equal(lossy.lost(200), again.lost(200))
    assert not np.array_equal(lossy.lost(200), other.lost(200))
    assert 0.2 < lossy.lost(2000).mean() < 0.4
    s = lossy.timestamps(T)
    s = s[np.isfinite(s)]
    assert np.all(np.diff(s) >= 0)  # in order: a held packet is never replaced by an older one
    held = np.unique(s)
    assert np.allclose(held * 10, np.round(held * 10))  # only sampling instants are held
    bursty = Sampled(rate=10.0, delay=0.05, loss=1.0, burst=(0.05, 0.3), seed=4)
    runs = np.diff(np.flatnonzero(np.diff(bursty.lost(5000).astype(int))))
    assert runs.mean() > 2  # losses come in bursts


def test_channel_validation():
    with pytest.raises(ValueError, match="delay must be a finite number >= 0"):
        ConstantDelay(-1.0)
    with pytest.raises(ValueError, match="loss must be a probability"):
        Sampled(rate=10, loss=1.5)
    with pytest.raises(ValueError, match="times must start at 0"):
        SwitchingDelay((1.0, 2.0), (0.1, 0.2))


# --- channels in the delay solver --------------------------------------------------


def _negative_feedback(channel, t_end=6.0, dt=0.01):
    from flexsync.solvers import reference
    from flexsync.solvers.grid import make_grid

    jumps = np.concatenate([channel.jumps(t_end), channel.release(t_end)])
    grid = make_grid(t_end, dt, [], jumps=jumps)
    lags = reference.Lags(
        delays=np.array([np.nan]), components=np.array([[0]]), channels=(channel,)
    )
    traj = reference.integrate(
        lambda t, x, z: (-z[:, 0], None), np.ones(1), grid, lags, lambda s, c: np.ones(c.shape)
    )
    return traj.times, traj.states[:, 0]


def test_a_time_varying_delay_that_is_constant_gives_the_constant_delay_path():
    from test_dde_solver import solve_negative_feedback

    t, y = solve_negative_feedback(0.7654321, 6.0, 0.01, order=1)
    for channel in (
        SwitchingDelay((0.0, 2.0), (0.7654321, 0.7654321)),
        SineDelay(0.7654321, 0.0, 1.0),
        ConstantDelay(0.7654321),
    ):
        t2, y2 = _negative_feedback(channel)
        assert np.array_equal(t, t2) and np.array_equal(y, y2)


def test_sine_delay_converges_at_high_order():
    channel = SineDelay(mean=0.8, amplitude=0.3, frequency=0.25)
    _, ref = _negative_feedback(channel, dt=0.00125)
    errors = []
    dts = (0.04, 0.02, 0.01)
    for dt in dts:
        t, y = _negative_feedback(channel, dt=dt)
        errors.append(abs(y[-1] - ref[-1]))
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert slope > 3.5 and errors[-1] < 1e-8


def test_switching_delay_is_exact_across_the_switch():
    """y' = -y(t - T(t)), T = 1 then 0.5 from t = 1.5 (out of order): the exact
    solution is y = 1 - t on [0, 1], Y(t) = 1 - t + (t - 1)^2 / 2 on [1, 1.5], and on
    [1.5, 2] y(t) = Y(1.5) - int_1^(t - 0.5) Y(s) ds."""
    channel = SwitchingDelay((0.0, 1.5), (1.0, 0.5), in_order=False)
    t, y = _negative_feedback(channel, t_end=2.0, dt=0.01)

    def antiderivative(s):  # of Y
        return s - s**2 / 2 + (s - 1) ** 3 / 6

    exact = 1 - 1.5 + 0.5**2 / 2 - (antiderivative(t - 0.5) - antiderivative(1.0))
    late = t >= 1.5
    assert np.abs(y[late] - exact[late]).max() < 1e-12


def test_fast_sampling_with_hold_approaches_the_ideal_channel():
    from test_dde_solver import exact_negative_feedback

    errors = []
    for rate in (200.0, 2000.0):
        t, y = _negative_feedback(Sampled(rate=rate, delay=0.5), t_end=2.0, dt=0.01)
        exact = np.array([exact_negative_feedback(x, 0.5) for x in t])
        errors.append(np.abs(y - exact).max())
        assert errors[-1] < 1.0 / rate  # the hold lags by at most one period
    assert errors[0] / errors[1] > 8  # first order in the sampling period


# --- channels in the closed loop (both RK4 solvers) ---------------------------------

SOLVERS = ("rk4-reference", "rk4")


def _paper(channels, t_end=2.0, solver="rk4-reference", **kw):
    import flexsync as fs

    sc = fs.paper_scenario(0.5, channels=channels)
    return fs.simulate(sc, t_end=t_end, solver=solver, **kw)


@pytest.mark.parametrize("solver", SOLVERS)
def test_closed_loop_with_a_constant_in_fact_channel_is_the_constant_path(solver):
    import flexsync as fs

    const = fs.simulate(fs.paper_scenario(0.5), t_end=2.0, solver=solver)
    channels = [SwitchingDelay((0.0, 1.0), (0.5, 0.5))]
    if solver == "rk4":  # the compiled lookups of every kind, against the class path
        channels += [SineDelay(0.5, 0.0, 1.0), ConstantDelay(0.5)]
    for channel in channels:
        run = _paper(channel, solver=solver)
        assert np.array_equal(const.q1, run.q1) and np.array_equal(const.u, run.u)


@pytest.mark.parametrize("solver", SOLVERS)
def test_closed_loop_hold_without_loss_approaches_the_ideal_channel(solver):
    import flexsync as fs

    ideal = fs.simulate(fs.paper_scenario(0.5), t_end=1.2, solver=solver)
    errors = []
    for rate in (250.0, 1000.0):
        held = _paper(Sampled(rate=rate, delay=0.5), t_end=1.2, solver=solver)
        errors.append(np.abs(held.q1 - ideal.q1).max())
    assert errors[1] < 1e-4 and errors[0] / errors[1] > 3  # first order in 1 / rate


@pytest.mark.parametrize("solver", SOLVERS)
def test_loss_and_jitter_runs_are_reproducible_per_seed(solver):
    def lossy(seed):
        return [Sampled(rate=50.0, delay=0.1, loss=0.3, seed=seed + e) for e in range(3)]

    def jittery(seed):
        return SwitchingDelay.jitter(minimum=0.2, spread=0.3, period=0.25, t_end=2.0, seed=seed)

    for make in (lossy, jittery):
        a, b, c = (_paper(make(seed), t_end=1.2, solver=solver) for seed in (1, 1, 2))
        assert np.array_equal(a.q1, b.q1)
        assert np.abs(a.q1 - c.q1).max() > 1e-6


def test_in_order_receiver_holds_the_newest_packet_in_the_closed_loop():
    """Robot 0 -> 1 switches from 0.2 s to 1 s at t = 2: in order, robot 1 keeps the jet
    sent at 1.8 s until t - 1 catches up (t = 2.8); out of order it goes back to older
    ones. What robot 1 receives is ``deg q1 - e1`` (its weighted in-degree is 1)."""
    import flexsync as fs

    switch = ((0.0, 2.0, 4.0), (0.2, 1.0, 0.1))
    received = {}
    for in_order in (True, False):
        channels = {(0, 1): SwitchingDelay(*switch, in_order=in_order)}
        res = fs.simulate(fs.paper_scenario(0.5, channels=channels), t_end=3.0, dt=2e-3)
        received[in_order] = res.q1[:, 1, 0] - res.e1[:, 1, 0]
    t = res.t
    hold = (t >= 2.0) & (t < 2.8 - 1e-9)
    sent_at_1_8 = res.q1[np.argmin(np.abs(t - 1.8)), 0, 0]
    assert np.abs(received[True][hold] - sent_at_1_8).max() < 1e-14
    assert np.abs(received[False][hold] - sent_at_1_8).max() > 1e-3


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_packet_without_transport_delay_carries_the_current_jet(solver):
    """Sampled at 50 Hz, no transport delay: at every arrival (t = 0, 0.02, ...) robot 1
    receives robot 0's jet of that instant (``deg q1 - e1``, in-degree 1)."""

    res = _paper(Sampled(rate=50.0), t_end=0.1, solver=solver, dt=1e-3)
    received = res.q1[:, 1, 0] - res.e1[:, 1, 0]
    arrivals = np.flatnonzero(np.isclose(res.t * 50, np.round(res.t * 50), atol=1e-9))
    np.testing.assert_allclose(received[arrivals], res.q1[arrivals, 0, 0], rtol=0, atol=1e-15)
    # Between arrivals it holds: one sample later it still is the packet's value.
    np.testing.assert_allclose(received[arrivals[:-1] + 1], res.q1[arrivals[:-1], 0, 0], atol=1e-15)


def test_solvers_refuse_channels_they_cannot_run():
    import flexsync as fs
    from flexsync.channels import Channel

    sc = fs.paper_scenario(0.5, channels=SineDelay(0.5, 0.1, 0.2))
    with pytest.raises(ValueError, match=r"dt must be <= the smallest delay of channels\[0\]"):
        fs.simulate(sc, t_end=1.0, dt=0.45, solver="rk4-reference")

    class Halved(Channel):  # a channel model the compiled kernel does not know
        def timestamps(self, t, left=False):
            return np.asarray(t, dtype=float) / 2

        def max_delay(self, t_end):
            return t_end / 2

        def min_delay(self, t_end):
            return 0.0

    custom = fs.paper_scenario(0.5, channels=[Halved(), None, None])
    for solver in ("rk4", "dp54", "ros34pw2"):
        with pytest.raises(ValueError, match="channels of type Halved run on solver='rk4-refer"):
            fs.simulate(custom, t_end=1.0, solver=solver)
    for solver in ("dp54", "ros34pw2"):
        zero = fs.paper_scenario(0.5, channels=SwitchingDelay((0.0, 0.5), (0.3, 0.0)))
        with pytest.raises(ValueError, match=r"channels\[0\] has a zero delay"):
            fs.simulate(zero, t_end=1.0, solver=solver)


# --- the compiled RK4 kernel against the NumPy reference ----------------------------

T_END = 1.5
#: One of each kind, with switches, releases and arrivals inside [0, T_END].
KINDS = {
    "sine": SineDelay(0.3, 0.12, 1.0, 0.4),
    "switching": SwitchingDelay((0.0, 0.5, 0.9), (0.25, 0.6, 0.15)),
    "jitter": SwitchingDelay.jitter(minimum=0.1, spread=0.3, period=0.2, t_end=T_END, seed=1),
    "jitter-out-of-order": SwitchingDelay.jitter(
        minimum=0.1, spread=0.3, period=0.2, t_end=T_END, seed=1, in_order=False
    ),
    "random-walk": SwitchingDelay.random_walk(
        start=0.3, step=0.05, lower=0.1, upper=0.5, period=0.15, t_end=T_END, seed=3
    ),
    "bernoulli": Sampled(rate=50.0, delay=0.1, loss=0.3, seed=4),
    "gilbert-elliott": Sampled(rate=40.0, delay=0.05, loss=1.0, burst=(0.1, 0.3), seed=5),
    "sampled-without-delay": Sampled(rate=50.0, loss=0.2, seed=6),
}


def _assert_same(res, ref):
    """The compiled kernel gives the reference's numbers bit for bit (measured for
    every kind here). With a sine delay it only has to agree to 1e-12 relative: both
    evaluate ``sin``, NumPy with its own SIMD loops on some CPUs, numba with libm."""
    from test_kernel import FIELDS, assert_close

    exact = not any(isinstance(c, SineDelay) for c in res.scenario.channels)
    assert_close(res, ref, rel=1e-12)
    for name in FIELDS if exact else ():
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name


@pytest.mark.parametrize("kind", [*KINDS, "mix-with-constant"])
def test_compiled_rk4_runs_every_channel_kind_like_the_reference(kind):
    import flexsync as fs

    if kind == "mix-with-constant":
        channels = [KINDS["sine"], None, KINDS["bernoulli"]]
    else:
        channels = KINDS[kind]
    sc = fs.paper_scenario(0.5, channels=channels)
    ref = fs.simulate(sc, t_end=T_END, dt=2e-3, solver="rk4-reference")
    res = fs.simulate(sc, t_end=T_END, dt=2e-3)
    assert res.stats["solver"] == "rk4"
    _assert_same(res, ref)


def test_compiled_rk4_with_channels_on_a_random_heterogeneous_network():
    """Every kind and constant delays on one random digraph of two-joint robots, serial
    and parallel build."""
    from test_kernel import random_network

    import flexsync as fs
    from flexsync.closedloop import ClosedLoop
    from flexsync.simulate import _grid
    from flexsync.solvers import rk4

    base = random_network(4)
    kinds = [None, *KINDS.values()]
    channels = [kinds[e % len(kinds)] for e in range(base.graph.n_edges)]
    sc = base.replace(channels=channels)
    ref = fs.simulate(sc, t_end=T_END, dt=0.01, solver="rk4-reference")
    res = fs.simulate(sc, t_end=T_END, dt=0.01)
    _assert_same(res, ref)
    cl = ClosedLoop.from_scenario(sc)
    grid = _grid(sc, T_END, 0.01, 3, 1, "rk4")
    serial = rk4.integrate(cl, grid, blowup=1e6, parallel=False)
    par = rk4.integrate(cl, grid, blowup=1e6, parallel=True)
    np.testing.assert_array_equal(par[1], serial[1])
    for name in serial[2]:
        np.testing.assert_array_equal(par[2][name], serial[2][name])


def test_history_of_lossy_and_jittery_channels_is_bounded_by_their_delays():
    """A held packet is latched on arrival: the lookback of a sampled channel is its
    transport delay and one step however long losses hold a packet; a switching
    channel's is its largest delay. Neither grows with t_end."""
    import flexsync as fs
    from flexsync.closedloop import ClosedLoop
    from flexsync.solvers import flat

    lossy = Sampled(rate=50.0, delay=0.1, loss=1.0, burst=(0.3, 0.01), seed=2)
    for t_end in (5.0, 500.0):
        jitter = SwitchingDelay.jitter(minimum=0.1, spread=0.3, period=0.2, t_end=t_end, seed=1)
        cl = ClosedLoop.from_scenario(fs.paper_scenario(0.5, channels=[lossy, jitter, None]))
        _, lookback = flat.channel_tables(cl, t_end, 1e-3)
        assert lookback == max(0.1 + 1e-3, max(jitter.values))
    assert lossy.max_delay(500.0) == 500.0  # what the reference's history would need


@pytest.mark.parametrize(
    "lower, upper, step", [(0.2, 0.3, 0.25), (0.1, 0.1, 0.05), (0.0, 0.05, 0.5)]
)
def test_random_walk_stays_in_its_bounds_for_any_step(lower, upper, step):
    walk = SwitchingDelay.random_walk(start=lower, step=step, lower=lower, upper=upper,
                                      period=0.1, t_end=20.0, seed=3)  # fmt: skip
    values = np.array(walk.values)
    assert values.min() >= lower and values.max() <= upper


def test_held_packets_arriving_within_a_step_are_refused():
    import flexsync as fs

    sc = fs.paper_scenario(0.0).replace(channels=(Sampled(rate=50.0, delay=5e-4),) * 3)
    with pytest.raises(ValueError, match=r"dt must be <= the smallest delay of channels\[0\]"):
        fs.simulate(sc, t_end=0.1, dt=1e-3)
    # A step no longer than the transport delay: the kernel equals the reference.
    res = fs.simulate(sc, t_end=0.1, dt=5e-4)
    ref = fs.simulate(sc, t_end=0.1, dt=5e-4, solver="rk4-reference")
    assert np.array_equal(res.q1, ref.q1) and np.array_equal(res.u, ref.u)


@pytest.mark.parametrize(
    "build, error, message",
    [
        (lambda: SwitchingDelay((0.0, np.nan), (0.5, 0.2)), ValueError, "times must be finite"),
        (lambda: SineDelay(0.5, 0.1, 0.1, phase=np.nan), ValueError, "phase must be a finite"),
        (lambda: Sampled(rate=10, seed="x"), TypeError, "seed must be an integer >= 0, got 'x'"),
        (lambda: Sampled(rate=10, seed=-1), ValueError, "seed must be an integer >= 0, got -1"),
        (lambda: Sampled(rate=10, burst=0.1), ValueError, "burst must be two probabilities"),
        (lambda: Sampled(rate=10, loss="x"), ValueError, "loss must be a probability"),
        (
            lambda: SwitchingDelay.jitter(minimum=0.1, spread=0.1, period=1e-9, t_end=1e3, seed=0),
            ValueError,
            r"1e\+12 pieces, more than 1e\+07",
        ),
        (
            lambda: Sampled(rate=1e9, delay=0.05).packets(0.5),
            ValueError,
            r"4.5e\+08 packets, more than 1e\+07",
        ),
    ],
)
def test_channel_arguments_are_checked_before_any_work(build, error, message):
    with pytest.raises(error, match=message):
        build()


def test_random_walk_with_a_step_beyond_the_band_reflects_in_closed_form():
    # A step of many band widths used to reflect for ever; reflection has period 2 w.
    kw = dict(start=0.5, lower=0.1, upper=1.0, period=0.1, t_end=2.0, seed=3)
    big = SwitchingDelay.random_walk(step=1e9 + 0.05, **kw)
    w2 = 2 * (1.0 - 0.1)
    small = SwitchingDelay.random_walk(step=(1e9 + 0.05) % w2, **kw)
    assert big.values == small.values
    assert all(0.1 <= v <= 1.0 for v in big.values)


def test_sine_delay_frequency_is_in_hertz():
    # a quarter period of 0.5 Hz is 0.5 s: T = mean + amplitude there
    ch = SineDelay(0.5, 0.2, 0.5)
    assert ch.delay_at(0.5) == pytest.approx(0.7, abs=1e-15)
    assert ch.timestamps(0.5) == pytest.approx(-0.2, abs=1e-15)


# --- the adaptive solvers ------------------------------------------------------------


@pytest.mark.parametrize("solver", ["bs32", "dp54", "ros34pw2"])
@pytest.mark.parametrize("kind", [*KINDS, "mix-with-constant"])
def test_adaptive_solvers_run_every_channel_kind(kind, solver):
    """At tolerance 1e-8 within 1e-7 rad of RK4 at dt = 0.25 ms (measured: at most
    4e-8 rad, dp54 on out-of-order jitter), landing on every switch and arrival."""
    import flexsync as fs

    channels = (
        [KINDS["sine"], None, KINDS["bernoulli"]] if kind == "mix-with-constant" else KINDS[kind]
    )
    sc = fs.paper_scenario(0.5, channels=channels)
    times = np.linspace(0.0, T_END, 31)
    fine = fs.simulate(sc, t_end=T_END, dt=2.5e-4, times=times)
    res = fs.simulate(sc, t_end=T_END, times=times, solver=solver, rtol=1e-8, atol=1e-8)
    assert np.abs(res.q1 - fine.q1).max() < 1e-7
    assert np.abs(res.u - fine.u).max() < 1e-5  # the torque jumps with every packet


@pytest.mark.parametrize("method", ["dp54", "ros34pw2"])
def test_adaptive_parallel_build_takes_every_channel_like_the_serial_one(method):
    from test_kernel import random_network

    from flexsync.closedloop import ClosedLoop
    from flexsync.solvers import adaptive

    base = random_network(4)
    kinds = [None, *KINDS.values()]
    sc = base.replace(channels=[kinds[e % len(kinds)] for e in range(base.graph.n_edges)])
    cl = ClosedLoop.from_scenario(sc)
    kw = dict(t_end=T_END, times=np.linspace(0.0, T_END, 16), rtol=1e-7, atol=1e-7)
    serial, info_s = adaptive.integrate(cl, adaptive.METHODS[method], parallel=False, **kw)
    par, info_p = adaptive.integrate(cl, adaptive.METHODS[method], parallel=True, **kw)
    assert serial[3] == par[3] == "success"
    assert info_s["n_steps"] == info_p["n_steps"]
    np.testing.assert_allclose(par[1], serial[1], rtol=0, atol=1e-12)
