"""Adaptive embedded Runge-Kutta methods for the delayed closed loop.

Two explicit FSAL pairs with error control and dense output:

* :data:`BS32` -- Bogacki-Shampine 3(2), 3 new right-hand sides per step, cubic Hermite
  dense output (the pair jitcdde uses);
* :data:`DP54` -- Dormand-Prince 5(4), 6 new right-hand sides per step, Hairer's
  4th-order continuous extension;

and, for stiff joints, the linearly implicit Rosenbrock-W method
:data:`~flexsync.solvers.rosenbrock.ROS34PW2` (3(2), 4 right-hand sides per step).

The steps land on the propagated discontinuities ``t = T_a + T_b + ...`` (sums of up
to ``discontinuity_order`` delays, propagated through the time-varying channels'
sender-time maps as on RK4's grid, :func:`flexsync.solvers.grid.capped_breakpoints`; by
default the method's order, lowered where a network's many distinct delays would make
more of them than :data:`MIN_LANDINGS` and :data:`LANDINGS_PER_STEP` allow); at the
ones where the right-hand side jumps (a single delay, a channel's switch, release or
packet arrival) the step ending there is evaluated from the left, the left rate of
the transmitted jet is kept, and the next step starts from the right-hand rate. Every
accepted step stores the transmitted link jets and their rates in the same history
ring as the fixed-step kernel; delayed values come from the same cubic Hermite
interpolation, and the channels' lookups are the same. Steps never exceed the smallest
positive delay (of a channel: its least), so delayed values are always in completed
steps.

Error control: the RMS over all state entries of the embedded error estimate scaled by
``atol + rtol * max(|x_n|, |x_n+1|)`` must be <= 1; Hairer's PI step-size controller.
Outputs at the requested times come from the dense output of the step containing them,
their signals (torque, errors) from one right-hand side evaluation each.

The compiled drivers are :func:`flexsync.solvers.explicit._explicit_driver` (explicit
pairs) and :func:`flexsync.solvers.rosenbrock._w_driver`; this module holds the explicit
tableaux and the Python entry point of all three.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from fractions import Fraction as F

import numpy as np
from numpy.polynomial import polynomial as poly

from flexsync import closedloop
from flexsync._validation import int_at_least, positive_float
from flexsync.armloop import ArmLoop
from flexsync.solvers import compiled, explicit, flat, kernel, rosenbrock, stepping
from flexsync.solvers.grid import (
    capped_breakpoints,
    channel_breaks,
    check_step_count,
    land_on,
)
from flexsync.solvers.rosenbrock import ROS34PW2, WMethod

__all__ = [
    "EmbeddedPair", "BS32", "DP54", "PAIRS", "METHODS", "integrate", "output_times",
    "default_order", "landing_budget",
]  # fmt: skip


#: Exit codes of the kernel where the step control gave up (no entry left the bound).
GAVE_UP = (stepping.STEP_TOO_SMALL, stepping.TOO_MANY_STEPS)
#: Breakpoints landed on by default: at most ``max(MIN_LANDINGS, LANDINGS_PER_STEP *
#: t_end / tau_min)``, the smallest delay ``tau_min`` being the longest step. The sums of
#: ``k`` of ``D`` distinct delays grow like ``D^k / k!``: with 45 delays over 40 s
#: there are 1,080 sums of up to two, 17,295 of three and 2.1 million of five, each a
#: step, while a sum of three or more is a jump in a third or higher derivative, which
#: the error control handles at a few steps' cost.
MIN_LANDINGS = 1000
LANDINGS_PER_STEP = 4


@dataclass(frozen=True, eq=False)
class EmbeddedPair:
    """An explicit FSAL embedded Runge-Kutta pair with a dense output.

    Attributes
    ----------
    name : str
    order : int
        Order of the propagated solution.
    error_order : int
        Order of the embedded solution used for the error estimate.
    c, A, b, e : ndarray
        Nodes, coefficients, weights (``b = A[-1]``, FSAL) and error weights
        ``b - b_hat``.
    dense : ndarray, shape (S, degree)
        Dense output ``x(t + theta h) = x + h sum_m B_m(theta) K_m`` with
        ``B_m(theta) = sum_p dense[m, p] theta^(p + 1)``.
    beta : float
        PI step-size controller's ``beta`` (0: plain integral control); ``0.4 / k`` with
        ``k = error_order + 1`` (Hairer's suggestion) damps the step-size oscillation
        of stability-limited steps: on the paper's experiment it cuts the rejected
        steps from about 20 % to under 1 % (DP54).
    """

    name: str
    order: int
    error_order: int
    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    e: np.ndarray
    dense: np.ndarray
    beta: float = 0.0
    stages: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "stages", self.c.size)
        for name in ("c", "A", "b", "e", "dense"):
            getattr(self, name).setflags(write=False)

    @property
    def rhs_per_step(self) -> int:
        """New right-hand-side evaluations per step (FSAL)."""
        return self.stages - 1

    def __repr__(self) -> str:
        return f"EmbeddedPair({self.name!r}, order={self.order}({self.error_order}))"


def _arr(rows) -> np.ndarray:
    return np.array([[float(v) for v in r] for r in rows])


def _square(rows, s) -> np.ndarray:
    A = np.zeros((s, s))
    for i, r in enumerate(rows):
        A[i, : len(r)] = [float(v) for v in r]
    return A


def _bs32() -> EmbeddedPair:
    c = np.array([0.0, 0.5, 0.75, 1.0])
    A = _square([[], [F(1, 2)], [0, F(3, 4)], [F(2, 9), F(1, 3), F(4, 9)]], 4)
    b = A[3].copy()
    bhat = np.array([7 / 24, 1 / 4, 1 / 3, 1 / 8])
    # Cubic Hermite on (x_n, f_n, x_n+1, f_n+1): B(th) = h01 b + h10 e_1 + h11 e_4.
    h01 = np.array([0.0, 3.0, -2.0])  # coefficients of th, th^2, th^3
    h10 = np.array([1.0, -2.0, 1.0])
    h11 = np.array([0.0, -1.0, 1.0])
    dense = b[:, None] * h01[None, :]
    dense[0] += h10
    dense[3] += h11
    return EmbeddedPair("bs32", 3, 2, c, A, b, b - bhat, dense, beta=0.4 / 3)


def _dp54() -> EmbeddedPair:
    c = np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1, 1])
    A = _square(
        [
            [],
            [F(1, 5)],
            [F(3, 40), F(9, 40)],
            [F(44, 45), F(-56, 15), F(32, 9)],
            [F(19372, 6561), F(-25360, 2187), F(64448, 6561), F(-212, 729)],
            [F(9017, 3168), F(-355, 33), F(46732, 5247), F(49, 176), F(-5103, 18656)],
            [F(35, 384), 0, F(500, 1113), F(125, 192), F(-2187, 6784), F(11, 84)],
        ],
        7,
    )
    b = A[6].copy()
    bhat = np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])
    d = np.array(
        [
            -12715105075 / 11282082432,
            0,
            87487479700 / 32700410799,
            -10690763975 / 1880347072,
            701980252875 / 199316789632,
            -1453857185 / 822651844,
            69997945 / 29380423,
        ]
    )
    # Hairer's contd5: x + th (yd + (1-th) (bs + th (r4 + (1-th) r5))), per unit h.
    e1 = np.eye(7)[0]
    e7 = np.eye(7)[6]
    yd, bs = b, e1 - b
    r4 = b - e7 - bs
    r5 = d
    th = np.array([0.0, 1.0])
    one_minus = np.array([1.0, -1.0])
    dense = np.zeros((7, 4))
    for m in range(7):
        inner = poly.polyadd([r4[m]], poly.polymul(one_minus, [r5[m]]))
        inner = poly.polyadd([bs[m]], poly.polymul(th, inner))
        inner = poly.polyadd([yd[m]], poly.polymul(one_minus, inner))
        full = poly.polymul(th, inner)  # degree 4 in theta, no constant term
        dense[m, : full.size - 1] = full[1:]
    return EmbeddedPair("dp54", 5, 4, c, A, b, b - bhat, dense, beta=0.4 / 5)


BS32 = _bs32()
DP54 = _dp54()
#: The explicit pairs by name.
PAIRS = {"bs32": BS32, "dp54": DP54}
#: The adaptive methods by name (the solver names of :func:`flexsync.simulate`).
METHODS = {**PAIRS, "ros34pw2": ROS34PW2}


def check_tolerances(rtol, atol) -> tuple[float, float]:
    """Validated ``(rtol, atol)``: finite, ``rtol >= 0``, ``atol > 0``."""
    out = []
    for name, value in (("rtol", rtol), ("atol", atol)):
        try:
            v = float(value)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name} must be a number, got {value!r}") from exc
        if not np.isfinite(v) or v < 0 or (name == "atol" and v == 0):
            rule = "> 0" if name == "atol" else ">= 0"
            raise ValueError(f"{name} must be finite and {rule}, got {value!r}")
        out.append(v)
    if out[0] < 1e-13:
        warnings.warn(
            f"rtol = {out[0]:g} is below what double precision can deliver (about 1e-13)",
            stacklevel=3,
        )
    return out[0], out[1]


def output_times(t_end: float, dt: float, save_every: int = 1) -> np.ndarray:
    """Every ``save_every``-th node of the uniform grid ``k t_end / round(t_end / dt)``
    and ``t_end`` (the times the RK4 path records)."""
    t_end = positive_float(t_end, "t_end")
    dt = positive_float(dt, "dt")
    int_at_least(save_every, "save_every")
    if dt > t_end:
        raise ValueError(f"dt must be <= t_end = {t_end:g} s, got {dt:g} s")
    check_step_count(t_end, dt)
    n = max(1, int(round(t_end / dt)))
    k = np.arange(0, n + 1, save_every)
    if k[-1] != n:
        k = np.append(k, n)
    times = k * (t_end / n)
    times[-1] = t_end
    return times


def landing_budget(delays, t_end: float) -> float:
    """How many breakpoints the adaptive solvers land on at most by default:
    ``max(MIN_LANDINGS, LANDINGS_PER_STEP t_end / tau_min)``, ``tau_min`` the smallest
    positive delay [s] (of ``delays``: the constant ones and the channels' least)."""
    lags = np.asarray(delays, dtype=float)
    positive = lags[lags > 0]
    if not positive.size:
        return float(MIN_LANDINGS)
    return max(float(MIN_LANDINGS), LANDINGS_PER_STEP * t_end / float(positive.min()))


def default_order(method, delays, t_end: float, channels=None) -> int:
    """The discontinuity order ``method`` lands on by default for ``delays`` [s] (and the
    time-varying ``channels`` where given, one per channel or ``None``) over
    ``[0, t_end]``: its order, lowered while there would be more breakpoints than
    :func:`landing_budget`."""
    plain, varying, _, starts = channel_breaks(delays, channels, t_end)
    budget = landing_budget(_least_delays(plain, varying, t_end), t_end)
    _, order = capped_breakpoints(
        plain, t_end, method.order, budget, channels=varying, starts=starts
    )
    return order


def _least_delays(plain, varying, t_end: float) -> np.ndarray:
    """The constant delays and each channel's least delay [s] (a held packet's
    transport delay): the longest step is the smallest positive one, so that every
    delayed value lies in completed steps."""
    return np.concatenate([plain, [ch.min_delay(t_end) for ch in varying]])


def min_step(t_end: float) -> float:
    """The smallest step [s] the adaptive solvers take over ``[0, t_end]``."""
    return 1e-12 * max(1.0, t_end)


def landing_spacing(t_end: float) -> float:
    """Breakpoints closer than this [s] are landed on as one: 100 minimum steps."""
    return 100 * min_step(t_end)


def close_delays(delays, t_end: float) -> str | None:
    """Why ``delays`` [s] cannot run on the adaptive solvers over ``[0, t_end]``: two
    distinct delays closer than 100 minimum steps, where the right-hand side jumps
    twice (:func:`landing_spacing`); or ``None``."""
    lags = np.unique(np.asarray(delays, dtype=float))
    positive = lags[lags > 0]
    spacing = landing_spacing(t_end)
    near = np.flatnonzero(np.diff(positive) <= spacing)
    if not near.size:
        return None
    a, b = positive[near[0]], positive[near[0] + 1]
    return (
        f"delays {float(a)!r} s and {float(b)!r} s differ by {b - a:.3g} s: the adaptive "
        f"solvers cannot land two steps that close ({spacing:.3g} s apart at t_end = "
        f"{t_end:g} s); give them one value, or use solver='rk4'"
    )


def _landings(plain, varying, jumps, starts, t_end, order, budget):
    """The breakpoints a run lands on, closed by ``t_end``; per point whether the
    right-hand side jumps there (a constant delay, or where what a channel delivers
    jumps: a switch, a packet's arrival, a release); the order.

    The points are the sums of up to ``order`` constant delays propagated through the
    channels ``varying`` from 0 and ``starts`` (:func:`~flexsync.solvers.grid.
    capped_breakpoints`); the jumps are landed on whatever the order. A step must be
    longer than the minimum step, so points within :func:`landing_spacing` of a jump,
    of the point before, of 0 or of ``t_end`` are dropped (channel jumps that close are
    landed on as one); two constant delays that close are an error
    (:func:`close_delays`).
    """
    problem = close_delays(plain, t_end)
    if problem is not None:
        raise ValueError(problem)
    spacing = landing_spacing(t_end)

    def inside(points):
        return points[(points > spacing) & (points < t_end - spacing)]

    positive = np.unique(plain[plain > 0])
    bps, order = capped_breakpoints(positive, t_end, order, budget, channels=varying,
                                    starts=starts)  # fmt: skip
    single = inside(positive) if order > 0 else np.zeros(0)
    single = np.union1d(single, inside(np.asarray(jumps, dtype=float)))
    bps = land_on(inside(bps), single, 0.0, spacing)
    return np.append(bps, t_end), np.append(np.isin(bps, single), False), order


def integrate(
    cl: closedloop.ClosedLoop | ArmLoop,
    method: EmbeddedPair,
    *,
    t_end: float,
    times: np.ndarray,
    rtol: float,
    atol: float,
    discontinuity_order: int | None = None,
    blowup: float = 1e6,
    first_step: float | None = None,
    max_step: float | None = None,
    max_steps: int = 10_000_000,
    rows=None,
    cols=None,
    spill=None,
    parallel: bool | None = None,
    past_spacing: float = 1e-3,
):
    """Integrate ``cl`` on ``[0, t_end]`` with ``method``, recording at ``times``.

    Parameters
    ----------
    cl : ClosedLoop or ArmLoop
        One-joint robots or arms.
    method : EmbeddedPair or WMethod
    t_end : float
        Final time [s].
    times : ndarray
        Output times, increasing, in ``[0, t_end]``.
    rtol, atol : float
        Relative and absolute tolerances on every state entry.
    discontinuity_order : int, optional
        Land on sums of up to this many delays (default: the method's order, lowered
        while there would be more than ``max(MIN_LANDINGS, LANDINGS_PER_STEP t_end /
        tau_min)`` of them).
    blowup : float
        An accepted state entry beyond this magnitude stops the run as diverged.
    first_step, max_step : float, optional
        Initial step (default: Hairer's estimate) and largest step (default and at
        most: the smallest positive delay).
    max_steps : int
        Give up after this many step attempts.
    rows, cols : array of int, optional
        The state rows and signal columns recorded (default: all). Without signals an
        output costs no evaluation (the states come from the dense output).
    spill : path, optional
        A folder for the records (memory-mapped files, :func:`~flexsync.solvers.flat.recording`).
    parallel : bool, optional
        Split every stage over the numba threads (default: large networks).
    past_spacing : float
        Largest spacing [s] of the samples of a past that varies in time
        (:func:`flexsync.solvers.flat.past_history`).

    Returns
    -------
    traj : tuple
        ``(times, states, signals, status, failed_time, failed_index, n_rhs)`` as the
        fixed-step kernel returns.
    info : dict
        ``n_steps`` (accepted), ``n_rejected``, ``n_rhs``, ``history_nodes`` (ring size),
        ``discontinuity_order`` (the one landed on), ``message``.
    """
    order = (
        method.order
        if discontinuity_order is None
        else int_at_least(discontinuity_order, "discontinuity_order", minimum=0)
    )
    x0, net, Pr, flags, unique = flat.flatten(cl)
    model = flat.model_of(cl)
    plain, varying, jumps, starts = channel_breaks(cl.delays, cl.channels, t_end)
    least = _least_delays(plain, varying, t_end)
    positive = least[least > 0]
    hmax = min(float(positive.min()) if positive.size else np.inf, t_end)
    if max_step is not None:
        hmax = min(hmax, float(max_step))
    hmin = min_step(t_end)
    budget = landing_budget(least, t_end) if discontinuity_order is None else np.inf
    bps, bp_jump, order = _landings(plain, varying, jumps, starts, t_end, order, budget)
    tables, lookback = flat.channel_tables(cl, t_end, hmax)
    lookback = max(lookback, float(unique.max(initial=0.0)))
    past = flat.past_history(cl, lookback, past_spacing)
    # Left rates are kept at every jump node a lookup may still read.
    jump_times = bps[bp_jump]
    BJ = flat.ring_size(jump_times, lookback + hmax) if jump_times.size else 1
    times = np.asarray(times, dtype=float)
    N = cl.n_agents
    rows, cols = flat.all_records(x0.shape[1], rows, cols)
    rec_x, rec_sig = flat.recording(times.size, x0, rows, cols, spill)
    # Ring: about the nodes in one longest lookback at a stability-limited step (the
    # driver doubles it when steps get shorter).
    B0 = 16
    if lookback > 0:
        B0 = 1 << int(np.ceil(np.log2(max(16.0, 2 * lookback / min(hmax, 0.02) + 4))))
    B0 = max(B0, 1 << int(np.ceil(np.log2(past[0].size + 16))))  # and the stored past
    control = (
        1.0 / (method.error_order + 1) - 0.75 * method.beta, method.beta,
    )  # fmt: skip
    nblk = kernel.n_blocks(x0.shape[0], parallel, model.parallel_min_rows)
    # Times this close are one: sender times at 0, and a switch or arrival landed on as
    # one with a jump that close (:func:`_landings`).
    tol = max(1e-12 * max(1.0, lookback), landing_spacing(t_end))
    common = (
        float(rtol), float(atol), -1.0 if first_step is None else float(first_step),
        float(hmax), hmin, int(max_steps), bps, bp_jump, times, int(B0), BJ,
        net, Pr, flags, unique, tables, past, lookback, tol, float(blowup),
        rec_x, rec_sig, rows, cols, nblk,
    )  # fmt: skip
    # The parallel build takes every channel; a serial one only where there are some.
    variant = nblk > 1, nblk > 1 or tables[0].size > 0
    law = getattr(cl, "compiled", None)
    if isinstance(method, WMethod):
        two_state = bool(cl.two_state) and not model.coupled  # (arms: from the state)
        run = compiled.call(
            rosenbrock.w_driver(*variant, two_state, model=model, law=law), x0,
            method.alpha, method.a, method.c, method.m, method.e, method.gamma, *control,
            *common,
        )  # fmt: skip
    else:
        run = compiled.call(
            explicit.explicit_driver(*variant, model=model, law=law), x0, method.A,
            method.c, method.e, method.dense, *control, float(method.order), *common,
        )  # fmt: skip
    code, t_fail, bad, n_acc, n_rej, n_rhs, n_out, B = run
    messages = {
        stepping.OK: "completed",
        stepping.DIVERGED: "diverged",
        stepping.STEP_TOO_SMALL: "step size fell below its minimum",
        stepping.TOO_MANY_STEPS: f"more than max_steps = {max_steps} step attempts",
    }
    ok = code == stepping.OK
    traj = (
        times[:n_out],
        flat.unflatten_states(rec_x[:, :n_out], N),
        flat.unflatten_signals(rec_sig[:, :n_out], N, cols),
        "success" if ok else "diverged",
        None if ok else float(t_fail),
        flat._unflatten_index(int(bad), cl) if code == stepping.DIVERGED else None,
        int(n_rhs),
    )
    info = dict(
        n_steps=int(n_acc),
        n_rejected=int(n_rej),
        n_rhs=int(n_rhs),
        history_nodes=int(B),
        discontinuity_order=order,
        message=messages[code],
        worst=flat._unflatten_index(int(bad), cl) if code in GAVE_UP else None,
    )
    return traj, info
