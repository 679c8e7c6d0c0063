"""A linear retarded delay system with sparse coefficient matrices."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from flexsync.spectrum import (
    LinearDelaySystem,
)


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
    block : int
        Size of the diagonal blocks the state is made of (an agent's rows; 0: one
        block), over which the delayed outputs are found
        (:attr:`delayed_outputs`).
    links : ndarray of int, optional
        State indices of the link angles, whose jets (angle and three derivatives)
        give every other physical state of a flexible joint (:attr:`link_jets`).
    """

    a0: scipy.sparse.csr_array
    delays: np.ndarray
    matrices: tuple
    block: int = 0
    links: np.ndarray | None = None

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

    @functools.cached_property
    def delayed_outputs(self) -> scipy.sparse.csr_array:
        """``C`` (p, m) with orthonormal rows spanning the rows of every delayed matrix.

        The delayed terms read the state only through ``y = C x`` (``A_k = A_k C^T C``): in
        the closed loop each agent sends its link jet, which depends on four of its five
        rows and spans two directions (the paper's law), so only ``y`` needs a history. The
        basis is found per block of ``block`` columns (an agent's rows), by an SVD of
        the delayed rows that touch it; singular values below ``1e-13`` of the largest are
        dropped.
        """
        m = self.dim
        block = self.block or m
        stacked = scipy.sparse.vstack(self.matrices, format="csc") if self.matrices else None
        rows, cols, data, p = [], [], [], 0
        for start in range(0, m if stacked is not None else 0, block):
            part = stacked[:, start : start + block]
            part = part[np.unique(part.nonzero()[0])].toarray()
            if part.size == 0:
                continue
            _, s, vt = np.linalg.svd(part, full_matrices=False)
            rank = int(np.count_nonzero(s > 1e-13 * s[0]))
            r, c = np.nonzero(np.ones((rank, vt.shape[1]), bool))
            rows.append(p + r)
            cols.append(start + c)
            data.append(vt[:rank].ravel())
            p += rank
        if not rows:
            return scipy.sparse.csr_array((0, m))
        return scipy.sparse.csr_array(
            (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(p, m)
        )

    @functools.cached_property
    def link_jets(self) -> tuple[scipy.sparse.csr_array, tuple, np.ndarray] | None:
        """``(C, reads, sizes)``: ``y = C x`` the link angles (:attr:`links`), the
        physical state as ``x = sum_j reads[j] y^(j)`` (each ``(m, p)``; ``y^(j)`` the
        ``j``-th derivative) wherever the delayed terms read, and ``sizes[k, j] =
        ||A_k reads[j]||_inf`` (for the rounding estimate of
        :func:`flexsync.stability.roots.history`); ``None`` where that does not hold.

        In a flexible joint the link angle is a flat output: its first three
        derivatives give the link rate, the motor angle and the motor rate (the link's
        acceleration reads no delayed value, nor does its derivative), so a collocation
        can keep one history per link instead of the two or more directions of
        :attr:`delayed_outputs` (the paper's network: 3 histories instead of 6; see
        :func:`flexsync.stability.roots.history`). ``None`` without ``links``, where a
        delayed term reads a controller state, or where a link acceleration reads a
        delayed value.
        """
        if self.links is None or not self.matrices:
            return None
        m, links = self.dim, np.asarray(self.links)
        p = links.size
        chain = [scipy.sparse.csr_array((np.ones(p), (np.arange(p), links)), shape=(p, m))]
        for _ in range(3):
            chain.append(scipy.sparse.csr_array(chain[-1] @ self.a0))
        jets = scipy.sparse.vstack(chain, format="csr")  # row j p + i: d^j/dt^j of link i
        delayed = scipy.sparse.hstack(self.matrices, format="csr")
        if np.abs(jets[: 3 * p] @ delayed).max() > 1e-13 * np.abs(delayed).max():
            return None  # the jet up to the third derivative reads a delayed value
        owner = np.tile(links // (self.block or m), 4)
        rows, cols, data = [], [], []
        for agent in np.unique(owner):
            mine = np.flatnonzero(owner == agent)
            part = jets[mine]
            support = np.unique(part.nonzero()[1])
            if support.size != mine.size:
                return None
            square = part[:, support].toarray()
            if np.linalg.cond(square) > 1e10:
                return None
            inverse = np.linalg.inv(square)  # the agent's physical state from its jets
            rows.append(np.repeat(support, mine.size))
            cols.append(np.tile(mine, support.size))
            data.append(inverse.ravel())
        inverse = scipy.sparse.csr_array(
            (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(m, 4 * p)
        )
        stacked = scipy.sparse.vstack(self.matrices, format="csr")
        if np.abs(stacked @ (inverse @ jets) - stacked).max() > 1e-9 * np.abs(stacked).max():
            return None  # a delayed term reads a state the jets do not give
        reads = tuple(scipy.sparse.csr_array(inverse[:, j * p : (j + 1) * p]) for j in range(4))
        through = np.abs(stacked @ inverse).tocsc()
        sums = [through[:, j * p : (j + 1) * p].sum(axis=1) for j in range(4)]
        sizes = np.array([s.reshape(len(self.matrices), m).max(axis=1) for s in sums]).T
        return chain[0], reads, sizes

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
