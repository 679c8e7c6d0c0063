"""The exact linearisation of the closed loop about its consensus equilibrium (complex
step on the one description of the dynamics)."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from flexsync.armloop import ArmLoop, arm_derivatives, arm_transmitted
from flexsync.arms import PlanarArms
from flexsync.closedloop import PAPER, ClosedLoop, derivatives, motor_packets, transmitted
from flexsync.robots import Robots
from flexsync.scenario import Scenario
from flexsync.stability.system import SparseDelaySystem

#: Rows of the linear state per agent and joint (a controller without states, such as
#: a baseline law, has the first four only).
ROW_NAMES = ("q1", "dq1", "q2", "dq2", "sigma")
Q1, V1, Q2, V2, SIG = range(5)
#: Complex step: Jacobian = Im f(x + i h e_k) / h, exact to rounding for h this small.
_H = 1e-30
#: Central differences (a user's law that is not complex-step safe): the step relative
#: to ``1 + max |x|``; truncation ``h^2 f^(3) / 6`` and rounding ``eps f / h`` both about
#: 1e-10 relative at the scales of these robots.
_FD_STEP = 1e-5
_EQUILIBRIUM_TOL = 1e-10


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

    def __init__(self, cl: ClosedLoop | ArmLoop, n_states: int):
        self.cl = cl
        self.n_states = int(n_states)
        # the one description of the dynamics of this kind of loop
        arms = isinstance(cl, ArmLoop)
        self.derivatives = arm_derivatives if arms else derivatives
        self.transmitted = arm_transmitted if arms else transmitted
        # A user's law keeps all its states; the paper's (zeta, z) enter through sigma.
        self.custom = getattr(cl, "custom", None) is not None
        self.two_state = self.n_states == 2 and not self.custom
        # a user's law may not be analytic (abs, min, max): then central differences
        self.complex_step = not self.custom or bool(getattr(cl.custom[0], "complex_step", True))
        self.dtype = complex if self.complex_step else float
        self.lam2 = cl.gains.get("lam2") if arms else cl.gains[1]
        self.rows = 4 + (self.n_states if self.custom else min(self.n_states, 1))
        self.shape = (cl.n_agents, self.rows, cl.n_joints)

    @property
    def row_names(self) -> tuple[str, ...]:
        """Names of the linear state's rows (a user's law: ``c0, c1, ...``)."""
        if self.custom:
            return ROW_NAMES[:4] + tuple(f"c{k}" for k in range(self.n_states))
        return ROW_NAMES[: self.rows]

    def embed(self, r: np.ndarray) -> np.ndarray:
        cl = self.cl
        x = np.zeros((cl.n_agents, cl.n_rows, cl.n_joints), dtype=r.dtype)
        x[:, : self.rows] = r
        return x

    def project(self, dx: np.ndarray) -> np.ndarray:
        out = dx[:, : self.rows].copy()
        if self.two_state:
            out[:, SIG] = dx[:, SIG] + self.lam2 * dx[:, SIG + 1]
        return out


def _equilibrium_rows(rows: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(unknowns, equations) of the equilibrium among ``rows`` rows of the linear state:
    the motor angle solves ``q1'' = 0`` (true plant), the controller states their rates
    ``= 0``."""
    states = tuple(range(4, rows))
    return (Q2, *states), (V1, *states)


def _reduction(scenario: Scenario) -> _Reduction:
    kind = ArmLoop if isinstance(scenario.plant, PlanarArms) else ClosedLoop
    cl = kind.from_scenario(scenario)
    return _Reduction(cl, getattr(scenario.controller, "n_states", cl.n_rows - 6))


def _rhs(red: _Reduction, r: np.ndarray, received: np.ndarray) -> np.ndarray:
    """Linear-state derivative at ``r`` with the channels delivering ``received``."""
    return red.project(red.derivatives(red.cl, red.embed(r), received)[0])


def _at_rest_received(red: _Reduction, r: np.ndarray) -> np.ndarray:
    """What the channels deliver when everyone has been at ``r`` for ever."""
    return red.transmitted(red.cl, red.embed(r))[red.cl.senders]


def _directional(red: _Reduction, f, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """The derivative of ``f`` at ``x`` along ``dx``: by a complex step (exact to
    rounding) or, for a user's law that is not complex-step safe, by central
    differences (about 1e-10 relative)."""
    if red.complex_step:
        return f(x + 1j * _H * dx).imag / _H
    h = _FD_STEP * (1.0 + np.abs(x).max())
    return (f(x + h * dx) - f(x - h * dx)) / (2.0 * h)


def _unit(shape, *index) -> np.ndarray:
    out = np.zeros(shape)
    out[index] = 1.0
    return out


def _local_jacobian(red: _Reduction, r: np.ndarray, received: np.ndarray, rows) -> np.ndarray:
    """``d f_i / d r_i[rows]`` with the received jets held: shape (N, 5, n, len(rows), n).

    One evaluation per (row, joint) perturbs that entry of every agent at once:
    agent ``i``'s derivative depends on its own state and its received jets only.
    """
    n_agents, _, n = red.shape
    out = np.empty((n_agents, red.rows, n, len(rows), n))
    rec = received.astype(red.dtype)
    for a, row in enumerate(rows):
        for j in range(n):
            dr = _unit(r.shape, slice(None), row, j)
            out[:, :, :, a, j] = _directional(red, lambda rc: _rhs(red, rc, rec), r, dr)
    return out


def _check_reduction(red: _Reduction, r: np.ndarray, received: np.ndarray) -> None:
    """The dropped directions (``s1, s2``, a placeholder controller row, ``z - zeta /
    Lambda_2``) must not feed back."""
    cl = red.cl
    x = red.embed(r)
    rec = received.astype(red.dtype)
    directions = [cl.n_rows - 2, cl.n_rows - 1] + list(range(red.rows, cl.n_rows - 2))
    if red.two_state:
        directions = [d for d in directions if d != SIG + 1] + [None]
    for row in directions:
        dx = np.zeros(x.shape)
        if row is None:  # zeta -> zeta - Lambda_2 d, z -> z + d leaves sigma unchanged
            dx[:, SIG] = -red.lam2
            dx[:, SIG + 1] = 1.0
        else:
            dx[:, row] = 1.0
        change = _directional(red, lambda xc: red.project(red.derivatives(cl, xc, rec)[0]), x, dx)
        effect = np.abs(change).max()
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
    r[:, Q1] = q_c
    r[:, Q2] = q_c
    unknowns, equations = _equilibrium_rows(red.rows)
    for _ in range(20):
        received = _at_rest_received(red, r)
        f = _rhs(red, r, received)
        g = f[:, equations].transpose(0, 2, 1).reshape(n_agents, -1)
        jac = _local_jacobian(red, r, received, unknowns)[:, equations]
        k = len(unknowns)
        jac = jac.transpose(0, 2, 1, 4, 3).reshape(n_agents, k * n, k * n)
        try:
            step = np.linalg.solve(jac, g[..., None])[..., 0].reshape(n_agents, n, k)
        except np.linalg.LinAlgError:
            raise ValueError(
                f"the equilibrium of {red.row_names[4:] or ('q2',)} at q_c = {q_c.tolist()} "
                "is not unique (its Jacobian is singular): the controller's states have a "
                "direction that never moves, which the linearisation cannot certify; "
                "write the law with the states its outputs depend on"
            ) from None
        r[:, unknowns] -= step.transpose(0, 2, 1)
        if np.abs(step).max() <= 1e-15 * (1.0 + np.abs(r).max()):
            break
    received = _at_rest_received(red, r)
    f = _rhs(red, r, received)
    scale = 1.0 + np.abs(f).max(initial=0.0) + np.abs(r).max()
    bad = np.abs(f) > _EQUILIBRIUM_TOL * scale
    if np.any(bad):
        agent, row, joint = (int(k) for k in np.argwhere(bad)[0])
        cause = (
            "the law brings the motor angles together, and under gravity the links of "
            "different robots (or a gravity compensation at the motor angles) then hang "
            "apart"
            if motor_packets(getattr(red.cl, "law", PAPER))
            else "the nominal gravity or stiffness differs from the plant's, so the "
            "controller's gravity compensation cannot hold the links at q_c"
        )
        raise ValueError(
            f"the scenario has no consensus equilibrium at q_c = {q_c.tolist()}: at rest "
            f"the derivative of {red.row_names[row]} of agent {agent}, joint {joint} is "
            f"{f[agent, row, joint]:.3g} (not 0). Likely cause: {cause}; q_c = 0 or pi "
            "(no gravity torque) is an equilibrium"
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
    ndarray, shape (N, rows, n)
        Rows ``ROW_NAMES`` = ``q1 [rad], q1' [rad/s], q2 [rad], q2' [rad/s], sigma``
        (the first four for a law without states; a user's law: its states ``c0, c1``).
        For the two-state realisation ``sigma = zeta + Lambda_2 z``.
    """
    check_scenario(scenario)
    return _equilibrium(_reduction(scenario), _resolve_qc(scenario, q_c))


# ---------------------------------------------------------------------------
# Linearisation.


@dataclass(frozen=True, eq=False)
class Linearisation:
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
        links = np.arange(self.dim).reshape(self.shape)[:, Q1].ravel()
        return SparseDelaySystem(
            a0=a0, delays=taus, matrices=mats, block=self.shape[1] * self.shape[2], links=links
        )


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


def check_scenario(scenario) -> None:
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(scenario.plant, Robots | PlanarArms):
        raise ValueError(
            "the stability analysis linearises one-joint robots (flexsync.Robots) and "
            "planar arms (flexsync.PlanarArms); "
            f"a plant of {type(scenario.plant).__name__} is not covered"
        )


def linearisation(scenario: Scenario, q_c=None, *, checked: bool = True) -> Linearisation:
    """The Jacobian blocks at the consensus equilibrium; ``checked=False`` skips the
    check of the reduction and the equilibrium tangent (left empty), for the many
    linearisations of a gain design."""
    check_scenario(scenario)
    red = _reduction(scenario)
    cl = red.cl
    q_c = _resolve_qc(scenario, q_c)
    r = _equilibrium(red, q_c)
    received = _at_rest_received(red, r)
    if checked:
        _check_reduction(red, r, received)
    n_agents, _, n = red.shape
    rows = red.rows
    b = rows * n
    every = tuple(range(rows))
    local = _local_jacobian(red, r, received, every).reshape(n_agents, b, b)
    if checked and red.custom and red.complex_step:
        _check_complex_step(red, r, received, local)
    # d f_receiver / d received jet, by colours: channels at the same position within
    # their receiver's list never share a receiver, so they are perturbed together.
    n_edges = cl.senders.shape[0]
    position = np.arange(n_edges) - cl.indptr[cl.receivers]
    d_received = np.empty((n_edges, rows, n, 4, n))
    base = red.embed(r).astype(red.dtype)

    def rates(rec):
        return red.project(red.derivatives(cl, base, rec)[0])

    for colour in range(int(position.max(initial=-1)) + 1):
        chosen = position == colour
        for k in range(4):
            for j in range(n):
                df = _directional(red, rates, received, _unit(received.shape, chosen, k, j))
                d_received[chosen, :, :, k, j] = df[cl.receivers[chosen]]
    # d jet_i / d r_i
    d_jet = np.empty((n_agents, 4, n, rows, n))
    for row in every:
        for j in range(n):
            rc = r.astype(complex)
            rc[:, row, j] += 1j * _H
            d_jet[:, :, :, row, j] = red.transmitted(cl, red.embed(rc)).imag / _H
    channel = np.einsum(
        "eab,ebc->eac",
        d_received.reshape(n_edges, b, 4 * n),
        d_jet.reshape(n_agents, 4 * n, b)[cl.senders],
    )
    lin = Linearisation(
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
    return dataclasses.replace(lin, tangent=_tangent(lin)) if checked else lin


def _check_complex_step(red: _Reduction, r, received, local: np.ndarray) -> None:
    """A user's law must be analytic for the complex step: its local Jacobian against
    central differences."""
    differences = copy.copy(red)
    differences.complex_step, differences.dtype = False, float
    fd = _local_jacobian(differences, r, received, tuple(range(red.rows))).reshape(local.shape)
    scale = np.abs(local).max()
    gap = np.abs(fd - local).max()
    if gap > 1e-6 * (1.0 + scale):
        name = type(red.cl.custom[0]).__name__
        raise ValueError(
            f"{name}.law is not complex-step safe: its Jacobian by a complex step differs "
            f"from central differences by {gap:.3g} (largest entry {scale:.3g}). Does it use "
            "abs, min, max or a comparison? Set complex_step = False on the class: the "
            "analysis then uses central differences (about 1e-10 relative)"
        )


def _tangent(lin: Linearisation) -> np.ndarray:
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
    unknowns, equations = _equilibrium_rows(lin.shape[1])
    unknown = index[:, list(unknowns)].ravel()
    equation = index[:, list(equations)].ravel()
    square = scipy.sparse.csc_array(total[equation][:, unknown])
    out = np.zeros((lin.dim, n))
    for j in range(n):
        t = np.zeros(lin.shape)
        t[:, Q1, j] = 1.0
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
    system = linearisation(scenario, q_c).system()
    return system if sparse else system.to_dense()
