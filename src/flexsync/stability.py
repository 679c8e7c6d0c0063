"""Stability of the delayed closed loop: exact linearisation and characteristic roots.

The closed loop of a :class:`~flexsync.scenario.Scenario` is linearised about its
consensus equilibrium (every link at ``q_c``, at rest, motors at the spring deflection
that holds gravity in the true plant, controller states at rest) by differentiating the
one description of the dynamics, :func:`flexsync.closedloop.derivatives` and
:func:`flexsync.closedloop.transmitted`, with the complex-step method (Jacobians exact
to rounding; no physics is derived here). The result is a linear retarded system

    x'(t) = A0 x(t) + sum_k A_k x(t - tau_k),     x = (q1, q1', q2, q2', sigma) per agent

whose characteristic roots (:mod:`flexsync.spectrum`) give the convergence rate of the
consensus, its dominant frequency and a predicted settling time, for any initial state
close to consensus.

Front doors: :func:`linearise`, :func:`analyse` (a :class:`StabilityReport`),
:func:`rate_against_delay`, :func:`delay_margin`, :func:`gain_map`, and
:func:`stability_report` (figures and a JSON summary; what ``flexsync stability``
calls).

Three kinds of roots are told apart:

* the **consensus modes**: ``n`` roots at exactly 0 (one per joint), from the family of
  equilibria ``q_c`` (translation invariance of consensus). They are recognised (the
  equilibrium tangent ``t`` is checked to satisfy ``Delta(0) t = 0``), counted and set
  aside;
* **hidden modes**: roots whose eigenvector moves no link apart from the others. The
  motor filter of the paper's law has one per agent and joint at exactly
  ``-Lambda_2`` (its state ``q2 - q2d`` does not feed back when ``b2 = 0``); they set the
  convergence of the controller state but not of the robots;
* the rest, which show in the disagreement ``max_ij |q1_i - q1_j|``: the rightmost of
  them sets the convergence ``rate`` that a simulation shows.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from flexsync.closedloop import ClosedLoop, derivatives, transmitted
from flexsync.robots import Robots
from flexsync.scenario import Scenario
from flexsync.spectrum import (
    LinearDelaySystem,
    _chebyshev,
    _chebyshev_points,
    _exponential_mismatch,
    _interpolation_row,
    characteristic_roots,
)

__all__ = [
    "SparseDelaySystem",
    "StabilityReport",
    "ROW_NAMES",
    "SOLVERS",
    "analyse",
    "default_degree",
    "delay_margin",
    "equilibrium",
    "gain_map",
    "linearise",
    "parse_delays",
    "plot_gain_map",
    "plot_rate_against_delay",
    "plot_spectrum",
    "rate_against_delay",
    "stability_report",
]

#: Rows of the linear state per agent and joint (a controller without states, such as
#: a baseline law, has the first four only).
ROW_NAMES = ("q1", "dq1", "q2", "dq2", "sigma")
_Q1, _V1, _Q2, _V2, _SIG = range(5)
#: Complex step: Jacobian = Im f(x + i h e_k) / h, exact to rounding for h this small.
_H = 1e-30
#: Largest collocation matrix solved densely; beyond it ``n_roots`` is required.
_DENSE_MAX = 2000
#: Roots polished by Newton and reported when ``n_roots`` is not given.
_DEFAULT_N_ROOTS = 40
#: First collocation degree with delays, and the adaptive ceiling and tolerance (see
#: :func:`default_degree`).
_DEFAULT_DEGREE = 30
_DEGREE_CAP = 160
_DEGREE_RTOL = 1e-6
#: Relative size of the link disagreement in a unit eigenvector below which a mode is
#: hidden (exactly hidden modes measure ~1e-15, the faintest visible ones ~1e-4).
_HIDDEN_TOL = 1e-9
_NEWTON_MAXITER = 30
_NEWTON_TOL = 1e-14
_NEWTON_MAX_MOVE = 1e-3
_EQUILIBRIUM_TOL = 1e-10


# ---------------------------------------------------------------------------
# A linear delay system with sparse coefficients.


@dataclass(frozen=True, eq=False)
class SparseDelaySystem:
    """``x'(t) = a0 x(t) + sum_k matrices[k] x(t - delays[k])`` with sparse matrices.

    The large-network twin of :class:`~flexsync.spectrum.LinearDelaySystem` (which
    stores dense arrays); :meth:`to_dense` converts.

    Attributes
    ----------
    a0 : scipy.sparse.csr_array, shape (m, m)
        Undelayed coefficients [1/s].
    delays : ndarray, shape (K,)
        Distinct positive delays [s], ascending.
    matrices : tuple of scipy.sparse.csr_array
        One ``(m, m)`` matrix per delay [1/s].
    """

    a0: scipy.sparse.csr_array
    delays: np.ndarray
    matrices: tuple

    @property
    def dim(self) -> int:
        """State dimension ``m``."""
        return self.a0.shape[0]

    @property
    def tau_max(self) -> float:
        """Largest delay [s] (0 without delays)."""
        return float(self.delays.max(initial=0.0))

    def to_dense(self) -> LinearDelaySystem:
        """The same system as a dense :class:`~flexsync.spectrum.LinearDelaySystem`."""
        m = self.dim
        mats = np.array([a.toarray() for a in self.matrices]).reshape(len(self.matrices), m, m)
        return LinearDelaySystem(self.a0.toarray(), self.delays, mats)

    def characteristic_matrix(self, lam: complex) -> scipy.sparse.csc_array:
        """``Delta(lam) = lam I - A0 - sum_k A_k exp(-lam tau_k)`` (sparse, complex)."""
        out = lam * scipy.sparse.eye_array(self.dim, dtype=complex) - self.a0
        for tau, a in zip(self.delays, self.matrices, strict=True):
            out = out - np.exp(-lam * tau) * a
        return scipy.sparse.csc_array(out)

    def characteristic_derivative(self, lam: complex) -> scipy.sparse.csr_array:
        """``Delta'(lam) = I + sum_k tau_k A_k exp(-lam tau_k)`` (sparse, complex)."""
        out = scipy.sparse.eye_array(self.dim, dtype=complex, format="csr")
        for tau, a in zip(self.delays, self.matrices, strict=True):
            out = out + tau * np.exp(-lam * tau) * a
        return scipy.sparse.csr_array(out)

    def scale(self, lam: complex) -> float:
        """Size of the terms of ``Delta(lam)`` (for relative residuals)."""
        total = abs(lam) + scipy.sparse.linalg.norm(self.a0, 1)
        for tau, a in zip(self.delays, self.matrices, strict=True):
            total += scipy.sparse.linalg.norm(a, 1) * math.exp(min(-lam.real * tau, 700.0))
        return float(total)


# ---------------------------------------------------------------------------
# The reduced state: (q1, q1', q2, q2', sigma) per agent and joint.


class _Reduction:
    """Maps between the closed loop's state and the linear state.

    The integrals ``s1, s2`` (identity checks only) are dropped, and so is the
    placeholder row of a controller without states. The two-state realisation
    ``(zeta, z)`` enters the dynamics only through ``sigma = zeta + Lambda_2 z``; it is
    represented by ``zeta = sigma, z = 0`` and its ``sigma' = zeta' + Lambda_2 z'``.
    These facts are verified on the Jacobians (:func:`_check_reduction`).
    """

    def __init__(self, cl: ClosedLoop, n_states: int):
        self.cl = cl
        self.n_states = int(n_states)
        self.two_state = self.n_states == 2
        self.lam2 = cl.gains[1]
        self.rows = 4 + min(self.n_states, 1)
        self.shape = (cl.n_agents, self.rows, cl.n_joints)

    def embed(self, r: np.ndarray) -> np.ndarray:
        cl = self.cl
        x = np.zeros((cl.n_agents, cl.n_rows, cl.n_joints), dtype=r.dtype)
        x[:, : self.rows] = r
        return x

    def project(self, dx: np.ndarray) -> np.ndarray:
        out = dx[:, : self.rows].copy()
        if self.two_state:
            out[:, _SIG] = dx[:, _SIG] + self.lam2 * dx[:, _SIG + 1]
        return out


#: (unknowns, equations) of the equilibrium by rows of the linear state: the motor angle
#: solves ``q1'' = 0`` (true plant), the controller state ``sigma' = 0``.
_EQUILIBRIUM_ROWS = {5: ((_Q2, _SIG), (_V1, _SIG)), 4: ((_Q2,), (_V1,))}


def _reduction(scenario: Scenario) -> _Reduction:
    cl = ClosedLoop.from_scenario(scenario)
    return _Reduction(cl, getattr(scenario.controller, "n_states", cl.n_rows - 6))


def _rhs(red: _Reduction, r: np.ndarray, received: np.ndarray) -> np.ndarray:
    """Linear-state derivative at ``r`` with the channels delivering ``received``."""
    return red.project(derivatives(red.cl, red.embed(r), received)[0])


def _at_rest_received(red: _Reduction, r: np.ndarray) -> np.ndarray:
    """What the channels deliver when everyone has been at ``r`` for ever."""
    return transmitted(red.cl, red.embed(r))[red.cl.senders]


def _local_jacobian(red: _Reduction, r: np.ndarray, received: np.ndarray, rows) -> np.ndarray:
    """``d f_i / d r_i[rows]`` with the received jets held: shape (N, 5, n, len(rows), n).

    One complex evaluation per (row, joint) perturbs that entry of every agent at once:
    agent ``i``'s derivative depends on its own state and its received jets only.
    """
    n_agents, _, n = red.shape
    out = np.empty((n_agents, red.rows, n, len(rows), n))
    rec = received.astype(complex)
    for a, row in enumerate(rows):
        for j in range(n):
            rc = r.astype(complex)
            rc[:, row, j] += 1j * _H
            out[:, :, :, a, j] = _rhs(red, rc, rec).imag / _H
    return out


def _check_reduction(red: _Reduction, r: np.ndarray, received: np.ndarray) -> None:
    """The dropped directions (``s1, s2``, a placeholder controller row, ``z - zeta /
    Lambda_2``) must not feed back."""
    cl = red.cl
    x = red.embed(r).astype(complex)
    rec = received.astype(complex)
    directions = [cl.n_rows - 2, cl.n_rows - 1] + list(range(red.rows, cl.n_rows - 2))
    if red.two_state:
        directions = [d for d in directions if d != _SIG + 1] + [None]
    for row in directions:
        xc = x.copy()
        if row is None:  # zeta -> zeta - Lambda_2 d, z -> z + d leaves sigma unchanged
            xc[:, _SIG] -= 1j * _H * red.lam2
            xc[:, _SIG + 1] += 1j * _H
        else:
            xc[:, row] += 1j * _H
        effect = np.abs(red.project(derivatives(cl, xc, rec)[0]).imag / _H).max()
        if effect > 1e-8:
            raise RuntimeError(
                "internal: a state dropped from the linearisation feeds back into the "
                f"closed loop (effect {effect:.3g}); flexsync.closedloop changed?"
            )


def _resolve_qc(scenario: Scenario, q_c) -> np.ndarray:
    n = scenario.n_joints
    if q_c is None or (isinstance(q_c, str) and q_c == "mean"):
        return np.asarray(scenario.q1_0, dtype=float).mean(axis=0)
    if isinstance(q_c, str):
        if q_c != "simulate":
            raise ValueError(
                f"q_c must be a number, an (n,) array, 'mean' or 'simulate', got {q_c!r}"
            )
        from flexsync.simulate import simulate

        t_end = 60.0 + 100.0 * scenario.max_delay
        result = simulate(scenario, t_end=t_end, save_every=1000)
        return result.q1[-1].mean(axis=0)
    try:
        arr = np.array(q_c, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"q_c must be numeric, got {q_c!r}") from exc
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (n,)):
        raise ValueError(f"q_c must be a scalar or an array of shape ({n},), got shape {arr.shape}")
    arr = np.broadcast_to(arr, (n,)).astype(float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"q_c must be finite, got {q_c!r}")
    return arr


def _equilibrium(red: _Reduction, q_c: np.ndarray) -> np.ndarray:
    """The consensus equilibrium in linear-state coordinates, shape (N, 5, n).

    Links at ``q_c``, at rest; the motor angles and the controller state solve
    ``q1'' = 0`` (true plant) and ``sigma' = 0`` by Newton's method on the closed loop
    itself; every other entry of the derivative is then checked to vanish.
    """
    n_agents, _, n = red.shape
    r = np.zeros(red.shape)
    r[:, _Q1] = q_c
    r[:, _Q2] = q_c
    unknowns, equations = _EQUILIBRIUM_ROWS[red.rows]
    for _ in range(20):
        received = _at_rest_received(red, r)
        f = _rhs(red, r, received)
        g = f[:, equations].transpose(0, 2, 1).reshape(n_agents, -1)
        jac = _local_jacobian(red, r, received, unknowns)[:, equations]
        k = len(unknowns)
        jac = jac.transpose(0, 2, 1, 4, 3).reshape(n_agents, k * n, k * n)
        step = np.linalg.solve(jac, g[..., None])[..., 0].reshape(n_agents, n, k)
        r[:, unknowns] -= step.transpose(0, 2, 1)
        if np.abs(step).max() <= 1e-15 * (1.0 + np.abs(r).max()):
            break
    received = _at_rest_received(red, r)
    f = _rhs(red, r, received)
    scale = 1.0 + np.abs(f).max(initial=0.0) + np.abs(r).max()
    bad = np.abs(f) > _EQUILIBRIUM_TOL * scale
    if np.any(bad):
        agent, row, joint = (int(k) for k in np.argwhere(bad)[0])
        raise ValueError(
            f"the scenario has no consensus equilibrium at q_c = {q_c.tolist()}: at rest "
            f"the derivative of {ROW_NAMES[row]} of agent {agent}, joint {joint} is "
            f"{f[agent, row, joint]:.3g} (not 0). Likely cause: the nominal gravity or "
            "stiffness differs from the plant's, so the controller's gravity compensation "
            "cannot hold the links at q_c; q_c = 0 or pi (no gravity torque) is an equilibrium"
        )
    return r


def equilibrium(scenario: Scenario, *, q_c=None) -> np.ndarray:
    """The consensus equilibrium the linearisation is taken about.

    Parameters
    ----------
    scenario : Scenario
    q_c : float, array (n,), "mean" or "simulate", optional
        Consensus link angle [rad]. Default (``None`` or ``"mean"``): the mean initial
        link angle per joint. ``"simulate"`` runs :func:`flexsync.simulate` for
        ``60 + 100 * max_delay`` s and takes the final mean link angle.

    Returns
    -------
    ndarray, shape (N, 5, n)
        Rows ``ROW_NAMES`` = ``q1 [rad], q1' [rad/s], q2 [rad], q2' [rad/s], sigma``.
        For the two-state realisation ``sigma = zeta + Lambda_2 z``.
    """
    _check_scenario(scenario)
    return _equilibrium(_reduction(scenario), _resolve_qc(scenario, q_c))


# ---------------------------------------------------------------------------
# Linearisation.


@dataclass(frozen=True, eq=False)
class _Linearisation:
    """Local and per-channel Jacobian blocks of one scenario at its equilibrium."""

    shape: tuple[int, int, int]
    q_c: np.ndarray
    state: np.ndarray  # (N, 5, n)
    local: np.ndarray  # (N, b, b)
    channel: np.ndarray  # (E, b, b): d f_receiver / d r_sender through the channel
    senders: np.ndarray
    receivers: np.ndarray
    delays: np.ndarray  # per channel
    tangent: np.ndarray  # (m, n) equilibrium tangent d state / d q_c
    name: str

    @property
    def dim(self) -> int:
        return int(np.prod(self.shape))

    def system(self, common_delay: float | None = None) -> SparseDelaySystem:
        """The linear delay system; ``common_delay`` puts every channel on one delay."""
        n_agents, _, _ = self.shape
        delays = self.delays if common_delay is None else np.full(self.delays.shape, common_delay)
        agents = np.arange(n_agents)
        zero = delays == 0.0
        a0 = _blocks(
            np.concatenate([self.local, self.channel[zero]]),
            np.concatenate([agents, self.receivers[zero]]),
            np.concatenate([agents, self.senders[zero]]),
            n_agents,
        )
        taus = np.unique(delays[~zero])
        mats = tuple(
            _blocks(
                self.channel[delays == t],
                self.receivers[delays == t],
                self.senders[delays == t],
                n_agents,
            )
            for t in taus
        )
        return SparseDelaySystem(a0=a0, delays=taus, matrices=mats)


def _blocks(data: np.ndarray, brow: np.ndarray, bcol: np.ndarray, nb: int):
    """Sparse ``(nb b, nb b)`` matrix summing blocks ``data[k]`` at ``(brow[k], bcol[k])``."""
    b = data.shape[1]
    idx = np.arange(b)
    rows = (brow[:, None, None] * b + idx[None, :, None]) + 0 * idx[None, None, :]
    cols = (bcol[:, None, None] * b + idx[None, None, :]) + 0 * idx[None, :, None]
    out = scipy.sparse.coo_array(
        (data.ravel(), (rows.ravel(), cols.ravel())), shape=(nb * b, nb * b)
    ).tocsr()
    out.eliminate_zeros()
    return out


def _check_scenario(scenario) -> None:
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(scenario.plant, Robots):
        raise ValueError(
            "the stability analysis linearises the one-joint model (flexsync.Robots); "
            f"a plant of {type(scenario.plant).__name__} is not covered"
        )


def _linearisation(scenario: Scenario, q_c=None) -> _Linearisation:
    _check_scenario(scenario)
    red = _reduction(scenario)
    cl = red.cl
    q_c = _resolve_qc(scenario, q_c)
    r = _equilibrium(red, q_c)
    received = _at_rest_received(red, r)
    _check_reduction(red, r, received)
    n_agents, _, n = red.shape
    rows = red.rows
    b = rows * n
    every = tuple(range(rows))
    local = _local_jacobian(red, r, received, every).reshape(n_agents, b, b)
    # d f_receiver / d received jet, by colours: channels at the same position within
    # their receiver's list never share a receiver, so they are perturbed together.
    n_edges = cl.senders.shape[0]
    position = np.arange(n_edges) - cl.indptr[cl.receivers]
    d_received = np.empty((n_edges, rows, n, 4, n))
    base = red.embed(r).astype(complex)
    for colour in range(int(position.max(initial=-1)) + 1):
        chosen = position == colour
        for k in range(4):
            for j in range(n):
                rec = received.astype(complex)
                rec[chosen, k, j] += 1j * _H
                df = red.project(derivatives(cl, base, rec)[0]).imag / _H
                d_received[chosen, :, :, k, j] = df[cl.receivers[chosen]]
    # d jet_i / d r_i
    d_jet = np.empty((n_agents, 4, n, rows, n))
    for row in every:
        for j in range(n):
            rc = r.astype(complex)
            rc[:, row, j] += 1j * _H
            d_jet[:, :, :, row, j] = transmitted(cl, red.embed(rc)).imag / _H
    channel = np.einsum(
        "eab,ebc->eac",
        d_received.reshape(n_edges, b, 4 * n),
        d_jet.reshape(n_agents, 4 * n, b)[cl.senders],
    )
    lin = _Linearisation(
        shape=red.shape,
        q_c=q_c,
        state=r,
        local=local,
        channel=channel,
        senders=cl.senders.copy(),
        receivers=cl.receivers.copy(),
        delays=np.asarray(scenario.delays, dtype=float).copy(),
        tangent=np.zeros((0, 0)),
        name=scenario.name,
    )
    return dataclasses.replace(lin, tangent=_tangent(lin))


def _tangent(lin: _Linearisation) -> np.ndarray:
    """``d state / d q_c`` (one column per joint): the consensus modes' eigenvectors.

    Solves the rows ``q1'' = 0`` and ``sigma' = 0`` of ``Delta(0) t = 0`` for the motor
    and controller entries with ``t_q1 = 1`` (joint ``j``) and velocities 0.
    """
    n_agents, _, n = lin.shape
    sys = lin.system()
    total = sys.a0.copy()
    for a in sys.matrices:
        total = total + a
    total = scipy.sparse.csr_array(total)
    index = np.arange(lin.dim).reshape(lin.shape)
    unknowns, equations = _EQUILIBRIUM_ROWS[lin.shape[1]]
    unknown = index[:, list(unknowns)].ravel()
    equation = index[:, list(equations)].ravel()
    square = scipy.sparse.csc_array(total[equation][:, unknown])
    out = np.zeros((lin.dim, n))
    for j in range(n):
        t = np.zeros(lin.shape)
        t[:, _Q1, j] = 1.0
        rhs = -(total @ t.ravel())[equation]
        t.ravel()[unknown] = scipy.sparse.linalg.spsolve(square, rhs)
        out[:, j] = t.ravel()
    return out


def linearise(scenario: Scenario, *, q_c=None, sparse: bool = False):
    """The closed loop of ``scenario`` linearised exactly about its consensus equilibrium.

    Parameters
    ----------
    scenario : Scenario
        Any scenario: controller, graph, per-channel delays, nominal and true models.
    q_c : float, array (n,), "mean" or "simulate", optional
        Consensus link angle [rad] (see :func:`equilibrium`; default: the mean initial
        link angle). Without gravity the spectrum does not depend on it; with gravity it
        does, through ``Mgl cos(q_c)``.
    sparse : bool
        Return a :class:`SparseDelaySystem` (for large networks) instead of a dense
        :class:`~flexsync.spectrum.LinearDelaySystem`.

    Returns
    -------
    LinearDelaySystem or SparseDelaySystem
        ``x' = A0 x + sum_k A_k x(t - tau_k)`` in 1/s, one ``A_k`` per distinct positive
        channel delay ``tau_k`` [s]; zero-delay channels are folded into ``A0``. The state
        is ``(agent, row, joint)`` flattened in C order, rows ``ROW_NAMES``.

    Notes
    -----
    ``A0 = d f / d x`` with the zero-delay channels delivering the current jets, and
    ``A_tau = sum over channels with delay tau of d f / d received @ d jet / d sender``,
    each factor a complex-step derivative of :func:`flexsync.closedloop.derivatives` or
    :func:`flexsync.closedloop.transmitted` (exact to rounding). The integrals ``s1, s2``
    of the identity check do not feed back and are dropped; the two-state controller is
    represented by ``sigma = zeta + Lambda_2 z`` (the only way ``zeta, z`` enter).
    """
    system = _linearisation(scenario, q_c).system()
    return system if sparse else system.to_dense()


# ---------------------------------------------------------------------------
# Roots.

SOLVERS = ("auto", "dense", "sparse")


def default_degree(tau_max: float) -> int:
    """First collocation degree of the adaptive default: 30 with delays, 0 without.

    With ``degree=None`` the analysis uses 30, then 45, 68, 102, ... (factor 1.5, up to
    160) until the abscissa and the rate agree to 1e-6 (relative) between consecutive
    degrees, and keeps the last: 45 for the paper's network at every delay.

    Why start at 30: a root comes out of the collocation accurate to about 1e-10
    (before Newton's polish) for ``|lam| tau_max <= 1.4 (N - 18)`` (measured on
    ``y' = -a y(t - T)``, see :func:`flexsync.spectrum.characteristic_roots`), i.e.
    ``|lam| tau_max <= 17`` at ``N = 30`` and ``<= 38`` at 45. In the paper's network
    the roots that set the rate are delay roots whose frequency scales like
    ``1 / tau_max`` (``|lam| tau_max`` between 1 and 3 for the dominant pair from 0.05 s
    to 40 s), and the chains of delay roots move left as the frequency grows (checked up
    to 200 rad/s): the rate is the same to 1e-12 from degree 14 on, and the 10
    rightmost roots are resolved to 1e-12 unpolished from degree 20 on, for delays from
    0.05 s to 40 s (``tests/test_stability.py``). One degree therefore serves every
    delay. The check at 45 is not a luxury: a loop whose fast motor resonance
    (``sqrt(K / J)`` ~ 90 rad/s) is destabilised by the delay has its rightmost root at
    ``|lam| tau`` ~ 56 (the paper's network with a nominal motor inertia of 0.3 J and
    ``K_d2 = 0.11`` at a 0.6 s delay: an unstable pair at 94 rad/s, growth 0.043 1/s,
    confirmed by simulation), which degree 30 misses and the adaptive default finds at
    68. A rightmost root beyond what two consecutive degrees resolve is missed by both:
    the same loop at a 1 s delay (unstable at 94 rad/s, ``|lam| tau`` ~ 94) needs an
    explicit ``degree=150, solver="dense"``. :attr:`StabilityReport.resolved_frequency`
    says up to which frequency roots are resolved; for long delays with fast
    resonances pass a larger ``degree``. The norm-based default of
    :mod:`flexsync.spectrum` is not usable here: the stiff motor loop (entries ~1e4 1/s)
    would ask for a degree above 2000.
    """
    if not tau_max > 0:
        return 0
    return _DEFAULT_DEGREE


def _collocation(system: SparseDelaySystem, degree: int) -> scipy.sparse.csr_array:
    """Sparse collocation matrix of the generator (the scheme of :mod:`flexsync.spectrum`)."""
    m, tau = system.dim, system.tau_max
    x, d = _chebyshev(degree)
    first = scipy.sparse.csr_array(np.eye(1, degree + 1))
    top = scipy.sparse.kron(first, system.a0, format="csr")
    for t, a in zip(system.delays, system.matrices, strict=True):
        row = _interpolation_row(x, 1.0 - 2.0 * t / tau)
        row[np.abs(row) < 1e-300] = 0.0
        top = top + scipy.sparse.kron(scipy.sparse.csr_array(row[None, :]), a, format="csr")
    bottom = scipy.sparse.kron(d[1:] * (2.0 / tau), scipy.sparse.eye_array(m), format="csr")
    return scipy.sparse.vstack([top, bottom], format="csr")


def _candidates(system: SparseDelaySystem, degree: int, n_roots: int | None, solver: str):
    """Collocation estimates of the rightmost roots, and ``phi(0)`` where available."""
    m, tau = system.dim, system.tau_max
    size = m * (degree + 1) if tau > 0 else m
    if solver == "auto":
        solver = "dense" if size <= _DENSE_MAX else "sparse"
    if solver == "dense":
        if tau == 0:
            total = system.a0.toarray() + sum(a.toarray() for a in system.matrices)
            values = scipy.linalg.eigvals(total)
        else:
            values = characteristic_roots(system.to_dense(), degree=degree, refine=False).roots
        values = values[np.lexsort((-values.imag, -values.real))]
        return values[: n_roots or _DEFAULT_N_ROOTS], None
    if n_roots is None:
        raise ValueError(
            f"n_roots must be given for a large system: the collocation matrix has size "
            f"{size} (state {m}, degree {degree}), above {_DENSE_MAX}; the sparse "
            "shift-invert solver then finds the n_roots roots nearest 0"
        )
    shift = 0.01 / tau if tau > 0 else 1e-3
    if tau == 0:
        matrix = scipy.sparse.csc_array(system.a0 + sum(system.matrices, 0 * system.a0))
    else:
        matrix = _collocation(system, degree).tocsc()
    start = np.random.default_rng(0).standard_normal(matrix.shape[0])
    values, vectors = scipy.sparse.linalg.eigs(
        matrix, k=min(n_roots, matrix.shape[0] - 2), sigma=shift, v0=start
    )
    if tau > 0:
        theta = tau * (_chebyshev_points(degree) - 1.0) / 2.0
        trusted = _exponential_mismatch(values, vectors, theta) <= 1e-3
        values, vectors = values[trusted], vectors[:, trusted]
    order = np.lexsort((-values.imag, -values.real))
    return values[order], vectors[:m, order]


def _solver(matrix):
    if scipy.sparse.issparse(matrix):
        return scipy.sparse.linalg.splu(scipy.sparse.csc_array(matrix)).solve
    lu = scipy.linalg.lu_factor(matrix)
    return lambda b: scipy.linalg.lu_solve(lu, b)


def _null_vector(system, lam: complex, dense: bool) -> np.ndarray:
    """Approximate null vector of ``Delta(lam)``: SVD (dense) or shifted inverse iteration."""
    if dense:
        return scipy.linalg.svd(system.characteristic_matrix(lam))[2][-1].conj()
    shifted = lam + 1e-9 * (1.0 + abs(lam))
    solve = _solver(system.characteristic_matrix(shifted))
    v = np.random.default_rng(1).standard_normal(system.dim) + 0j
    for _ in range(3):
        v = solve(v)
        v = v / np.linalg.norm(v)
    return v


def _scale(system, lam: complex, dense: bool) -> float:
    """Size of the terms of ``Delta(lam)``, for relative residuals."""
    if not dense:
        return system.scale(lam)
    total = abs(lam) + np.abs(system.a0).sum(axis=0).max(initial=0.0)
    for tau, a in zip(system.delays, system.matrices, strict=True):
        total += np.abs(a).sum(axis=0).max(initial=0.0) * math.exp(min(-lam.real * tau, 700.0))
    return float(total)


def _polish(system, lam: complex, v: np.ndarray | None):
    """Newton on ``[Delta(lam) v = 0, c^H v = 1]``; returns ``(lam, v, residual)``.

    The polished root is kept only if it lowers the relative residual
    ``||Delta(lam) v|| / (||v|| scale)`` and moves by less than ``1e-3 (1 + |lam|)``.
    """
    dense = not isinstance(system, SparseDelaySystem)

    def residual(z, w):
        with np.errstate(all="ignore"):
            value = np.linalg.norm(system.characteristic_matrix(z) @ w) / (
                np.linalg.norm(w) * _scale(system, z, dense)
            )
        return float(value) if np.isfinite(value) else np.inf

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        if v is None or not np.all(np.isfinite(v)) or not np.any(v):
            v = _null_vector(system, lam, dense)
        v = np.asarray(v, complex) / np.linalg.norm(v)
        best = (complex(lam), v, residual(lam, v))
        c, z, w = v.copy(), complex(lam), v
        for _ in range(_NEWTON_MAXITER):
            try:
                y = _solver(system.characteristic_matrix(z))(
                    system.characteristic_derivative(z) @ w
                )
            except (RuntimeError, np.linalg.LinAlgError, ValueError):
                break
            step = 1.0 / np.vdot(c, y)
            if not np.isfinite(step):
                break
            z, w = z - step, y * step
            if abs(step) <= _NEWTON_TOL * (1.0 + abs(z)):
                break
        if abs(z - lam) < _NEWTON_MAX_MOVE * (1.0 + abs(lam)) and np.all(np.isfinite(w)):
            res = residual(z, w)
            if res < best[2]:
                best = (complex(z), w / np.linalg.norm(w), res)
    return best


def _disagreement_share(v: np.ndarray, shape) -> float:
    """Norm of the link disagreement (q1 less its agent mean) in a unit eigenvector."""
    q1 = v.reshape(shape)[:, _Q1, :]
    return float(np.linalg.norm(q1 - q1.mean(axis=0)) / np.linalg.norm(v))


# ---------------------------------------------------------------------------
# The report.


@dataclass(frozen=True, eq=False)
class StabilityReport:
    """What the characteristic roots say about one scenario's consensus.

    Attributes
    ----------
    name : str
        The scenario's name.
    q_c : ndarray, shape (n,)
        Consensus link angle of the equilibrium [rad].
    delays : ndarray
        Distinct positive channel delays of the linear system [s].
    degree : int
        Collocation degree used (0 without delays).
    dim : int
        State dimension of the linear system (5 per agent and joint).
    roots : ndarray of complex
        The rightmost roots found [1/s], sorted by real part (descending), each polished
        by Newton's method.
    residuals : ndarray
        Relative residual ``||Delta(lam) v|| / (||v|| scale)`` of each root (~1e-16).
    disagreement_share : ndarray
        Size of the link disagreement (``q1`` less its mean over agents) in each root's
        unit eigenvector.
    kind : ndarray of str
        ``"consensus"`` (``|lam| < zero_tol``: set aside), ``"hidden"`` (no link
        disagreement: share below 1e-9) or ``"visible"``, per root.
    consensus_roots : ndarray of complex
        The consensus modes (one per joint expected, at 0).
    consensus_residual : float
        ``max|Delta(0) t| / (||A||_1 max|t|)`` for the equilibrium tangents ``t``
        (``d state / d q_c``): how exactly the linearisation has the zero root that
        translation invariance demands (~1e-16).
    abscissa : float
        Largest real part of the roots but the consensus modes [1/s]: the whole state
        (motor filter and controller included) converges like ``exp(abscissa t)``.
    rate : float
        Convergence rate of the disagreement [1/s]: minus the largest real part of the
        visible roots. ``max_ij |q1_i - q1_j|`` decays like ``exp(-rate t)``.
    frequency : float
        ``|Im|`` of the dominant visible root [rad/s].
    dominant_root : complex
        The rightmost visible root [1/s].
    settling_time : float
        ``ln(1 / settle) / rate`` [s]: time for a small disagreement to fall to
        ``settle`` of its size (``inf`` when ``rate <= 0``).
    settle : float
        Fraction that defines the settling time (0.02: 2 %).
    degree_change : float
        Largest change of ``rate`` and ``abscissa`` (relative to ``1e-3 + |value|``)
        between ``degree`` and the degree before (adaptive default) or 1.5 times it
        (``check_degree``); ``nan`` if unchecked or without delay.
    """

    name: str
    q_c: np.ndarray
    delays: np.ndarray
    degree: int
    dim: int
    roots: np.ndarray
    residuals: np.ndarray
    disagreement_share: np.ndarray
    kind: np.ndarray
    consensus_roots: np.ndarray
    consensus_residual: float
    abscissa: float
    rate: float
    frequency: float
    dominant_root: complex
    settling_time: float
    settle: float
    degree_change: float = float("nan")

    @property
    def resolved_frequency(self) -> float:
        """Frequency [rad/s] up to which the collocation resolves roots to about 1e-10
        before Newton's polish, ``1.4 (degree - 18) / tau_max`` (``inf`` without delay).
        A root beyond it can be missed (see :func:`default_degree`)."""
        if self.delays.size == 0:
            return float("inf")
        return 1.4 * max(self.degree - 18, 0) / float(self.delays.max())

    @property
    def stable(self) -> bool:
        """Every root but the consensus modes has a negative real part."""
        return bool(self.abscissa < 0)

    @property
    def hidden_roots(self) -> np.ndarray:
        """Roots that move no link apart (e.g. the motor filter's ``-Lambda_2``)."""
        return self.roots[self.kind == "hidden"]

    def to_dict(self) -> dict:
        """Plain-Python summary (JSON-ready: complex as ``[re, im]``, inf/nan as None)."""
        return _jsonable(
            {
                "name": self.name,
                "q_c_rad": self.q_c,
                "delays_s": self.delays,
                "degree": self.degree,
                "degree_change": self.degree_change,
                "resolved_frequency_rad_s": self.resolved_frequency,
                "dim": self.dim,
                "stable": self.stable,
                "rate_per_s": self.rate,
                "abscissa_per_s": self.abscissa,
                "frequency_rad_s": self.frequency,
                "dominant_root": self.dominant_root,
                f"settling_time_{round(self.settle * 100)}pct_s": self.settling_time,
                "consensus_roots": self.consensus_roots,
                "consensus_residual": self.consensus_residual,
                "hidden_roots": self.hidden_roots,
                "roots": self.roots,
                "kind": self.kind.tolist(),
            }
        )

    def __repr__(self) -> str:
        return (
            f"StabilityReport(name={self.name!r}, rate={self.rate:.6g} 1/s, "
            f"frequency={self.frequency:.6g} rad/s, settling_time={self.settling_time:.4g} s, "
            f"abscissa={self.abscissa:.6g}, consensus_roots={self.consensus_roots.size}, "
            f"degree={self.degree})"
        )


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, complex | np.complexfloating):
        return [_jsonable(float(value.real)), _jsonable(float(value.imag))]
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def _check_options(degree, n_roots, zero_tol, settle, solver) -> None:
    for name, value in (("degree", degree), ("n_roots", n_roots)):
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1
        ):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if isinstance(zero_tol, bool) or not (
        isinstance(zero_tol, int | float) and np.isfinite(zero_tol) and zero_tol > 0
    ):
        raise ValueError(f"zero_tol must be a finite number > 0, got {zero_tol!r}")
    if isinstance(settle, bool) or not (isinstance(settle, int | float) and 0 < settle < 1):
        raise ValueError(f"settle must be a fraction in (0, 1), got {settle!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")


def _roots(lin, system, degree, n_roots, solver):
    """Polished rightmost roots, their residuals and disagreement shares."""
    values, vectors = _candidates(system, max(degree, 1), n_roots, solver)
    work = system if system.dim > _DENSE_MAX else system.to_dense()
    out = []
    for i, lam in enumerate(values):
        z, v, res = _polish(work, complex(lam), None if vectors is None else vectors[:, i])
        out.append((z, res, _disagreement_share(v, lin.shape)))
    roots = np.array([o[0] for o in out], dtype=complex)
    order = np.lexsort((-roots.imag, -roots.real))
    residuals = np.array([o[1] for o in out])[order]
    shares = np.array([o[2] for o in out])[order]
    return roots[order], residuals, shares


def _classify(roots, shares, zero_tol):
    hidden = np.where(shares > _HIDDEN_TOL, "visible", "hidden")
    return np.where(np.abs(roots) < zero_tol, "consensus", hidden)


def _rate_of(roots, kind) -> tuple[float, float, complex]:
    """``(abscissa, rate, dominant visible root)``."""
    rest = roots[kind != "consensus"]
    visible = roots[kind == "visible"]
    abscissa = float(rest.real.max(initial=-np.inf))
    dominant = complex(visible[0]) if visible.size else complex(np.nan, np.nan)
    return abscissa, -dominant.real, dominant


def _change(a: tuple, b: tuple) -> float:
    """Largest relative change of ``(abscissa, rate)`` between two root sets."""
    out = 0.0
    for x, y in zip(a, b, strict=True):
        if x == y or (np.isnan(x) and np.isnan(y)):
            continue
        if not (np.isfinite(x) and np.isfinite(y)):
            return float("inf")
        out = max(out, abs(x - y) / (1e-3 + abs(x)))
    return out


def _summary(found, zero_tol) -> tuple[float, float]:
    roots, _, shares = found
    return _rate_of(roots, _classify(roots, shares, zero_tol))[:2]


def _spectrum(lin, system, *, degree, n_roots, solver, zero_tol, check_degree, stacklevel):
    """Roots at a fixed or the adaptive degree: ``(roots, residuals, shares, degree, change)``.

    ``degree=None``: degrees 30, 45, 68, ... (factor 1.5, at most ``_DEGREE_CAP``, and
    on the automatic solver no further than the dense solver goes once it started
    there) until the abscissa and the rate agree to ``_DEGREE_RTOL`` between
    consecutive degrees; the last is kept. An explicit degree is used as it is
    (``check_degree``: compared with 1.5 times it).
    """
    if system.tau_max == 0:
        return (*_roots(lin, system, 0, n_roots, solver), 0, float("nan"))
    adaptive = degree is None
    current_degree = _DEFAULT_DEGREE if adaptive else int(degree)
    current = _roots(lin, system, current_degree, n_roots, solver)
    change = float("nan")
    if not (adaptive or check_degree):
        return (*current, current_degree, change)
    limit = _DEGREE_CAP
    if solver == "auto" and system.dim * (current_degree + 1) <= _DENSE_MAX:
        limit = min(limit, _DENSE_MAX // system.dim - 1)  # stay on the dense solver
    while True:
        finer_degree = min(int(math.ceil(1.5 * current_degree)), limit)
        if finer_degree <= current_degree:
            break
        finer = _roots(lin, system, finer_degree, n_roots, solver)
        change = _change(_summary(current, zero_tol), _summary(finer, zero_tol))
        compared = (current_degree, finer_degree)
        if not adaptive:
            break
        current, current_degree = finer, finer_degree
        if change <= _DEGREE_RTOL:
            break
    if change > _DEGREE_RTOL:
        warnings.warn(
            f"{lin.name}: the rate or abscissa changed by {change:.2g} (relative) between "
            f"collocation degrees {compared[0]} and {compared[1]}; pass a larger degree "
            "(and solver='dense' or n_roots)",
            RuntimeWarning,
            stacklevel=stacklevel,
        )
    return (*current, current_degree, change)


def _analyse_system(
    lin: _Linearisation,
    system: SparseDelaySystem,
    *,
    degree: int | None,
    n_roots: int | None,
    zero_tol: float,
    settle: float,
    solver: str = "auto",
    check_degree: bool = False,
    warn_stacklevel: int = 3,
) -> StabilityReport:
    roots, residuals, shares, degree, change = _spectrum(
        lin,
        system,
        degree=degree,
        n_roots=n_roots,
        solver=solver,
        zero_tol=zero_tol,
        check_degree=check_degree,
        stacklevel=warn_stacklevel + 1,
    )
    kind = _classify(roots, shares, zero_tol)
    consensus = roots[kind == "consensus"]
    n_joints = lin.shape[2]
    if consensus.size != n_joints:
        warnings.warn(
            f"{lin.name}: found {consensus.size} roots with |lam| < zero_tol = {zero_tol:g}, "
            f"expected {n_joints} consensus mode(s) (one per joint); the other roots are "
            "reported as they are",
            RuntimeWarning,
            stacklevel=warn_stacklevel,
        )
    abscissa, rate, dominant = _rate_of(roots, kind)
    total = system.a0.copy()
    for a in system.matrices:
        total = total + a
    t = lin.tangent
    norm = scipy.sparse.linalg.norm(total, 1) * np.abs(t).max()
    consensus_residual = float(np.abs(total @ t).max() / norm) if norm > 0 else 0.0
    settling = math.log(1.0 / settle) / rate if rate > 0 else float("inf")
    return StabilityReport(
        name=lin.name,
        q_c=lin.q_c.copy(),
        delays=system.delays.copy(),
        degree=degree,
        dim=system.dim,
        roots=roots,
        residuals=residuals,
        disagreement_share=shares,
        kind=kind,
        consensus_roots=consensus,
        consensus_residual=consensus_residual,
        abscissa=abscissa,
        rate=float(rate),
        frequency=float(abs(dominant.imag)),
        dominant_root=dominant,
        settling_time=float(settling),
        settle=float(settle),
        degree_change=change,
    )


def analyse(
    scenario: Scenario,
    *,
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    zero_tol: float = 1e-8,
    settle: float = 0.02,
    solver: str = "auto",
    check_degree: bool = False,
) -> StabilityReport:
    """Characteristic roots of the linearised closed loop and what they predict.

    Parameters
    ----------
    scenario : Scenario
        What to analyse, with its channel delays as they are.
    q_c : float, array (n,), "mean" or "simulate", optional
        Consensus link angle [rad] (see :func:`equilibrium`; default: the mean initial
        link angle).
    degree : int, optional
        Collocation degree. Default: adaptive from 30 (see :func:`default_degree`).
    n_roots : int, optional
        How many roots to compute and polish: the rightmost (default 40). Required for
        large systems (collocation matrix above 2000, e.g. 13 or more one-joint
        robots with delays): the sparse shift-invert solver then returns the
        ``n_roots`` roots nearest 0.
    zero_tol : float
        Roots with ``|lam| < zero_tol`` [1/s] are the consensus modes.
    settle : float
        Fraction for the settling time (0.02: 2 %).
    solver : {"auto", "dense", "sparse"}
        Dense QR eigenvalues of the collocation matrix, or sparse shift-invert
        (``scipy.sparse.linalg.eigs``); "auto" picks by size.
    check_degree : bool
        With an explicit ``degree``: also compute at 1.5 times it and warn if the rate or
        abscissa moves by more than 1e-6 (relative); the change is
        ``report.degree_change`` (the adaptive default always records it).

    Returns
    -------
    StabilityReport
    """
    _check_options(degree, n_roots, zero_tol, settle, solver)
    lin = _linearisation(scenario, q_c)
    return _analyse_system(
        lin,
        lin.system(),
        degree=degree,
        n_roots=n_roots,
        zero_tol=zero_tol,
        settle=settle,
        solver=solver,
        check_degree=check_degree,
    )


# ---------------------------------------------------------------------------
# Sweeps: a common delay, two gains.

QUANTITIES = ("rate", "abscissa")


def _as_values(values, name: str) -> np.ndarray:
    try:
        arr = np.array(values, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a sequence of numbers, got {values!r}") from exc
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr[~np.isfinite(arr)][0]!r}")
    return arr


def _quantity(report: StabilityReport, quantity: str) -> float:
    return report.rate if quantity == "rate" else report.abscissa


def rate_against_delay(
    scenario: Scenario,
    delays,
    *,
    quantity: str = "rate",
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    zero_tol: float = 1e-8,
) -> np.ndarray:
    """A stability chart: the convergence rate with the same delay on every channel.

    The scenario is linearised once; for each delay ``T`` every channel is put on ``T``
    (the linearisation's blocks do not depend on the delay, only on where they act). A
    Proposition 1 controller is analysed as the same law with delays (law (19) with
    ``b1 = b2 = 0``), although :class:`Scenario` would not simulate it so.

    Parameters
    ----------
    scenario : Scenario
    delays : array_like of float
        Common delays [s], >= 0.
    quantity : {"rate", "abscissa"}
        ``rate`` of the disagreement [1/s] (positive: converges), or the ``abscissa``
        of all roots but the consensus modes [1/s] (negative: stable).
    q_c, degree, n_roots, zero_tol
        As in :func:`analyse`.

    Returns
    -------
    ndarray of float, same shape as ``delays``
    """
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    _check_options(degree, n_roots, zero_tol, 0.02, "auto")
    shape = np.shape(delays)
    grid = _as_values(delays, "delays")
    if np.any(grid < 0):
        raise ValueError(f"delays must be >= 0, got {grid[grid < 0][0]!r}")
    lin = _linearisation(scenario, q_c)
    out = [
        _quantity(
            _analyse_system(
                lin,
                lin.system(t),
                degree=degree,
                n_roots=n_roots,
                zero_tol=zero_tol,
                settle=0.02,
                warn_stacklevel=4,
            ),
            quantity,
        )
        for t in grid
    ]
    return np.array(out).reshape(shape)


def _first_crossing(function, grid: np.ndarray, values: np.ndarray, rtol: float) -> float | None:
    crossed = np.flatnonzero(values >= 0)
    if crossed.size == 0:
        return None
    i = int(crossed[0])
    if i == 0:
        return 0.0
    return float(
        scipy.optimize.brentq(
            function, grid[i - 1], grid[i], xtol=1e-3 * rtol * grid[-1], rtol=rtol
        )
    )


def delay_margin(
    scenario: Scenario,
    *,
    t_max: float,
    n_scan: int = 50,
    rtol: float = 1e-8,
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    zero_tol: float = 1e-8,
) -> float | None:
    """Smallest common delay [s] at which the consensus is lost, if any up to ``t_max``.

    The abscissa (consensus modes set aside) with every channel on delay ``T`` is scanned
    at ``n_scan + 1`` points of ``[0, t_max]``; the first sign change to ``>= 0`` is
    narrowed by :func:`scipy.optimize.brentq` to ``rtol``. Crossings back and forth
    within one scan interval are not seen.

    Returns
    -------
    float or None
        The margin [s]; 0.0 if the loop is unstable without delay; ``None`` if it stays
        stable on the whole of ``[0, t_max]`` (the paper's network under Proposition 2:
        its rate only tends to 0, like ``T^-2.5`` to ``T^-3``).
    """
    if isinstance(t_max, bool) or not (
        isinstance(t_max, int | float) and np.isfinite(t_max) and t_max > 0
    ):
        raise ValueError(f"t_max must be a finite positive delay [s], got {t_max!r}")
    if isinstance(n_scan, bool) or not isinstance(n_scan, int | np.integer) or n_scan < 1:
        raise ValueError(f"n_scan must be a positive integer, got {n_scan!r}")
    if not (isinstance(rtol, int | float) and 0 < rtol < 1):
        raise ValueError(f"rtol must be in (0, 1), got {rtol!r}")
    _check_options(degree, n_roots, zero_tol, 0.02, "auto")
    lin = _linearisation(scenario, q_c)

    def abscissa(t: float) -> float:
        report = _analyse_system(
            lin,
            lin.system(float(t)),
            degree=degree,
            n_roots=n_roots,
            zero_tol=zero_tol,
            settle=0.02,
            warn_stacklevel=5,
        )
        return report.abscissa

    grid = np.linspace(0.0, float(t_max), int(n_scan) + 1)
    values = np.array([abscissa(t) for t in grid])
    return _first_crossing(abscissa, grid, values, rtol)


def _gain_names(scenario: Scenario) -> tuple[str, ...]:
    """The controller gains a map may vary (``c_hat`` is an estimate, not a gain)."""
    return tuple(k for k in scenario.gains if k != "c_hat")


def _with_gains(scenario: Scenario, changes: dict) -> Scenario:
    controller = dataclasses.replace(scenario.controller, **changes)
    return scenario.replace(controller=controller)


def gain_map(
    scenario: Scenario,
    *,
    gain_a: str = "lam1",
    values_a,
    gain_b: str = "b1",
    values_b,
    quantity: str = "rate",
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    zero_tol: float = 1e-8,
) -> np.ndarray:
    """The convergence rate over a grid of two controller gains (to help choose them).

    Each point is the scenario with ``controller.<gain_a> = a`` and
    ``controller.<gain_b> = b`` (scalars for every agent), rebuilt with
    ``scenario.replace(controller=dataclasses.replace(scenario.controller, ...))`` and so
    validated as usual; the channel delays are the scenario's.

    Parameters
    ----------
    scenario : Scenario
    gain_a, gain_b : str
        Controller gains, the keys of ``scenario.gains`` but ``c_hat``: for the paper's
        law ``lam1, lam2, kd1, kd2, b1, b2`` (``b1, b2`` need Proposition 2).
    values_a, values_b : array_like of float
        The values of each gain.
    quantity : {"rate", "abscissa"}
        As in :func:`rate_against_delay`.
    q_c, degree, n_roots, zero_tol
        As in :func:`analyse`.

    Returns
    -------
    ndarray, shape (len(values_a), len(values_b))
    """
    _check_scenario(scenario)
    allowed = _gain_names(scenario)
    for name, gain in (("gain_a", gain_a), ("gain_b", gain_b)):
        if gain not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {gain!r}")
    if gain_a == gain_b:
        raise ValueError(f"gain_a and gain_b must differ, got {gain_a!r} twice")
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    _check_options(degree, n_roots, zero_tol, 0.02, "auto")
    va, vb = _as_values(values_a, "values_a"), _as_values(values_b, "values_b")
    out = np.empty((va.size, vb.size))
    for i, a in enumerate(va):
        for j, b in enumerate(vb):
            lin = _linearisation(_with_gains(scenario, {gain_a: a, gain_b: b}), q_c)
            report = _analyse_system(
                lin,
                lin.system(),
                degree=degree,
                n_roots=n_roots,
                zero_tol=zero_tol,
                settle=0.02,
                warn_stacklevel=4,
            )
            out[i, j] = _quantity(report, quantity)
    return out


# ---------------------------------------------------------------------------
# Figures and the report folder.


def _pyplot():
    from flexsync import plots  # matplotlib (Agg) on first use only

    return plots.plt


def plot_spectrum(report: StabilityReport, ax=None):
    """The roots of ``report`` in the complex plane; returns ``ax``."""
    plt = _pyplot()
    ax = ax or plt.gca()
    styles = {
        "visible": dict(marker="o", color="C0", label="shows in the disagreement"),
        "hidden": dict(marker="x", color="0.5", label="hidden (no link disagreement)"),
        "consensus": dict(marker="*", color="C3", s=120, label="consensus mode (set aside)"),
    }
    for kind, style in styles.items():
        z = report.roots[report.kind == kind]
        if z.size:
            ax.scatter(z.real, z.imag, zorder=3, **{"s": 25, **style})
    if np.isfinite(report.dominant_root.real):
        z = report.dominant_root
        ax.scatter(
            [z.real] * 2,
            [z.imag, -z.imag],
            s=160,
            facecolors="none",
            edgecolors="k",
            zorder=4,
            label=f"dominant: rate {report.rate:.4g} 1/s",
        )
    ax.axvline(0.0, color="k", lw=0.8)
    finite = report.roots[np.isfinite(report.roots)]
    if finite.size:
        left, right = float(finite.real.min()), float(finite.real.max())
        span = max(right - left, 1e-3)
        ax.set_xlim(left - 0.05 * span, max(right, 0.0) + 0.15 * span)
    ax.set_xlabel("Re $\\lambda$ [1/s]")
    ax.set_ylabel("Im $\\lambda$ [rad/s]")
    ax.set_title(f"{report.name}: rightmost {report.roots.size} roots (degree {report.degree})")
    ax.legend(fontsize="small", loc="best")
    ax.grid(alpha=0.3)
    return ax


def plot_rate_against_delay(delays, rates, ax=None, *, margin: float | None = None):
    """Rate [1/s] against the common delay [s]; a log axis when every rate is positive."""
    plt = _pyplot()
    ax = ax or plt.gca()
    delays, rates = np.asarray(delays, float), np.asarray(rates, float)
    ax.plot(delays, rates, "o-", ms=3)
    if np.all(rates > 0):
        ax.set_yscale("log")
    else:
        ax.axhline(0.0, color="k", lw=0.8)
    if margin is not None:
        ax.axvline(margin, color="C3", ls="--", label=f"delay margin {margin:.6g} s")
        ax.legend(fontsize="small")
    ax.set_xlabel("delay on every channel [s]")
    ax.set_ylabel("convergence rate of the disagreement [1/s]")
    ax.grid(alpha=0.3, which="both")
    return ax


def plot_gain_map(values_a, values_b, rates, gain_a: str, gain_b: str, ax=None, *, mark=None):
    """Map of the rate over two gains, the stability boundary (rate 0) as a contour."""
    plt = _pyplot()
    ax = ax or plt.gca()
    va, vb, rates = np.asarray(values_a, float), np.asarray(values_b, float), np.asarray(rates)
    mesh = ax.pcolormesh(vb, va, rates, shading="nearest", cmap="viridis")
    ax.figure.colorbar(mesh, ax=ax, label="convergence rate [1/s]")
    if rates.min() < 0 < rates.max() and min(va.size, vb.size) > 1:
        ax.contour(vb, va, rates, levels=[0.0], colors="w", linewidths=1.5)
    if mark is not None:
        ax.plot([mark[1]], [mark[0]], "r+", ms=14, mew=2, label="scenario's gains")
        ax.legend(fontsize="small")
    ax.set_xlabel(gain_b)
    ax.set_ylabel(gain_a)
    return ax


def parse_delays(text: str) -> np.ndarray:
    """Delays from a command-line string [s]: ``"0:5:0.05"`` (start:stop:step, stop
    included), ``"0,0.5,2.5"`` or ``"2.5"``."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"delays must be 'start:stop:step', 'a,b,c' or a number, got {text!r}")
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if not step > 0 or stop < start:
                raise ValueError
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            values = start + step * np.arange(count)
        else:
            values = np.array([float(p) for p in text.split(",")])
    except ValueError:
        raise ValueError(
            f"delays must be 'start:stop:step' (step > 0, stop >= start), 'a,b,c' or a "
            f"number, got {text!r}"
        ) from None
    if np.any(values < 0) or not np.all(np.isfinite(values)):
        raise ValueError(f"delays must be finite and >= 0, got {text!r}")
    return np.round(values, 12)


DEFAULT_DELAYS = "0:5:0.1"


def _resolve_gain_grid(scenario: Scenario, gains):
    """``(gain_a, values_a, gain_b, values_b)`` for :func:`stability_report`, or False."""
    if gains is False:
        return False
    if gains is None:
        if "lam1" not in scenario.gains:  # not the paper's law: no default map
            return False
        second = "b1" if getattr(scenario.controller, "proposition", 2) == 2 else "kd1"
        return ("lam1", np.linspace(0.5, 3.0, 6), second, np.linspace(0.0, 1.0, 6))
    if not (isinstance(gains, tuple | list) and len(gains) == 4):
        raise ValueError(
            f"gains must be (gain_a, values_a, gain_b, values_b), None or False, got {gains!r}"
        )
    gain_a, values_a, gain_b, values_b = gains
    allowed = _gain_names(scenario)
    for name, gain in (("gains[0] (gain_a)", gain_a), ("gains[2] (gain_b)", gain_b)):
        if gain not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {gain!r}")
    return (
        gain_a,
        _as_values(values_a, "gains[1] (values_a)"),
        gain_b,
        _as_values(values_b, "gains[3] (values_b)"),
    )


def stability_report(
    scenario: Scenario,
    *,
    delays=DEFAULT_DELAYS,
    out_dir="results/stability",
    gains=None,
    t_max: float | None = None,
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
) -> dict[str, Path]:
    """Figures and a JSON summary of the stability of ``scenario``, written to ``out_dir``.

    Writes ``spectrum``, ``rate_against_delay`` and ``gain_map`` as PNG and PDF, and
    ``stability.json`` (the :class:`StabilityReport`, the chart, the delay margin and the
    gain map).

    Parameters
    ----------
    scenario : Scenario
    delays : str or array_like of float
        Common delays of the chart [s]; a string as :func:`parse_delays` reads it
        (default ``"0:5:0.1"``). The chart always includes 0.
    out_dir : str or Path
        Output folder (created).
    gains : tuple (gain_a, values_a, gain_b, values_b), False or None
        The gain map; ``None``: ``lam1`` in 0.5..3 against ``b1`` in 0..1 (``kd1`` in
        0..1 under Proposition 1), 6 x 6 points, at the scenario's delays (no map for a
        controller without ``lam1``). ``False``: no map.
    t_max : float, optional
        Largest delay [s] searched for a margin; default the largest delay of the chart.
        The margin is found on the chart's points, then narrowed.
    q_c, degree, n_roots
        As in :func:`analyse`.

    Returns
    -------
    dict of str to Path
        ``spectrum_png``, ``spectrum_pdf``, ``rate_png``, ``rate_pdf``, ``gain_map_png``,
        ``gain_map_pdf`` (absent with ``gains=False``), ``summary_json``.
    """
    _check_scenario(scenario)
    gains = _resolve_gain_grid(scenario, gains)
    plt = _pyplot()
    grid = parse_delays(delays) if isinstance(delays, str) else _as_values(delays, "delays")
    if np.any(grid < 0):
        raise ValueError(f"delays must be >= 0, got {grid[grid < 0][0]!r}")
    grid = np.unique(np.concatenate([[0.0], grid]))  # the margin scan starts at 0
    if t_max is not None:
        if not (isinstance(t_max, int | float) and np.isfinite(t_max) and t_max > 0):
            raise ValueError(f"t_max must be a finite positive delay [s], got {t_max!r}")
        grid = np.unique(np.concatenate([grid, np.linspace(0.0, float(t_max), 26)]))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = analyse(scenario, q_c=q_c, degree=degree, n_roots=n_roots)
    lin = _linearisation(scenario, q_c)

    def at(t: float) -> StabilityReport:
        return _analyse_system(
            lin,
            lin.system(float(t)),
            degree=degree,
            n_roots=n_roots,
            zero_tol=1e-8,
            settle=0.02,
            warn_stacklevel=4,
        )

    chart = [at(t) for t in grid]
    rates = np.array([r.rate for r in chart])
    abscissae = np.array([r.abscissa for r in chart])
    margin = _first_crossing(lambda t: at(t).abscissa, grid, abscissae, 1e-8)
    paths: dict[str, Path] = {}

    from flexsync import plots

    def save(fig, stem: str, key: str) -> None:
        fig.tight_layout()
        for path in plots.save(fig, out / stem):
            paths[f"{key}_{path.suffix[1:]}"] = path

    fig, ax = plt.subplots(figsize=(7, 5))
    plot_spectrum(report, ax)
    save(fig, "spectrum", "spectrum")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_rate_against_delay(grid, rates, ax, margin=margin)
    ax.set_title(f"{scenario.name}: rate against a common delay")
    save(fig, "rate_against_delay", "rate")
    summary = {
        "report": report.to_dict(),
        "chart": {"delays_s": grid, "rate_per_s": rates, "abscissa_per_s": abscissae},
        "delay_margin_s": margin,
        "delay_margin_searched_up_to_s": float(grid[-1]),
    }
    if gains is not False:
        gain_a, values_a, gain_b, values_b = gains
        table = gain_map(
            scenario,
            gain_a=gain_a,
            values_a=values_a,
            gain_b=gain_b,
            values_b=values_b,
            q_c=q_c,
            degree=degree,
            n_roots=n_roots,
        )
        current = [np.asarray(scenario.gains[g]) for g in (gain_a, gain_b)]
        mark = [float(c.flat[0]) for c in current] if all(np.ptp(c) == 0 for c in current) else None
        fig, ax = plt.subplots(figsize=(6.5, 5))
        plot_gain_map(values_a, values_b, table, gain_a, gain_b, ax, mark=mark)
        ax.set_title(f"{scenario.name}: rate over {gain_a} and {gain_b}")
        save(fig, "gain_map", "gain_map")
        summary["gain_map"] = {
            "gain_a": gain_a,
            "values_a": values_a,
            "gain_b": gain_b,
            "values_b": values_b,
            "rate_per_s": table,
        }
    path = out / "stability.json"
    path.write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    paths["summary_json"] = path
    return paths
