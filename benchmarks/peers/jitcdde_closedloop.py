"""Peer implementation of the delayed closed loop in jitcdde (independent of flexsync).

Closed loop of agent ``i`` (one joint, all scalars; see ``problems.py`` for the
parameter names).  State per agent: ``(q1, v1, q2, v2, sigma)``.

Plant (true parameters I, B, Mgl, J, K; motor damping 0)::

    q1'' = (-B v1 - Mgl sin q1 - K (q1 - q2)) / I
    q2'' = (u + K (q1 - q2)) / J

Nominal jet of an agent (controller's model: D, Mgl, K; B unknown)::

    a = (-Mgl sin q1 - K (q1 - q2)) / D
    j = (-Mgl cos(q1) v1 - K (v1 - v2)) / D

Every agent transmits (q1, v1, a, j); receiver ``i`` uses the sender's jet from
``t - T_ir``.  Before t = 0 the past is constant and the transmitted jet is
(q1(0), 0, 0, 0).

Formulation of the release jump
-------------------------------
jitcdde's past only holds the state, and for ``t - T < 0`` the state is the
constant initial state whose nominal acceleration ``a(q0, 0, q0)`` is *not* 0.
The received acceleration and jerk are therefore multiplied by a *release
switch* ``s_T`` (one jitcdde control parameter per distinct channel delay)::

    recv_a = s_T * a(y_r(t - T)),   recv_j = s_T * j(y_r(t - T))

with ``s_T = 0`` on ``[0, T)`` and ``s_T = 1`` from ``t = T`` on.  (``j`` of the
constant past is 0 anyway; the switch on it is for clarity.)  The integration
is driven step by step with jitcdde's own adaptive Bogacki-Shampine step
(``try_single_step``), but every step is clipped so that the integrator lands
exactly on the *landmarks* ``t = T, 2T, 3T, ...`` (all sums of channel delays up
to ``t_end``), i.e. on every point where the solution is not smooth.  At a
switch time the step that ends there is computed with ``s_T = 0`` (left-hand
limit); then the switch is set and the derivative stored at the last anchor is
replaced by the right-hand one with a zero-amplitude backward jump
(``apply_jump``, the mechanism behind ``jitcdde.adjust_diff``) of width
``shift_ratio`` times the last step.  The same is done at t = 0, where the
constant past (zero derivative) meets the equations.  Because steps land on
the landmarks, no Runge-Kutta stage ever evaluates the past inside such a
tiny jump interval or across a kink, so both one-sided derivatives are kept
and the method keeps its order.

No flexsync code is used.
"""

from __future__ import annotations

from contextlib import chdir
from tempfile import TemporaryDirectory
from time import perf_counter

import numpy as np
import symengine as se
from jitcdde import jitcdde, t, y

from .problems import check_params, edge_list, paper_problem, ring_problem

__all__ = [
    "JitcddeClosedLoop",
    "ReleasedDDE",
    "landmarks",
    "paper_problem",
    "ring_problem",
    "simulate_jitcdde",
]

VARIABLES = ("q1", "v1", "q2", "v2", "sigma")
NV = len(VARIABLES)  # state variables per agent


def landmarks(
    delays, t_end: float, max_count: int = 100_000, tol: float = 1e-12, max_terms=None
) -> np.ndarray:
    """All sums of positive ``delays`` (with repetition) in ``(0, t_end]``, sorted.

    These are the points where the solution of a DDE with a kink at t = 0 (and
    releases at the delays) can be non-smooth; the integrator lands on them.
    ``max_terms`` keeps only sums of at most that many delays (the discontinuities
    of low order: each further delay smooths the solution by one more derivative).
    """
    ds = sorted({float(d) for d in delays if d > 0})
    if not ds:
        return np.empty(0)
    points = {0.0}
    frontier = [0.0]
    depth = 0
    while frontier and (max_terms is None or depth < max_terms):
        depth += 1
        new = []
        for p in frontier:
            for d in ds:
                q = p + d
                if q <= t_end * (1 + tol) and q not in points:
                    points.add(q)
                    new.append(q)
        if len(points) > max_count:
            raise ValueError("too many landmarks; restrict t_end or use commensurate delays")
        frontier = new
    arr = np.array(sorted(points - {0.0}))
    # merge points closer than tol (relative) to keep from taking zero-length steps
    keep = np.concatenate(([True], np.diff(arr) > tol * np.maximum(1.0, arr[1:])))
    return arr[keep]


class ReleasedDDE:
    """A compiled jitcdde model whose received jets are released by switches; ``run``.

    Subclasses set ``self.switches`` (one control parameter per distinct channel
    delay), ``self.delays``, ``self.max_delay`` and ``self.edges`` (``(receiver,
    sender, delay)`` triples), build ``self.dde`` with :meth:`_compile` and define
    ``_initial_state`` and ``_unpack``. ``landmark_terms`` bounds the delay sums the steps land on
    (:func:`landmarks`; ``None``: all).
    """

    landmark_terms = None

    def _compile(self, f, helpers, do_cse: bool, chunk_size: int, extra_compile_args) -> None:
        """``self.dde``: the right-hand side ``f`` with ``helpers``, compiled to C."""
        self.dde = jitcdde(
            f,
            n=len(f),
            delays=self.delays,
            max_delay=self.max_delay,
            control_pars=self.switches,
            automatic_anchor_helpers=True,
            verbose=False,
        )
        # The helpers were generated in dependency order.  jitcdde's own
        # (recursive, quadratic) helper sort would overflow the recursion
        # limit for N = 100, so they are installed after construction.
        self.dde.helpers = [(se.sympify(h), se.sympify(expr)) for h, expr in helpers]
        self.n_helpers = len(helpers)
        # build outside any project directory (setuptools would read its pyproject.toml)
        with TemporaryDirectory() as build_dir, chdir(build_dir):
            self.dde.compile_C(
                simplify=False,
                do_cse=do_cse,
                chunk_size=chunk_size,
                extra_compile_args=extra_compile_args,
            )

    def run(
        self,
        q0,
        t_end: float,
        times=None,
        rtol: float = 1e-9,
        atol: float = 1e-9,
        *,
        q20=None,
        first_step: float = 1e-4,
        min_step: float = 1e-14,
        max_step: float | None = None,
        shift_ratio: float = 1e-6,
    ) -> dict:
        """Integrate from the constant past on ``[0, t_end]``.

        ``times`` (default: every 0.01 s) are filled by jitcdde's cubic Hermite
        dense output of the step containing them.  Returns a dict with ``t``,
        the state variables (``q1, v1, q2, v2, sigma``, shape ``(len(t), N)``, or
        ``(len(t), N, n)`` for arms), ``integrate_s``, ``n_steps`` (accepted),
        ``n_rejected``.
        """
        start = perf_counter()
        dde = self.dde
        state0 = self._initial_state(q0, q20)
        if times is None:
            times = np.linspace(0.0, t_end, int(round(t_end / 0.01)) + 1)
        times = np.asarray(times, dtype=float)
        if np.any(np.diff(times) < 0) or times[0] < 0 or times[-1] > t_end * (1 + 1e-12):
            raise ValueError("times must be sorted and lie in [0, t_end]")

        size = state0.shape[0]
        dde.purge_past()
        dde.add_past_point(-max(1.0, self.max_delay), state0, np.zeros_like(state0))
        dde.add_past_point(0.0, state0, np.zeros_like(state0))
        dde.set_integration_parameters(
            atol=atol,
            rtol=rtol,
            first_step=first_step,
            min_step=min_step,
            max_step=max_step if max_step is not None else max(t_end, 1.0),
        )
        dde.set_parameters(*[0.0] * len(self.switches))
        DDE = dde.DDE
        dde.initial_discontinuities_handled = True  # handled below and at every release

        out = np.empty((len(times), size))
        idx = 0
        while idx < len(times) and times[idx] <= 0.0:
            out[idx] = state0
            idx += 1

        # replace the zero derivative of the constant past at t = 0 by f(0+)
        last_step = self.max_delay
        DDE.apply_jump(np.zeros(size), -shift_ratio * last_step, shift_ratio * last_step)

        marks = landmarks([d for _, _, d in self.edges], t_end, max_terms=self.landmark_terms)
        marks = list(marks[marks < t_end * (1 - 1e-12)]) + [float(t_end)]
        release_at = {d: k for k, d in enumerate(self.delays)}
        switch_values = [0.0] * len(self.switches)
        n_steps = n_rej = 0
        for target in marks:
            while True:
                t_now = DDE.get_t()
                remaining = target - t_now
                if remaining <= 1e-13 * max(1.0, target):
                    break
                dt_ctrl = dde.dt
                if remaining <= dt_ctrl:
                    h = remaining
                elif remaining < 2.0 * dt_ctrl:
                    h = 0.5 * remaining
                else:
                    h = dt_ctrl
                accepted = dde.try_single_step(h)
                if h < dt_ctrl:
                    # step-size control acted on a clipped step: rescale from h, and
                    # never let the clipping shrink the controller's step
                    factor = dde.dt / dt_ctrl
                    dde.dt = max(dt_ctrl, h * factor) if accepted else h * factor
                if not accepted:
                    n_rej += 1
                    continue
                DDE.accept_step()
                n_steps += 1
                t_new = DDE.get_t()
                last_step = t_new - t_now
                while idx < len(times) and times[idx] <= t_new:
                    out[idx] = DDE.get_recent_state(times[idx])
                    idx += 1
                if n_steps % 2000 == 0:
                    DDE.forget(self.max_delay)
            # landed on a landmark: release the channels whose delay is reached
            k = release_at.get(_match(target, self.delays))
            if k is not None and target < t_end:
                switch_values[k] = 1.0
                dde.set_parameters(*switch_values)
                dde.initial_discontinuities_handled = True
                w = shift_ratio * last_step
                DDE.apply_jump(np.zeros(size), DDE.get_t() - w, w)
            DDE.forget(self.max_delay)
        while idx < len(times):  # times within rounding of t_end
            out[idx] = DDE.get_recent_state(times[idx])
            idx += 1

        res = {"t": times, **self._unpack(out)}
        res.update(integrate_s=perf_counter() - start, n_steps=n_steps, n_rejected=n_rej)
        return res


class JitcddeClosedLoop(ReleasedDDE):
    """Compiled jitcdde model of the networked closed loop; ``run`` integrates it.

    Compile once, then ``run`` as often as needed (other initial angles,
    tolerances, horizons); the delays and parameters are fixed at compile time.

    Parameters
    ----------
    params, senders, delay, gains
        See ``problems.py``.
    do_cse : bool
        Passed to ``jitcdde.compile_C`` (SymPy CSE; slow for large N, and the
        explicit helpers already share all common subexpressions).
    chunk_size : int
        Passed to ``compile_C``; smaller chunks compile faster for large N.
    extra_compile_args : list of str or None
        Compiler flags (jitcdde's default: ``-O3 -ffast-math -march=native``).
    """

    def __init__(
        self,
        params: dict,
        senders,
        delay,
        gains: dict,
        *,
        do_cse: bool = False,
        chunk_size: int = 100,
        extra_compile_args=None,
    ):
        start = perf_counter()
        self.n_agents = n = len(senders)
        self.params = p = check_params(params, n)
        self.gains = g = {
            k: float(gains.get(k, 0.0)) for k in ("lam1", "Kd1", "Kd2", "b1", "b2", "c_hat")
        }
        self.edges = edge_list(senders, delay)
        self.delays = sorted({d for _, _, d in self.edges if d > 0})
        if not self.delays:
            raise ValueError(
                "jitcdde needs at least one positive delay (use scipy_steps for T = 0)"
            )
        self.max_delay = max(self.delays)
        self.switches = [se.Symbol(f"release_{k}") for k in range(len(self.delays))]
        switch_of = dict(zip(self.delays, self.switches, strict=True))

        helpers = []

        def helper(name, expr):
            sym = se.Symbol(name)
            helpers.append((sym, expr))
            return sym

        def num(x):
            return se.RealDouble(float(x))

        # own nominal jet (and sin/cos) of every agent
        sin1, cos1, acc, jerk = [], [], [], []
        for i in range(n):
            q1, v1, q2, v2 = (y(NV * i + k) for k in range(4))
            Mgl, K, D = num(p["Mgl"][i]), num(p["K"][i]), num(p["D"][i])
            sin1.append(helper(f"sin_{i}", se.sin(q1)))
            cos1.append(helper(f"cos_{i}", se.cos(q1)))
            acc.append(helper(f"a_{i}", (-Mgl * sin1[i] - K * (q1 - q2)) / D))
            jerk.append(helper(f"j_{i}", (-Mgl * cos1[i] * v1 - K * (v1 - v2)) / D))

        # transmitted jets as seen by the receivers (one set per sender and delay)
        tx = {}
        for _, r, d in self.edges:
            if (r, d) in tx:
                continue
            if d == 0:
                tx[(r, d)] = (y(NV * r), y(NV * r + 1), acc[r], jerk[r])
                continue
            k = self.delays.index(d)
            q1, v1, q2, v2 = (y(NV * r + m, t - d) for m in range(4))
            Mgl, K, D = num(p["Mgl"][r]), num(p["K"][r]), num(p["D"][r])
            s = switch_of[d]
            tx[(r, d)] = (
                helper(f"rq_{r}_{k}", q1),
                helper(f"rv_{r}_{k}", v1),
                helper(f"ra_{r}_{k}", s * (-Mgl * se.sin(q1) - K * (q1 - q2)) / D),
                helper(f"rj_{r}_{k}", s * (-Mgl * se.cos(q1) * v1 - K * (v1 - v2)) / D),
            )

        lam1, Kd1, Kd2 = num(g["lam1"]), num(g["Kd1"]), num(g["Kd2"])
        b1, b2, c_hat = num(g["b1"]), num(g["b2"]), num(g["c_hat"])
        f = []
        for i in range(n):
            q1, v1, q2, v2, sg = (y(NV * i + k) for k in range(NV))
            own = (q1, v1, acc[i], jerk[i])
            e = [se.Integer(0)] * 4
            for rcv, r, d in self.edges:
                if rcv == i:
                    e = [e[k] + own[k] - tx[(r, d)][k] for k in range(4)]
            e = [helper(f"e{k}_{i}", e[k]) for k in range(4)]
            Mgl, K, D = num(p["Mgl"][i]), num(p["K"][i]), num(p["D"][i])
            J, Lam2 = num(p["J"][i]), num(p["Lam2"][i])
            a, s1, c1 = acc[i], sin1[i], cos1[i]
            eps1 = v1 + lam1 * e[0]
            ur = helper(f"ur_{i}", -D * lam1 * e[1] + Mgl * s1 - Kd1 * eps1 - b1 * e[1])
            ur1 = helper(
                f"ur1_{i}", -D * lam1 * e[2] + Mgl * c1 * v1 - Kd1 * (a + lam1 * e[1]) - b1 * e[2]
            )
            ur2 = helper(
                f"ur2_{i}",
                -D * lam1 * e[3]
                - Mgl * s1 * v1**2
                + Mgl * c1 * a
                - Kd1 * (jerk[i] + lam1 * e[2])
                - b1 * e[3],
            )
            q2d = helper(f"q2d_{i}", ur / K + c_hat - sg)
            sdot = helper(f"sdot_{i}", lam1 * e[0] - Lam2 * (q2 - q2d))
            q2d1 = helper(f"q2d1_{i}", ur1 / K - sdot)
            q2d2 = ur2 / K - (lam1 * e[1] - Lam2 * (v2 - q2d1))
            qt, qt1 = q2 - q2d, v2 - q2d1
            eps2 = qt1 + Lam2 * qt
            u = helper(f"u_{i}", ur - Kd2 * eps2 + J * (q2d2 - Lam2 * qt1) - b2 * qt1)
            Ip, Bp = num(p["I"][i]), num(p["B"][i])
            f += [
                v1,
                (-Bp * v1 - Mgl * s1 - K * (q1 - q2)) / Ip,
                v2,
                (u + K * (q1 - q2)) / J,
                sdot,
            ]

        self._compile(f, helpers, do_cse, chunk_size, extra_compile_args)
        self.compile_s = perf_counter() - start

    def _initial_state(self, q0, q20) -> np.ndarray:
        n = self.n_agents
        q0 = np.broadcast_to(np.asarray(q0, dtype=float), (n,))
        q20 = q0 if q20 is None else np.broadcast_to(np.asarray(q20, dtype=float), (n,))
        state0 = np.zeros(NV * n)
        state0[0::NV], state0[2::NV] = q0, q20
        return state0

    def _unpack(self, out: np.ndarray) -> dict:
        return {name: out[:, k::NV].copy() for k, name in enumerate(VARIABLES)}


def _match(x: float, values, tol: float = 1e-12):
    for v in values:
        if abs(x - v) <= tol * max(1.0, v):
            return v
    return None


def simulate_jitcdde(
    params: dict,
    senders,
    delay,
    q0,
    gains: dict,
    t_end: float,
    times=None,
    rtol: float = 1e-9,
    atol: float = 1e-9,
    *,
    do_cse: bool = False,
    chunk_size: int = 100,
    extra_compile_args=None,
    **run_kwargs,
) -> dict:
    """Compile and integrate in one call.

    Returns the dict of :meth:`JitcddeClosedLoop.run` plus ``compile_s``
    (symbolic set-up, C code generation and compilation).
    """
    model = JitcddeClosedLoop(
        params,
        senders,
        delay,
        gains,
        do_cse=do_cse,
        chunk_size=chunk_size,
        extra_compile_args=extra_compile_args,
    )
    res = model.run(q0, t_end, times, rtol, atol, **run_kwargs)
    res["compile_s"] = model.compile_s
    return res
