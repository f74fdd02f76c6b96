"""The ground phase's RK4 map with half the work: conjugate modes evaluated once.

:class:`~maglev_ctrl.simulation.kernel.GroundSolver` runs a vehicle on rigid ground as
the exact RK4 map in the modal coordinates of its (real) state matrix,
``z+ = mu z + Vinv G u``.  The eigenvalues of a real matrix are real or come in complex
conjugate pairs with conjugate eigenvectors, and the inputs are real, so the modal
coordinates of a pair stay conjugate: the state ``x = V z`` is the sum over the real modes
plus twice the real part over one member of each pair.  :class:`HalfModalMap` evaluates
exactly that map from the solver's public matrices (``mu``, ``G``, ``V``, ``Vinv``,
``CV``, ``D``) with real arithmetic for the real modes and one complex recursion per
pair (about half the products of the full complex map), drops the input columns that no
rail input drives (always zero), and returns at once when a chunk starts at rest with
zero inputs (a smooth track: the vehicle stays exactly at rest).  The results agree with
the solver's to rounding (the regression reference holds to 1e-10).
"""

from __future__ import annotations

import threading
import weakref

import numpy as np
from scipy.signal import lfilter

from .kernel import GroundSolver

__all__ = ["HalfModalMap", "half_modal_map"]


class HalfModalMap:
    """The map of a :class:`~maglev_ctrl.simulation.kernel.GroundSolver` ``solver`` (same
    ``run`` signature); ``columns`` are the input columns that can be non-zero."""

    def __init__(self, solver, columns) -> None:
        mu, V, Vinv = np.asarray(solver.mu), np.asarray(solver.V), np.asarray(solver.Vinv)
        real, pos = _pairs(mu, V)
        self.cols = np.asarray(sorted(columns), dtype=int)
        nu = solver.G.shape[1] // 3
        gcols = np.concatenate([self.cols + k * nu for k in range(3)])
        self.G = np.ascontiguousarray(solver.G[:, gcols])
        self.mu_r, self.mu_p = mu[real].real.copy(), mu[pos].copy()
        self.nr = len(real)
        # rows: real modes (real part), then the pairs' real and imaginary parts
        self.Vinv = np.vstack([Vinv[real].real, Vinv[pos].real, Vinv[pos].imag])
        CV = np.asarray(solver.CV)
        self.CV = np.hstack([CV[:, real].real, 2 * CV[:, pos].real, -2 * CV[:, pos].imag])
        self.V = np.hstack([V[:, real].real, 2 * V[:, pos].real, -2 * V[:, pos].imag])
        D = np.asarray(solver.D)[:, self.cols]
        self.drows = np.flatnonzero(np.any(D != 0, axis=1))
        self.D = np.ascontiguousarray(D[self.drows])
        self.n_out = solver.D.shape[0]
        self._local = threading.local()  # work arrays per thread (a map is shared by the runs of a process)

    def _work(self, n: int) -> tuple[np.ndarray, ...]:
        """Work arrays for n steps, kept between calls: a fresh multi-megabyte array costs
        its page faults on every chunk (measured on the loaded development machine: 20 ms
        to gather the inputs of 2048 steps into a new array, 1 ms into a kept one)."""
        bufs = getattr(self._local, "bufs", None)
        if bufs is None or bufs[0].shape[1] != n:
            rows = len(self.Vinv)
            bufs = (np.empty((3 * len(self.cols), n)), np.empty((self.G.shape[0], n)), np.empty((rows, n)),
                    np.empty((rows, n + 1)))
            self._local.bufs = bufs
        return bufs

    def run(self, x0: np.ndarray, U0: np.ndarray, Uh: np.ndarray, U1: np.ndarray, t0: float = 0.0):
        """Steps with inputs U0, Uh, U1 (nu x n): returns (x_end, Y (n_rec x n)), Y at the
        start of each step (as :meth:`GroundSolver.run`; ``t0``, the time of the first
        step, does not matter to an LTI vehicle)."""
        n, c, nc = U0.shape[1], self.cols, len(self.cols)
        U, GU, W, Z = self._work(n)
        for k, Uk in enumerate((U0, Uh, U1)):
            np.take(Uk, c, axis=0, out=U[k * nc:(k + 1) * nc])
        if not x0.any() and not U.any():  # at rest without input: exactly at rest
            return np.zeros_like(x0), np.zeros((self.n_out, n))
        nr, npair = self.nr, len(self.mu_p)
        np.matmul(self.G, U, out=GU)
        np.matmul(self.Vinv, GU, out=W)  # (nr + 2 npair, n) real
        z0 = self.Vinv @ x0
        Z[:, 0] = z0  # Z: modal states at the start of each step and at the end
        for i, mu in enumerate(self.mu_r):
            Z[i, 1:] = lfilter([1.0], [1.0, -mu], W[i], zi=[mu * z0[i]])[0]
        Wp = W[nr:nr + npair] + 1j * W[nr + npair:]
        zp0 = z0[nr:nr + npair] + 1j * z0[nr + npair:]
        for i, mu in enumerate(self.mu_p):
            zp = lfilter([1.0], [1.0, -mu], Wp[i], zi=[mu * zp0[i]])[0]
            Z[nr + i, 1:], Z[nr + npair + i, 1:] = zp.real, zp.imag
        Y = self.CV @ Z[:, :-1]
        if len(self.drows):
            Y[self.drows] += self.D @ U[:nc]
        return self.V @ Z[:, -1], Y


def _pairs(mu: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the real modes and of one member of each conjugate pair (the one with
    positive imaginary part); raises ValueError when the modes are not in exact pairs."""
    real = np.flatnonzero((mu.imag == 0) & np.all(V.imag == 0, axis=0))
    rest = np.setdiff1d(np.arange(len(mu)), real)
    pos = rest[mu[rest].imag > 0]
    neg = rest[mu[rest].imag < 0]
    if len(pos) != len(neg) or len(pos) + len(neg) != len(rest):
        raise ValueError("modes not in conjugate pairs")
    for i in pos:  # each partner: the conjugate eigenvalue and eigenvector
        j = neg[np.argmin(np.abs(mu[neg] - np.conj(mu[i])))]
        if mu[j] != np.conj(mu[i]) or np.any(V[:, j] != np.conj(V[:, i])):
            raise ValueError("modes not in conjugate pairs")
    return real, pos


_MAPS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def half_modal_map(solver, columns):
    """:class:`HalfModalMap` of a :class:`~maglev_ctrl.simulation.kernel.GroundSolver`
    (built once per solver and columns); any other ground phase (the compiled step of a
    nonlinear or delayed vehicle), or a solver whose modes are not in exact conjugate
    pairs, is returned as it is."""
    if not isinstance(solver, GroundSolver):
        return solver
    key = tuple(sorted(int(c) for c in columns))
    per_solver = _MAPS.setdefault(solver, {})
    if key not in per_solver:
        try:
            per_solver[key] = HalfModalMap(solver, key)
        except ValueError:
            per_solver[key] = solver
    return per_solver[key]
