"""Compiled kernels of the delayed closed loop (numba, cached on disk).

The same algorithm as :mod:`flexsync.solvers.reference`, specialised to the closed loop
of :mod:`flexsync.closedloop` and written over flat arrays; the fixed-step driver gives
the reference's numbers bit for bit, for constant delays and every channel kind.
Inside the kernels every agent-joint ``p = i n + q`` owns one contiguous row of each
array: its state ``(q1, q1', q2, q2', controller states, s1, s2)``, its stage
derivatives, its parameters (true plant, nominal model, gains, past jet, in-degree:
:data:`N_PARAMS` floats) and its history.

* The transmitted link jets and their rates live in a ring buffer of the last ``B``
  nodes (a power of two set by the longest lookback and the steps): 7 floats per
  agent-joint and node, ``q1, q1', q1'', q1'''`` and the rates of the last three (the
  rate of ``q1`` is ``q1'``). Memory does not grow with ``t_end``; it grows with the
  nodes inside the longest lookback, so channels that add many distinct grid nodes
  (one jitter sequence per channel, each with its own release) make it larger.
* The graph is CSR by receiver. Constant-delay channels are grouped by delay: one
  lookup (search pointer, ring slots, Hermite weights) per distinct delay and stage.
  Every other channel of :mod:`flexsync.channels` has its own lookup row, filled
  before each stage by :func:`_locate_channels_block` (in blocks of channels, one per thread
  in the parallel build): the sender time from the sine formula, or from the
  channel's table (switch times, packet arrivals; :func:`channel_tables`) through a
  pointer that moves with the time, then the ring search from where it was. In a run
  both pointers move by O(1) per step; only an out-of-order switch to a longer delay
  moves the ring pointer back, by the jump in delay over the step (at most
  ``spread / dt`` nodes for jitter), once per switch. A lookup costs O(1) amortized
  per channel and stage (about 10 ns). A held packet (sampled channels) is
  interpolated once, when its bracket is complete, and latched per channel: the ring
  reaches back the transport delay, not the longest hold.
* At a jump node (a delay, a switch, a release, a packet arrival: ``grid.jump``) the
  received jets of some agents jump, and with them the rates of those agents' jets:
  the left rates of every agent are kept in a second ring ``Hm`` over the jump nodes
  a lookup can still reach, and a lookup whose right node is a jump node reads them
  (the reference's one-sided rates).

One stage function, :func:`_stage_block`, evaluates the right-hand side of a block of
agents at the stage state ``x + sum_m a_m K[m]`` (formed on the fly), optionally
stores the history node and accumulates the embedded error estimate. The fixed-step
RK4 driver (:func:`_rk4_driver`) and the adaptive embedded-pair driver
(:func:`_explicit_driver`, tableaux in :mod:`flexsync.solvers.adaptive`) call it once
per stage on all agents or, in their parallel variants, through
:func:`_stage_parallel`, which gives each thread one block of agents for the whole
stage. The Rosenbrock-W driver of :mod:`flexsync.solvers.rosenbrock` uses the same
stage function and shares the adaptive drivers' step control and history helpers
defined here. Each driver is compiled per variant (serial or parallel; with or without
the lookups of non-constant channels), and only the drivers are cached
(:mod:`flexsync.solvers.compiled`). The helpers are inlined before typing
(``njit(inline="always")``): typed only where they are used, which made the first
compile of the paper experiment six times faster. ``error_model="numpy"`` (no
division checks) lets numba prune reference counting from the inner loops. numba also
prunes the counting of the arrays an inlined stage function is handed only if every
call in its body is inlined too: so the drivers, not inline wrappers, dispatch to the
parallel passes, and the physics is inlined (calls with fewer than 30 arguments; more
would be passed as ``*args``, which numba does not inline). A stray call there costs
32 atomic operations per stage (39 % of the paper experiment's time, measured).

The physics is the elementwise code of :mod:`flexsync.robots`,
:mod:`flexsync.controllers.paper` and :func:`flexsync.closedloop.agent_dynamics`,
compiled here, never rewritten. The drivers' cache entries carry a hash of those
modules' sources, so an edit there compiles afresh.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexsync import closedloop
from flexsync.channels import ConstantDelay, Sampled, SineDelay, SwitchingDelay
from flexsync.closedloop import PAPER, closed_loop_dynamics, motor_packets
from flexsync.history import past_nodes
from flexsync.result import empty_record
from flexsync.robots import link_acceleration, link_jerk, link_jet_rate
from flexsync.solvers import compiled
from flexsync.solvers.grid import TimeGrid

__all__ = [
    "integrate",
    "ring_size",
    "n_blocks",
    "flatten",
    "channel_tables",
    "CHANNEL_TYPES",
    "PARALLEL_MIN_AGENTS",
    "N_PARAMS",
]

_SNAP = 1e-9
_PAST, _INNER, _NOW = 0, 1, 2
#: Lookup mode of a held packet, kept per channel (:func:`_locate_channels_block`).
_HELD = 3
#: Kinds of non-constant channels: sine delay (formula), piecewise-constant delay
#: (table of switches), held packets (table of arrivals).
_CH_SINE, _CH_SWITCH, _CH_HOLD = 0, 1, 2
_START, _MID, _END = 0, 1, 2
N_SIGNALS = len(closedloop.SIGNALS)
#: Floats per agent-joint and node in the history ring.
H_ROWS = 7
#: Agent-joints from which the parallel build runs by default: a stage then takes about
#: a millisecond, so the launch (microseconds) does not matter, and a thread that the
#: operating system preempts on a busy machine costs at most a few stages.
#: ``NUMBA_NUM_THREADS=1`` keeps every run serial.
PARALLEL_MIN_AGENTS = 8192

# Columns of the per-agent-joint parameter rows.
_PLANT = 0  # I, B, Mgl, J, K, B2 of the true plant
_MODEL = 6  # D, Bn, Mgl, J, K, B2 of the controller's nominal model
_GAINS = 12  # lam1, lam2, kd1, kd2, b1, b2, c_hat
_PAST_JET = 19  # the jet sent before t = 0
_DEGREE = 23  # weighted in-degree
N_PARAMS = 24
# Columns of the integer lookup rows per delay class.
_L_MODE, _L_S0, _L_S1, _L_JUMP, _L_PTR = 0, 1, 2, 3, 4


def n_blocks(n_rows: int, parallel: bool | None) -> int:
    """Agent blocks per stage: 1 (serial) or one per numba thread (parallel)."""
    if parallel is None:
        parallel = n_rows >= PARALLEL_MIN_AGENTS
    return max(1, nb.get_num_threads()) if parallel else 1


# ---------------------------------------------------------------------------
# Lookups in the history ring


@nb.njit(inline="always", error_model="numpy")
def _locate(ts, side, first, last, mask, Th, Ch, cls_delay, tol, t_past, Li, Lc):
    """Per delay class: is ``ts - tau`` in the past, now, or between stored nodes.

    Nodes ``first``..``last`` (absolute indices) may be read; nodes before 0 hold a past
    that varies in time (:func:`past_history`), back to ``t_past`` (0 without them).
    Fills the class's row of ``Li`` (mode, ring slots of the bracketing nodes, the right
    node's tag ``Ch`` (here: its jump index) or -1, search pointer kept between calls)
    and of ``Lc`` (Hermite weights).
    """
    for c in range(cls_delay.shape[0]):
        tau = cls_delay[c]
        s = ts - tau
        if tau == 0.0:
            Li[c, _L_MODE] = _NOW
        elif _in_past(s, side == _END, tol, t_past):
            Li[c, _L_MODE] = _PAST
        else:
            _bracket(max(s, 0.0) if s >= -tol else s, first, last, mask, Th, Ch, Li, Lc, c)


@nb.njit(inline="always", error_model="numpy")
def _in_past(s, left, tol, t_past):
    """Whether sender time ``s`` reads the constant past jet: before ``t_past`` (where
    the stored past begins; 0 without one), or at 0 from the left (the jet just
    before the start)."""
    return s < t_past - tol or (s >= -tol and s <= tol and left)


@nb.njit(inline="always", error_model="numpy")
def _bracket(s, first, last, mask, Th, Ch, Li, Lc, c):
    """Lookup row ``c`` for sender time ``s`` between the stored nodes ``first..last``
    (:func:`_search`): mode ``_INNER``, the bracketing ring slots, the right node's tag
    and the Hermite weights."""
    j, s0, s1, h0, h1, h2, h3 = _search(s, first, last, mask, Th, Li[c, _L_PTR])
    Li[c, _L_MODE] = _INNER
    Li[c, _L_PTR] = j
    Li[c, _L_S0] = s0
    Li[c, _L_S1] = s1
    Li[c, _L_JUMP] = Ch[s1] if s1 != s0 else -1
    Lc[c, 0] = h0
    Lc[c, 1] = h1
    Lc[c, 2] = h2
    Lc[c, 3] = h3


@nb.njit(inline="always", error_model="numpy")
def _search(s, first, last, mask, Th, j):
    """The stored interval that holds sender time ``s``, searched from node ``j``:
    ``(j, slot_j, slot_j+1, Hermite weights)``. With one node stored, its slot twice
    and the weights of its value. From where the last lookup ended, a lookup that moves
    by a few nodes costs O(1). (Scalars in and out: an inlined helper that takes
    arrays costs reference counting in a loop over channels.)"""
    if last < first + 1:  # one node stored: its value
        return j, first & mask, first & mask, 1.0, 0.0, 0.0, 0.0
    j = min(max(j, first), last - 1)
    while j + 1 < last and Th[(j + 1) & mask] <= s:
        j += 1
    while j > first and Th[j & mask] > s:
        j -= 1
    s0 = j & mask
    s1 = (j + 1) & mask
    h = Th[s1] - Th[s0]
    # (h = 0 between the past's node at 0 and the start's: the start's value)
    th = min(max((s - Th[s0]) / h, 0.0), 1.0) if h > 0.0 else 1.0
    t2 = th * th
    t3 = t2 * th
    return j, s0, s1, 2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + th) * h, -2 * t3 + 3 * t2, (t3 - t2) * h


@nb.njit(inline="always", error_model="numpy")
def _received(Hh, Hm, Li, Lc, c, pr):
    """The jet of agent-joint row ``pr`` that lookup row ``c`` (mode ``_INNER``)
    delivers: Hermite interpolation between the bracketing nodes, with the right node's
    left rates where it is a jump node (its tag indexes the left-rate ring ``Hm``).
    :func:`_stage_block` has the same lines written out (a call there doubles its cost)."""
    s0 = Li[c, _L_S0]
    s1 = Li[c, _L_S1]
    l4 = Hh[s1, pr, 4]
    l5 = Hh[s1, pr, 5]
    l6 = Hh[s1, pr, 6]
    cj = Li[c, _L_JUMP]
    if cj >= 0:  # the right node is a jump of this sender's input
        js = cj & (Hm.shape[0] - 1)
        l4 = Hm[js, pr, 0]
        l5 = Hm[js, pr, 1]
        l6 = Hm[js, pr, 2]
    h0 = Lc[c, 0]
    h1 = Lc[c, 1]
    h2 = Lc[c, 2]
    h3 = Lc[c, 3]
    z0 = h0 * Hh[s0, pr, 0] + h1 * Hh[s0, pr, 1] + h2 * Hh[s1, pr, 0] + h3 * Hh[s1, pr, 1]
    z1 = h0 * Hh[s0, pr, 1] + h1 * Hh[s0, pr, 4] + h2 * Hh[s1, pr, 1] + h3 * l4
    z2 = h0 * Hh[s0, pr, 2] + h1 * Hh[s0, pr, 5] + h2 * Hh[s1, pr, 2] + h3 * l5
    z3 = h0 * Hh[s0, pr, 3] + h1 * Hh[s0, pr, 6] + h2 * Hh[s1, pr, 3] + h3 * l6
    return z0, z1, z2, z3


@nb.njit(inline="always", error_model="numpy")
def _locate_channels_block(lo, hi, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net):
    """Lookup rows of the non-constant channels ``lo..hi-1`` (channel ``v`` has row
    ``n_classes + v``) at ``at = (ts, side, first, last, tol, t_past)``, from the tables of
    :func:`channel_tables`.

    The sender time comes from the sine formula, or from the channel's table (switch
    times or packet arrivals) through its pointer ``pos[v, 0]``, moved by as many
    entries as the time passed (one or none per call in a run). A held packet is
    interpolated once, when its bracket is complete, and kept in ``latch`` (mode
    ``_HELD``): the ring then only needs to reach back the transport delay.
    """
    ts, side, first, last, tol, t_past = at
    senders = net[1]
    classes = net[3]
    # Taken from the tuple once, and indexed, not unpacked: numba 0.68 lost writes to
    # an array unpacked from it.
    vch = var[0]
    kind = var[1]
    par = var[2]
    off = var[3]
    tt = var[4]
    ta = var[5]
    tb = var[6]
    pos = var[7]
    latch = var[8]
    left = side == _END
    mask = Hh.shape[0] - 1
    for v in range(lo, hi):
        c = classes[vch[v]]
        held = kind[v] == _CH_HOLD
        k = 0
        if kind[v] == _CH_SINE:
            s = ts - (par[v, 0] + par[v, 1] * np.sin(par[v, 2] * ts + par[v, 3]))
        else:
            base = off[v]
            # Table entries at or before ts (before, from the left), - 1; an entry within
            # tol of ts counts as at ts (the step landed on it, up to rounding).
            k = pos[v, 0]
            if left:
                t_read = ts - tol
                while tt[base + k + 1] < t_read:
                    k += 1
                while k >= 0 and tt[base + k] >= t_read:
                    k -= 1
            else:
                t_read = ts + tol
                while tt[base + k + 1] <= t_read:
                    k += 1
                while k >= 0 and tt[base + k] > t_read:
                    k -= 1
            pos[v, 0] = k
            if held:  # the newest packet received, or the past before the first
                s = ta[base + k] if k >= 0 else -np.inf
            else:  # the piece's delay, or the newest sender time seen (in order)
                kk = max(k, 0)
                s = max(ts - ta[base + kk], tb[base + kk])
        # At s = 0 a streaming channel's left limit is the past; a held packet sent at
        # 0 carries the state at 0.
        if _in_past(s, left and not held, tol, t_past):
            Li[c, _L_MODE] = _PAST
        elif held and s >= ts - tol:  # sent now (no transport delay): the current jet
            Li[c, _L_MODE] = _NOW
        elif held and pos[v, 1] == k:
            Li[c, _L_MODE] = _HELD
            Li[c, _L_S0] = v
        else:  # _bracket, written out (a call here costs reference counting)
            s = max(s, 0.0) if s >= -tol else s
            j, s0, s1, h0, h1, h2, h3 = _search(s, first, last, mask, Th, Li[c, _L_PTR])
            Li[c, _L_MODE] = _INNER
            Li[c, _L_PTR] = j
            Li[c, _L_S0] = s0
            Li[c, _L_S1] = s1
            Li[c, _L_JUMP] = Ch[s1] if s1 != s0 else -1
            Lc[c, 0] = h0
            Lc[c, 1] = h1
            Lc[c, 2] = h2
            Lc[c, 3] = h3
            if held and last >= first and s <= Th[last & mask]:  # final: keep the jet
                r = senders[vch[v]]
                for q in range(n):
                    z0, z1, z2, z3 = _received(Hh, Hm, Li, Lc, c, r * n + q)
                    latch[v * n + q, 0] = z0
                    latch[v * n + q, 1] = z1
                    latch[v * n + q, 2] = z2
                    latch[v * n + q, 3] = z3
                pos[v, 1] = k
                Li[c, _L_MODE] = _HELD
                Li[c, _L_S0] = v


# ---------------------------------------------------------------------------
# One stage on a block of agents


@nb.njit(inline="always", error_model="numpy")
def _stage_block(
    lo, hi, X3, ib, it, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
    Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol, atol,
):  # fmt: skip
    """Right-hand side of agents ``lo..hi-1`` at the stage state.

    The stage state ``X3[ib] + sum_{m0 <= m < ns} acoef[m] K[m]`` is written to
    ``X3[it]``, its derivative to ``K[ko]``, the own nominal link acceleration and jerk
    to ``jets``, the signals to ``sig`` (if ``want_sig``) and the history node to ring
    slot ``node_slot`` (if >= 0). With ``n_err > 0`` (``ko`` must then be
    ``n_err - 1``) returns the block's sum of squared scaled errors
    ``(sum_{m < n_err} ecoef[m] K[m] / (atol + rtol max(|X3[ib]|, |X3[it]|)))^2``,
    else 0.
    """
    indptr, senders, weights, classes = net
    two_state, velocity_damping, law = flags
    motor_packed = motor_packets(law)
    R = X3.shape[2]
    n = X3.shape[1] // (indptr.shape[0] - 1)
    acc = 0.0
    for i in range(lo, hi):
        c_lo = indptr[i]
        c_hi = indptr[i + 1]
        for q in range(n):
            p = i * n + q
            # The stage state in registers (rows: q1, v1, q2, v2, c0, [c1], s1, s2).
            q1 = X3[ib, p, 0]
            v1 = X3[ib, p, 1]
            q2 = X3[ib, p, 2]
            v2 = X3[ib, p, 3]
            c0 = X3[ib, p, 4]
            c1 = X3[ib, p, 5] if two_state else 0.0
            s1 = X3[ib, p, R - 2]
            s2 = X3[ib, p, R - 1]
            for m in range(m0, ns):
                w = acoef[m]
                q1 += w * K[m, p, 0]
                v1 += w * K[m, p, 1]
                q2 += w * K[m, p, 2]
                v2 += w * K[m, p, 3]
                c0 += w * K[m, p, 4]
                if two_state:
                    c1 += w * K[m, p, 5]
                s1 += w * K[m, p, R - 2]
                s2 += w * K[m, p, R - 1]
            X3[it, p, 0] = q1
            X3[it, p, 1] = v1
            X3[it, p, 2] = q2
            X3[it, p, 3] = v2
            X3[it, p, 4] = c0
            if two_state:
                X3[it, p, 5] = c1
            X3[it, p, R - 2] = s1
            X3[it, p, R - 1] = s2
            D = Pr[p, _MODEL]
            Bn = Pr[p, _MODEL + 1]
            Mgln = Pr[p, _MODEL + 2]
            Kn = Pr[p, _MODEL + 4]
            a1n = link_acceleration(q1, v1, q2, D, Bn, Mgln, Kn)
            j1n = link_jerk(q1, v1, a1n, v2, D, Bn, Mgln, Kn)
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            g3 = 0.0
            for ch in range(c_lo, c_hi):
                r = senders[ch]
                c = classes[ch]
                w = weights[ch]
                pr = r * n + q
                mode = Li[c, _L_MODE]
                if mode == _INNER:  # _received, written out: an inlined helper taking
                    # arrays adds reference counting per channel (measured: the paper
                    # experiment 1.45 -> 2.8 ms, the ring of 100 22.5 -> 31.7 ms)
                    n0 = Li[c, _L_S0]
                    n1 = Li[c, _L_S1]
                    l4 = Hh[n1, pr, 4]
                    l5 = Hh[n1, pr, 5]
                    l6 = Hh[n1, pr, 6]
                    cj = Li[c, _L_JUMP]
                    if cj >= 0:  # the right node is a jump of this sender's input
                        js = cj & (Hm.shape[0] - 1)
                        l4 = Hm[js, pr, 0]
                        l5 = Hm[js, pr, 1]
                        l6 = Hm[js, pr, 2]
                    h0 = Lc[c, 0]
                    h1 = Lc[c, 1]
                    h2 = Lc[c, 2]
                    h3 = Lc[c, 3]
                    g0 += w * (h0 * Hh[n0, pr, 0] + h1 * Hh[n0, pr, 1]
                               + h2 * Hh[n1, pr, 0] + h3 * Hh[n1, pr, 1])  # fmt: skip
                    g1 += w * (h0 * Hh[n0, pr, 1] + h1 * Hh[n0, pr, 4]
                               + h2 * Hh[n1, pr, 1] + h3 * l4)  # fmt: skip
                    g2 += w * (h0 * Hh[n0, pr, 2] + h1 * Hh[n0, pr, 5]
                               + h2 * Hh[n1, pr, 2] + h3 * l5)  # fmt: skip
                    g3 += w * (h0 * Hh[n0, pr, 3] + h1 * Hh[n0, pr, 6]
                               + h2 * Hh[n1, pr, 3] + h3 * l6)  # fmt: skip
                elif mode == _PAST:
                    g0 += w * Pr[pr, _PAST_JET]
                    g1 += w * Pr[pr, _PAST_JET + 1]
                    g2 += w * Pr[pr, _PAST_JET + 2]
                    g3 += w * Pr[pr, _PAST_JET + 3]
                elif mode == _HELD:  # a held packet of a non-constant channel
                    lr = Li[c, _L_S0] * n + q
                    g0 += w * latch[lr, 0]
                    g1 += w * latch[lr, 1]
                    g2 += w * latch[lr, 2]
                    g3 += w * latch[lr, 3]
                else:  # no delay: the sender's jet at its own stage state
                    rq1 = X3[ib, pr, 0]
                    rv1 = X3[ib, pr, 1]
                    rq2 = X3[ib, pr, 2]
                    rv2 = X3[ib, pr, 3]
                    for m in range(m0, ns):
                        rq1 += acoef[m] * K[m, pr, 0]
                        rv1 += acoef[m] * K[m, pr, 1]
                        rq2 += acoef[m] * K[m, pr, 2]
                        rv2 += acoef[m] * K[m, pr, 3]
                    rD = Pr[pr, _MODEL]
                    rB = Pr[pr, _MODEL + 1]
                    rM = Pr[pr, _MODEL + 2]
                    rK = Pr[pr, _MODEL + 4]
                    if motor_packed:
                        g0 += w * rq2
                        g1 += w * rv2
                    else:
                        ra = link_acceleration(rq1, rv1, rq2, rD, rB, rM, rK)
                        rj = link_jerk(rq1, rv1, ra, rv2, rD, rB, rM, rK)
                        g0 += w * rq1
                        g1 += w * rv1
                        g2 += w * ra
                        g3 += w * rj
            deg = Pr[p, _DEGREE]
            if motor_packed:  # the packet is (q2, q2', 0, 0)
                e0 = deg * q2 - g0
                e1 = deg * v2 - g1
                e2 = deg * 0.0 - g2
                e3 = deg * 0.0 - g3
            else:
                e0 = deg * q1 - g0
                e1 = deg * v1 - g1
                e2 = deg * a1n - g2
                e3 = deg * j1n - g3
            plant = (Pr[p, _PLANT], Pr[p, _PLANT + 1], Pr[p, _PLANT + 2], Pr[p, _PLANT + 3],
                     Pr[p, _PLANT + 4], Pr[p, _PLANT + 5])  # fmt: skip
            model = (D, Bn, Mgln, Pr[p, _MODEL + 3], Kn, Pr[p, _MODEL + 5])
            gains = (Pr[p, _GAINS], Pr[p, _GAINS + 1], Pr[p, _GAINS + 2], Pr[p, _GAINS + 3],
                     Pr[p, _GAINS + 4], Pr[p, _GAINS + 5], Pr[p, _GAINS + 6])  # fmt: skip
            out = closed_loop_dynamics(
                law, q1, v1, q2, v2, c0, c1, s1, s2, e0, e1, e2, e3, a1n, j1n, plant, model,
                gains, two_state, velocity_damping,
            )  # fmt: skip
            a1, a2, dc0, dc1, ds1, ds2, eps1, eps2, u_, ur, id_link, id_motor, q2d = out
            K[ko, p, 0] = v1
            K[ko, p, 1] = a1
            K[ko, p, 2] = v2
            K[ko, p, 3] = a2
            K[ko, p, 4] = dc0
            if two_state:
                K[ko, p, 5] = dc1
            K[ko, p, R - 2] = ds1
            K[ko, p, R - 1] = ds2
            jets[p, 0] = a1n
            jets[p, 1] = j1n
            if want_sig:
                sig[p, 0] = u_
                sig[p, 1] = e0
                sig[p, 2] = eps1
                sig[p, 3] = eps2
                sig[p, 4] = ur
                sig[p, 5] = id_link
                sig[p, 6] = id_motor
                sig[p, 7] = q2d
            if node_slot >= 0:
                _store_node(Hh, node_slot, p, motor_packed, q1, v1, q2, v2, a1, a2, a1n, j1n,
                            D, Bn, Mgln, Kn)  # fmt: skip
            if n_err > 0:  # the error estimate, row by row in registers as above
                # (written out: a shared inlined helper for both sums made numba 0.68
                # emit NumbaIRAssumptionWarning, and helpers taking arrays add
                # reference counting, see _search)
                d0 = d1 = d2 = d3 = d4 = d5 = d6 = d7 = 0.0
                for m in range(n_err):
                    w = ecoef[m]
                    d0 += w * K[m, p, 0]
                    d1 += w * K[m, p, 1]
                    d2 += w * K[m, p, 2]
                    d3 += w * K[m, p, 3]
                    d4 += w * K[m, p, 4]
                    if two_state:
                        d5 += w * K[m, p, 5]
                    d6 += w * K[m, p, R - 2]
                    d7 += w * K[m, p, R - 1]
                acc += _scaled_square(d0, X3[ib, p, 0], q1, rtol, atol)
                acc += _scaled_square(d1, X3[ib, p, 1], v1, rtol, atol)
                acc += _scaled_square(d2, X3[ib, p, 2], q2, rtol, atol)
                acc += _scaled_square(d3, X3[ib, p, 3], v2, rtol, atol)
                acc += _scaled_square(d4, X3[ib, p, 4], c0, rtol, atol)
                if two_state:
                    acc += _scaled_square(d5, X3[ib, p, 5], c1, rtol, atol)
                acc += _scaled_square(d6, X3[ib, p, R - 2], s1, rtol, atol)
                acc += _scaled_square(d7, X3[ib, p, R - 1], s2, rtol, atol)
    return acc


@nb.njit(inline="always", error_model="numpy")
def _scaled_square(err, x_old, x_new, rtol, atol):
    """``(err / (atol + rtol max(|x_old|, |x_new|)))^2``: one entry of the error norm."""
    err /= atol + rtol * max(abs(x_old), abs(x_new))
    return err * err


@nb.njit(inline="always", error_model="numpy")
def _store_node(Hh, slot, p, motor_packed, q1, v1, q2, v2, a1, a2, a1n, j1n, D, Bn, Mgl, K):
    """The packet row ``p`` transmits and the rates of its last three entries."""
    if motor_packed:  # (q2, q2', 0, 0)
        Hh[slot, p, 0] = q2
        Hh[slot, p, 1] = v2
        Hh[slot, p, 2] = 0.0
        Hh[slot, p, 3] = 0.0
        Hh[slot, p, 4] = a2
        Hh[slot, p, 5] = 0.0
        Hh[slot, p, 6] = 0.0
    else:  # the link jet of the nominal model
        rate = link_jet_rate(q1, v1, a1, a2, a1n, v2, D, Bn, Mgl, K)
        Hh[slot, p, 0] = q1
        Hh[slot, p, 1] = v1
        Hh[slot, p, 2] = a1n
        Hh[slot, p, 3] = j1n
        Hh[slot, p, 4] = rate[1]
        Hh[slot, p, 5] = rate[2]
        Hh[slot, p, 6] = rate[3]


@nb.njit(inline="always", error_model="numpy")
def _node_block(lo, hi, node_slot, X3, ix, K, kk, jets, Hh, Pr, flags, blowup):
    """Store the history node of agent-joint rows ``lo..hi-1`` from state ``X3[ix]``
    and rate ``K[kk]``; returns the number of state entries beyond ``blowup``."""
    R = X3.shape[2]
    motor_packed = motor_packets(flags[2])
    bad = 0
    for p in range(lo, hi):
        _store_node(
            Hh, node_slot, p, motor_packed, X3[ix, p, 0], X3[ix, p, 1], X3[ix, p, 2],
            X3[ix, p, 3], K[kk, p, 1], K[kk, p, 3], jets[p, 0], jets[p, 1],
            Pr[p, _MODEL], Pr[p, _MODEL + 1], Pr[p, _MODEL + 2], Pr[p, _MODEL + 4],
        )  # fmt: skip
        for a in range(R):
            if not (abs(X3[ix, p, a]) <= blowup):
                bad += 1
    return bad


@nb.njit(inline="always", error_model="numpy")
def _rk4_update_block(lo, hi, X3, K, h, blowup):
    """``x += h/6 (k1 + 2 k2 + 2 k3 + k4)`` on rows ``lo..hi-1``; returns bad entries."""
    R = X3.shape[2]
    bad = 0
    for p in range(lo, hi):
        for a in range(R):
            v = X3[0, p, a] + h / 6.0 * (
                K[0, p, a] + 2.0 * K[1, p, a] + 2.0 * K[2, p, a] + K[3, p, a]
            )
            X3[0, p, a] = v
            if not (abs(v) <= blowup):
                bad += 1
    return bad


# Parallel passes: one block of agents per thread for a whole pass. They are inlined
# into the parallel variants of the drivers (which makes those parallel functions
# themselves, see :mod:`flexsync.solvers.compiled`); the prange bodies call compiled (not
# inlined) copies of the block functions.


@nb.njit(error_model="numpy")
def _stage_block_call(
    lo, hi, X3, ib, it, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
    Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol, atol,
):  # fmt: skip
    return _stage_block(
        lo, hi, X3, ib, it, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
        Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol, atol,
    )  # fmt: skip


@nb.njit(error_model="numpy")
def _node_block_call(lo, hi, node_slot, X3, ix, K, kk, jets, Hh, Pr, flags, blowup):
    return _node_block(lo, hi, node_slot, X3, ix, K, kk, jets, Hh, Pr, flags, blowup)


@nb.njit(error_model="numpy")
def _rk4_update_block_call(lo, hi, X3, K, h, blowup):
    return _rk4_update_block(lo, hi, X3, K, h, blowup)


@nb.njit(error_model="numpy")
def _locate_channels_block_call(lo, hi, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net):
    _locate_channels_block(lo, hi, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net)


@nb.njit(inline="always", error_model="numpy")
def _locate_channels_parallel(nblk, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net):
    V = var[0].shape[0]
    size = (V + nblk - 1) // nblk
    for b in nb.prange(nblk):
        _locate_channels_block_call(
            b * size, min(V, (b + 1) * size), n, at, Th, Ch, var, Li, Lc, Hh, Hm, net
        )


@nb.njit(inline="always", error_model="numpy")
def _stage_parallel(
    nblk, X3, ib, it, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
    Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol, atol,
):  # fmt: skip
    N = net[0].shape[0] - 1
    size = (N + nblk - 1) // nblk
    part = np.zeros(nblk)
    for b in nb.prange(nblk):
        part[b] = _stage_block_call(
            b * size, min(N, (b + 1) * size), X3, ib, it, K, m0, ns, acoef, ko, sig,
            want_sig, jets, node_slot, Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol,
            atol,
        )  # fmt: skip
    return part.sum()


@nb.njit(inline="always", error_model="numpy")
def _node_parallel(nblk, node_slot, X3, ix, K, kk, jets, Hh, Pr, flags, blowup):
    Np = X3.shape[1]
    size = (Np + nblk - 1) // nblk
    part = np.zeros(nblk, dtype=np.int64)
    for b in nb.prange(nblk):
        part[b] = _node_block_call(
            b * size, min(Np, (b + 1) * size), node_slot, X3, ix, K, kk, jets, Hh, Pr, flags,
            blowup,
        )  # fmt: skip
    return part.sum()


@nb.njit(inline="always", error_model="numpy")
def _rk4_update_parallel(nblk, X3, K, h, blowup):
    Np = X3.shape[1]
    size = (Np + nblk - 1) // nblk
    part = np.zeros(nblk, dtype=np.int64)
    for b in nb.prange(nblk):
        part[b] = _rk4_update_block_call(b * size, min(Np, (b + 1) * size), X3, K, h, blowup)
    return part.sum()


@register_jitable
def _left_rates(slot, X3, ix, K, kk, jets, Hm, Pr, flags):
    """Left rates of every agent-joint's packet at a jump node (from state ``X3[ix]``
    and left derivative ``K[kk]``), into slot ``slot`` of the left-rate ring ``Hm``."""
    motor_packed = motor_packets(flags[2])
    for p in range(X3.shape[1]):
        if motor_packed:
            Hm[slot, p, 0] = K[kk, p, 3]
            Hm[slot, p, 1] = 0.0
            Hm[slot, p, 2] = 0.0
            continue
        rate = link_jet_rate(
            X3[ix, p, 0], X3[ix, p, 1], K[kk, p, 1], K[kk, p, 3], jets[p, 0], X3[ix, p, 3],
            Pr[p, _MODEL], Pr[p, _MODEL + 1], Pr[p, _MODEL + 2], Pr[p, _MODEL + 4],
        )  # fmt: skip
        Hm[slot, p, 0] = rate[1]
        Hm[slot, p, 1] = rate[2]
        Hm[slot, p, 2] = rate[3]


@register_jitable
def _worst_error(K, ecoef, X3, ib, it, rtol, atol):
    """Flat index (``p * R + row``) of the largest scaled entry of the last trial's error
    estimate: where a step size that keeps shrinking is being spent."""
    best = -1.0
    where = 0
    for p in range(X3.shape[1]):
        for a in range(X3.shape[2]):
            d = 0.0
            for m in range(ecoef.shape[0]):
                d += ecoef[m] * K[m, p, a]
            v = abs(d) / (atol + rtol * max(abs(X3[ib, p, a]), abs(X3[it, p, a])))
            if v > best:
                best = v
                where = p * X3.shape[2] + a
    return where


@register_jitable
def _first_bad(x, blowup):
    flat = x.ravel()
    for idx in range(flat.size):
        if not (abs(flat[idx]) <= blowup):
            return idx
    return 0


# ---------------------------------------------------------------------------
# Fixed-step RK4 on a grid


@nb.njit(inline="always", error_model="numpy")
def rk4_evaluation(job, k, times, h, acoef, slot):
    """Evaluation ``job`` at node ``k`` of an RK4 driver: 1-3 the remaining stages of the
    step from node ``k - 1`` (``h`` long; their weight is set in ``acoef``), 4 the
    left-hand derivative where received jets jump, 5 the node itself. Returns ``(ts,
    side, m0, ns, ko, node_slot)``: the time and side of the lookups, the stage
    combination ``K[m0:ns]``, the slot of ``K`` written and the history slot stored
    (-1: none)."""
    if job <= 3:
        acoef[job - 1] = 0.5 * h if job < 3 else h
        if job < 3:
            return times[k - 1] + h / 2, _MID, job - 1, job, job, -1
        return times[k], _END, job - 1, job, job, -1
    if job == 4:
        return times[k], _END, 0, 0, 4, -1
    return times[k], _START, 0, 0, 0, slot


@nb.njit(inline="always", error_model="numpy")
def _copy_into(dst, src):
    """``dst[:] = src`` for 2-d arrays of one shape, as loops (a slice assignment compiles
    numba's broadcasting checks and their messages: seconds of compile time)."""
    for p in range(src.shape[0]):
        for r in range(src.shape[1]):
            dst[p, r] = src[p, r]


@nb.njit(inline="always", error_model="numpy")
def _record(lo, hi, rec_x, rec_sig, k, X3, ix, sig, rows, cols):
    """Output ``k`` of agent-joints ``lo..hi-1``: the state rows ``rows`` of ``X3[ix]``
    and the signal columns ``cols`` of ``sig`` into the slabs of the records (one per
    recorded row and signal)."""
    for p in range(lo, hi):
        for a in range(rows.shape[0]):
            rec_x[a, k, p] = X3[ix, p, rows[a]]
        for j in range(cols.shape[0]):
            rec_sig[j, k, p] = sig[p, cols[j]]


@nb.njit(inline="always", error_model="numpy")
def _record_dense(lo, hi, rec_x, k, X3, ib, K, m0, ns, acoef, rows):
    """Output ``k`` of the state rows ``rows`` only, of agent-joints ``lo..hi-1``, from
    the dense output ``X3[ib] + sum_{m0 <= m < ns} acoef[m] K[m]``: no evaluation (no
    signal is recorded)."""
    for p in range(lo, hi):
        for a in range(rows.shape[0]):
            r = rows[a]
            v = X3[ib, p, r]
            for m in range(m0, ns):
                v += acoef[m] * K[m, p, r]
            rec_x[a, k, p] = v


@nb.njit(error_model="numpy")
def _record_call(lo, hi, rec_x, rec_sig, k, X3, ix, sig, rows, cols):
    _record(lo, hi, rec_x, rec_sig, k, X3, ix, sig, rows, cols)


@nb.njit(error_model="numpy")
def _record_dense_call(lo, hi, rec_x, k, X3, ib, K, m0, ns, acoef, rows):
    _record_dense(lo, hi, rec_x, k, X3, ib, K, m0, ns, acoef, rows)


@nb.njit(inline="always", error_model="numpy")
def _record_parallel(nblk, rec_x, rec_sig, k, X3, ix, sig, rows, cols):
    """:func:`_record` in ``nblk`` blocks of agent-joints, one per thread."""
    Np = X3.shape[1]
    size = (Np + nblk - 1) // nblk
    for b in nb.prange(nblk):
        _record_call(b * size, min(Np, (b + 1) * size), rec_x, rec_sig, k, X3, ix, sig, rows,
                     cols)  # fmt: skip


@nb.njit(inline="always", error_model="numpy")
def _record_dense_parallel(nblk, rec_x, k, X3, ib, K, m0, ns, acoef, rows):
    """:func:`_record_dense` in ``nblk`` blocks of agent-joints, one per thread."""
    Np = X3.shape[1]
    size = (Np + nblk - 1) // nblk
    for b in nb.prange(nblk):
        _record_dense_call(b * size, min(Np, (b + 1) * size), rec_x, k, X3, ib, K, m0, ns,
                           acoef, rows)  # fmt: skip


def _rk4_driver(parallel: bool, channels: bool, law=None):
    """The fixed-step RK4 driver: serial or in ``nblk`` blocks of agents (``parallel``),
    with or without the lookups of non-constant channels (``channels``), for the
    built-in laws or a user's ``law``."""

    def run(
        x0, times, jump, record, B, BJ, net, Pr, flags, cls_delay, var, past, tol, blowup,
        rec_x, rec_sig, rows, cols, nblk,
    ):  # fmt: skip
        """RK4 on the nodes ``times``; at nodes with ``jump`` the left rates of every packet
        are kept (in a ring of ``BJ`` jump nodes); the state ``rows`` and signal ``cols``
        are recorded; ``past`` holds the nodes of a past that varies in time
        (:func:`past_history`). Returns ``(k, bad, n_rhs, n_rec)``."""
        Np, R = x0.shape
        n_agents = net[0].shape[0] - 1  # a stage block runs over agents, Np over rows
        mask = B - 1
        X3 = np.empty((2, Np, R))
        _copy_into(X3[0], x0)
        K = np.empty((5, Np, R))  # k1..k4 and the left-hand derivative at a jump node
        sig = np.empty((Np, N_SIGNALS))
        jets = np.empty((Np, 2))
        Hh = np.zeros((B, Np, H_ROWS))
        Th = np.zeros(B)
        Ch = np.full(B, -1, dtype=np.int64)
        Hm = np.zeros((BJ, Np, 3))
        n_cls = cls_delay.shape[0]
        n_var = var[0].shape[0]
        latch = var[8]
        n_look = n_cls + n_var  # a lookup row per delay class and other channel
        n = Np // (net[0].shape[0] - 1)
        Li = np.zeros((n_look, 5), dtype=np.int64)
        Lc = np.zeros((n_look, 4))
        acoef = np.zeros(4)
        no_err = np.zeros(0)
        n_past, t_past = _store_past(past, Hh, Th)
        n_rhs = 0
        n_rec = 0
        n_jump = 0
        n_nodes = times.shape[0]
        for k in range(n_nodes):
            first = max(-n_past, k - B + 2)
            slot = k & mask
            h = times[k] - times[k - 1] if k > 0 else 0.0
            want = n_rec < record.shape[0] and record[n_rec] == k
            # Evaluations at this node: the three remaining stages of the RK4 step from node
            # k - 1 (jobs 1-3), the left-hand derivative where received jets jump (job 4),
            # and the node itself (job 5). One call site keeps the inlined stage single.
            job = 1 if k > 0 else 4
            while job <= 5:
                if job == 4 and not jump[k]:
                    job = 5
                ts, side, m0, ns, ko, node_slot = rk4_evaluation(job, k, times, h, acoef, slot)
                _locate(ts, side, first, k - 1, mask, Th, Ch, cls_delay, tol, t_past, Li, Lc)
                if channels and n_var > 0:  # the other channels' lookups, in blocks
                    at = (ts, side, first, k - 1, tol, t_past)
                    if parallel:
                        _locate_channels_parallel(nblk, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net)
                    else:  # compiled once, called once per stage
                        _locate_channels_block_call(
                            0, n_var, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net
                        )
                if job == 5:
                    Th[slot] = times[k]
                    Ch[slot] = n_jump if jump[k] else -1
                want_sig = want and job == 5 and cols.shape[0] > 0
                if parallel:  # (dispatched here: a call inside an inlined helper that takes
                    # arrays would keep their reference counting in the loop)
                    _stage_parallel(
                        nblk, X3, 0, 1, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
                        Hh, Hm, latch, Li, Lc, net, Pr, flags, no_err, 0, 0.0, 0.0,
                    )  # fmt: skip
                else:
                    _stage_block(
                        0, n_agents, X3, 0, 1, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
                        Hh, Hm, latch, Li, Lc, net, Pr, flags, no_err, 0, 0.0, 0.0,
                    )  # fmt: skip
                n_rhs += 1
                if job == 3:
                    if parallel:
                        n_bad = _rk4_update_parallel(nblk, X3, K, h, blowup)
                    else:
                        n_bad = _rk4_update_block(0, Np, X3, K, h, blowup)
                    if n_bad > 0:
                        return k, _first_bad(X3[0], blowup), n_rhs, n_rec
                elif job == 4:
                    # Kept for the lookups whose right node this is.
                    _left_rates(n_jump & (BJ - 1), X3, 1, K, 4, jets, Hm, Pr, flags)
                job += 1
            if jump[k]:
                n_jump += 1
            if want:
                if parallel:
                    _record_parallel(nblk, rec_x, rec_sig, n_rec, X3, 0, sig, rows, cols)
                else:
                    _record(0, Np, rec_x, rec_sig, n_rec, X3, 0, sig, rows, cols)
                n_rec += 1
        return n_nodes, -1, n_rhs, n_rec

    name = "rk4" + ("-parallel" if parallel else "-channels" if channels else "")
    return compiled.driver(run, name, parallel=parallel, law=law)


#: The RK4 drivers by ``(parallel, channels)``; the parallel one takes every channel.
rk4_driver = compiled.Variants(_rk4_driver, ((False, False), (False, True), (True, True)))


# ---------------------------------------------------------------------------
# Adaptive embedded pair (FSAL) with dense output

_JOB_NODE0, _JOB_HINIT, _JOB_TRIAL, _JOB_RIGHT, _JOB_OUT = 0, 1, 2, 3, 4
#: Exit codes of the adaptive drivers (:data:`explicit_driver`).
OK, DIVERGED, STEP_TOO_SMALL, TOO_MANY_STEPS = 0, 1, 2, 3


# ---------------------------------------------------------------------------
# Step control and history ring of the adaptive drivers

_SHRINK = 5.0  # a step shrinks at most 5x
_GROW = 10.0  # and grows at most 10x
_SAFE = 0.9


@register_jitable
def next_step(h, hh, err, facold, rejected_before, expo, beta):
    """Hairer's PI controller after an accepted step ``hh`` with error ``err <= 1``:
    ``(h, facold)`` for the next trial; a step shortened to land on a breakpoint
    (``hh < h``) does not shorten the next one, and after a rejection it does not grow."""
    fac = max(1.0 / _GROW, min(_SHRINK, err**expo / facold**beta / _SAFE))
    hnew = hh / fac
    if rejected_before:
        hnew = min(hnew, hh)
    return (max(h, hnew) if hh < h else hnew), max(err, 1e-4)


@register_jitable
def shorter_step(hh, err, expo):
    """The step to retry after ``hh`` was rejected with error ``err > 1`` (or NaN)."""
    if err == err:
        return hh / min(_SHRINK, err**expo / _SAFE)
    return hh / _SHRINK  # not finite: shrink hard


@register_jitable
def trial_step(t, h, hmax, breakpoint):
    """The next trial from ``t``: ``(hh, land, t_new)``, ``h`` capped at ``hmax`` and
    shortened to land on ``breakpoint`` (or to halve the rest when it is near)."""
    hh = min(h, hmax)
    rem = breakpoint - t
    if rem <= hh * (1.0 + 1e-9):
        return rem, True, breakpoint
    if rem < 2.0 * hh:
        hh = 0.5 * rem
    return hh, False, t + hh


@register_jitable
def adaptive_history(B, Np, n_look, BJ):
    """The history of an adaptive driver: node ring ``Hh, Th, Ch`` of ``B`` nodes, the
    ring ``Hm`` of the left rates at the last ``BJ`` jump nodes, and the lookup rows
    ``Li, Lc`` (one per delay class and other channel)."""
    return (
        np.zeros((B, Np, H_ROWS)),
        np.zeros(B),
        np.full(B, -1, dtype=np.int64),
        np.zeros((BJ, Np, 3)),
        np.zeros((n_look, 5), dtype=np.int64),
        np.zeros((n_look, 4)),
    )


@register_jitable
def _store_past(past, Hh, Th):
    """The nodes ``past = (times, nodes)`` of a past that varies in time into the ring,
    as nodes ``-M..-1`` (the last at ``t = 0``, before the start's own node 0):
    ``(M, t_past)``, ``t_past`` the first node's time (0 without a stored past)."""
    times, nodes = past
    M = times.shape[0]
    mask = Th.shape[0] - 1
    for i in range(M):
        slot = (i - M) & mask
        Th[slot] = times[i]
        _copy_into(Hh[slot], nodes[i])
    return M, (times[0] if M > 0 else 0.0)


@register_jitable
def first_guess(x, f, rtol, atol):
    """Hairer's first step guess from the scaled norms of the state ``x`` and its rate
    ``f``: ``0.01 |x| / |f|``, or 1e-6 s where either is tiny."""
    acc0 = 0.0
    acc1 = 0.0
    for p in range(x.shape[0]):
        for a in range(x.shape[1]):
            sk = atol + rtol * abs(x[p, a])
            acc0 += (x[p, a] / sk) ** 2
            acc1 += (f[p, a] / sk) ** 2
    dny = np.sqrt(acc0 / x.size)
    dnf = np.sqrt(acc1 / x.size)
    return 1e-6 if (dnf <= 1e-5 or dny <= 1e-5) else 0.01 * dny / dnf


@register_jitable
def oldest_needed(first, last, Th, t_oldest):
    """The oldest node a lookup back to ``t_oldest`` can still read (from ``first``)."""
    mask = Th.shape[0] - 1
    while first + 1 < last and Th[(first + 1) & mask] <= t_oldest:
        first += 1
    return first


@register_jitable
def grown_ring(Hh, Th, Ch, Li, first, last):
    """The history ring at twice its size, nodes ``first..last`` kept (and the lookups'
    search pointers moved into them)."""
    B = Th.shape[0]
    B2 = 2 * B
    Hh2 = np.zeros((B2, Hh.shape[1], Hh.shape[2]))
    Th2 = np.zeros(B2)
    Ch2 = np.full(B2, -1, dtype=np.int64)
    for j in range(first, last + 1):
        _copy_into(Hh2[j & (B2 - 1)], Hh[j & (B - 1)])
        Th2[j & (B2 - 1)] = Th[j & (B - 1)]
        Ch2[j & (B2 - 1)] = Ch[j & (B - 1)]
    for cc in range(Li.shape[0]):
        Li[cc, _L_PTR] = max(Li[cc, _L_PTR], first)
    return Hh2, Th2, Ch2


@register_jitable
def _scaled_rms(a, b, x, rtol, atol, inv_h):
    """RMS over all entries of ``(a - b) inv_h / (atol + rtol |x|)``."""
    fa = a.ravel()
    fb = b.ravel()
    fx = x.ravel()
    acc = 0.0
    for j in range(fa.size):
        v = (fa[j] - fb[j]) * inv_h / (atol + rtol * abs(fx[j]))
        acc += v * v
    return np.sqrt(acc / fa.size)


def _explicit_driver(parallel: bool, channels: bool, law=None):
    """The driver of the explicit embedded pairs, serial or in ``nblk`` blocks of agents
    (``parallel``), with or without the lookups of non-constant channels
    (``channels``)."""

    def run(
        x0, A, c, e, P, expo, beta, order, rtol, atol, h_first, hmax, hmin, max_steps,
        bps, bp_jump, out_times, B, BJ, net, Pr, flags, cls_delay, var, past, lookback, tol,
        blowup, rec_x, rec_sig, rows, cols, nblk,
    ):  # fmt: skip
        """Integrate with the FSAL embedded pair ``(A, c, b = A[-1], e = b - bhat)``.

        Steps land on every breakpoint ``bps`` (the last is ``t_end``); at those where the
        right-hand side jumps (``bp_jump``: a delay, a switch, a packet's arrival) the step
        ending there is evaluated from the left, the left rates are kept (in a ring of
        ``BJ`` jump nodes) and the next step starts from the right-hand derivative.
        Accepted steps are stored in the history ring (grown when steps shrink), which
        lookups read back to ``lookback`` [s]; outputs at ``out_times`` use the dense
        output ``x + h sum_m (sum_p P[m, p] theta^(p+1)) K[m]`` and one evaluation each
        for their signals. The channels other than constant delays are the tables
        ``var`` (:func:`channel_tables`); ``past`` holds the nodes of a past that varies
        in time (:func:`past_history`).

        Returns
        ``(code, t_fail, index, n_acc, n_rej, n_rhs, n_out, B)``; ``index`` is the entry that
        left the bound (``DIVERGED``) or the largest entry of the last error estimate (when
        the step control gave up).
        """
        Np, R = x0.shape
        n_agents = net[0].shape[0] - 1  # a stage block runs over agents, Np over rows
        S = c.shape[0]
        M = Np * R
        KR = S  # right-hand derivative at a jump node
        KO = S + 1  # derivative at an output time (unused)
        mask = B - 1
        X3 = np.empty((3, Np, R))  # x, x_new (alternating) and a scratch stage state
        _copy_into(X3[0], x0)
        ix = 0
        K = np.empty((S + 2, Np, R))
        sig = np.empty((Np, N_SIGNALS))
        jets = np.empty((Np, 2))
        n_var = var[0].shape[0]
        latch = var[8]
        n = Np // n_agents
        Hh, Th, Ch, Hm, Li, Lc = adaptive_history(B, Np, cls_delay.shape[0] + n_var, BJ)
        n_past, t_past = _store_past(past, Hh, Th)
        n_jump = 0
        acoef = np.zeros(S)
        ecoef = np.zeros(S)
        n_out = out_times.shape[0]
        io = 0
        t = 0.0
        first = -n_past
        last = -1
        ib = 0
        h = h_first
        h0 = 0.0
        hh = 0.0
        t_new = 0.0
        land = False
        facold = 1e-4
        rejected_before = False
        n_acc = 0
        n_rej = 0
        n_rhs = 0
        s = 1
        new_slot = 0
        job = _JOB_NODE0
        while True:
            # ---- what to evaluate
            base = ix
            target = 2
            m0 = 0
            ns = 0
            ko = 0
            want = False
            node_slot = -1
            use_err = False
            side = _START
            ts = t
            if job == _JOB_NODE0:
                node_slot = 0
                want = True
                Th[0] = 0.0
                Ch[0] = -1
            elif job == _JOB_HINIT:
                ts = h0
                side = _MID
                ns = 1
                acoef[0] = h0
                ko = KR
            elif job == _JOB_TRIAL:
                for m in range(s):
                    acoef[m] = hh * A[s, m]
                ns = s
                ko = s
                if c[s] == 1.0:
                    ts = t_new
                    side = _END
                else:
                    ts = t + c[s] * hh
                    side = _MID
                if s == S - 1:
                    target = 1 - ix
                    use_err = True
                    for m in range(S):
                        ecoef[m] = hh * e[m]
            elif job == _JOB_RIGHT:
                ts = t_new
                base = 1 - ix
                ko = KR
                node_slot = new_slot
            else:  # _JOB_OUT
                ts = out_times[io]
                th = (ts - t) / hh
                for m in range(S):
                    v = 0.0
                    for pp in range(P.shape[1] - 1, -1, -1):
                        v = (v + P[m, pp]) * th
                    acoef[m] = hh * v
                ns = S
                ko = KO
                want = True
            n_err = S if use_err else 0
            acc = 0.0
            if job != _JOB_OUT or cols.shape[0] > 0:  # an output of states only: no call
                _locate(ts, side, first, last, mask, Th, Ch, cls_delay, tol, t_past, Li, Lc)
                if channels and n_var > 0:  # the other channels' lookups, in blocks
                    at = (ts, side, first, last, tol, t_past)
                    if parallel:
                        _locate_channels_parallel(nblk, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net)
                    else:
                        _locate_channels_block_call(
                            0, n_var, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net
                        )
                if parallel:  # (dispatched here, as in the RK4 driver)
                    acc = _stage_parallel(
                        nblk, X3, base, target, K, m0, ns, acoef, ko, sig, want, jets,
                        node_slot, Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol,
                        atol,
                    )  # fmt: skip
                else:
                    acc = _stage_block(
                        0, n_agents, X3, base, target, K, m0, ns, acoef, ko, sig, want, jets,
                        node_slot, Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol,
                        atol,
                    )  # fmt: skip
                n_rhs += 1
            # ---- what follows
            start_trial = False
            after_step = False
            if job == _JOB_NODE0:
                last = 0
                if n_out > 0 and out_times[0] <= 0.0:
                    _record(0, Np, rec_x, rec_sig, 0, X3, 0, sig, rows, cols)
                    io = 1
                if h_first > 0.0:
                    h = min(h_first, hmax)
                    start_trial = True
                else:  # Hairer's initial step from |x| and |x'| ...
                    h0 = min(first_guess(X3[0], K[0], rtol, atol), hmax)
                    job = _JOB_HINIT
                    continue
            elif job == _JOB_HINIT:
                # ... and the second difference of an explicit Euler step.
                der2 = _scaled_rms(K[KR], K[0], X3[0], rtol, atol, 1.0 / h0)
                acc1 = 0.0
                for p in range(Np):
                    for a in range(R):
                        acc1 += (K[0, p, a] / (atol + rtol * abs(X3[0, p, a]))) ** 2
                der1 = np.sqrt(acc1 / M)
                der12 = max(der2, der1)
                h1 = max(1e-6, h0 * 1e-3) if der12 <= 1e-15 else (0.01 / der12) ** (1.0 / order)
                h = min(100.0 * h0, h1, hmax)
                start_trial = True
            elif job == _JOB_TRIAL:
                if s < S - 1:
                    s += 1
                    continue
                err = np.sqrt(acc / M)
                if err <= 1.0:
                    n_acc += 1
                    # Store the node, growing the ring if the steps got shorter.
                    if last + 1 - first >= B - 1:
                        Hh, Th, Ch = grown_ring(Hh, Th, Ch, Li, first, last)
                        B = Th.shape[0]
                        mask = B - 1
                    new_slot = (last + 1) & mask
                    Th[new_slot] = t_new
                    jump_node = land and bp_jump[ib]
                    Ch[new_slot] = n_jump if jump_node else -1
                    xn = 1 - ix
                    if jump_node:
                        # The last stage (from the left) gives the left rates.
                        _left_rates(n_jump & (BJ - 1), X3, xn, K, S - 1, jets, Hm, Pr, flags)
                        n_jump += 1
                        n_bad = 0
                        for p in range(Np):
                            for a in range(R):
                                if not (abs(X3[xn, p, a]) <= blowup):
                                    n_bad += 1
                    elif parallel:
                        n_bad = _node_parallel(
                            nblk, new_slot, X3, xn, K, S - 1, jets, Hh, Pr, flags, blowup
                        )
                    else:
                        n_bad = _node_block(
                            0, Np, new_slot, X3, xn, K, S - 1, jets, Hh, Pr, flags, blowup
                        )
                    if n_bad > 0:
                        bad = _first_bad(X3[xn], blowup)
                        return DIVERGED, t_new, bad, n_acc, n_rej, n_rhs, io, B
                    # Step-size control: Hairer's PI controller; a step shortened to land
                    # on a breakpoint does not shorten the next one.
                    h, facold = next_step(h, hh, err, facold, rejected_before, expo, beta)
                    rejected_before = False
                    if jump_node:
                        job = _JOB_RIGHT  # the right-hand derivative, stored as the node
                        continue
                    last += 1
                    after_step = True
                else:
                    n_rej += 1
                    h = shorter_step(hh, err, expo)
                    rejected_before = True
                    if n_acc + n_rej >= max_steps:
                        worst = _worst_error(K, ecoef, X3, ix, 1 - ix, rtol, atol)
                        return TOO_MANY_STEPS, t, worst, n_acc, n_rej, n_rhs, io, B
                    start_trial = True
            elif job == _JOB_RIGHT:
                last += 1
                after_step = True
            else:  # _JOB_OUT
                if cols.shape[0] > 0 and parallel:
                    _record_parallel(nblk, rec_x, rec_sig, io, X3, 2, sig, rows, cols)
                elif cols.shape[0] > 0:
                    _record(0, Np, rec_x, rec_sig, io, X3, 2, sig, rows, cols)
                elif parallel:  # the states from the dense output, without an evaluation
                    _record_dense_parallel(nblk, rec_x, io, X3, ix, K, 0, S, acoef, rows)
                else:
                    _record_dense(0, Np, rec_x, io, X3, ix, K, 0, S, acoef, rows)
                io += 1
                after_step = True
            if after_step:
                if io < n_out and out_times[io] <= t_new:
                    job = _JOB_OUT
                    continue
                # The step is complete.
                if Ch[new_slot] >= 0:
                    _copy_into(K[0], K[KR])
                else:
                    _copy_into(K[0], K[S - 1])
                ix = 1 - ix
                t = t_new
                if land:
                    ib += 1
                first = oldest_needed(first, last, Th, t - lookback)
                if ib >= bps.shape[0]:
                    return OK, t, -1, n_acc, n_rej, n_rhs, io, B
                if n_acc + n_rej >= max_steps:
                    worst = _worst_error(K, ecoef, X3, ix, 1 - ix, rtol, atol)
                    return TOO_MANY_STEPS, t, worst, n_acc, n_rej, n_rhs, io, B
                start_trial = True
            if start_trial:
                # The next trial from t, shortened to land on the next breakpoint.
                s = 1
                job = _JOB_TRIAL
                hh, land, t_new = trial_step(t, h, hmax, bps[ib])
                if hh < hmin:
                    worst = _worst_error(K, ecoef, X3, ix, 1 - ix, rtol, atol)
                    return STEP_TOO_SMALL, t, worst, n_acc, n_rej, n_rhs, io, B

    name = "explicit" + ("-parallel" if parallel else "-channels" if channels else "")
    return compiled.driver(run, name, parallel=parallel, law=law)


#: The explicit pairs' drivers by ``(parallel, channels)``; the parallel one takes every
#: channel.
explicit_driver = compiled.Variants(_explicit_driver, ((False, False), (False, True), (True, True)))


def stage_functions(law) -> dict:
    """The stage functions of a user's compiled ``law``, by the names the drivers read
    (:func:`flexsync.solvers.compiled.driver` puts them in a driver's globals)."""
    if law.key not in _STAGES:
        block = compiled.rebind(_stage_block, closed_loop_dynamics=law.dynamics)
        call = compiled.rebind(_stage_block_call, _stage_block=block)
        parallel = compiled.rebind(_stage_parallel, _stage_block_call=call)
        _STAGES[law.key] = {"_stage_block": block, "_stage_parallel": parallel}
    return _STAGES[law.key]


_STAGES: dict[str, dict] = {}


# ---------------------------------------------------------------------------
# Python side


def ring_size(times: np.ndarray, max_delay: float) -> int:
    """Nodes the history must hold so every delayed lookup finds its interval, rounded
    up to a power of two."""
    if max_delay <= 0:
        need = 2
    else:
        # A stage of the step into node k reads back to the interval that holds
        # t_{k-1} - max_delay while node k is written: one more than the nodes spanned.
        start = np.searchsorted(times, times - max_delay, side="right") - 1
        need = int(np.max(np.arange(times.size) - np.maximum(start, 0))) + 3
    return 1 << int(np.ceil(np.log2(max(need, 2))))


def flatten(cl: closedloop.ClosedLoop, *, channels: bool = False):
    """The kernels' inputs: ``x0`` as ``(N n, rows)``, the network tuple,
    parameter rows ``(N n, N_PARAMS)``, flags and the distinct constant delays.

    The network tuple's ``classes`` give each constant-delay channel its delay class
    and the ``v``-th other channel (in CSR order) the lookup row ``n_classes + v``;
    such channels need ``channels=True`` (the RK4 kernel, with
    :func:`channel_tables`), else this raises.
    """
    if cl.custom is not None and cl.compiled is None:
        raise ValueError(
            "a custom controller that writes torque runs on solver='rk4-reference' only; "
            "write its law (CustomController.law) to compile it"
        )
    plain = _constant_channels(cl)
    if not channels and not plain.all():
        raise ValueError(
            "time-varying, sampled or lossy channels run on the fixed-step RK4 kernel "
            "(solver='rk4') or the NumPy reference; the adaptive solvers take constant "
            "delays"
        )
    N, R, n = cl.x0.shape
    unique, classes = np.unique(cl.delays[plain], return_inverse=True)
    rows = np.empty(plain.size, dtype=np.int64)
    rows[plain] = classes.reshape(-1)
    rows[~plain] = unique.size + np.arange(np.count_nonzero(~plain))
    net = (
        cl.indptr.astype(np.int64),
        cl.senders.astype(np.int64),
        cl.weights.astype(float),
        rows,
    )
    Pr = np.empty((N, n, N_PARAMS))
    Pr[:, :, _PLANT : _PLANT + 6] = cl.plant.transpose(1, 2, 0)
    Pr[:, :, _MODEL : _MODEL + 6] = cl.model.transpose(1, 2, 0)
    Pr[:, :, _GAINS : _GAINS + 7] = cl.gains[:7].transpose(1, 2, 0)
    Pr[:, :, _PAST_JET : _PAST_JET + 4] = cl.past_jet.transpose(0, 2, 1)
    Pr[:, :, _DEGREE] = cl.in_degree[:, None]
    x0 = np.ascontiguousarray(cl.x0.transpose(0, 2, 1).reshape(N * n, R))
    flags = (bool(cl.two_state), bool(cl.velocity_damping), int(getattr(cl, "law", PAPER)))
    return (
        x0,
        net,
        Pr.reshape(N * n, N_PARAMS),
        flags,
        unique.astype(float),
    )


def _constant_channels(cl: closedloop.ClosedLoop) -> np.ndarray:
    """Per channel (CSR order): is it a plain constant delay (no Channel object)?"""
    if cl.channels is None:
        return np.ones(cl.senders.shape, dtype=bool)
    return np.array([c is None for c in cl.channels], dtype=bool)


#: The channel models the RK4 kernel runs (others run on the NumPy reference).
CHANNEL_TYPES = (ConstantDelay, SineDelay, SwitchingDelay, Sampled)


def channel_tables(cl: closedloop.ClosedLoop, t_end: float, dt: float):
    """The channels of ``cl`` other than plain constant delays, as the flat arrays the
    RK4 kernel reads, and how far back [s] their lookups reach into the senders' past.

    Returns ``(tables, lookback)`` with ``tables`` the tuple ``(vch, kind, par, off,
    tt, ta, tb, pos, latch)``: per such channel ``v`` (lookup row ``n_classes + v``) its
    CSR index ``vch``, ``kind`` (sine, switching, held), sine parameters ``par`` (mean,
    amplitude, angular frequency, phase), its slice ``off[v]..off[v+1]`` of the tables
    ``tt`` (switch or arrival times, closed by ``inf``), ``ta`` (delays or send times)
    and ``tb`` (newest sender time before each switch, in order, else ``-inf``); and
    the run's state: table pointers and latched packet indices ``pos`` and the latched
    packets ``latch`` (``(V n, 4)``).

    A held packet is latched on arrival, so a sampled channel's lookback is its
    transport delay and a step, however long it holds a packet.
    """
    plain = _constant_channels(cl)
    var = np.flatnonzero(~plain)
    n = cl.n_joints
    kind = np.empty(var.size, dtype=np.int64)
    par = np.zeros((var.size, 4))
    tt, ta, tb = [], [], []
    lookback = 0.0
    for v, e in enumerate(var):
        ch = cl.channels[e]
        if isinstance(ch, SineDelay):
            kind[v] = _CH_SINE
            par[v] = ch.mean, ch.amplitude, ch.angular_frequency, ch.phase
            times = values = newest = np.zeros(0)
            lookback = max(lookback, ch.max_delay(t_end))
        elif isinstance(ch, ConstantDelay | SwitchingDelay):
            kind[v] = _CH_SWITCH
            if isinstance(ch, ConstantDelay):
                times, values, newest = np.zeros(1), np.array([ch.delay]), np.array([-np.inf])
            else:
                times, values, newest = ch.pieces()
            lookback = max(lookback, ch.max_delay(t_end))
        elif isinstance(ch, Sampled):
            kind[v] = _CH_HOLD
            values, times = ch.packets(t_end)  # send and arrival times
            newest = np.zeros(values.shape)
            lookback = max(lookback, ch.delay + dt)
        else:
            raise ValueError(
                f"channels[{e}] of type {type(ch).__name__} runs on solver='rk4-reference' "
                "only (the RK4 kernel knows ConstantDelay, SineDelay, SwitchingDelay and "
                "Sampled)"
            )
        tt.append(np.append(times, np.inf))
        ta.append(np.append(values, 0.0))
        tb.append(np.append(newest, -np.inf))
    sizes = np.array([a.size for a in tt], dtype=np.int64)
    off = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    pos = np.empty((var.size, 2), dtype=np.int64)
    pos[:, 0] = -1  # no table entry passed yet
    pos[:, 1] = -2  # no packet latched
    tables = (
        var.astype(np.int64),
        kind,
        par,
        off,
        np.concatenate(tt) if tt else np.zeros(0),
        np.concatenate(ta) if ta else np.zeros(0),
        np.concatenate(tb) if tb else np.zeros(0),
        pos,
        np.zeros((var.size * n, 4)),
    )
    return tables, lookback


def past_history(cl, lookback: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The nodes of ``cl``'s past where it varies in time
    (:class:`~flexsync.history.PastFunction`), sampled on ``[-lookback, 0]`` at most
    ``spacing`` [s] apart (:func:`flexsync.history.past_nodes`), as the drivers read
    them: ``(times (M,), nodes (M, N n, H_ROWS))``; none (``M = 0``) for a constant
    past, which the drivers read from the parameter rows."""
    N, _, n = cl.x0.shape
    if cl.past is None or lookback <= 0:
        return np.zeros(0), np.zeros((0, N * n, H_ROWS))
    times, jets, rates = past_nodes(cl.past, lookback, spacing)
    nodes = np.concatenate([jets, rates], axis=2).transpose(0, 1, 3, 2)  # (M, N, n, rows)
    return times, np.ascontiguousarray(nodes.reshape(times.size, N * n, H_ROWS))


def recording(n_out: int, x0: np.ndarray, rows, cols, spill=None) -> tuple[np.ndarray, np.ndarray]:
    """Empty records of the state ``rows`` ``(rows, T, N n)`` and the signal ``cols``
    ``(cols, T, N n)`` for ``n_out`` output times of the kernel state ``x0``
    (``(N n, rows)``): one contiguous slab per row and signal, so that each recorded
    variable is copied out in one pass; with ``spill`` (a folder) memory-mapped files
    there (:func:`flexsync.result.empty_record`)."""
    Np = x0.shape[0]
    return (
        empty_record((len(rows), n_out, Np), spill, "states"),
        empty_record((len(cols), n_out, Np), spill, "signals"),
    )


def unflatten_states(rec: np.ndarray, n_agents: int) -> np.ndarray:
    """``(rows, T, N n)`` records to a ``(T, N, rows, n)`` view (each row contiguous)."""
    R, T, Np = rec.shape
    return rec.reshape(R, T, n_agents, Np // n_agents).transpose(1, 2, 0, 3)


def unflatten_signals(rec: np.ndarray, n_agents: int, cols) -> dict:
    """``(cols, T, N n)`` records to a dict of contiguous ``(T, N, n)`` arrays, by the
    names of the signal columns ``cols`` (:data:`flexsync.closedloop.SIGNALS`)."""
    S, T, Np = rec.shape
    rec = rec.reshape(S, T, n_agents, Np // n_agents)
    return {closedloop.SIGNALS[c]: rec[j] for j, c in enumerate(cols)}


def integrate(
    cl: closedloop.ClosedLoop,
    grid: TimeGrid,
    *,
    blowup: float,
    rows=None,
    cols=None,
    spill=None,
    parallel: bool | None = None,
):
    """Run the RK4 kernel on ``grid``; returns the tuple ``simulate`` turns into a Result.

    ``grid`` must land on the jumps and releases of ``cl``'s channels
    (``simulate._grid``). ``rows``, ``cols``: the state rows and signal columns recorded
    (default: all); ``spill``: a folder for the records (:func:`recording`).
    ``parallel``: split every stage over the numba threads (default: for networks of at
    least :data:`PARALLEL_MIN_AGENTS` agent-joints).
    """
    x0, net, Pr, flags, unique = flatten(cl, channels=True)
    t_end = float(grid.times[-1])
    tables, lookback = channel_tables(cl, t_end, grid.dt)
    lookback = max(lookback, float(unique.max(initial=0.0)))
    past = past_history(cl, lookback, grid.dt)
    # Left rates are kept at every jump node a lookup may still read.
    jump_times = grid.times[grid.jump]
    BJ = ring_size(jump_times, lookback + grid.dt) if jump_times.size else 1
    N = cl.n_agents
    rows, cols = all_records(x0.shape[1], rows, cols)
    rec_x, rec_sig = recording(grid.record.size, x0, rows, cols, spill)
    nblk = n_blocks(x0.shape[0], parallel)
    run = rk4_driver(nblk > 1, nblk > 1 or tables[0].size > 0, law=cl.compiled)
    k_end, bad, n_rhs, n_rec = compiled.call(
        run, x0, grid.times, grid.jump, grid.record.astype(np.int64),
        ring_size(np.concatenate([past[0], grid.times]), lookback), BJ, net, Pr, flags, unique,
        tables, past, _SNAP * grid.dt, float(blowup), rec_x, rec_sig, rows, cols, nblk,
    )  # fmt: skip
    status = "success" if bad < 0 else "diverged"
    failed_time = None if bad < 0 else float(grid.times[k_end])
    return (
        grid.times[grid.record[:n_rec]],
        unflatten_states(rec_x[:, :n_rec], N),
        unflatten_signals(rec_sig[:, :n_rec], N, cols),
        status,
        failed_time,
        None if bad < 0 else _unflatten_index(int(bad), cl),
        n_rhs,
    )


def all_records(n_rows: int, rows=None, cols=None) -> tuple[np.ndarray, np.ndarray]:
    """The state rows and signal columns to record as int64 arrays (default: all
    ``n_rows`` rows, all :data:`flexsync.closedloop.SIGNALS`)."""
    rows = np.arange(n_rows) if rows is None else rows
    cols = np.arange(N_SIGNALS) if cols is None else cols
    return np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def _unflatten_index(flat: int, cl: closedloop.ClosedLoop) -> int:
    """A flat index into the kernel's ``(N n, rows)`` state as one into ``(N, rows, n)``."""
    N, R, n = cl.x0.shape
    p, row = divmod(flat, R)
    agent, joint = divmod(p, n)
    return (agent * R + row) * n + joint
