"""Characteristic roots of a linear delay system: collocation, candidates, Newton's
polish."""

from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from flexsync.spectrum import (
    _chebyshev,
    _chebyshev_points,
    _exponential_mismatch,
    _interpolation_row,
    characteristic_roots,
)
from flexsync.stability.linearisation import Q1
from flexsync.stability.system import SparseDelaySystem

#: Largest collocation matrix solved densely; beyond it ``n_roots`` is required.
DENSE_MAX = 2000
#: Roots polished by Newton and reported when ``n_roots`` is not given.
_DEFAULT_N_ROOTS = 40
#: First collocation degree with delays, and the adaptive ceiling and tolerance (see
#: :func:`default_degree`).
DEFAULT_DEGREE = 30
DEGREE_CAP = 160
DEGREE_RTOL = 1e-6
_NEWTON_MAXITER = 30
_NEWTON_TOL = 1e-14
_NEWTON_MAX_MOVE = 1e-3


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
    return DEFAULT_DEGREE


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


def candidate_roots(system: SparseDelaySystem, degree: int, n_roots: int | None, solver: str):
    """Collocation estimates of the rightmost roots, and ``phi(0)`` where available."""
    m, tau = system.dim, system.tau_max
    size = m * (degree + 1) if tau > 0 else m
    if solver == "auto":
        solver = "dense" if size <= DENSE_MAX else "sparse"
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
            f"{size} (state {m}, degree {degree}), above {DENSE_MAX}; the sparse "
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


def polish_root(system, lam: complex, v: np.ndarray | None):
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


def mode_disagreement(v: np.ndarray, shape) -> float:
    """Norm of the link disagreement (q1 less its agent mean) in a unit eigenvector."""
    q1 = v.reshape(shape)[:, Q1, :]
    return float(np.linalg.norm(q1 - q1.mean(axis=0)) / np.linalg.norm(v))
