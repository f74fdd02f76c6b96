"""The ground phase's RK4 map with half the work: conjugate modes evaluated once.

:class:`~maglev_ctrl.simulation.kernel.GroundSolver` runs a vehicle on rigid ground as
the exact RK4 map in the modal coordinates of its (real) state matrix,
``z+ = mu z + Vinv G u``.  The eigenvalues of a real matrix are real or come in complex
conjugate pairs with conjugate eigenvectors, and the inputs are real, so the modal
coordinates of a pair stay conjugate: the state ``x = V z`` is the sum over the real modes
plus twice the real part over one member of each pair.  :class:`HalfModalMap` evaluates
exactly that map from the solver's public matrices (``mu``, ``VB = Vinv B``, the stage
weights, ``V``, ``Vinv``, ``CV``, ``D``) in real arithmetic, with about half the products
of the full complex map:

* the modal rows are the real modes two by two (a zero row pads an odd count) and, for
  each pair, the real and imaginary part of one member, so the recursion is a set of
  independent 2x2 blocks: ``diag(mu_a, mu_b)`` for two real modes, the rotation
  ``[[Re mu, -Im mu], [Im mu, Re mu]]`` for a pair (the complex product written out);
* the run loop's inputs at the 2n + 1 half steps of n steps enter through one product
  ``(Vinv B) U`` (the rail-driven input columns; a smooth track skips it), and the RK4
  stage weights ``Vinv G = diag(c) Vinv B`` are applied block by block in the recursion;
* the recursion of all blocks runs in compiled code (:class:`BlockRecursion`, chunks of
  :data:`BlockRecursion.K` steps through CasADi's buffer interface, no argument
  conversion), or, without a compiler, as one first-order filter per mode;
* a chunk that starts at rest with zero inputs returns at once (a smooth track: the
  vehicle stays exactly at rest); a chunk with zero inputs from a state that is not at
  rest (a smooth track's run-out) is the recursion without inputs, ``z_k = mu z_k-1``,
  as one cumulative product per kind of mode (real, pair).

The results agree with the solver's to rounding (the regression reference holds to 1e-10).
"""

from __future__ import annotations

import hashlib
import sys
import threading
import weakref

import casadi as ca
import numpy as np

from . import codegen
from .kernel import GroundSolver, HalfStepInputs

__all__ = ["HalfModalMap", "half_modal_map", "BlockRecursion", "block_recursion", "request_block_recursion"]


class BlockRecursion:
    """The modal recursion of the ground phase for ``m`` independent 2x2 blocks (state rows
    ``2b, 2b + 1``), as a compiled CasADi function of :data:`K` steps; all coefficients are
    runtime data, so one compiled function serves every vehicle with the same number of
    blocks.

    Step k reads ``p_2k`` (carried), ``p_2k+1`` and ``p_2k+2`` (the modal image of the
    inputs at the step's start, middle and end) and computes
    ``z_k+1 = Mu z_k + C0 p_2k + Ch p_2k+1 + C1 p_2k+2``, each matrix block diagonal.  The
    carried state is ``s_k = (z_k, p_2k)`` (4m values) and the per-step input
    ``q_k = (p_2k+1, p_2k+2)``, so the rows of the half-step samples ``p_1 ... p_2n``
    (C order) are the inputs of the steps without a copy."""

    K = 64  # steps per compiled call (a shorter call is padded with zero inputs)

    def __init__(self, m: int, fun: ca.Function):
        self.m, self.fun = int(m), fun
        self._local = threading.local()  # a CasADi buffer and padding arrays per thread

    @staticmethod
    def function(m: int, K: int) -> ca.Function:
        """The CasADi function ``(s0 (4m), Q (4m x K), C (16m)) -> S (4m x K)``, S the carried
        states after each step; C holds the blocks of Mu, C0, Ch, C1 (4m values each,
        block b's ``(c11, c12, c21, c22)`` at ``4b``).

        One 2x2 block's update is a small function mapped over the m blocks (a loop in the
        generated code, whose size does not grow with m), and the K steps are a chain of
        calls that all read the one C (a ``mapaccum`` would first copy C for every step:
        16 m K values per call).  Against one unrolled step chained by ``mapaccum``: the
        same values bit for bit (the same products and sums in the same order), 0.14
        against 1.0 s of gcc time and 49 against 66-70 us per 64 steps for 73 blocks."""
        n = 2 * m
        s, q, c = ca.MX.sym("s", 4 * m), ca.MX.sym("q", 4 * m), ca.MX.sym("c", 16 * m)
        pair = lambda v: ca.reshape(v, 2, m)  # column b: rows 2b, 2b + 1
        quad = lambda k: ca.reshape(c[4 * m * k:4 * m * (k + 1)], 4, m)  # column b: block b of matrix k
        Z = _block_update().map(m, "serial")(pair(s[:n]), pair(s[n:]), pair(q[:n]), pair(q[n:]),
                                              *(quad(k) for k in range(4))) if m else ca.MX(2, 0)  # m = 0: no state
        step = ca.Function("ground_block_step", [s, q, c], [ca.vertcat(ca.vec(Z), q[n:])])
        S0, Q, C = ca.MX.sym("s0", 4 * m), ca.MX.sym("Q", 4 * m, K), ca.MX.sym("C", 16 * m)
        S, carried = [], S0
        for col in ca.horzsplit(Q):
            carried = step(carried, col, C)
            S.append(carried)
        return ca.Function(f"ground_blocks_{m}_{K}", [S0, Q, C], [ca.horzcat(*S)], ["s0", "Q", "C"], ["S"])

    def _buffers(self):
        got = getattr(self._local, "got", None)
        if got is None:
            buf, ev = self.fun.buffer()
            got = self._local.got = (buf, ev, np.zeros((self.K, 4 * self.m)), np.zeros((self.K, 4 * self.m)))
        return got

    def run(self, coeffs: np.ndarray, S: np.ndarray, Q: np.ndarray) -> None:
        """Steps with inputs ``Q`` (n x 4m, C order): row 0 of ``S`` ((n + 1) x 4m, C order)
        holds the carried state at the start, rows 1..n receive it after each step."""
        buf, ev, qpad, spad = self._buffers()
        K, n = self.K, Q.shape[0]
        buf.set_arg(2, memoryview(coeffs))
        for j in range(0, n, K):
            k = min(K, n - j)
            buf.set_arg(0, memoryview(S[j]))
            if k == K:  # whole chunks read and write the caller's arrays in place (column-major 4m x K)
                buf.set_arg(1, memoryview(Q[j:j + K]))
                buf.set_res(0, memoryview(S[j + 1:j + 1 + K]))
            else:
                qpad[:k], qpad[k:] = Q[j:], 0.0
                buf.set_arg(1, memoryview(qpad))
                buf.set_res(0, memoryview(spad))
            ev()
            if k < K:
                S[j + 1:] = spad[:k]


def _block_update() -> ca.Function:
    """One block's ``z+ = Mu z + (C0 p_2k + Ch p_2k+1 + C1 p_2k+2)`` (2 values each, the
    blocks' 4 coefficients ``(c11, c12, c21, c22)``)."""
    z, p, ph, p1 = (ca.SX.sym(x, 2) for x in ("z", "p", "ph", "p1"))
    cm, c0, ch, c1 = (ca.SX.sym(x, 4) for x in ("cm", "c0", "ch", "c1"))

    def times(cc, v):
        return ca.vertcat(cc[0] * v[0] + cc[1] * v[1], cc[2] * v[0] + cc[3] * v[1])

    zz = times(cm, z) + (times(c0, p) + times(ch, ph) + times(c1, p1))
    return ca.Function("ground_block", [z, p, ph, p1, cm, c0, ch, c1], [zz])


_RECURSIONS: dict = {}  # m -> BlockRecursion, None, or the codegen.Build under way
_RECURSIONS_LOCK = threading.Lock()


def request_block_recursion(m: int, compiled: bool | None = None) -> None:
    """Start building the recursion :func:`block_recursion` gives for ``m`` blocks and return
    at once (its compiler runs in the background, see
    :func:`maglev_ctrl.simulation.codegen.request`)."""
    if _wanted(compiled):
        with _RECURSIONS_LOCK:
            if m not in _RECURSIONS:
                _RECURSIONS[m] = _request(m)


def block_recursion(m: int, compiled: bool | None = None) -> BlockRecursion | None:
    """The compiled :class:`BlockRecursion` of ``m`` blocks (built once per process and
    kept in the compiled-code cache), or None when compiled code is not wanted
    (``compiled=False``) or not available (no compiler: CasADi's virtual machine would be
    slower than a NumPy filter).  Waits for a build :func:`request_block_recursion` started."""
    if not _wanted(compiled):
        return None
    with _RECURSIONS_LOCK:
        got = _RECURSIONS.get(m)
        if got is None and m not in _RECURSIONS:
            got = _request(m)
        if isinstance(got, codegen.Build):
            done = got.result()
            got = None if done is got.fun else BlockRecursion(m, done)
        _RECURSIONS[m] = got
        return got


def _wanted(compiled: bool | None) -> bool:
    return codegen.compiler_available() is not None if compiled is None else bool(compiled)


def _request(m: int) -> codegen.Build:
    K = BlockRecursion.K
    fun = BlockRecursion.function(m, K)
    h = hashlib.sha256(fun.serialize().encode())
    h.update(f"{ca.__version__}|{sys.platform}|{sys.implementation.cache_tag}".encode())
    name = f"maglev_ground_{h.hexdigest()[:16]}_{m}_{K}"
    return codegen.request(fun, name, f"ground-phase recursion of {m} 2x2 blocks")


class HalfModalMap(HalfStepInputs):
    """The map of a :class:`~maglev_ctrl.simulation.kernel.GroundSolver` ``solver`` (same
    ``run`` and ``run_half_steps`` signatures); ``columns`` are the input columns that can
    be non-zero; ``compiled`` as for the compiled kernel (None: when a C compiler is
    available).

    :meth:`run_half_steps` (the run loop's call) takes the 2n + 1 half-step inputs once,
    only the rows of ``columns`` (:attr:`input_rows`; the rail inputs, the others are zero:
    a product without the zero rows, 20 % cheaper for the 3D vehicle's 112 of 128 inputs):
    their modal image ``P = (Vinv B) U`` is one product, and the stage weights of
    :attr:`GroundSolver.stage_weights <maglev_ctrl.simulation.kernel.GroundSolver>` are
    applied inside the recursion.  :meth:`run` accepts any three input sequences."""

    rest_is_exact = True  # the solver's linear map

    def __init__(self, solver, columns, compiled: bool | None = None) -> None:
        mu, V, Vinv = np.asarray(solver.mu), np.asarray(solver.V), np.asarray(solver.Vinv)
        real, pos = _pairs(mu, V)
        self.cols = np.asarray(sorted(columns), dtype=int)
        nr, npair, nx = len(real), len(pos), len(mu)
        self.nr, self.n_pairs = nr, npair
        self.p0 = nr + nr % 2  # first row of the pairs (a zero row pads an odd number of real modes)
        self.nz = nz = self.p0 + 2 * npair
        self.Vinv = _rows(Vinv, real, pos, self.p0)
        self.CV = _columns(np.asarray(solver.CV), real, pos, self.p0)
        self.V = _columns(V, real, pos, self.p0)
        self.input_rows = self.cols
        # (n_cols, nz): P^T = U^T (Vinv B)^T over the rail columns (U: those rows only)
        self.Bt = np.ascontiguousarray(_rows(np.asarray(solver.VB), real, pos, self.p0)[:, self.cols].T)
        self.mu_r, self.mu_p = np.r_[mu[real].real, np.zeros(nr % 2)], mu[pos].copy()
        pad = np.zeros(nr % 2)
        stages = [_block_coefficients(np.r_[w[real].real, pad], w[pos]) for w in solver.stage_weights]
        self.stages = [c.reshape(-1, 4) for c in stages]
        mu_c = _block_coefficients(self.mu_r, self.mu_p)
        self.coeffs = np.concatenate([mu_c, *stages])  # Mu, C0, Ch, C1
        one = _block_coefficients(np.ones(self.p0), np.ones(npair, complex))
        self.coeffs_w = np.concatenate([mu_c, np.zeros_like(mu_c), one, np.zeros_like(mu_c)])  # z+ = Mu z + w
        self._blocks, self._compiled, self._recursion = nz // 2, compiled, False
        request_block_recursion(self._blocks, compiled)  # compiled in the background until first needed
        D = np.asarray(solver.D)
        self.drows = np.flatnonzero(np.any(D[:, self.cols] != 0, axis=1))
        self.dpos = np.flatnonzero(np.any(D[np.ix_(self.drows, self.cols)] != 0, axis=0))  # among cols
        self.dcols = self.cols[self.dpos]
        self.D = np.ascontiguousarray(D[np.ix_(self.drows, self.dcols)])
        self.n_out = D.shape[0]
        self._local = threading.local()  # work arrays per thread (a map is shared by the runs of a process)

    @property
    def recursion(self) -> BlockRecursion | None:
        """The compiled recursion (:func:`block_recursion`; the first use waits for its
        build), or None without compiled code."""
        if self._recursion is False:
            self._recursion = block_recursion(self._blocks, self._compiled)
        return self._recursion

    def wait_built(self) -> None:
        _ = self.recursion  # the first use waits for the build

    def _work(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Work arrays for n steps (leading rows of arrays kept between calls and grown
        when needed): a fresh multi-megabyte array costs its page faults on every chunk
        (measured on the loaded development machine: 20 ms to gather the inputs of 2048
        steps into a new array, 1 ms into a kept one)."""
        bufs = getattr(self._local, "bufs", None)
        if bufs is None or bufs[1].shape[0] < n + 1:
            bufs = self._local.bufs = (np.empty((2 * n + 1, self.nz)), np.empty((n + 1, 2 * self.nz)))
        return bufs[0][:2 * n + 1], bufs[1][:n + 1]

    def _free(self, x0: np.ndarray, n: int) -> np.ndarray:
        """The modal states of n steps without input from x0 ((n + 1) x nz, row k after k
        steps): with zero inputs the recursion is ``z_k+1 = mu z_k``, each real mode a
        product by its mu and each pair's member one complex product (the 2x2 block's
        four products and two sums, in the same roundings), so one cumulative product
        per kind gives the recursion's numbers without its input rows (the base case's
        smooth run-out of 1563 steps, the map with its outputs: 2.2-2.5 against 3.6-3.8 ms
        CPU in the run)."""
        Z = getattr(self._local, "free", None)
        if Z is None or Z.shape[0] < n + 1:
            Z = self._local.free = np.empty((n + 1, self.nz))
        Z = Z[:n + 1]
        Z[0] = self.Vinv @ x0
        real, pairs = Z[:, :self.p0], Z[:, self.p0:].view(complex)
        real[1:], pairs[1:] = self.mu_r, self.mu_p
        np.multiply.accumulate(real, axis=0, out=real)
        np.multiply.accumulate(pairs, axis=0, out=pairs)
        return Z

    def run_half_steps(self, x0: np.ndarray, U: np.ndarray, t0: float = 0.0):
        """n steps with the inputs at the 2n + 1 half steps (U: the rows :attr:`input_rows`
        of the inputs x (2n + 1)): returns (x_end, Y (n_rec x n)), Y at the start of each step."""
        n = (U.shape[1] - 1) // 2
        driven = U.any()  # a smooth track gives zero inputs
        if not driven and not x0.any():  # at rest without input: exactly at rest
            return np.zeros_like(x0), np.zeros((self.n_out, n))
        if not driven:
            return self._outputs(self._free(x0, n), None)
        Pt, S = self._work(n)
        np.matmul(U.T, self.Bt, out=Pt)  # row j: the modal image of the inputs at half step j
        S[0, :self.nz], S[0, self.nz:] = self.Vinv @ x0, Pt[0]
        Q = Pt[1:].reshape(n, 2 * self.nz)  # row k: (p_2k+1, p_2k+2)
        if self.recursion is not None:
            self.recursion.run(self.coeffs, S, Q)
        else:
            c0, ch, c1 = self.stages
            W = _apply(c0, Pt[0:-1:2]) + _apply(ch, Pt[1::2]) + _apply(c1, Pt[2::2])
            self._filter(W, S)
        return self._outputs(S, U[self.dpos, 0:-1:2])

    def run(self, x0: np.ndarray, U0: np.ndarray, Uh: np.ndarray, U1: np.ndarray, t0: float = 0.0):
        """Steps with inputs U0, Uh, U1 (nu x n): returns (x_end, Y (n_rec x n)), Y at the
        start of each step (as :meth:`GroundSolver.run`; ``t0``, the time of the first
        step, does not matter to an LTI vehicle)."""
        n = U0.shape[1]
        c0, ch, c1 = self.stages
        cols = self.cols
        W = _apply(c0, U0[cols].T @ self.Bt) + _apply(ch, Uh[cols].T @ self.Bt) + _apply(c1, U1[cols].T @ self.Bt)
        _, S = self._work(n)
        S[0, :self.nz], S[0, self.nz:] = self.Vinv @ x0, 0.0
        if self.recursion is not None:
            self.recursion.run(self.coeffs_w, S, np.hstack([W, np.zeros_like(W)]))
        else:
            self._filter(W, S)
        return self._outputs(S, U0[self.dcols])

    def _outputs(self, S: np.ndarray, Ud: np.ndarray | None):
        """x_end and Y from the carried states S and the inputs the feed-through reads
        (None: all zero, no feed-through)."""
        n, nz = S.shape[0] - 1, self.nz
        Y = self.CV @ S[:n, :nz].T
        if len(self.drows) and Ud is not None:
            Y[self.drows] += self.D @ Ud
        return self.V @ S[n, :nz], Y

    def _filter(self, W: np.ndarray, S: np.ndarray) -> None:
        """The recursion ``z+ = mu z + w`` (W: n x nz) without compiled code: a first-order
        filter per real mode and one complex one per pair, into ``S[1:, :nz]``."""
        from scipy.signal import lfilter  # (imported on use: see analysis.code_checks.filters)

        z0, p0 = S[0, :self.nz], self.p0
        for i, mu in enumerate(self.mu_r[:self.nr]):
            S[1:, i] = lfilter([1.0], [1.0, -mu], W[:, i], zi=[mu * z0[i]])[0]
        S[1:, self.nr:p0] = 0.0
        for i, mu in enumerate(self.mu_p):
            r = p0 + 2 * i
            zp = lfilter([1.0], [1.0, -mu], W[:, r] + 1j * W[:, r + 1], zi=[mu * (z0[r] + 1j * z0[r + 1])])[0]
            S[1:, r], S[1:, r + 1] = zp.real, zp.imag


def _apply(c: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Block-diagonal coefficients ``c`` (m x 4) times every row of X (n x 2m)."""
    a, b = X[:, 0::2], X[:, 1::2]
    out = np.empty(X.shape)
    out[:, 0::2], out[:, 1::2] = c[:, 0] * a + c[:, 1] * b, c[:, 2] * a + c[:, 3] * b
    return out


def _rows(M: np.ndarray, real: np.ndarray, pos: np.ndarray, p0: int) -> np.ndarray:
    """The map's modal rows of a matrix with a row per mode: the real modes, a zero row
    padding an odd count, then each pair member's real and imaginary part."""
    out = np.zeros((p0 + 2 * len(pos), M.shape[1]))
    out[:len(real)], out[p0::2], out[p0 + 1::2] = M[real].real, M[pos].real, M[pos].imag
    return out


def _columns(M: np.ndarray, real: np.ndarray, pos: np.ndarray, p0: int) -> np.ndarray:
    """The real matrix that maps the map's modal rows to ``M @ z`` (z the full complex
    modal state with conjugate pairs): real modes as they are, a pair member's real and
    imaginary part with ``2 Re M`` and ``-2 Im M`` (``2 Re(M_i z_i)``)."""
    out = np.zeros((M.shape[0], p0 + 2 * len(pos)))
    out[:, :len(real)] = M[:, real].real
    out[:, p0::2], out[:, p0 + 1::2] = 2 * M[:, pos].real, -2 * M[:, pos].imag
    return out


def _block_coefficients(w_r: np.ndarray, w_p: np.ndarray) -> np.ndarray:
    """(c11, c12, c21, c22) of every 2x2 block of a diagonal modal weight: two real modes
    (``w_r``, even length), then one block per pair (``w_p``, the complex product)."""
    c = np.zeros((len(w_r) // 2 + len(w_p), 4))
    nb = len(w_r) // 2
    c[:nb, 0], c[:nb, 3] = w_r[0::2], w_r[1::2]
    c[nb:, 0], c[nb:, 1], c[nb:, 2], c[nb:, 3] = w_p.real, -w_p.imag, w_p.imag, w_p.real
    return c.ravel()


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
    (built once per solver and columns, compiled as the solver's ``compiled`` says); any
    other ground phase (the compiled step of a nonlinear or delayed vehicle), or a solver
    whose modes are not in exact conjugate pairs, is returned as it is."""
    if not isinstance(solver, GroundSolver):
        return solver
    key = tuple(sorted(int(c) for c in columns))
    per_solver = _MAPS.setdefault(solver, {})
    if key not in per_solver:
        try:
            per_solver[key] = HalfModalMap(solver, key, solver.compiled)
        except ValueError:
            per_solver[key] = solver
    return per_solver[key]
