"""Characteristic roots of a linear delay system: collocation, candidates, Newton's
polish."""

from __future__ import annotations

import functools
import math
import warnings

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg
from threadpoolctl import ThreadpoolController

from flexsync.spectrum import (
    LinearDelaySystem,
    _chebyshev,
    _chebyshev_points,
    _dense,
    _exponential_mismatch,
    _interpolation_row,
)
from flexsync.stability.linearisation import Q1
from flexsync.stability.system import SparseDelaySystem

#: Largest collocation matrix solved densely; beyond it ``n_roots`` is required.
DENSE_MAX = 2000
#: Roots polished by Newton and reported when ``n_roots`` is not given.
_DEFAULT_N_ROOTS = 40
#: The adaptive default's ladder of degrees: 30, 45, 68, ... (factor 1.5) up to
#: ``DEGREE_CAP``, solved from the second on (see :func:`default_degree`); with an
#: explicit degree, ``check_degree`` compares with 1.5 times it to ``DEGREE_RTOL``.
LADDER_BASE = 30
DEGREE_CAP = 160
DEGREE_RTOL = 1e-6
_NEWTON_MAXITER = 30
_NEWTON_TOL = 1e-14
_NEWTON_MAX_MOVE = 1e-3
#: A collocation eigenvalue is a root if Newton brings its relative residual below this;
#: candidates beyond the wanted number polished with each batch.
_TRUST_RESIDUAL = 1e-10
_SPURIOUS_MARGIN = 10


SOLVERS = ("auto", "dense", "sparse")


def resolved_frequency(degree: int, tau_max: float) -> float:
    """Frequency [rad/s] up to which a collocation of ``degree`` on ``[-tau_max, 0]``
    resolves roots to about 1e-10 before Newton's polish: ``1.4 (degree - 18) / tau_max``
    (``inf`` without delay; measured on ``y' = -a y(t - T)``, see
    :func:`flexsync.spectrum.characteristic_roots`)."""
    if not tau_max > 0:
        return float("inf")
    return 1.4 * max(degree - 18, 0) / tau_max


def ladder_step(degree: int) -> int:
    """The next degree of the adaptive ladder (factor 1.5, rounded up)."""
    return int(math.ceil(1.5 * degree))


def default_degree(tau_max: float) -> int:
    """First collocation degree of the adaptive default: 45 with delays, 0 without.

    With ``degree=None`` the analysis solves at 45, then 68, 102, ... (factor 1.5, up to
    160), and keeps the first degree ``N`` at which the roots that set the abscissa and
    the rate lie within what the degree before it on the ladder (30 for 45, 45 for 68,
    ...) resolves, ``|lam| tau_max <= 1.4 (N / 1.5 - 18)`` (:func:`resolved_frequency`):
    degree ``N`` has then searched the band that it resolves beyond the coarser degree
    and found no root to their right there. This is what comparing the roots of two
    consecutive degrees checks, at the cost of one dense eigenvalue problem instead of
    two (the paper's network on its link jets, :func:`history`: 5 ms at 45, and 3 ms
    more for 30). For the paper's network it keeps 45 at every delay.

    Why the law and the start: a root comes out of the collocation accurate to about
    1e-10 (before Newton's polish) for ``|lam| tau_max <= 1.4 (N - 18)`` (measured on
    ``y' = -a y(t - T)``, see :func:`flexsync.spectrum.characteristic_roots`; on the
    link jets' history, whose derivatives lose digits, 2e-10 at degree 45 and 1e-9 at 68
    on the paper's network and the loop below, ample for Newton's polish), i.e.
    ``|lam| tau_max <= 17`` at ``N = 30`` and ``<= 38`` at 45. In the paper's network
    the roots that set the rate are delay roots whose frequency scales like
    ``1 / tau_max`` (``|lam| tau_max`` between 1 and 3 for the dominant pair from 0.05 s
    to 40 s), and the chains of delay roots move left as the frequency grows (checked up
    to 200 rad/s): the rate is the same to 1e-12 from degree 14 on, and the 10
    rightmost roots are resolved to 1e-12 unpolished from degree 20 on, for delays from
    0.05 s to 40 s (``tests/test_stability.py``). One start therefore serves every
    delay. Degree 45 and the climb are not a luxury: a loop whose fast motor resonance
    (``sqrt(K / J)`` ~ 90 rad/s) is destabilised by the delay has its rightmost root at
    ``|lam| tau`` ~ 56 (the paper's network with a nominal motor inertia of 0.3 J and
    ``K_d2 = 0.11`` at a 0.6 s delay: an unstable pair at 94 rad/s, growth 0.043 1/s,
    confirmed by simulation), which degree 30 misses; 45 finds it, beyond what 30
    resolves, and the ladder keeps 102, where the root lies within what 68 resolves. A
    rightmost root beyond what degree 45 finds is missed: the same loop at a 1 s delay
    (unstable at 94 rad/s, ``|lam| tau`` ~ 94) needs an explicit degree (55 finds it).
    :attr:`StabilityReport.resolved_frequency` says up to which frequency roots are
    resolved; for long delays with fast resonances pass a larger ``degree``. The
    norm-based default of :mod:`flexsync.spectrum` is not usable here: the stiff motor
    loop (entries ~1e4 1/s) would ask for a degree above 2000.
    """
    if not tau_max > 0:
        return 0
    return ladder_step(LADDER_BASE)


#: Largest rounding, relative to the state, that reading the past through the link
#: angles' derivatives may add at a degree (:func:`history`); well below the 1e-6 by
#: which :func:`trusted_roots` tells a repeated root from a moved candidate.
_JET_ROUNDING = 1e-8


def history(system: SparseDelaySystem, degree: int) -> tuple:
    """What a collocation of ``degree`` keeps the history of: ``(C, reads)``, the
    outputs ``y = C x`` (p, m) and how the delayed terms read the past state,
    ``x = sum_j reads[j] y^(j)``.

    The link angles' jets (:attr:`SparseDelaySystem.link_jets`, one history per link)
    where their derivatives at the delays stay accurate: the ``j``-th derivative of the
    interpolant weighs the node values by up to ``(2 N^2 / tau)^j``, and rounding then
    moves a root by about ``eps`` times that weight (measured on the paper's network:
    the consensus root moves by 7e-13 at 2.5 s and degree 45, by 1.5e-4 at 0.01 s).
    Where that estimate exceeds ``_JET_ROUNDING`` (the paper's network at 45: below
    0.19 s), and for systems without link jets, the delayed outputs
    (:attr:`SparseDelaySystem.delayed_outputs`, ``reads = (C^T,)``).
    """
    jets = system.link_jets
    if jets is not None and _jet_rounding(system, degree, jets[2]) <= _JET_ROUNDING:
        return jets[:2]
    c = system.delayed_outputs
    return c, (scipy.sparse.csr_array(c.T),)


@functools.lru_cache(maxsize=256)
def _jet_weights(degree: int, tau_max: float, delays: tuple, order: int) -> tuple:
    """Per delay, the weights ``(order + 1, N + 1)`` that give the value and the first
    ``order`` derivatives of the history's interpolant at ``-tau_k`` from its node
    values (read-only, cached)."""
    x, d = _chebyshev(degree)
    powers = [np.eye(degree + 1)]
    for _ in range(order):
        powers.append(powers[-1] @ (d * (2.0 / tau_max)))
    out = []
    for t in delays:
        row = _interpolation_row(x, 1.0 - 2.0 * t / tau_max)
        weights = np.array([row @ power for power in powers])
        weights[np.abs(weights) < 1e-300] = 0.0
        weights.setflags(write=False)
        out.append(weights)
    return tuple(out)


def _weights(system: SparseDelaySystem, degree: int, order: int) -> tuple:
    return _jet_weights(degree, system.tau_max, tuple(system.delays.tolist()), order)


def _jet_rounding(system: SparseDelaySystem, degree: int, sizes: np.ndarray) -> float:
    """Rounding that the derivatives add to the delayed terms, relative to the values'
    (``sizes`` from :attr:`SparseDelaySystem.link_jets`)."""
    weights = _weights(system, degree, sizes.shape[1] - 1)
    sums = np.array([np.abs(w).sum(axis=1) for w in weights])  # (K, order + 1)
    total = sizes * sums
    return float(np.finfo(float).eps * total.max() / total[:, 0].max())


def collocation_size(system: SparseDelaySystem, degree: int) -> int:
    """Size ``m + p N`` of :func:`collocation` (``m`` without delays)."""
    if system.tau_max == 0:
        return system.dim
    return system.dim + history(system, degree)[0].shape[0] * degree


def collocation(system: SparseDelaySystem, degree: int, outputs=None, *, dense: bool = False):
    """The generator discretised on the history of ``y = C x`` only.

    The scheme of :mod:`flexsync.spectrum` (Chebyshev collocation on ``theta_j = tau_max
    (x_j - 1) / 2``) with the state ``[x(0); y(theta_1); ...; y(theta_N)]``, size
    ``m + p N`` instead of ``m (N + 1)``: block row 0 is ``x' = A0 x + sum_k A_k
    sum_j R_j y^(j)(-tau_k)`` (``y(theta_0) = C x(0)``; ``y^(j)(-tau_k)`` the ``j``-th
    derivative of the interpolant there), the others ``y' = D y``. ``outputs`` is
    ``(C, (R_0, R_1, ...))``, default :func:`history`: the link angles and their jets
    (``p`` = one per link), or the delayed outputs with ``R_0 = C^T`` (the full
    collocation's eigenvalues less ``m - p`` copies of the spectrum of ``D`` with a zero
    boundary value, spurious ones far left, as the history of ``(I - C^T C) x``
    decouples). An ndarray with ``dense``, else a ``scipy.sparse.csr_array``.
    """
    c, reads = history(system, degree) if outputs is None else outputs
    if dense:
        a0, matrices = system.a0.toarray(), [a.toarray() for a in system.matrices]
        c, reads = _dense(c, "outputs"), [_dense(r, "reads") for r in reads]
        kron, eye, block, zeros = np.kron, np.eye, np.block, np.zeros
    else:
        a0, matrices = system.a0.copy(), system.matrices

        def kron(a, b):
            return scipy.sparse.kron(a, b, format="csr")

        def block(blocks):
            return scipy.sparse.block_array(blocks, format="csr")

        eye, zeros = scipy.sparse.eye_array, scipy.sparse.csr_array
    p = c.shape[0]
    _, d = _chebyshev(degree)
    d = d * (2.0 / system.tau_max)
    top_left, top_right = a0, zeros((system.dim, p * degree))
    weights = _weights(system, degree, len(reads) - 1)
    for a, w in zip(matrices, weights, strict=True):
        for row, read in zip(w, reads, strict=True):
            through = a @ read
            top_left = top_left + row[0] * (through @ c)
            top_right = top_right + kron(row[None, 1:], through)
    return block([[top_left, top_right], [kron(d[1:, :1], c), kron(d[1:, 1:], eye(p))]])


@functools.cache
def _threadpools() -> ThreadpoolController:
    return ThreadpoolController()


def one_blas_thread():
    """Context in which BLAS runs on one thread (see :func:`dense_eigenvalues`)."""
    return _threadpools().limit(limits=1, user_api="blas")


def dense_eigenvalues(matrix: np.ndarray) -> np.ndarray:
    """Eigenvalues of a dense collocation matrix, on one BLAS thread.

    QR on these sizes (up to ``DENSE_MAX``) gains little from a second thread and loses
    much when the cores are busy (size 1140 on this project's 2-core machine with the
    other core loaded: 1.1 s on one thread, 4.3 s on two).
    """
    with one_blas_thread():
        return np.linalg.eigvals(matrix).astype(complex)


def rightmost_roots(system: SparseDelaySystem, degree: int, n_roots: int | None, solver: str):
    """The rightmost roots from a collocation of ``degree``, polished by Newton:
    ``(roots, unit vectors (k, m), residuals)``, sorted by real part.

    Dense: the eigenvalues, trusted if Newton makes them roots (:func:`trusted_roots`).
    Sparse: the ``n_roots`` nearest 0 by shift-invert, trusted if their eigenvectors are
    exponentials, then polished one by one (:func:`polish_root`)."""
    m, tau = system.dim, system.tau_max
    outputs = history(system, degree)[0] if tau > 0 else None
    size = collocation_size(system, degree)
    if solver == "auto":
        solver = "dense" if size <= DENSE_MAX else "sparse"
    if solver == "dense" and tau == 0:
        values = scipy.linalg.eigvals(
            system.a0.toarray() + sum(a.toarray() for a in system.matrices)
        )
        values = values[np.lexsort((-values.imag, -values.real))]
        return polish_roots(system.to_dense(), values[: n_roots or _DEFAULT_N_ROOTS], None)
    if solver == "sparse" and n_roots is None:
        raise ValueError(
            f"n_roots must be given for a large system: the collocation matrix has size "
            f"{size} (state {m}, degree {degree}), above {DENSE_MAX}; the sparse "
            "shift-invert solver then finds the n_roots roots nearest 0"
        )
    if solver == "dense":
        values = dense_eigenvalues(collocation(system, degree, dense=True))
        stacked = system.to_dense() if m <= DENSE_MAX else system
        return trusted_roots(stacked, values, n_roots or _DEFAULT_N_ROOTS)
    if tau == 0:
        matrix = scipy.sparse.csc_array(system.a0 + sum(system.matrices, 0 * system.a0))
    else:
        matrix = collocation(system, degree)
    shift = 0.01 / tau if tau > 0 else 1e-3
    start = np.random.default_rng(0).standard_normal(matrix.shape[0])
    values, vectors = scipy.sparse.linalg.eigs(
        matrix.tocsc(), k=min(n_roots, matrix.shape[0] - 2), sigma=shift, v0=start
    )
    if tau > 0:
        theta = tau * (_chebyshev_points(degree) - 1.0) / 2.0
        past = np.concatenate([outputs @ vectors[:m], vectors[m:]])
        scale = np.linalg.norm(vectors, axis=0)
        trusted = _exponential_mismatch(values, past, theta, scale) <= 1e-3
        values, vectors = values[trusted], vectors[:, trusted]
    order = np.lexsort((-values.imag, -values.real))[: n_roots or _DEFAULT_N_ROOTS]
    return _polish_each(system, values[order], vectors[:m, order].T)


def _polish_each(system, values: np.ndarray, vectors) -> tuple:
    """:func:`polish_root` of each value (from the matching row of ``vectors``, or from
    ``Delta``'s null vector where ``vectors`` is ``None``), stacked as
    :func:`polish_roots` returns them."""
    out = [
        polish_root(system, complex(lam), None if vectors is None else vectors[i])
        for i, lam in enumerate(values)
    ]
    return (
        np.array([o[0] for o in out], dtype=complex),
        np.array([o[1] for o in out], dtype=complex).reshape(len(out), system.dim),
        np.array([o[2] for o in out]),
    )


def trusted_roots(
    system: LinearDelaySystem | SparseDelaySystem,
    values: np.ndarray,
    n_roots: int,
    *,
    distinct: bool = False,
):
    """The rightmost collocation eigenvalues that Newton turns into roots of ``Delta``:
    ``(roots, unit vectors (k, m), residuals)``, at most ``n_roots``, by real part.

    Candidates are polished in order of real part, a batch at a time (at most ``2 n_roots +
    _SPURIOUS_MARGIN`` in all). One whose relative residual stays above
    ``_TRUST_RESIDUAL`` is spurious (its collocation eigenvector is no exponential) and
    dropped; so is one that Newton moved (by more than ``1e-6 (1 + |lam|)``) onto a root
    already found, and with ``distinct`` every repeat. Eigenvalues alone cost a third
    less than with eigenvectors, and Newton on ``Delta`` (size ``m``) replaces the check
    of the eigenvectors. A dense ``system`` is polished in stacked solves; a sparse one
    (a state too large to stack ``Delta`` for every candidate) one root at a time.
    """
    values = values[np.lexsort((-values.imag, -values.real))]
    roots, units, residuals = [np.empty((0,), complex)], [np.empty((0, system.dim), complex)], []
    found, start = 0, 0
    while found < n_roots and start < min(values.size, 2 * n_roots + _SPURIOUS_MARGIN):
        batch = values[start : start + n_roots + _SPURIOUS_MARGIN]
        start += batch.size
        sparse = isinstance(system, SparseDelaySystem)
        z, unit, residual = (_polish_each if sparse else polish_roots)(system, batch, None)
        trusted = residual <= _TRUST_RESIDUAL
        earlier = np.concatenate([*roots, z[trusted]])  # kept so far, then this batch's
        index = found + np.cumsum(trusted) - trusted  # of each candidate's first successor
        close = np.abs(z[:, None] - earlier[None, :]) <= 1e-8 * (1.0 + np.abs(z))[:, None]
        close &= np.arange(earlier.size)[None, :] < index[:, None]
        moved = np.abs(z - batch) > 1e-6 * (1.0 + np.abs(z))
        keep = trusted & ~(close.any(axis=1) & (distinct | moved))
        roots.append(z[keep])
        units.append(unit[keep])
        residuals.append(residual[keep])
        found += int(keep.sum())
    roots, units, residuals = (np.concatenate(a) for a in (roots, units, [np.empty(0), *residuals]))
    order = np.lexsort((-roots.imag, -roots.real))[:n_roots]
    return roots[order], units[order], residuals[order]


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


def _stacked(system: LinearDelaySystem, z: np.ndarray):
    """``Delta(z_i)`` and ``Delta'(z_i)`` for every ``z_i``: shapes (k, m, m)."""
    eye = np.eye(system.dim)
    with np.errstate(all="ignore"):
        weights = np.exp(-np.multiply.outer(z, system.delays))
        delta = z[:, None, None] * eye - system.a0 - np.tensordot(weights, system.matrices, 1)
        slope = eye + np.tensordot(weights * system.delays, system.matrices, 1)
    return delta, slope


def _stacked_residuals(system: LinearDelaySystem, z: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Relative residuals ``||Delta(z_i) v_i|| / (||v_i|| scale(z_i))`` (``inf`` if not
    finite), as :func:`polish_root` measures them."""
    delta, _ = _stacked(system, z)
    norms = [np.abs(a).sum(axis=0).max(initial=0.0) for a in system.matrices]
    with np.errstate(all="ignore"):
        growth = np.exp(np.minimum(-np.multiply.outer(z.real, system.delays), 700.0))
        scale = np.abs(z) + np.abs(system.a0).sum(axis=0).max(initial=0.0) + growth @ norms
        value = np.linalg.norm(np.einsum("kij,kj->ki", delta, v), axis=1) / (
            np.linalg.norm(v, axis=1) * scale
        )
    return np.where(np.isfinite(value), value, np.inf)


def _null_vectors(system: LinearDelaySystem, z: np.ndarray) -> np.ndarray:
    """Approximate null vectors of ``Delta(z_i)``, shape (k, m): two steps of inverse
    iteration (an SVD where a solve fails; NaN where ``Delta`` overflows)."""
    delta = _stacked(system, z)[0]
    start = np.random.default_rng(1).standard_normal(system.dim) + 0j
    v = np.broadcast_to(start, (z.size, system.dim))
    with np.errstate(all="ignore"):
        try:
            for _ in range(2):
                v = np.linalg.solve(delta, v[..., None])[..., 0]
                v = v / np.linalg.norm(v, axis=1, keepdims=True)
        except np.linalg.LinAlgError:
            v = np.full((z.size, system.dim), np.nan, complex)
    bad = ~np.all(np.isfinite(v), axis=1) & np.all(np.isfinite(delta), axis=(1, 2))
    if bad.any():
        v = np.array(v)
        v[bad] = np.linalg.svd(delta[bad])[2][:, -1].conj()
    return v


def polish_roots(system: LinearDelaySystem, values: np.ndarray, vectors: np.ndarray | None):
    """:func:`polish_root` for many roots of a dense system at once (one stacked solve
    per Newton step); returns ``(roots, unit vectors (k, m), residuals)``."""
    z0 = np.asarray(values, complex)
    if vectors is None:
        v = _null_vectors(system, z0)
    else:
        v = np.asarray(vectors, complex).T.copy()
        bad = ~np.all(np.isfinite(v), axis=1) | ~np.any(v, axis=1)
        if bad.any():
            v[bad] = _null_vectors(system, z0[bad])
    with np.errstate(all="ignore"):  # NaN where Delta overflows: its residual is inf
        v /= np.linalg.norm(v, axis=1, keepdims=True)
    best = _stacked_residuals(system, z0, v)
    c, z, w = v.copy(), z0.copy(), v.copy()
    active = np.ones(z.size, bool)
    for _ in range(_NEWTON_MAXITER):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        delta, slope = _stacked(system, z[idx])
        rhs = np.einsum("kij,kj->ki", slope, w[idx])
        y = np.full_like(rhs, np.nan)
        with np.errstate(all="ignore"):
            try:
                y = np.linalg.solve(delta, rhs[..., None])[..., 0]
            except np.linalg.LinAlgError:  # one of them exactly singular: one at a time
                for j in range(idx.size):
                    try:
                        y[j] = np.linalg.solve(delta[j], rhs[j])
                    except np.linalg.LinAlgError:
                        pass
            step = 1.0 / np.einsum("ki,ki->k", c[idx].conj(), y)
        ok = np.isfinite(step)
        active[idx[~ok]] = False
        idx, step, y = idx[ok], step[ok], y[ok]
        z[idx] -= step
        w[idx] = y * step[:, None]
        active[idx[np.abs(step) <= _NEWTON_TOL * (1.0 + np.abs(z[idx]))]] = False
    with np.errstate(all="ignore"):
        w = w / np.linalg.norm(w, axis=1, keepdims=True)
    moved = np.abs(z - z0) < _NEWTON_MAX_MOVE * (1.0 + np.abs(z0))
    moved &= np.all(np.isfinite(w), axis=1)
    residual = np.full(z.size, np.inf)
    residual[moved] = _stacked_residuals(system, z[moved], w[moved])
    keep = residual < best
    roots = np.where(keep, z, z0)
    return roots, np.where(keep[:, None], w, v), np.where(keep, residual, best)


def mode_disagreement(v: np.ndarray, shape) -> float | np.ndarray:
    """Norm of the link disagreement (q1 less its agent mean) in a unit eigenvector, or
    in each row of a stack of them (shape (k, m))."""
    v = np.asarray(v)
    q1 = v.reshape(v.shape[:-1] + tuple(shape))[..., :, Q1, :]
    spread = q1 - q1.mean(axis=-2, keepdims=True)
    share = np.linalg.norm(spread.reshape(v.shape[:-1] + (-1,)), axis=-1)
    share = share / np.linalg.norm(v, axis=-1)
    return float(share) if v.ndim == 1 else share
