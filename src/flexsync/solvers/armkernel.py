"""The compiled parts of n-joint planar arms: the stage function every driver calls.

The algorithm of :mod:`flexsync.solvers.reference` (what "exact" means here) for the
closed loop of :mod:`flexsync.armloop`, compiled as the arm counterpart of the one-joint
stage function of :mod:`flexsync.solvers.kernel`, with the same signatures and the same
flat layout: agent-joint ``p = i n + q`` owns one row of the state, the stage
derivatives, the signals and the history ring (7 floats per node: the packet ``q1,
q1', a1n, j1n``, or a motor packet ``q2, q2', 0, 0``, and the rates of the last three).
An arm's ``n`` rows are contiguous, because its physics couples its joints (``D(q1)``
is full). So every driver (fixed-step RK4, the explicit pairs, the W-method) runs arms
unchanged: :data:`MODEL` gives a driver these functions in place of the one-joint ones
(:func:`flexsync.solvers.compiled.driver`), and the W-method takes one Jacobian block
per arm (:mod:`flexsync.solvers.rosenbrock`). The lookups of the history ring and of
the channels are the one-joint kernel's.

One evaluation of the right-hand side is two passes over the arms: the stage state
``x + sum_m a_m k_m`` and each arm's own nominal jet (what a channel without delay
delivers), then the consensus errors, the controller and the plant. For large networks
each pass gives one block of arms to each numba thread. The passes, the node function
and the left rates are cached blocks (:func:`flexsync.solvers.compiled.block`), which
every driver calls: they compile once for all drivers (about 21 s of the first arm
run's 27.5 s), and another solver's first arm run then compiles only its driver.

The per-arm physics is :mod:`flexsync.arms` (closed-form ``D``, ``C``, ``G``, exact
derivatives in hyper-dual arithmetic, LDL solves) and the elementwise law of
:mod:`flexsync.controllers.paper`, compiled here, never rewritten: the result is the
reference's to the last bit. numba counts references to every array handed to a
compiled call (an atomic add per call and argument), so the passes call the ``*_in``
forms of those functions: each block keeps one work array of its own
(:func:`flexsync.arms.work_rows` rows), copies an arm's inputs into its input rows and
reads the results from its rows, with no allocation and two array arguments per call;
the loops over arms hand no helper the shared arrays, whose reference counts all
threads would otherwise fight over. (With the array-taking forms a step was 1.4-1.6x
slower.)

The parameters ``Pr`` the drivers hand through are the tuple ``(Pp, Pm, G, past_jet,
deg)``: packed true and nominal arms ``(N, L)``, gains ``(N, 7, n)``, the jet sent
before ``t = 0`` ``(N, 4, n)`` and the weighted in-degrees ``(N,)``
(:func:`flexsync.solvers.flat.flatten`).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexsync.arms import (
    _IA1,
    _IA1N,
    _IA2,
    _IB1,
    _IE0,
    _IKD1,
    _ILAM1,
    _IQ1,
    _IQ2,
    _IU,
    _inputs,
    arm_coriolis_matrix,
    arm_inertia_matrix,
    gravity_in,
    jet_rate_in,
    link_jet_in,
    plant_accelerations_in,
    reference_torque_jet_in,
    work_rows,
)
from flexsync.closedloop import PAPER, RIGID, RIGID_MOTOR, SIGNALS, motor_packets
from flexsync.controllers.baselines import pd_torque
from flexsync.controllers.paper import (
    GAIN_NAMES,
    desired_motor_sigma,
    desired_motor_two_state,
    motor_torque,
)
from flexsync.solvers import compiled
from flexsync.solvers.kernel import (
    _HELD,
    _INNER,
    _L_MODE,
    _L_S0,
    _PAST,
    _received,
    _scaled_square,
)

__all__ = ["MODEL", "PARALLEL_MIN_ROWS"]

#: Agent-joints from which the parallel build runs by default (512 two-link arms: a
#: stage then takes about half a millisecond). ``NUMBA_NUM_THREADS=1`` keeps every run
#: serial.
PARALLEL_MIN_ROWS = 1024
N_SIGNALS = len(SIGNALS)
# Rows of the gains (the order of GAIN_NAMES).
_LAM1, _LAM2, _KD1, _KD2, _B1, _B2, _C_HAT = range(len(GAIN_NAMES))
# Columns of the packed parameters (flexsync.arms): start of K, J, B2 less n^2.
_P_K, _P_J, _P_B2 = 2, 3, 4


# ---------------------------------------------------------------------------
# One evaluation: pass 1 (stage state, own jets), pass 2 (the rest)


@compiled.block("arms-jets")
def _jets_block(lo, hi, X3, ib, it, K, m0, ns, acoef, jets, Pr):
    """Stage state ``X3[it] = X3[ib] + sum_{m0 <= m < ns} acoef[m] K[m]`` of arms
    ``lo..hi-1`` and their nominal link acceleration and jerk ``jets[p] = (a1n, j1n)``."""
    Pm = Pr[1]
    R = X3.shape[2]
    n = X3.shape[1] // Pm.shape[0]
    wk = np.empty((work_rows(n), n))
    i0 = _inputs(n)
    pm = np.empty(Pm.shape[1])
    for i in range(lo, hi):
        for q in range(n):
            p = i * n + q
            for a in range(R):
                v = X3[ib, p, a]
                for m in range(m0, ns):
                    v += acoef[m] * K[m, p, a]
                X3[it, p, a] = v
            for a in range(4):  # input rows q1, q1', q2, q2' are the state's first four
                wk[i0 + a, q] = X3[it, p, a]
        for c in range(pm.shape[0]):
            pm[c] = Pm[i, c]
        link_jet_in(wk, pm)
        for q in range(n):
            jets[i * n + q, 0] = wk[n + 2, q]
            jets[i * n + q, 1] = wk[n + 3, q]


@register_jitable
def _load_packet_rates(wk, X3, ix, K, kk, i, n):
    """Arm ``i``'s state ``X3[ix]`` and accelerations ``K[kk]`` into ``wk``'s input rows
    (what :func:`flexsync.arms.jet_rate_in` reads)."""
    i0 = _inputs(n)
    for q in range(n):
        p = i * n + q
        for a in range(4):
            wk[i0 + a, q] = X3[ix, p, a]
        wk[i0 + _IA1, q] = K[kk, p, 1]
        wk[i0 + _IA2, q] = K[kk, p, 3]


@register_jitable
def _store_packet(Hh, slot, X3, ix, K, kk, jets, wk, i, n, motor):
    """Arm ``i``'s packet rows (state ``X3[ix]``, rates ``K[kk]``, own jets; ``wk``
    holding :func:`flexsync.arms.jet_rate_in`'s results) in ring slot ``slot``."""
    for q in range(n):
        p = i * n + q
        if motor:
            Hh[slot, p, 0] = X3[ix, p, 2]
            Hh[slot, p, 1] = X3[ix, p, 3]
            Hh[slot, p, 2] = 0.0
            Hh[slot, p, 3] = 0.0
            Hh[slot, p, 4] = K[kk, p, 3]
            Hh[slot, p, 5] = 0.0
            Hh[slot, p, 6] = 0.0
        else:
            Hh[slot, p, 0] = X3[ix, p, 0]
            Hh[slot, p, 1] = X3[ix, p, 1]
            Hh[slot, p, 2] = jets[p, 0]
            Hh[slot, p, 3] = jets[p, 1]
            Hh[slot, p, 4] = K[kk, p, 1]
            Hh[slot, p, 5] = wk[n + 3, q]
            Hh[slot, p, 6] = wk[n + 5, q]


@compiled.block("arms-dynamics")
def _dynamics_block(
    lo, hi, X3, ib, it, K, ko, sig, want_sig, jets, node_slot, Hh, Hm, latch, Li, Lc, net,
    Pr, flags, ecoef, n_err, rtol, atol,
):  # fmt: skip
    """Derivative ``K[ko]`` of arms ``lo..hi-1`` at the stage state ``X3[it]`` (own jets
    in ``jets``), their signals (if ``want_sig``) and history node (if ``node_slot >=
    0``); with ``n_err > 0`` the block's sum of squared scaled errors, as the one-joint
    stage function returns it."""
    indptr, senders, weights, classes = net
    Pp, Pm, G, past_jet, deg = Pr
    law = flags[2]
    motor = motor_packets(law)
    R = X3.shape[2]
    n = X3.shape[1] // Pm.shape[0]
    wk = np.empty((work_rows(n), n))  # the arm functions' scratch and inputs
    i0 = _inputs(n)
    q1, v1, a1, a2 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    e1, dqt, ddq2d = np.empty(n), np.empty(n), np.empty(n)
    pm, pp = np.empty(Pm.shape[1]), np.empty(Pp.shape[1])
    acc = 0.0
    for i in range(lo, hi):
        for c in range(pm.shape[0]):
            pm[c] = Pm[i, c]
            pp[c] = Pp[i, c]
        d = deg[i]
        for q in range(n):
            p = i * n + q
            for a in range(4):  # input rows q1, q1', q2, q2' are the state's first four
                wk[i0 + a, q] = X3[it, p, a]
            wk[i0 + _IA1N, q] = jets[p, 0]
            wk[i0 + _IA1N + 1, q] = jets[p, 1]
            wk[i0 + _ILAM1, q] = G[i, _LAM1, q]
            wk[i0 + _IKD1, q] = G[i, _KD1, q]
            wk[i0 + _IB1, q] = G[i, _B1, q]
            # The consensus error and its first three derivatives.
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            g3 = 0.0
            for ch in range(indptr[i], indptr[i + 1]):
                r = senders[ch]
                c = classes[ch]
                w = weights[ch]
                pr = r * n + q
                mode = Li[c, _L_MODE]
                if mode == _INNER:  # Hermite between stored nodes
                    z0, z1, z2, z3 = _received(Hh, Hm, Li, Lc, c, pr)
                    g0 += w * z0
                    g1 += w * z1
                    g2 += w * z2
                    g3 += w * z3
                elif mode == _PAST:
                    g0 += w * past_jet[r, 0, q]
                    g1 += w * past_jet[r, 1, q]
                    g2 += w * past_jet[r, 2, q]
                    g3 += w * past_jet[r, 3, q]
                elif mode == _HELD:  # a held packet, latched per channel
                    v = Li[c, _L_S0] * n + q
                    g0 += w * latch[v, 0]
                    g1 += w * latch[v, 1]
                    g2 += w * latch[v, 2]
                    g3 += w * latch[v, 3]
                elif motor:  # no delay: the sender's motor angle at its stage state
                    g0 += w * X3[it, pr, 2]
                    g1 += w * X3[it, pr, 3]
                else:  # no delay: the sender's jet at its stage state
                    g0 += w * X3[it, pr, 0]
                    g1 += w * X3[it, pr, 1]
                    g2 += w * jets[pr, 0]
                    g3 += w * jets[pr, 1]
            if motor:
                wk[i0 + _IE0, q] = d * X3[it, p, 2] - g0
                wk[i0 + _IE0 + 1, q] = d * X3[it, p, 3] - g1
                wk[i0 + _IE0 + 2, q] = 0.0 - g2
                wk[i0 + _IE0 + 3, q] = 0.0 - g3
            else:
                wk[i0 + _IE0, q] = d * X3[it, p, 0] - g0
                wk[i0 + _IE0 + 1, q] = d * X3[it, p, 1] - g1
                wk[i0 + _IE0 + 2, q] = d * jets[p, 0] - g2
                wk[i0 + _IE0 + 3, q] = d * jets[p, 1] - g3
        if law != PAPER:
            _baseline_torque(i, X3, it, K, ko, sig, want_sig, wk, pm, G, law)
        else:
            _paper_torque(i, X3, it, K, ko, sig, want_sig, wk, pm, G, e1, dqt, ddq2d, flags)
        plant_accelerations_in(wk, pp)  # a1, a2 to rows n + 2, n + 3
        for q in range(n):
            p = i * n + q
            a1[q] = wk[n + 2, q]
            a2[q] = wk[n + 3, q]
            wk[i0 + _IA1, q] = a1[q]
            wk[i0 + _IA2, q] = a2[q]
            K[ko, p, 0] = X3[it, p, 1]
            K[ko, p, 1] = a1[q]
            K[ko, p, 2] = X3[it, p, 3]
            K[ko, p, 3] = a2[q]
        if want_sig and law == PAPER:
            for q in range(n):
                q1[q] = X3[it, i * n + q, 0]
                v1[q] = X3[it, i * n + q, 1]
            _identity(i, X3, it, q1, v1, a1, a2, dqt, ddq2d, e1, pm, G, sig)
        if node_slot >= 0:
            if not motor:
                jet_rate_in(wk, pm)  # d/dt a1n, d/dt j1n to rows n + 3, n + 5
            _store_packet(Hh, node_slot, X3, it, K, ko, jets, wk, i, n, motor)
        if n_err > 0:
            for q in range(n):
                p = i * n + q
                for a in range(R):
                    e = 0.0
                    for m in range(n_err):
                        e += ecoef[m] * K[m, p, a]
                    acc += _scaled_square(e, X3[ib, p, a], X3[it, p, a], rtol, atol)
    return acc


@register_jitable(inline="always")
def _baseline_torque(i, X3, it, K, ko, sig, want_sig, wk, pm, G, law):
    """Torque of arm ``i`` under a baseline law (consensus error in ``wk``'s input
    rows) to its input row ``u``; ``s1, s2`` stay constant."""
    R = X3.shape[2]
    n = wk.shape[1]
    i0 = _inputs(n)
    gravity_in(wk, i0 + (_IQ2 if law == RIGID_MOTOR else _IQ1), 0, 1, pm)
    for q in range(n):
        p = i * n + q
        v = X3[it, p, 1] if law == RIGID else X3[it, p, 3]
        u = pd_torque(wk[1, q], v, wk[i0 + _IE0, q], G[i, 0, q], G[i, 1, q])
        wk[i0 + _IU, q] = u
        K[ko, p, R - 2] = 0.0
        K[ko, p, R - 1] = 0.0
        if want_sig:
            sig[p, 0] = u
            sig[p, 1] = wk[i0 + _IE0, q]
            for c in range(2, N_SIGNALS):
                sig[p, c] = np.nan


@register_jitable(inline="always")
def _paper_torque(i, X3, it, K, ko, sig, want_sig, wk, pm, G, e1, dqt, ddq2d, flags):
    """Torque of arm ``i`` under the paper's law to ``wk``'s input row ``u``, with the
    controller's and ``s1, s2``'s rates and the signals; ``e1``, ``dqt``, ``ddq2d``
    (per joint) are kept for the identity."""
    two_state, velocity_damping, _ = flags
    R = X3.shape[2]
    n = wk.shape[1]
    ng = n * n
    i0 = _inputs(n)
    reference_torque_jet_in(wk, pm)  # u_r and its derivatives to rows 0, 1, 2
    for q in range(n):
        p = i * n + q
        Kn = pm[ng + _P_K * n + q]
        lam1, lam2 = G[i, _LAM1, q], G[i, _LAM2, q]
        q2, v2 = X3[it, p, 2], X3[it, p, 3]
        e0, e1[q] = wk[i0 + _IE0, q], wk[i0 + _IE0 + 1, q]
        ur = wk[0, q]
        if two_state:
            q2d, dq2d, ddq2d[q], dc0, dc1 = desired_motor_two_state(
                q2, v2, X3[it, p, 4], X3[it, p, 5], ur, wk[1, q], wk[2, q], e0, e1[q], Kn,
                lam1, lam2, G[i, _C_HAT, q],
            )  # fmt: skip
            K[ko, p, 5] = dc1
        else:
            q2d, dq2d, ddq2d[q], dc0 = desired_motor_sigma(
                q2, v2, X3[it, p, 4], ur, wk[1, q], wk[2, q], e0, e1[q], Kn, lam1, lam2,
                G[i, _C_HAT, q],
            )  # fmt: skip
        u, eps2 = motor_torque(
            q2, v2, q2d, dq2d, ddq2d[q], ur, pm[ng + _P_J * n + q], pm[ng + _P_B2 * n + q],
            lam2, G[i, _KD2, q], G[i, _B2, q], velocity_damping,
        )  # fmt: skip
        wk[i0 + _IU, q] = u
        dqt[q] = v2 - dq2d
        eps1 = X3[it, p, 1] + lam1 * e0
        K[ko, p, 4] = dc0
        K[ko, p, R - 2] = eps1
        K[ko, p, R - 1] = eps2
        if want_sig:
            sig[p, 0] = u
            sig[p, 1] = e0
            sig[p, 2] = eps1
            sig[p, 3] = eps2
            sig[p, 4] = ur
            sig[p, 7] = q2d


@register_jitable
def _identity(i, X3, it, q1, v1, a1, a2, dqt, ddq2d, e1, p, G, sig):
    """Signal columns 5 and 6 of arm ``i``: the closed-loop identity of
    :func:`flexsync.armloop.arm_derivatives` with the nominal ``D``, ``C``, ``K``,
    ``J`` (columns 2, 3 hold ``eps1``, ``eps2``)."""
    R = X3.shape[2]
    n = q1.shape[0]
    ng = n * n
    D = arm_inertia_matrix(q1, p)
    C = arm_coriolis_matrix(q1, v1, p)
    for a in range(n):
        pa = i * n + a
        dd = 0.0
        cc = 0.0
        for b in range(n):
            dd += D[a, b] * (a1[b] + G[i, _LAM1, b] * e1[b])
            cc += C[a, b] * sig[i * n + b, 2]
        spring = p[ng + _P_K * n + a] * (X3[it, pa, R - 2] - X3[it, pa, R - 1])
        eps1 = sig[pa, 2]
        sig[pa, 5] = dd + cc + G[i, _KD1, a] * eps1 + spring + G[i, _B1, a] * e1[a]
        sig[pa, 6] = (
            p[ng + _P_J * n + a] * (a2[a] - ddq2d[a] + G[i, _LAM2, a] * dqt[a])
            + G[i, _KD2, a] * sig[pa, 3]
            - spring
            + G[i, _B2, a] * dqt[a]
        )


# ---------------------------------------------------------------------------
# The stage function and the node functions, with the one-joint kernel's signatures


@nb.njit(inline="always", error_model="numpy")
def _stage_block(
    lo, hi, X3, ib, it, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
    Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol, atol,
):  # fmt: skip
    """:func:`flexsync.solvers.kernel._stage_block` for arms ``lo..hi-1``: both passes
    (the serial drivers call it on every arm)."""
    ib, it, m0, ns, ko = np.int64(ib), np.int64(it), np.int64(m0), np.int64(ns), np.int64(ko)
    _jets_block(np.int64(lo), np.int64(hi), X3, ib, it, K, m0, ns, acoef, jets, Pr)
    return _dynamics_block(
        np.int64(lo), np.int64(hi), X3, ib, it, K, ko, sig, want_sig, jets,
        np.int64(node_slot), Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, np.int64(n_err),
        rtol, atol,
    )  # fmt: skip


@compiled.block("arms-nodes")
def _node_block(lo, hi, node_slot, X3, ix, K, kk, jets, Hh, Pr, flags, blowup):
    """Store the history node of rows ``lo..hi-1`` (whole arms) from state ``X3[ix]``,
    rate ``K[kk]`` and own jets; returns the number of state entries beyond
    ``blowup``."""
    Pm = Pr[1]
    R = X3.shape[2]
    n = X3.shape[1] // Pm.shape[0]
    motor = motor_packets(flags[2])
    wk = np.empty((work_rows(n), n))
    pm = np.empty(Pm.shape[1])
    bad = 0
    for i in range(lo // n, hi // n):
        if not motor:
            for c in range(pm.shape[0]):
                pm[c] = Pm[i, c]
            _load_packet_rates(wk, X3, ix, K, kk, i, n)
            jet_rate_in(wk, pm)
        _store_packet(Hh, node_slot, X3, ix, K, kk, jets, wk, i, n, motor)
        for p in range(i * n, i * n + n):
            for a in range(R):
                if not (abs(X3[ix, p, a]) <= blowup):
                    bad += 1
    return bad


@compiled.block("arms-left-rates")
def _left_rates_block(slot, X3, ix, K, kk, jets, Hm, Pr, flags):
    """Left rates of every arm's packet at a jump node (state ``X3[ix]``, left
    derivative ``K[kk]``) into slot ``slot`` of the left-rate ring ``Hm``: ``(a1, a1n',
    j1n')``, or ``(a2, 0, 0)`` of a motor packet."""
    Pm = Pr[1]
    N = Pm.shape[0]
    n = X3.shape[1] // N
    motor = motor_packets(flags[2])
    wk = np.empty((work_rows(n), n))
    pm = np.empty(Pm.shape[1])
    for i in range(N):
        if motor:
            for q in range(n):
                Hm[slot, i * n + q, 0] = K[kk, i * n + q, 3]
                Hm[slot, i * n + q, 1] = 0.0
                Hm[slot, i * n + q, 2] = 0.0
            continue
        for c in range(pm.shape[0]):
            pm[c] = Pm[i, c]
        _load_packet_rates(wk, X3, ix, K, kk, i, n)
        jet_rate_in(wk, pm)
        for q in range(n):
            Hm[slot, i * n + q, 0] = K[kk, i * n + q, 1]
            Hm[slot, i * n + q, 1] = wk[n + 3, q]
            Hm[slot, i * n + q, 2] = wk[n + 5, q]


@nb.njit(inline="always", error_model="numpy")
def _node_serial(lo, hi, node_slot, X3, ix, K, kk, jets, Hh, Pr, flags, blowup):
    """:func:`flexsync.solvers.kernel._node_block` for rows ``lo..hi-1`` (whole arms)."""
    return _node_block(
        np.int64(lo), np.int64(hi), np.int64(node_slot), X3, np.int64(ix), K, np.int64(kk),
        jets, Hh, Pr, flags, blowup,
    )  # fmt: skip


@nb.njit(inline="always", error_model="numpy")
def _left_rates(slot, X3, ix, K, kk, jets, Hm, Pr, flags):
    """:func:`flexsync.solvers.kernel._left_rates` for arms."""
    _left_rates_block(np.int64(slot), X3, np.int64(ix), K, np.int64(kk), jets, Hm, Pr, flags)


# Parallel passes: one block of arms per thread and pass, inlined into the parallel
# drivers; the prange bodies call the cached blocks.


@nb.njit(inline="always", error_model="numpy")
def _stage_parallel(
    nblk, X3, ib, it, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
    Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol, atol,
):  # fmt: skip
    N = net[0].shape[0] - 1
    size = (N + nblk - 1) // nblk
    ib, it, m0, ns, ko = np.int64(ib), np.int64(it), np.int64(m0), np.int64(ns), np.int64(ko)
    node_slot, n_err = np.int64(node_slot), np.int64(n_err)
    for b in nb.prange(nblk):
        _jets_block(b * size, min(N, (b + 1) * size), X3, ib, it, K, m0, ns, acoef, jets, Pr)
    part = np.zeros(nblk)
    for b in nb.prange(nblk):
        part[b] = _dynamics_block(
            b * size, min(N, (b + 1) * size), X3, ib, it, K, ko, sig, want_sig, jets,
            node_slot, Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol, atol,
        )  # fmt: skip
    return part.sum()


@nb.njit(inline="always", error_model="numpy")
def _node_parallel(nblk, node_slot, X3, ix, K, kk, jets, Hh, Pr, flags, blowup):
    N = Pr[1].shape[0]
    n = X3.shape[1] // N
    size = (N + nblk - 1) // nblk
    part = np.zeros(nblk, dtype=np.int64)
    node_slot, ix, kk = np.int64(node_slot), np.int64(ix), np.int64(kk)
    for b in nb.prange(nblk):
        part[b] = _node_block(
            b * size * n, min(N, (b + 1) * size) * n, node_slot, X3, ix, K, kk, jets, Hh, Pr,
            flags, blowup,
        )  # fmt: skip
    return part.sum()


#: The arms' parts as the drivers read them (:func:`flexsync.solvers.compiled.driver`).
MODEL = compiled.Model(
    name="arms",
    reads=dict(
        _stage_block=_stage_block,
        _stage_parallel=_stage_parallel,
        _node_block=_node_serial,
        _node_parallel=_node_parallel,
        _left_rates=_left_rates,
    ),
    coupled=True,
    parallel_min_rows=PARALLEL_MIN_ROWS,
    blocks=(_jets_block, _dynamics_block, _node_block, _left_rates_block),
    block_seconds=25,
)
