"""The compiled engine's core: one stage function and the history it reads.

The compiled solvers are written over flat arrays (:mod:`flexsync.solvers.flat`): every
agent-joint ``p = i n + q`` owns one contiguous row of each array: its state ``(q1,
q1', q2, q2', controller states, s1, s2)``, its stage derivatives, its parameters (true
plant, nominal model, gains, past jet, in-degree: :data:`N_PARAMS` floats) and its
history. The engine is layered:

* this module: the history ring and its lookups, and :func:`_stage_block`, the one
  stage function every driver calls;
* the drivers, each generic over the stage function: fixed-step RK4
  (:mod:`flexsync.solvers.rk4`), the explicit embedded pairs
  (:mod:`flexsync.solvers.explicit`, step control in :mod:`flexsync.solvers.stepping`)
  and the Rosenbrock-W method (:mod:`flexsync.solvers.rosenbrock`);
* the law: :func:`flexsync.closedloop.closed_loop_dynamics` for the built-in laws, or a
  user's compiled law (:class:`flexsync.controllers.custom.CompiledLaw`), whose stage
  functions :func:`stage_functions` builds and :func:`flexsync.solvers.compiled.driver`
  puts in a driver's place of the built-in ones.

The history:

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
  channel's table (switch times, packet arrivals;
  :func:`~flexsync.solvers.flat.channel_tables`) through a pointer that moves with the
  time, then the ring search from where it was. In a run both pointers move by O(1)
  per step; only an out-of-order switch to a longer delay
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

The stage function :func:`_stage_block` evaluates the right-hand side of a block of
agents at the stage state ``x + sum_m a_m K[m]`` (formed on the fly), optionally stores
the history node and accumulates the embedded error estimate. The drivers call it once
per stage on all agents or, in their parallel variants, through
:func:`_stage_parallel`, which gives each thread one block of agents for the whole
stage. Each driver is compiled per variant (serial or parallel; with or without the
lookups of non-constant channels; per law), and only the drivers are cached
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
from flexsync.closedloop import closed_loop_dynamics, motor_packets
from flexsync.robots import link_acceleration, link_jerk, link_jet_rate
from flexsync.solvers import compiled

__all__ = ["n_blocks", "stage_functions", "MODEL", "PARALLEL_MIN_AGENTS", "N_PARAMS"]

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


def n_blocks(n_rows: int, parallel: bool | None, minimum: int = PARALLEL_MIN_AGENTS) -> int:
    """Agent blocks per stage: 1 (serial) or one per numba thread (parallel; by default
    from ``minimum`` agent-joints)."""
    if parallel is None:
        parallel = n_rows >= minimum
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
def _first_bad(x, n_agents, blowup):
    """Flat index (``p * R + row``) of the first entry of the state ``x`` beyond
    ``blowup`` in the reference's order (agent, row, joint)."""
    n = x.shape[0] // n_agents
    for i in range(n_agents):
        for a in range(x.shape[1]):
            for q in range(n):
                if not (abs(x[i * n + q, a]) <= blowup):
                    return (i * n + q) * x.shape[1] + a
    return 0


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

#: The one-joint robots' parts: the drivers' own names (:class:`compiled.Model`).
MODEL = compiled.Model(name="", reads={}, coupled=False, parallel_min_rows=PARALLEL_MIN_AGENTS)
