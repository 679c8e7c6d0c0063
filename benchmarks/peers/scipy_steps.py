"""Second peer: method of steps with SciPy's DOP853 (independent of flexsync and jitcdde).

Used for T = 0 (a plain ODE, which jitcdde cannot take) and as a high-order
cross-check of the jitcdde peer.  Only one common delay ``T`` is supported:
on ``[kT, (k+1)T]`` the delayed state is the DOP853 dense output of the
previous interval (7th order); on ``[0, T]`` it is the constant past and the
received acceleration and jerk are 0 (the jet of a constant past).  Every
interval starts a fresh integration, so the kinks at ``kT`` are never stepped
over.  The equations are written out again here in NumPy, so this is also an
independent check of the symbolic jitcdde model.
"""

from __future__ import annotations

from time import perf_counter

import numpy as np
from scipy.integrate import solve_ivp

from .problems import check_params, edge_list

__all__ = ["closed_loop_rhs", "simulate_scipy"]

NV = 5


def _jet(p, q1, v1, q2, v2):
    a = (-p["Mgl"] * np.sin(q1) - p["K"] * (q1 - q2)) / p["D"]
    j = (-p["Mgl"] * np.cos(q1) * v1 - p["K"] * (v1 - v2)) / p["D"]
    return a, j


def closed_loop_rhs(x, x_delayed, released: bool, p: dict, g: dict, rcv, snd):
    """Right-hand side; ``x_delayed`` is the state at ``t - T`` (``x`` itself for T = 0)."""
    q1, v1, q2, v2, sg = (x[k::NV] for k in range(NV))
    a, j = _jet(p, q1, v1, q2, v2)
    dq1, dv1, dq2, dv2 = (x_delayed[k::NV] for k in range(4))
    ra, rj = _jet(p, dq1, dv1, dq2, dv2)
    if not released:
        ra, rj = 0.0 * ra, 0.0 * rj
    n = len(q1)
    own = (q1, v1, a, j)
    recv = (dq1, dv1, ra, rj)
    e = [np.bincount(rcv, weights=own[k][rcv] - recv[k][snd], minlength=n) for k in range(4)]
    lam1, Kd1, Kd2, b1, b2 = g["lam1"], g["Kd1"], g["Kd2"], g["b1"], g["b2"]
    D, Mgl, K, J, L2 = p["D"], p["Mgl"], p["K"], p["J"], p["Lam2"]
    s1, c1 = np.sin(q1), np.cos(q1)
    eps1 = v1 + lam1 * e[0]
    ur = -D * lam1 * e[1] + Mgl * s1 - Kd1 * eps1 - b1 * e[1]
    ur1 = -D * lam1 * e[2] + Mgl * c1 * v1 - Kd1 * (a + lam1 * e[1]) - b1 * e[2]
    ur2 = -D * lam1 * e[3] - Mgl * s1 * v1**2 + Mgl * c1 * a - Kd1 * (j + lam1 * e[2]) - b1 * e[3]
    q2d = ur / K + g["c_hat"] - sg
    sdot = lam1 * e[0] - L2 * (q2 - q2d)
    q2d1 = ur1 / K - sdot
    q2d2 = ur2 / K - (lam1 * e[1] - L2 * (v2 - q2d1))
    qt, qt1 = q2 - q2d, v2 - q2d1
    eps2 = qt1 + L2 * qt
    u = ur - Kd2 * eps2 + J * (q2d2 - L2 * qt1) - b2 * qt1
    dx = np.empty_like(x)
    dx[0::NV] = v1
    dx[1::NV] = (-p["B"] * v1 - Mgl * s1 - K * (q1 - q2)) / p["I"]
    dx[2::NV] = v2
    dx[3::NV] = (u + K * (q1 - q2)) / J
    dx[4::NV] = sdot
    return dx


def simulate_scipy(
    params: dict,
    senders,
    delay: float,
    q0,
    gains: dict,
    t_end: float,
    times=None,
    rtol: float = 1e-12,
    atol: float = 1e-12,
    *,
    method: str = "DOP853",
) -> dict:
    """Method of steps (one common delay, or T = 0) with SciPy's ``method``.

    Returns ``t, q1, v1, q2, v2, sigma``, ``integrate_s`` and the work summed over the
    intervals: ``n_steps``, ``nfev`` (finite-difference Jacobians included), ``njev``
    and ``nlu`` (implicit methods).
    """
    start = perf_counter()
    n = len(senders)
    p = check_params(params, n)
    g = {k: float(gains.get(k, 0.0)) for k in ("lam1", "Kd1", "Kd2", "b1", "b2", "c_hat")}
    edges = edge_list(senders, delay)
    if len({d for _, _, d in edges}) != 1:
        raise ValueError("simulate_scipy supports one common delay only")
    T = float(edges[0][2])
    rcv = np.array([e[0] for e in edges])
    snd = np.array([e[1] for e in edges])
    if times is None:
        times = np.linspace(0.0, t_end, int(round(t_end / 0.01)) + 1)
    times = np.asarray(times, dtype=float)
    q0 = np.broadcast_to(np.asarray(q0, dtype=float), (n,))
    x0 = np.zeros(NV * n)
    x0[0::NV] = x0[2::NV] = q0
    out = np.empty((len(times), NV * n))
    work = dict.fromkeys(("n_steps", "nfev", "njev", "nlu"), 0)

    def count(sol):
        work["n_steps"] += len(sol.t) - 1
        for key in ("nfev", "njev", "nlu"):
            work[key] += int(getattr(sol, key))

    if T == 0.0:
        sol = solve_ivp(
            lambda _t, x: closed_loop_rhs(x, x, True, p, g, rcv, snd),
            (0.0, t_end),
            x0,
            method=method,
            rtol=rtol,
            atol=atol,
            dense_output=True,
        )
        if not sol.success:
            raise RuntimeError(sol.message)
        out[:] = sol.sol(times).T
        count(sol)
    else:
        prev = None  # dense output on the previous interval
        n_int = int(np.ceil(t_end / T - 1e-12))
        x = x0
        for k in range(n_int):
            t0, t1 = k * T, min((k + 1) * T, t_end)
            if prev is None:

                def rhs(_t, xx):
                    return closed_loop_rhs(xx, x0, False, p, g, rcv, snd)
            else:

                def rhs(tt, xx, prev=prev):
                    return closed_loop_rhs(xx, prev(tt - T), True, p, g, rcv, snd)

            sol = solve_ivp(
                rhs, (t0, t1), x, method=method, rtol=rtol, atol=atol, dense_output=True
            )
            if not sol.success:
                raise RuntimeError(sol.message)
            count(sol)
            mask = (times >= t0) & (times <= t1)
            out[mask] = sol.sol(times[mask]).T
            prev, x = sol.sol, sol.y[:, -1]

    res = {"t": times}
    for k, name in enumerate(("q1", "v1", "q2", "v2", "sigma")):
        res[name] = out[:, k::NV].copy()
    res.update(integrate_s=perf_counter() - start, **work)
    return res
