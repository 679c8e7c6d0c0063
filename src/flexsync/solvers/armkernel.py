"""Compiled fixed-step RK4 for networks of n-joint planar arms (numba, cached on disk).

The algorithm of :mod:`flexsync.solvers.reference` (what "exact" means here) for the
closed loop of :mod:`flexsync.armloop`, compiled: classical RK4 on a
:class:`~flexsync.solvers.grid.TimeGrid`, the transmitted link jets
``(q1, q1', a1n, j1n)`` kept as nodes with their rates and read back by cubic Hermite
interpolation, both one-sided rates at the nodes equal to a delay. Arrays keep the
layout of :class:`~flexsync.armloop.ArmLoop`: agent ``i`` owns ``x[i]`` of shape
``(rows, n)`` (``q1, q1', q2, q2'``, controller states, ``s1, s2``), because its
physics couples its joints (``D(q1)`` is full).

* History: a ring of the last ``B`` nodes (:func:`~flexsync.solvers.flat.ring_size`)
  of 7 rows per agent-joint (agent ``i``, joint ``q``: row ``i n + q``, the one-joint
  kernel's layout), the packet ``q1, q1', a1n, j1n`` (or a motor packet ``q2, q2', 0,
  0``) and the rates of the last three; a past that varies in time is stored as nodes
  before 0 (:func:`~flexsync.solvers.flat.past_history`).
* Channels are CSR by receiver: one lookup row per distinct constant delay
  (:func:`~flexsync.solvers.kernel._locate`) and one per other channel, filled by the
  one-joint kernel's :func:`~flexsync.solvers.kernel._locate_channels_block` (sine
  delays, switching delays, jitter, random walks, sampled channels with loss, their
  held packets latched per channel). At every jump node (``grid.jump``) the left rates
  of every packet are kept in a ring, which a lookup whose right node it is reads.
* One evaluation of the right-hand side is two passes over the agents: the stage
  state ``x + sum_m a_m k_m`` and each arm's own nominal jet (what a channel without
  delay delivers), then the consensus errors, the controller and the plant. For
  large networks each pass gives one block of agents to each numba thread.

The per-arm physics is :mod:`flexsync.arms` (closed-form ``D``, ``C``, ``G``, exact
derivatives in hyper-dual arithmetic, LDL solves) and the elementwise law of
:mod:`flexsync.controllers.paper`, compiled here, never rewritten: the result is the
reference's to the last bit. numba counts references to every array handed to a
compiled call (an atomic add per call and argument), so the kernel calls the ``*_in``
forms of those functions: each block keeps one work array of its own
(:func:`flexsync.arms.work_rows` rows), copies an agent's inputs into its input rows
and reads the results from its rows, with no allocation and two array arguments per
call; the loops over agents hand no helper the shared arrays, whose reference counts
all threads would otherwise fight over. (With the array-taking forms a step was
1.4-1.6x slower.) The driver is compiled serial or parallel and cached as
:mod:`flexsync.solvers.compiled` describes; its cache entries carry a hash of those
modules' sources, so an edit there compiles afresh.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexsync.armloop import ArmLoop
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
    arm_jet_rate,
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
from flexsync.result import empty_record
from flexsync.solvers import compiled
from flexsync.solvers.flat import (
    all_records,
    channel_tables,
    lookup_rows,
    past_history,
    ring_size,
)
from flexsync.solvers.grid import TimeGrid
from flexsync.solvers.kernel import (
    _HELD,
    _INNER,
    _L_MODE,
    _L_S0,
    _PAST,
    _first_bad,
    _locate,
    _locate_channels_block_call,
    _locate_channels_parallel,
    _received,
    _rk4_update_block,
    _rk4_update_parallel,
    _store_past,
    n_blocks,
)
from flexsync.solvers.reference import _SNAP
from flexsync.solvers.rk4 import rk4_evaluation

__all__ = ["integrate", "PARALLEL_MIN_AGENTS"]

#: Arms from which the parallel build runs by default (a stage then takes about half a
#: millisecond). ``NUMBA_NUM_THREADS=1`` keeps every run serial.
PARALLEL_MIN_AGENTS = 512
N_SIGNALS = len(SIGNALS)
#: Rows per agent and joint and node in the history ring.
H_ROWS = 7
# Rows of the gains (the order of GAIN_NAMES).
_LAM1, _LAM2, _KD1, _KD2, _B1, _B2, _C_HAT = range(len(GAIN_NAMES))
# Columns of the packed parameters (flexsync.arms): start of K, J, B2 less n^2.
_P_K, _P_J, _P_B2 = 2, 3, 4


# ---------------------------------------------------------------------------
# One evaluation: pass 1 (stage state, own jets), pass 2 (the rest)


@register_jitable
def _jets_block(lo, hi, X, S, K, m0, ns, acoef, J, Pm):
    """Stage state ``S = X + sum_{m0 <= m < ns} acoef[m] K[m]`` and the nominal link
    acceleration and jerk ``J[i] = (a1n, j1n)`` of agents ``lo..hi-1``."""
    R, n = X.shape[1], X.shape[2]
    wk = np.empty((work_rows(n), n))
    i0 = _inputs(n)
    pm = np.empty(Pm.shape[1])
    for i in range(lo, hi):
        for a in range(R):
            for q in range(n):
                v = X[i, a, q]
                for m in range(m0, ns):
                    v += acoef[m] * K[m, i, a, q]
                S[i, a, q] = v
        for a in range(4):  # input rows q1, q1', q2, q2' are the state's first four
            for q in range(n):
                wk[i0 + a, q] = S[i, a, q]
        for c in range(pm.shape[0]):
            pm[c] = Pm[i, c]
        link_jet_in(wk, pm)
        for q in range(n):
            J[i, 0, q] = wk[n + 2, q]
            J[i, 1, q] = wk[n + 3, q]


@register_jitable
def _dynamics_block(
    lo, hi, S, K, ko, sig, want_sig, J, node_slot, Hh, Hm, latch, Li, Lc, net, Pp, Pm, G, past_jet,
    deg, flags,
):  # fmt: skip
    """Derivative ``K[ko]`` of agents ``lo..hi-1`` at the stage state ``S`` (own jets
    in ``J``), their signals (if ``want_sig``) and history node (if ``node_slot >= 0``).
    """
    indptr, senders, weights, classes = net
    law = flags[2]
    motor = motor_packets(law)
    n = S.shape[2]
    wk = np.empty((work_rows(n), n))  # the arm functions' scratch and inputs
    i0 = _inputs(n)
    q1, v1, a1, a2 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    e1, dqt, ddq2d = np.empty(n), np.empty(n), np.empty(n)
    pm, pp = np.empty(Pm.shape[1]), np.empty(Pp.shape[1])
    for i in range(lo, hi):
        for c in range(pm.shape[0]):
            pm[c] = Pm[i, c]
            pp[c] = Pp[i, c]
        d = deg[i]
        for q in range(n):
            for a in range(4):  # input rows q1, q1', q2, q2' are the state's first four
                wk[i0 + a, q] = S[i, a, q]
            wk[i0 + _IA1N, q] = J[i, 0, q]
            wk[i0 + _IA1N + 1, q] = J[i, 1, q]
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
                    g0 += w * S[r, 2, q]
                    g1 += w * S[r, 3, q]
                else:  # no delay: the sender's jet at its stage state
                    g0 += w * S[r, 0, q]
                    g1 += w * S[r, 1, q]
                    g2 += w * J[r, 0, q]
                    g3 += w * J[r, 1, q]
            if motor:
                wk[i0 + _IE0, q] = d * S[i, 2, q] - g0
                wk[i0 + _IE0 + 1, q] = d * S[i, 3, q] - g1
                wk[i0 + _IE0 + 2, q] = 0.0 - g2
                wk[i0 + _IE0 + 3, q] = 0.0 - g3
            else:
                wk[i0 + _IE0, q] = d * S[i, 0, q] - g0
                wk[i0 + _IE0 + 1, q] = d * S[i, 1, q] - g1
                wk[i0 + _IE0 + 2, q] = d * J[i, 0, q] - g2
                wk[i0 + _IE0 + 3, q] = d * J[i, 1, q] - g3
        if law != PAPER:
            _baseline_torque(i, S, K, ko, sig, want_sig, wk, pm, G, law)
        else:
            _paper_torque(i, S, K, ko, sig, want_sig, wk, pm, G, e1, dqt, ddq2d, flags)
        plant_accelerations_in(wk, pp)  # a1, a2 to rows n + 2, n + 3
        for q in range(n):
            a1[q] = wk[n + 2, q]
            a2[q] = wk[n + 3, q]
            wk[i0 + _IA1, q] = a1[q]
            wk[i0 + _IA2, q] = a2[q]
            K[ko, i, 0, q] = S[i, 1, q]
            K[ko, i, 1, q] = a1[q]
            K[ko, i, 2, q] = S[i, 3, q]
            K[ko, i, 3, q] = a2[q]
        if want_sig and law == PAPER:
            for q in range(n):
                q1[q] = S[i, 0, q]
                v1[q] = S[i, 1, q]
            _identity(i, S, q1, v1, a1, a2, dqt, ddq2d, e1, pm, G, sig)
        if node_slot >= 0 and motor:
            for q in range(n):
                pr = i * n + q
                Hh[node_slot, pr, 0] = S[i, 2, q]
                Hh[node_slot, pr, 1] = S[i, 3, q]
                Hh[node_slot, pr, 2] = 0.0
                Hh[node_slot, pr, 3] = 0.0
                Hh[node_slot, pr, 4] = a2[q]
                Hh[node_slot, pr, 5] = 0.0
                Hh[node_slot, pr, 6] = 0.0
        elif node_slot >= 0:
            jet_rate_in(wk, pm)  # d/dt a1n, d/dt j1n to rows n + 3, n + 5
            for q in range(n):
                pr = i * n + q
                Hh[node_slot, pr, 0] = S[i, 0, q]
                Hh[node_slot, pr, 1] = S[i, 1, q]
                Hh[node_slot, pr, 2] = J[i, 0, q]
                Hh[node_slot, pr, 3] = J[i, 1, q]
                Hh[node_slot, pr, 4] = a1[q]
                Hh[node_slot, pr, 5] = wk[n + 3, q]
                Hh[node_slot, pr, 6] = wk[n + 5, q]


@register_jitable(inline="always")
def _baseline_torque(i, S, K, ko, sig, want_sig, wk, pm, G, law):
    """Torque of agent ``i`` under a baseline law (consensus error in ``wk``'s input
    rows) to its input row ``u``; ``s1, s2`` stay constant."""
    R, n = S.shape[1], S.shape[2]
    i0 = _inputs(n)
    gravity_in(wk, i0 + (_IQ2 if law == RIGID_MOTOR else _IQ1), 0, 1, pm)
    for q in range(n):
        v = S[i, 1, q] if law == RIGID else S[i, 3, q]
        u = pd_torque(wk[1, q], v, wk[i0 + _IE0, q], G[i, 0, q], G[i, 1, q])
        wk[i0 + _IU, q] = u
        K[ko, i, R - 2, q] = 0.0
        K[ko, i, R - 1, q] = 0.0
        if want_sig:
            sig[i, 0, q] = u
            sig[i, 1, q] = wk[i0 + _IE0, q]
            for c in range(2, N_SIGNALS):
                sig[i, c, q] = np.nan


@register_jitable(inline="always")
def _paper_torque(i, S, K, ko, sig, want_sig, wk, pm, G, e1, dqt, ddq2d, flags):
    """Torque of agent ``i`` under the paper's law to ``wk``'s input row ``u``, with the
    controller's and ``s1, s2``'s rates and the signals; ``e1``, ``dqt``, ``ddq2d``
    (per joint) are kept for the identity."""
    two_state, velocity_damping, _ = flags
    R, n = S.shape[1], S.shape[2]
    ng = n * n
    i0 = _inputs(n)
    reference_torque_jet_in(wk, pm)  # u_r and its derivatives to rows 0, 1, 2
    for q in range(n):
        Kn = pm[ng + _P_K * n + q]
        lam1, lam2 = G[i, _LAM1, q], G[i, _LAM2, q]
        q2, v2 = S[i, 2, q], S[i, 3, q]
        e0, e1[q] = wk[i0 + _IE0, q], wk[i0 + _IE0 + 1, q]
        ur = wk[0, q]
        if two_state:
            q2d, dq2d, ddq2d[q], dc0, dc1 = desired_motor_two_state(
                q2, v2, S[i, 4, q], S[i, 5, q], ur, wk[1, q], wk[2, q], e0, e1[q], Kn, lam1,
                lam2, G[i, _C_HAT, q],
            )  # fmt: skip
            K[ko, i, 5, q] = dc1
        else:
            q2d, dq2d, ddq2d[q], dc0 = desired_motor_sigma(
                q2, v2, S[i, 4, q], ur, wk[1, q], wk[2, q], e0, e1[q], Kn, lam1, lam2,
                G[i, _C_HAT, q],
            )  # fmt: skip
        u, eps2 = motor_torque(
            q2, v2, q2d, dq2d, ddq2d[q], ur, pm[ng + _P_J * n + q], pm[ng + _P_B2 * n + q],
            lam2, G[i, _KD2, q], G[i, _B2, q], velocity_damping,
        )  # fmt: skip
        wk[i0 + _IU, q] = u
        dqt[q] = v2 - dq2d
        eps1 = S[i, 1, q] + lam1 * e0
        K[ko, i, 4, q] = dc0
        K[ko, i, R - 2, q] = eps1
        K[ko, i, R - 1, q] = eps2
        if want_sig:
            sig[i, 0, q] = u
            sig[i, 1, q] = e0
            sig[i, 2, q] = eps1
            sig[i, 3, q] = eps2
            sig[i, 4, q] = ur
            sig[i, 7, q] = q2d


@register_jitable
def _identity(i, S, q1, v1, a1, a2, dqt, ddq2d, e1, p, G, sig):
    """Signal rows 5 and 6 of agent ``i``: the closed-loop identity of
    :func:`flexsync.armloop.arm_derivatives` with the nominal ``D``, ``C``, ``K``,
    ``J`` (``sig[i]`` rows 2, 3 hold ``eps1``, ``eps2``)."""
    R, n = S.shape[1], S.shape[2]
    ng = n * n
    D = arm_inertia_matrix(q1, p)
    C = arm_coriolis_matrix(q1, v1, p)
    for a in range(n):
        dd = 0.0
        cc = 0.0
        for b in range(n):
            dd += D[a, b] * (a1[b] + G[i, _LAM1, b] * e1[b])
            cc += C[a, b] * sig[i, 2, b]
        spring = p[ng + _P_K * n + a] * (S[i, R - 2, a] - S[i, R - 1, a])
        eps1 = sig[i, 2, a]
        sig[i, 5, a] = dd + cc + G[i, _KD1, a] * eps1 + spring + G[i, _B1, a] * e1[a]
        sig[i, 6, a] = (
            p[ng + _P_J * n + a] * (a2[a] - ddq2d[a] + G[i, _LAM2, a] * dqt[a])
            + G[i, _KD2, a] * sig[i, 3, a]
            - spring
            + G[i, _B2, a] * dqt[a]
        )


@register_jitable
def _left_rates(slot, S, K, kk, Hm, Pm, motor):
    """Left rates of every arm's packet at a jump node (state ``S``, left derivative
    ``K[kk]``) into slot ``slot`` of the left-rate ring ``Hm``: ``(a1, a1n', j1n')``, or
    ``(a2, 0, 0)`` of a motor packet (``motor``)."""
    N, n = S.shape[0], S.shape[2]
    for i in range(N):
        if motor:
            for q in range(n):
                Hm[slot, i * n + q, 0] = K[kk, i, 3, q]
                Hm[slot, i * n + q, 1] = 0.0
                Hm[slot, i * n + q, 2] = 0.0
            continue
        da1n, dj1n = arm_jet_rate(
            S[i, 0], S[i, 1], S[i, 2], S[i, 3], K[kk, i, 1], K[kk, i, 3], Pm[i]
        )
        for q in range(n):
            Hm[slot, i * n + q, 0] = K[kk, i, 1, q]
            Hm[slot, i * n + q, 1] = da1n[q]
            Hm[slot, i * n + q, 2] = dj1n[q]


# Parallel passes: one block of agents per thread and pass, inlined into the parallel
# driver; the prange bodies call compiled (not inlined) copies of the block functions.


@nb.njit(error_model="numpy")
def _jets_block_call(lo, hi, X, S, K, m0, ns, acoef, J, Pm):
    _jets_block(lo, hi, X, S, K, m0, ns, acoef, J, Pm)


@nb.njit(error_model="numpy")
def _dynamics_block_call(
    lo, hi, S, K, ko, sig, want_sig, J, node_slot, Hh, Hm, latch, Li, Lc, net, Pp, Pm, G, past_jet,
    deg, flags,
):  # fmt: skip
    _dynamics_block(
        lo, hi, S, K, ko, sig, want_sig, J, node_slot, Hh, Hm, latch, Li, Lc, net, Pp, Pm,
        G, past_jet, deg, flags,
    )  # fmt: skip


@nb.njit(inline="always", error_model="numpy")
def _stage_parallel(
    nblk, X, S, K, m0, ns, acoef, ko, sig, want_sig, J, node_slot, Hh, Hm, latch, Li, Lc,
    net, Pp, Pm, G, past_jet, deg, flags,
):  # fmt: skip
    N = X.shape[0]
    size = (N + nblk - 1) // nblk
    for b in nb.prange(nblk):
        _jets_block_call(b * size, min(N, (b + 1) * size), X, S, K, m0, ns, acoef, J, Pm)
    for b in nb.prange(nblk):
        _dynamics_block_call(
            b * size, min(N, (b + 1) * size), S, K, ko, sig, want_sig, J, node_slot, Hh,
            Hm, latch, Li, Lc, net, Pp, Pm, G, past_jet, deg, flags,
        )  # fmt: skip


# ---------------------------------------------------------------------------
# Fixed-step RK4 on a grid


@nb.njit(inline="always", error_model="numpy")
def _evaluate(
    parallel, nblk, X, S, K, m0, ns, acoef, ko, sig, want_sig, J, node_slot, Hh, Hm, latch,
    Li, Lc, net, Pp, Pm, G, past_jet, deg, flags,
):  # fmt: skip
    """One right-hand side of all agents: both passes, in ``nblk`` blocks if
    ``parallel`` (a driver's compile-time constant)."""
    if parallel:
        _stage_parallel(
            nblk, X, S, K, m0, ns, acoef, ko, sig, want_sig, J, node_slot, Hh, Hm, latch, Li,
            Lc, net, Pp, Pm, G, past_jet, deg, flags,
        )  # fmt: skip
    else:
        N = X.shape[0]
        _jets_block(0, N, X, S, K, m0, ns, acoef, J, Pm)
        _dynamics_block(
            0, N, S, K, ko, sig, want_sig, J, node_slot, Hh, Hm, latch, Li, Lc, net, Pp, Pm,
            G, past_jet, deg, flags,
        )  # fmt: skip


def _arm_driver(parallel: bool, channels: bool):
    """The arms' RK4 driver, serial or in ``nblk`` blocks of arms (``parallel``), with
    or without the lookups of non-constant channels (``channels``)."""

    def run(
        x0, times, jump, record, B, BJ, net, Pp, Pm, G, past_jet, deg, flags, cls_delay,
        var, past, tol, blowup, rec_x, rec_sig, rows, cols, nblk,
    ):  # fmt: skip
        """RK4 on the nodes ``times``; at nodes with ``jump`` the left rates of every
        packet are kept (in a ring of ``BJ`` jump nodes); records the state ``rows`` and
        signal ``cols``; ``var`` are the non-constant channels' tables, ``past`` the
        nodes of a past that varies in time. Returns ``(k_end, bad, n_rhs, n_rec)``: the
        last node reached, the flat index of the first entry beyond ``blowup`` (-1:
        none), evaluations and recorded nodes."""
        N, R, n = x0.shape
        mask = B - 1
        X = x0.copy()
        S = np.empty_like(X)  # the stage state
        K = np.empty((5, N, R, n))  # k1..k4 and the left-hand derivative at a jump node
        # The same memory as one row per agent, for the update of the one-joint kernel.
        X_rows = X.reshape((1, N, R * n))
        K_rows = K.reshape((5, N, R * n))
        J = np.empty((N, 2, n))
        sig = np.empty((N, N_SIGNALS, n))
        Hh = np.zeros((B, N * n, H_ROWS))  # one row per agent-joint, as the lookups read
        Th = np.zeros(B)
        Ch = np.full(B, -1, dtype=np.int64)
        Hm = np.zeros((BJ, N * n, 3))
        n_cls = cls_delay.shape[0]
        n_var = var[0].shape[0]
        latch = var[8]
        Li = np.zeros((n_cls + n_var, 5), dtype=np.int64)
        Lc = np.zeros((n_cls + n_var, 4))
        acoef = np.zeros(3)
        n_past, t_past = _store_past(past, Hh, Th)
        motor = motor_packets(flags[2])
        n_rhs = 0
        n_rec = 0
        n_jump = 0
        n_nodes = times.shape[0]
        for k in range(n_nodes):
            first = max(-n_past, k - B + 2)
            slot = k & mask
            h = times[k] - times[k - 1] if k > 0 else 0.0
            want = n_rec < record.shape[0] and record[n_rec] == k
            # Evaluations at this node: stages 2-4 of the step from node k - 1 (jobs 1-3;
            # stage 1 is that node's derivative), the left-hand derivative where received
            # jets jump (job 4), the node itself (job 5). One call site keeps the inlined
            # evaluation, and the parallel variant's regions, single.
            job = 1 if k > 0 else 4
            while job <= 5:
                if job == 4 and not jump[k]:
                    job = 5
                ts, side, m0, ns, ko, node_slot = rk4_evaluation(job, k, times, h, acoef, slot)
                _locate(ts, side, first, k - 1, mask, Th, Ch, cls_delay, tol, t_past, Li, Lc)
                if channels and n_var > 0:  # the other channels' lookups
                    at = (ts, side, first, k - 1, tol, t_past)
                    if parallel:
                        _locate_channels_parallel(nblk, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net)
                    else:
                        _locate_channels_block_call(
                            0, n_var, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net
                        )
                if job == 5:
                    Th[slot] = times[k]
                    Ch[slot] = n_jump if jump[k] else -1
                _evaluate(
                    parallel, nblk, X, S, K, m0, ns, acoef, ko, sig,
                    want and job == 5 and cols.shape[0] > 0, J,
                    node_slot, Hh, Hm, latch, Li, Lc, net, Pp, Pm, G, past_jet, deg, flags,
                )  # fmt: skip
                n_rhs += 1
                if job == 3:
                    if parallel:
                        n_bad = _rk4_update_parallel(nblk, X_rows, K_rows, h, blowup)
                    else:
                        n_bad = _rk4_update_block(0, N, X_rows, K_rows, h, blowup)
                    if n_bad > 0:
                        return k, _first_bad(X, blowup), n_rhs, n_rec
                elif job == 4:  # kept for the lookups whose right node this is
                    _left_rates(n_jump & (BJ - 1), S, K, 4, Hm, Pm, motor)
                job += 1
            if jump[k]:
                n_jump += 1
            if want:
                for i in range(N):  # one slab per recorded state row and signal
                    for q in range(n):
                        for a in range(rows.shape[0]):
                            rec_x[a, n_rec, i, q] = X[i, rows[a], q]
                        for j in range(cols.shape[0]):
                            rec_sig[j, n_rec, i, q] = sig[i, cols[j], q]
                n_rec += 1
        return n_nodes, -1, n_rhs, n_rec

    name = "arms" + ("-parallel" if parallel else "-channels" if channels else "")
    return compiled.driver(run, name, parallel=parallel)


#: The arms' RK4 drivers by ``(parallel, channels)``; the parallel one takes every channel.
_ARMS = compiled.Variants(_arm_driver, ((False, False), (False, True), (True, True)))


# ---------------------------------------------------------------------------
# Python side


def integrate(
    loop: ArmLoop,
    grid: TimeGrid,
    *,
    blowup: float = 1e6,
    rows=None,
    cols=None,
    spill=None,
    parallel: bool | None = None,
):
    """Run the compiled RK4 of the arm closed loop on ``grid``.

    Parameters
    ----------
    loop : ArmLoop
        The closed loop (every channel kind of :data:`flexsync.solvers.flat.CHANNEL_TYPES`).
    grid : TimeGrid
        Step nodes (:func:`flexsync.solvers.grid.make_grid`).
    blowup : float
        A state entry beyond this magnitude stops the run as diverged.
    rows, cols : array of int, optional
        The state rows and signal columns recorded (default: all).
    spill : path, optional
        A folder for the records (memory-mapped files,
        :func:`flexsync.result.empty_record`).
    parallel : bool, optional
        Split every pass over the numba threads; default: for networks of at least
        :data:`PARALLEL_MIN_AGENTS` arms.

    Returns
    -------
    tuple
        ``(times, states, signals, status, failed_time, failed_index, n_rhs)`` as
        :func:`flexsync.solvers.rk4.integrate`: states ``(T, N, rows, n)``, signals
        a dict of ``(T, N, n)`` arrays (the keys of
        :func:`flexsync.armloop.arm_derivatives`), ``failed_index`` flat into
        ``(N, rows, n)``.
    """
    if not isinstance(loop, ArmLoop):
        raise TypeError(f"loop must be an ArmLoop, got {type(loop).__name__}")
    N, R, n = loop.x0.shape
    unique, lookup = lookup_rows(loop)
    net = (
        loop.indptr.astype(np.int64),
        loop.senders.astype(np.int64),
        loop.weights.astype(float),
        lookup,
    )
    tol = _SNAP * grid.dt
    tables, lookback = channel_tables(loop, float(grid.times[-1]), grid.dt)
    lookback = max(lookback, float(unique.max(initial=0.0)))
    past = past_history(loop, lookback, grid.dt)
    jump_times = grid.times[grid.jump]
    BJ = ring_size(jump_times, lookback + grid.dt) if jump_times.size else 1
    rows, cols = all_records(R, rows, cols)
    rec_x = empty_record((rows.size, grid.record.size, N, n), spill, "states")
    rec_sig = empty_record((cols.size, grid.record.size, N, n), spill, "signals")
    if parallel is None:
        parallel = N >= PARALLEL_MIN_AGENTS
    nblk = n_blocks(N, parallel)
    k_end, bad, n_rhs, n_rec = compiled.call(
        _ARMS(nblk > 1, nblk > 1 or tables[0].size > 0),
        np.ascontiguousarray(loop.x0, dtype=float), grid.times, grid.jump,
        grid.record.astype(np.int64),
        ring_size(np.concatenate([past[0], grid.times]), lookback), BJ, net,
        np.ascontiguousarray(loop.plant_p), np.ascontiguousarray(loop.model_p),
        loop.gain_rows, np.ascontiguousarray(loop.past_jet, dtype=float),
        loop.in_degree.astype(float),
        (bool(loop.two_state), bool(loop.velocity_damping), int(loop.law)),
        unique.astype(float), tables, past, tol, float(blowup), rec_x, rec_sig, rows, cols,
        nblk,
    )  # fmt: skip
    status = "success" if bad < 0 else "diverged"
    return (
        grid.times[grid.record[:n_rec]],
        np.moveaxis(rec_x[:, :n_rec], 0, 2),
        {SIGNALS[c]: rec_sig[j, :n_rec] for j, c in enumerate(cols)},
        status,
        None if bad < 0 else float(grid.times[k_end]),
        None if bad < 0 else int(bad),
        n_rhs,
    )
