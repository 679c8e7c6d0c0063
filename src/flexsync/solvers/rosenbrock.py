"""A linearly implicit (Rosenbrock-W) method for stiff joints.

The joint spring makes the closed loop stiff: on the paper's robots its mode has
eigenvalues near ``-38 +- 82i`` 1/s, and an explicit method's step is held at the
stability bound (about 20 ms) long after the solution has become smooth; a stiffer joint
shortens it by ``sqrt(K)``. A W-method solves, per stage, one linear system with
``I / (h gamma) - W`` and is stable for any step whatever ``W`` is; its order conditions
hold for *any* matrix ``W`` (Hairer & Wanner, *Solving ODEs II*, IV.7), so ``W`` need
not be the exact Jacobian.

Here ``W`` is block diagonal, one ``R x R`` block per agent-joint (for arms, whose
joints are coupled, one ``n R x n R`` block per arm): the derivative of the agent's
rates by its own state at ``t = 0`` (forward differences, every agent perturbed at
once: ``R`` evaluations once per run, ``n R`` for arms). Delayed packets are known history,
so the blocks hold all that is stiff: the spring, the motor loop and the controller's
own states. A zero-delay channel couples agents at the same time; the differences fold
that coupling into each block as if the neighbours moved alike. ``W`` is not refreshed,
and the explicit ``t``-derivative that a Rosenbrock method proper needs is not used: a
W-method needs neither, and keeps its order.

:data:`ROS34PW2` (Rang & Angermann, BIT 45, 2005): 4 stages, order 3, embedded order
2, L-stable, stiffly accurate; 4 right-hand sides per step (the one at the new node is
the next step's first stage and gives the history node). Written in Hairer & Wanner's
transformed variables ``U_i = h sum_j gamma_ij k_j``::

    (I / (h gamma) - W) U_i = f(t + alpha_i h, x + sum_j a_ij U_j) + sum_j c_ij U_j / h
    x_new = x + sum_i m_i U_i,   error = sum_i e_i U_i

Steps land on the propagated discontinuities and store the history ring exactly as the
explicit pairs of :mod:`flexsync.solvers.adaptive` do; outputs and the ring interpolate
with the cubic Hermite polynomial of the step's end values and rates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexsync.solvers import armkernel, compiled, kernel
from flexsync.solvers.explicit import _JOB_NODE0
from flexsync.solvers.kernel import (
    _END,
    _MID,
    _START,
    N_SIGNALS,
    _copy_into,
    _first_bad,
    _left_rates,
    _locate,
    _locate_channels_block_call,
    _locate_channels_parallel,
    _record,
    _record_dense,
    _record_dense_parallel,
    _record_parallel,
    _scaled_square,
    _stage_block,
    _stage_parallel,
    _store_past,
    _worst_error,
)
from flexsync.solvers.stepping import (
    DIVERGED,
    OK,
    STEP_TOO_SMALL,
    TOO_MANY_STEPS,
    adaptive_history,
    first_guess,
    grown_ring,
    next_step,
    oldest_needed,
    shorter_step,
    trial_step,
)

__all__ = ["WMethod", "ROS34PW2"]


@dataclass(frozen=True, eq=False)
class WMethod:
    """A Rosenbrock-W method with an embedded error estimate.

    Attributes
    ----------
    name : str
    order, error_order : int
        Orders of the solution and of the embedded one (for any ``W``).
    gamma : float
        Diagonal of the method's ``Gamma``.
    alpha : ndarray, shape (S,)
        Stage times (fractions of the step).
    a, c : ndarray, shape (S, S)
        Strictly lower coefficients in transformed variables (``A Gamma^-1`` and
        ``diag(Gamma)^-1 - Gamma^-1``).
    m, e : ndarray, shape (S,)
        Weights of the solution and of the error estimate in transformed variables.
    beta : float
        PI step-size controller's ``beta``, as for the explicit pairs.
    """

    name: str
    order: int
    error_order: int
    gamma: float
    alpha: np.ndarray
    a: np.ndarray
    c: np.ndarray
    m: np.ndarray
    e: np.ndarray
    beta: float = 0.0
    stages: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "stages", self.alpha.size)
        for name in ("alpha", "a", "c", "m", "e"):
            getattr(self, name).setflags(write=False)

    @property
    def rhs_per_step(self) -> int:
        """New right-hand-side evaluations per step (the first stage is the last node's)."""
        return self.stages

    @classmethod
    def from_gamma_form(cls, name, order, error_order, alpha_ij, gamma_ij, b, b_hat, beta):
        """The method from its published ``(alpha_ij, gamma_ij, b, b_hat)``."""
        G = np.asarray(gamma_ij, dtype=float)
        Gi = np.linalg.inv(G)
        b = np.asarray(b, dtype=float)
        a = np.tril(np.asarray(alpha_ij) @ Gi, -1)  # strictly lower: drop the rounding
        c = np.tril(np.diag(1.0 / np.diag(G)) - Gi, -1)
        return cls(
            name, order, error_order, float(G[0, 0]), np.asarray(alpha_ij).sum(axis=1), a, c,
            b @ Gi, (b - np.asarray(b_hat, dtype=float)) @ Gi, beta,
        )  # fmt: skip

    def __repr__(self) -> str:
        return f"WMethod({self.name!r}, order={self.order}({self.error_order}))"


def _ros34pw2() -> WMethod:
    g = 4.3586652150845900e-01
    alpha = np.zeros((4, 4))
    alpha[1, 0] = 8.7173304301691801e-01
    alpha[2, :2] = [8.4457060015369423e-01, -1.1299064236484185e-01]
    alpha[3, :3] = [0.0, 0.0, 1.0]
    gam = np.diag([g] * 4)
    gam[1, 0] = -8.7173304301691801e-01
    gam[2, :2] = [-9.0338057013044082e-01, 5.4180672388095326e-02]
    gam[3, :3] = [2.4212380706095346e-01, -1.2232505839045147e00, 5.4526025533510214e-01]
    b = [2.4212380706095346e-01, -1.2232505839045147e00, 1.5452602553351020e00, g]
    b_hat = [3.7810903145819369e-01, -9.6042292212423178e-02, 0.5, 2.1793326075422950e-01]
    return WMethod.from_gamma_form("ros34pw2", 3, 2, alpha, gam, b, b_hat, beta=0.4 / 3)


ROS34PW2 = _ros34pw2()


# ---------------------------------------------------------------------------
# Compiled driver


@nb.njit(inline="always", error_model="numpy")
def _factor(LU, piv, b, m):
    """LU with partial pivoting of block ``LU[b, :m, :m]`` in place, the pivots to
    ``piv[b]``, the diagonal of ``U`` kept inverted."""
    for k in range(m):
        big = k
        for r in range(k + 1, m):
            if abs(LU[b, r, k]) > abs(LU[b, big, k]):
                big = r
        piv[b, k] = big
        if big != k:
            for q in range(m):
                v = LU[b, k, q]
                LU[b, k, q] = LU[b, big, q]
                LU[b, big, q] = v
        LU[b, k, k] = 1.0 / LU[b, k, k]
        for r in range(k + 1, m):
            f = LU[b, r, k] * LU[b, k, k]
            LU[b, r, k] = f
            for q in range(k + 1, m):
                LU[b, r, q] -= f * LU[b, k, q]


@nb.njit(inline="always", error_model="numpy")
def _new_row(p, R, K, X3, ix, mcoef, ecoef, kd, err_rows, rtol, atol, blowup):
    """After the last stage, row ``p``'s new state ``X3[1 - ix]`` (``R`` entries), its
    increment ``K[kd]`` and its sum of squared scaled errors ``err_rows[p]``; returns
    its count of entries beyond ``blowup``."""
    S = mcoef.shape[0]
    bad = 0
    acc = 0.0
    for a in range(R):
        d = 0.0
        err = 0.0
        for j in range(S):
            d += mcoef[j] * K[j, p, a]
            err += ecoef[j] * K[j, p, a]
        x_old = X3[ix, p, a]
        x_new = x_old + d
        X3[1 - ix, p, a] = x_new
        K[kd, p, a] = d
        acc += _scaled_square(err, x_old, x_new, rtol, atol)
        if not (abs(x_new) <= blowup):
            bad += 1
    err_rows[p] = acc
    return bad


def _rows_solver(F: int):
    """The stage solve for ``F`` rows that feed back (``F = R - 2``: 5 with one
    controller state, 6 with the paper's two), ``F`` a compile-time constant: numba
    unrolls the small loops (measured on the paper experiment at 1e-6: 1.22 ms, against
    1.42 ms with ``F`` read from the shape), and a driver compiles the solve of its own
    state count only (the other one cost 18 % of the W-method's first compile).

    Returns ``(solve, solve_parallel)``: stage ``s`` of rows ``lo..hi-1``, and of every
    block of rows on numba's threads. ``K[s] = (I inv_hg - W)^-1 (K[src] + sum_j
    ccoef[j] K[j])``, the right-hand side formed in ``K[tmp]``. Only the first ``F``
    rows feed back (the integrals s1, s2 do not: W's last two columns are 0), so
    ``G = I inv_hg - W`` is inverted on those, and the integrals' rows follow by
    substitution. With ``refactor`` ``G`` is factored first (LU with partial pivoting
    in ``LU``, ``piv``). After the last stage: the new state ``X3[1 - ix]``, its
    increment ``K[kd]``, each row's sum of squared scaled errors in ``err_rows``
    (summed by the driver in row order, so that serial and parallel builds take the
    same steps); returns the count of entries beyond ``blowup``."""
    R = F + 2

    @nb.njit(inline="always", error_model="numpy")
    def solve(
        lo, hi, K, s, src, tmp, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef, ecoef,
        kd, err_rows, rtol, atol, blowup,
    ):  # fmt: skip
        S = mcoef.shape[0]
        bad = 0
        for p in range(lo, hi):
            if refactor:  # G = I inv_hg - W on the first F rows and columns
                for r in range(F):
                    for q in range(F):
                        LU[p, r, q] = -W[p, r, q]
                    LU[p, r, r] += inv_hg
                _factor(LU, piv, p, F)
            for a in range(R):
                v = K[src, p, a]
                for j in range(s):
                    v += ccoef[j] * K[j, p, a]
                K[tmp, p, a] = v
            for k in range(F):  # the row swaps, then L^-1 and U^-1
                big = piv[p, k]
                if big != k:
                    v = K[tmp, p, k]
                    K[tmp, p, k] = K[tmp, p, big]
                    K[tmp, p, big] = v
            for r in range(F):
                v = K[tmp, p, r]
                for q in range(r):
                    v -= LU[p, r, q] * K[tmp, p, q]
                K[tmp, p, r] = v
            for r in range(F - 1, -1, -1):
                v = K[tmp, p, r]
                for q in range(r + 1, F):
                    v -= LU[p, r, q] * K[s, p, q]
                K[s, p, r] = v * LU[p, r, r]
            for r in range(F, R):  # the integrals: their rows of G are (-W[r, :F], inv_hg)
                v = K[tmp, p, r]
                for q in range(F):
                    v += W[p, r, q] * K[s, p, q]
                K[s, p, r] = v / inv_hg
            if s == S - 1:
                bad += _new_row(p, R, K, X3, ix, mcoef, ecoef, kd, err_rows, rtol, atol, blowup)
        return bad

    @nb.njit(error_model="numpy")
    def solve_call(
        lo, hi, K, s, src, tmp, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef, ecoef,
        kd, err_rows, rtol, atol, blowup,
    ):  # fmt: skip
        return solve(
            lo, hi, K, s, src, tmp, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef,
            ecoef, kd, err_rows, rtol, atol, blowup,
        )  # fmt: skip

    @nb.njit(inline="always", error_model="numpy")
    def solve_parallel(
        nblk, K, s, src, tmp, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef, ecoef,
        kd, err_rows, rtol, atol, blowup,
    ):  # fmt: skip
        Np = X3.shape[1]
        size = (Np + nblk - 1) // nblk
        bad = np.zeros(nblk, dtype=np.int64)
        for b in nb.prange(nblk):
            bad[b] = solve_call(
                b * size, min(Np, (b + 1) * size), K, s, src, tmp, ccoef, refactor, inv_hg,
                W, LU, piv, X3, ix, mcoef, ecoef, kd, err_rows, rtol, atol, blowup,
            )  # fmt: skip
        return bad.sum()

    return solve, solve_parallel


#: The stage solves by ``two_state``: rows q1, q1', q2, q2', sigma, and the paper's
#: (zeta, z) in place of sigma.
_SOLVES = {False: _rows_solver(5), True: _rows_solver(6)}


@nb.njit(inline="always", error_model="numpy")
def _arm_solve(
    lo, hi, K, s, src, tmp, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef, ecoef, kd,
    err_rows, rtol, atol, blowup,
):  # fmt: skip
    """The stage solve of :func:`_rows_solver` for rows ``lo..hi-1`` (whole arms), one
    block per arm: its ``n F`` entries that feed back (``F = R - 2`` per joint, entry
    ``l`` being row ``l // F``, column ``l % F`` of the arm), ``W`` and ``LU`` of shape
    ``(N, n R, n R)`` (``W`` indexed by joint ``q`` and row ``a`` as ``q R + a``)."""
    N = W.shape[0]
    R = X3.shape[2]
    n = X3.shape[1] // N
    F = R - 2
    nF = n * F
    S = mcoef.shape[0]
    bad = 0
    for i in range(lo // n, hi // n):
        p0 = i * n
        if refactor:  # G = I inv_hg - W on the entries that feed back
            for r in range(nF):
                for q in range(nF):
                    LU[i, r, q] = -W[i, (r // F) * R + r % F, (q // F) * R + q % F]
                LU[i, r, r] += inv_hg
            _factor(LU, piv, i, nF)
        for p in range(p0, p0 + n):
            for a in range(R):
                v = K[src, p, a]
                for j in range(s):
                    v += ccoef[j] * K[j, p, a]
                K[tmp, p, a] = v
        for k in range(nF):  # the row swaps, then L^-1 and U^-1
            big = piv[i, k]
            if big != k:
                v = K[tmp, p0 + k // F, k % F]
                K[tmp, p0 + k // F, k % F] = K[tmp, p0 + big // F, big % F]
                K[tmp, p0 + big // F, big % F] = v
        for r in range(nF):
            v = K[tmp, p0 + r // F, r % F]
            for q in range(r):
                v -= LU[i, r, q] * K[tmp, p0 + q // F, q % F]
            K[tmp, p0 + r // F, r % F] = v
        for r in range(nF - 1, -1, -1):
            v = K[tmp, p0 + r // F, r % F]
            for q in range(r + 1, nF):
                v -= LU[i, r, q] * K[s, p0 + q // F, q % F]
            K[s, p0 + r // F, r % F] = v * LU[i, r, r]
        for j in range(n):  # the integrals: their rows of G are (-W[., feeding], inv_hg)
            for r in range(F, R):
                v = K[tmp, p0 + j, r]
                for q in range(nF):
                    v += W[i, j * R + r, (q // F) * R + q % F] * K[s, p0 + q // F, q % F]
                K[s, p0 + j, r] = v / inv_hg
        if s == S - 1:
            for p in range(p0, p0 + n):
                bad += _new_row(p, R, K, X3, ix, mcoef, ecoef, kd, err_rows, rtol, atol, blowup)
    return bad


@nb.njit(error_model="numpy")
def _arm_solve_call(
    lo, hi, K, s, src, tmp, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef, ecoef, kd,
    err_rows, rtol, atol, blowup,
):  # fmt: skip
    return _arm_solve(
        lo, hi, K, s, src, tmp, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef, ecoef,
        kd, err_rows, rtol, atol, blowup,
    )  # fmt: skip


@nb.njit(inline="always", error_model="numpy")
def _arm_solve_parallel(
    nblk, K, s, src, tmp, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef, ecoef, kd,
    err_rows, rtol, atol, blowup,
):  # fmt: skip
    N = W.shape[0]
    n = X3.shape[1] // N
    size = (N + nblk - 1) // nblk
    bad = np.zeros(nblk, dtype=np.int64)
    for b in nb.prange(nblk):
        bad[b] = _arm_solve_call(
            b * size * n, min(N, (b + 1) * size) * n, K, s, src, tmp, ccoef, refactor, inv_hg,
            W, LU, piv, X3, ix, mcoef, ecoef, kd, err_rows, rtol, atol, blowup,
        )  # fmt: skip
    return bad.sum()


# W by forward differences: column ``col`` of every block from one evaluation with the
# state entry ``col`` of every block perturbed (per agent-joint: entry ``col``; per arm:
# joint ``col // R``, entry ``col % R``).


@register_jitable
def _w_arrays(Np, R, n_agents):
    """``W``, ``LU`` and the pivots of one ``R x R`` block per agent-joint."""
    return np.zeros((Np, R, R)), np.zeros((Np, R, R)), np.zeros((Np, R), dtype=np.int64)


@register_jitable
def _w_perturb(K, KP, x, col, n_agents):
    """The perturbation of entry ``col`` of every agent-joint of the state ``x`` into
    ``K[KP]``."""
    for p in range(x.shape[0]):
        K[KP, p, col] = 1.5e-8 * max(1.0, abs(x[p, col]))


@register_jitable
def _w_column(W, K, KF, K0, KP, col, n_agents):
    """Column ``col`` of every block: the rates ``K[KF]`` at the perturbed state less
    ``K[K0]``, over the perturbation ``K[KP]`` (then cleared)."""
    for p in range(K.shape[1]):
        d = K[KP, p, col]
        for r in range(K.shape[2]):
            W[p, r, col] = (K[KF, p, r] - K[K0, p, r]) / d
        K[KP, p, col] = 0.0


@register_jitable
def _arm_w_arrays(Np, R, n_agents):
    """``W``, ``LU`` and the pivots of one ``n R x n R`` block per arm."""
    m = Np // n_agents * R
    return (
        np.zeros((n_agents, m, m)), np.zeros((n_agents, m, m)),
        np.zeros((n_agents, m), dtype=np.int64),
    )  # fmt: skip


@register_jitable
def _arm_w_perturb(K, KP, x, col, n_agents):
    R = x.shape[1]
    n = x.shape[0] // n_agents
    q, a = col // R, col % R
    for i in range(n_agents):
        K[KP, i * n + q, a] = 1.5e-8 * max(1.0, abs(x[i * n + q, a]))


@register_jitable
def _arm_w_column(W, K, KF, K0, KP, col, n_agents):
    R = K.shape[2]
    n = K.shape[1] // n_agents
    q, a = col // R, col % R
    for i in range(n_agents):
        d = K[KP, i * n + q, a]
        for j in range(n):
            for r in range(R):
                W[i, j * R + r, col] = (K[KF, i * n + j, r] - K[K0, i * n + j, r]) / d
        K[KP, i * n + q, a] = 0.0


def _w_parts(model, two_state: bool) -> dict:
    """The W-method's parts of ``model`` (and ``two_state``, where the one-joint solve is
    specialised): each driver variant is given its own as module-level names
    (``compiled.driver(reads=...)``), not through its closure."""
    if model.coupled:
        return dict(
            _solve_block=_arm_solve, _solve_parallel=_arm_solve_parallel,
            _w_arrays=_arm_w_arrays, _w_perturb=_arm_w_perturb, _w_column=_arm_w_column,
        )  # fmt: skip
    solve_block, solve_parallel = _SOLVES[two_state]
    return dict(_solve_block=solve_block, _solve_parallel=solve_parallel)


# The names the driver reads, before a variant is given its own (``_w_parts``).
_solve_block, _solve_parallel = _SOLVES[False]


_JOB_JAC, _JOB_STAGE, _JOB_LEFT, _JOB_RIGHT, _JOB_OUT = 1, 2, 3, 4, 5


def _w_driver(parallel: bool, channels: bool, two_state: bool, law=None, model=kernel.MODEL):
    """The W-method's driver, serial or in ``nblk`` blocks of agents (``parallel``), with
    or without the lookups of non-constant channels (``channels``), for one or two
    controller states per agent-joint (``two_state``; arms read it from the state), of
    the ``model``'s agents."""

    def run(
        x0, alpha, A, C, mcoef, ecoef, gamma, expo, beta, rtol, atol, h_first, hmax, hmin,
        max_steps, bps, bp_jump, out_times, B, BJ, net, Pr, flags, cls_delay, var, past,
        lookback, tol, blowup, rec_x, rec_sig, rows, cols, nblk,
    ):  # fmt: skip
        """Integrate with the W-method ``(alpha, A, C, mcoef, ecoef, gamma)``; the arguments
        and the return value are those of the explicit pairs' driver
        (:func:`flexsync.solvers.explicit._explicit_driver`)."""
        Np, R = x0.shape
        n_agents = net[0].shape[0] - 1
        S = alpha.shape[0]
        M = Np * R
        # Slots of K: the stage increments U_0..U_S-1, then
        KF = S  # the right-hand side of the current stage
        K0 = S + 1  # the rate at the step's start (right-hand)
        KD = S + 2  # the step's increment x_new - x
        KN = S + 3  # the rate at the new node (right-hand): the next step's K0
        KL = S + 4  # its left-hand rate, at a jump node
        KP = S + 5  # a perturbation (W), a stage's right-hand side, or an output's rate
        mask = B - 1
        X3 = np.empty((3, Np, R))
        _copy_into(X3[0], x0)
        ix = 0
        K = np.zeros((S + 6, Np, R))
        W, LU, piv = _w_arrays(Np, R, n_agents)
        n_cols = W.shape[2]  # evaluations for W
        sig = np.empty((Np, N_SIGNALS))
        jets = np.empty((Np, 2))
        n_var = var[0].shape[0]
        latch = var[8]
        n = Np // n_agents
        Hh, Th, Ch, Hm, Li, Lc = adaptive_history(B, Np, cls_delay.shape[0] + n_var, BJ)
        n_past, t_past = _store_past(past, Hh, Th)
        n_jump = 0
        acoef = np.zeros(S + 6)
        ccoef = np.zeros(S)
        no_err = np.zeros(0)
        n_out = out_times.shape[0]
        io = 0
        t = 0.0
        first = -n_past
        last = -1
        ib = 0
        h = h_first
        hh = 0.0
        t_new = 0.0
        land = False
        jumped = False
        facold = 1e-4
        rejected_before = False
        n_acc = 0
        n_rej = 0
        n_rhs = 0
        s = 1
        col = 0
        new_slot = 0
        err_rows = np.zeros(Np)
        n_bad = 0
        h_lu = -1.0  # the step G is factored for (steps held at hmax reuse it)
        job = _JOB_NODE0
        while True:
            # ---- what to evaluate
            base = ix
            m0 = 0
            ns = 0
            ko = KF
            want = False
            node_slot = -1
            side = _START
            ts = t
            if job == _JOB_NODE0:
                node_slot = 0
                want = True
                ko = K0
                Th[0] = 0.0
                Ch[0] = -1
            elif job == _JOB_JAC:
                m0 = KP
                ns = KP + 1
                acoef[KP] = 1.0
            elif job == _JOB_STAGE:
                for j in range(s):
                    acoef[j] = A[s, j]
                ns = s
                if alpha[s] == 1.0:
                    ts = t_new
                    side = _END
                else:
                    ts = t + alpha[s] * hh
                    side = _MID
            elif job == _JOB_LEFT:
                base = 1 - ix
                ts = t_new
                side = _END
                ko = KL
            elif job == _JOB_RIGHT:
                base = 1 - ix
                ts = t_new
                ko = KN
                node_slot = new_slot
            else:  # _JOB_OUT: cubic Hermite of the step's ends
                ts = out_times[io]
                th = (ts - t) / hh
                t2 = th * th
                acoef[K0] = hh * (t2 * th - 2.0 * t2 + th)
                acoef[KD] = 3.0 * t2 - 2.0 * t2 * th
                end = hh * (t2 * th - t2)
                acoef[KN] = 0.0 if jumped else end
                acoef[KL] = end if jumped else 0.0
                m0 = K0
                ns = KL + 1
                ko = KP
                want = True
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
                if parallel:
                    _stage_parallel(
                        nblk, X3, base, 2, K, m0, ns, acoef, ko, sig, want, jets, node_slot,
                        Hh, Hm, latch, Li, Lc, net, Pr, flags, no_err, 0, rtol, atol,
                    )  # fmt: skip
                else:
                    _stage_block(
                        0, n_agents, X3, base, 2, K, m0, ns, acoef, ko, sig, want, jets,
                        node_slot, Hh, Hm, latch, Li, Lc, net, Pr, flags, no_err, 0, rtol,
                        atol,
                    )  # fmt: skip
                n_rhs += 1
            # ---- what follows
            start_trial = False
            after_step = False
            solve = False
            if job == _JOB_NODE0:
                last = 0
                if n_out > 0 and out_times[0] <= 0.0:
                    _record(0, Np, rec_x, rec_sig, 0, X3, 0, sig, rows, cols)
                    io = 1
                job = _JOB_JAC
                col = 0
            elif job == _JOB_JAC:  # column col - 1 of every block, from this evaluation
                _w_column(W, K, KF, K0, KP, col - 1, n_agents)
            elif job == _JOB_STAGE:
                solve = True
            elif job == _JOB_LEFT:
                _left_rates(Ch[new_slot] & (BJ - 1), X3, 1 - ix, K, KL, jets, Hm, Pr, flags)
                n_jump += 1
                jumped = True
                job = _JOB_RIGHT
                continue
            elif job == _JOB_RIGHT:
                last += 1
                after_step = True
            else:  # _JOB_OUT
                if cols.shape[0] > 0 and parallel:
                    _record_parallel(nblk, rec_x, rec_sig, io, X3, 2, sig, rows, cols)
                elif cols.shape[0] > 0:
                    _record(0, Np, rec_x, rec_sig, io, X3, 2, sig, rows, cols)
                elif parallel:  # the states from the dense output, without an evaluation
                    _record_dense_parallel(nblk, rec_x, io, X3, ix, K, K0, KL + 1, acoef, rows)
                else:
                    _record_dense(0, Np, rec_x, io, X3, ix, K, K0, KL + 1, acoef, rows)
                io += 1
                after_step = True
            if job == _JOB_JAC:
                if col < n_cols:  # perturb entry col of every block
                    _w_perturb(K, KP, X3[0], col, n_agents)
                    col += 1
                    continue
                acoef[KP] = 0.0
                if h_first > 0.0:
                    h = min(h_first, hmax)
                else:  # Hairer's first guess, at least 1 us: |x'| is large on a stiff row,
                    # which does not limit this method's step
                    h = min(max(1e-6, first_guess(X3[0], K[K0], rtol, atol)), hmax)
                start_trial = True
            if after_step:
                if io < n_out and out_times[io] <= t_new:
                    job = _JOB_OUT
                    continue
                # The step is complete.
                _copy_into(K[K0], K[KN])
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
                s = 0  # the first stage needs no evaluation: its rate is K0
                solve = True
            while solve:
                if s == 0:  # a new trial from t
                    hh, land, t_new = trial_step(t, h, hmax, bps[ib])
                    if hh < hmin:
                        worst = _worst_error(K, ecoef, X3, ix, 1 - ix, rtol, atol)
                        return STEP_TOO_SMALL, t, worst, n_acc, n_rej, n_rhs, io, B
                for j in range(s):
                    ccoef[j] = C[s, j] / hh
                src = K0 if s == 0 else KF
                inv_hg = 1.0 / (hh * gamma)
                refactor = s == 0 and hh != h_lu
                h_lu = hh
                if parallel:
                    n_bad = _solve_parallel(
                        nblk, K, s, src, KP, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef,
                        ecoef, KD, err_rows, rtol, atol, blowup,
                    )  # fmt: skip
                else:
                    n_bad = _solve_block(
                        0, Np, K, s, src, KP, ccoef, refactor, inv_hg, W, LU, piv, X3, ix, mcoef,
                        ecoef, KD, err_rows, rtol, atol, blowup,
                    )  # fmt: skip
                if s < S - 1:  # evaluate the next stage
                    s += 1
                    job = _JOB_STAGE
                    break
                acc = 0.0
                for p in range(Np):
                    acc += err_rows[p]
                err = np.sqrt(acc / M)
                if err <= 1.0:
                    n_acc += 1
                    if n_bad > 0:
                        bad = _first_bad(X3[1 - ix], n_agents, blowup)
                        return DIVERGED, t_new, bad, n_acc, n_rej, n_rhs, io, B
                    if last + 1 - first >= B - 1:
                        Hh, Th, Ch = grown_ring(Hh, Th, Ch, Li, first, last)
                        B = Th.shape[0]
                        mask = B - 1
                    new_slot = (last + 1) & mask
                    Th[new_slot] = t_new
                    Ch[new_slot] = n_jump if land and bp_jump[ib] else -1
                    h, facold = next_step(h, hh, err, facold, rejected_before, expo, beta)
                    rejected_before = False
                    jumped = False
                    job = _JOB_LEFT if Ch[new_slot] >= 0 else _JOB_RIGHT
                    break
                n_rej += 1
                h = shorter_step(hh, err, expo)
                rejected_before = True
                if n_acc + n_rej >= max_steps:
                    worst = _worst_error(K, ecoef, X3, ix, 1 - ix, rtol, atol)
                    return TOO_MANY_STEPS, t, worst, n_acc, n_rej, n_rhs, io, B
                s = 0

    name = "w-method" + ("-two-state" if two_state else "")
    name += "-parallel" if parallel else "-channels" if channels else ""
    return compiled.driver(
        run, name, parallel=parallel, law=law, model=model, reads=_w_parts(model, two_state)
    )


#: The W-method's drivers by ``(parallel, channels, two_state)``. The arms' block solve
#: reads the controller's states from the state: their key's ``two_state`` is always
#: ``False``.
w_driver = compiled.Variants(
    _w_driver,
    {
        kernel.MODEL: [(p, ch, two) for p, ch in compiled.DRIVER_KEYS for two in (False, True)],
        armkernel.MODEL: [(p, ch, False) for p, ch in compiled.DRIVER_KEYS],
    },
)
