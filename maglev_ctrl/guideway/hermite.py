"""The irregularity's fast evaluator in compiled code: quintic Hermite interpolation of the
FFT grids (:meth:`~maglev_ctrl.guideway.irregularity.IrregularityProfile.evaluate_many`).

A profile channel's grid holds ``d^r w/dx^r`` (r = 0..4) at ``x_j = j h``, ``j = 0..M-1``
(one period).  A value of order ``o`` at ``x`` (already in ``[0, period)``) is

    u = x / h,  j = floor(u) mod M,  t = u - floor(u),  j1 = (j + 1) mod M,
    value = H0 g[o, j] + H3 g[o, j1] + H1 g[o+1, j] + H4 g[o+1, j1] + H2 g[o+2, j] + H5 g[o+2, j1]

with the quintic Hermite basis ``H0..H5`` of ``t`` (``H1, H4`` times h, ``H2, H5`` times
h^2).  :class:`CompiledHermite` is that formula, term for term in the same order as the
NumPy evaluator (so the values agree bit for bit), as a CasADi function of :data:`POINTS`
points whose grid arguments are read through CasADi's buffer interface (the multi-megabyte
grids are not copied); one function per list of channel orders and grid size M, compiled
through the verified cache of :mod:`maglev_ctrl.simulation.codegen`.  It is used whenever
a C compiler is available, whatever a run's ``compiled`` choice for its kernel (the values
do not depend on it).
"""

from __future__ import annotations

import hashlib
import sys
import threading
from pathlib import Path

import casadi as ca
import numpy as np

from ..simulation import codegen

__all__ = ["CompiledHermite", "compiled_hermite", "request_hermite", "quintic_basis", "POINTS"]

POINTS = 2048  # points per compiled call (a shorter call is padded)


def quintic_basis(t, h):
    """The quintic Hermite basis ``H0..H5`` at ``t`` in [0, 1) of an interval of length
    ``h`` (``H1, H4`` times h, ``H2, H5`` times h^2): the one definition of the NumPy
    evaluator and of the compiled one (NumPy arrays or CasADi symbols, the same operations
    in the same order, so both give the same values bit for bit)."""
    t2 = t * t
    t3 = t2 * t
    t4 = t3 * t
    t5 = t4 * t
    H0 = 1 - 10 * t3 + 15 * t4 - 6 * t5
    H1 = h * (t - 6 * t3 + 8 * t4 - 3 * t5)
    H2 = h * h * (0.5 * t2 - 1.5 * t3 + 1.5 * t4 - 0.5 * t5)
    H3 = 1 - H0
    H4 = h * (-4 * t3 + 7 * t4 - 3 * t5)
    H5 = h * h * (0.5 * t3 - t4 + 0.5 * t5)
    return H0, H1, H2, H3, H4, H5


class CompiledHermite:
    """Values of orders ``0..tops[c]`` of every channel c at the same points, from the
    channels' (5, M) grids; see the module text."""

    def __init__(self, tops: tuple[int, ...], M: int, fun: ca.Function):
        self.tops, self.M, self.fun = tuple(tops), int(M), fun
        self.n_out = sum(n + 1 for n in self.tops)
        self._local = threading.local()  # a CasADi buffer and padding arrays per thread

    @staticmethod
    def function(tops: tuple[int, ...], M: int, K: int) -> ca.Function:
        """``(x (K), h, g_0 (5M), g_1, ...) -> (v_0, v_1, ...)``: one output (K) per channel
        and order, channel by channel; ``g_c`` the channel's grid row by row."""
        x, h = ca.MX.sym("x", K), ca.MX.sym("h")
        grids = [ca.MX.sym(f"g{c}", 5 * M) for c in range(len(tops))]
        u = x / h
        jf = ca.floor(u)
        t = u - jf
        j = jf - M * (jf >= M)  # j mod M (j = M when the position rounds up to the period)
        j1 = j + 1
        j1 = j1 - M * (j1 >= M)
        H0, H1, H2, H3, H4, H5 = quintic_basis(t, h)
        rows = max(tops) + 3
        ja, jb = [j + r * M for r in range(rows)], [j1 + r * M for r in range(rows)]  # row r of a grid
        outs = []
        for g, n in zip(grids, tops):
            a = [g[ja[r]] for r in range(n + 3)]
            b = [g[jb[r]] for r in range(n + 3)]
            for o in range(n + 1):
                outs.append(H0 * a[o] + H3 * b[o] + H1 * a[o + 1] + H4 * b[o + 1] + H2 * a[o + 2] + H5 * b[o + 2])
        name = "hermite_" + "".join(map(str, tops)) + f"_{M}_{K}"
        return ca.Function(name, [x, h, *grids], outs)

    def _buffers(self):
        got = getattr(self._local, "got", None)
        if got is None:
            buf, ev = self.fun.buffer()
            got = self._local.got = (buf, ev, np.zeros(POINTS), np.zeros((self.n_out, POINTS)), np.zeros(1))
        return got

    def evaluate(self, x: np.ndarray, grids: list[np.ndarray], h: float) -> np.ndarray:
        """(n_out, len(x)) values at the points ``x`` (1-D, in ``[0, period)``) from the
        channels' (5, M) C-ordered grids, grid spacing ``h``."""
        buf, ev, xpad, opad, hv = self._buffers()
        x = np.ascontiguousarray(x, dtype=float)
        N, K = x.size, POINTS
        out = np.empty((self.n_out, N))
        hv[0] = h
        buf.set_arg(1, memoryview(hv))
        flat = [np.ascontiguousarray(g, dtype=float).reshape(-1) for g in grids]
        for c, g in enumerate(flat):
            if g.size != 5 * self.M:
                raise ValueError(f"grid {c} has {g.size} values; expected 5 x {self.M}")
            buf.set_arg(2 + c, memoryview(g))
        for i in range(0, N, K):
            k = min(K, N - i)
            if k == K:
                buf.set_arg(0, memoryview(x[i:i + K]))
                for r in range(self.n_out):
                    buf.set_res(r, memoryview(out[r, i:i + K]))
            else:
                xpad[:k], xpad[k:] = x[i:], 0.0
                buf.set_arg(0, memoryview(xpad))
                for r in range(self.n_out):
                    buf.set_res(r, memoryview(opad[r]))
            ev()
            if k < K:
                out[:, i:] = opad[:, :k]
        return out


_FUNCTIONS: dict = {}  # (tops, M) -> CompiledHermite, None, or the codegen.Build under way
_LOCK = threading.Lock()


def _key(tops, M) -> tuple[tuple[int, ...], int]:
    return tuple(int(n) for n in tops), int(M)


def request_hermite(tops: tuple[int, ...], M: int) -> None:
    """Start building the evaluator :func:`compiled_hermite` gives for ``(tops, M)`` and
    return at once (its compiler runs in the background, see
    :func:`maglev_ctrl.simulation.codegen.request`)."""
    key = _key(tops, M)
    with _LOCK:
        if key not in _FUNCTIONS:
            _FUNCTIONS[key] = _request(*key)


def compiled_hermite(tops: tuple[int, ...], M: int) -> CompiledHermite | None:
    """The compiled evaluator of channels with highest orders ``tops`` on grids of M points
    (built once per process and kept in the compiled-code cache), or None without a C
    compiler (or with ``MAGLEV_CTRL_NO_COMPILE`` set): the NumPy evaluator is then faster
    than CasADi's virtual machine.  Waits for a build :func:`request_hermite` started."""
    key = _key(tops, M)
    got = _FUNCTIONS.get(key, False)
    if got is None or isinstance(got, CompiledHermite):
        return got
    with _LOCK:
        got = _FUNCTIONS.get(key, False)
        if got is False:
            got = _request(*key)
        if isinstance(got, codegen.Build):
            done = got.result()
            got = None if done is got.fun else CompiledHermite(key[0], key[1], done)
        _FUNCTIONS[key] = got
        return got


def _request(tops: tuple[int, ...], M: int) -> codegen.Build | None:
    if codegen.compiler_available() is None:
        return None
    fun = CompiledHermite.function(tops, M, POINTS)
    # the function is this module's formula for (tops, M, POINTS): its source text names it
    # exactly (cheaper than serialising the graph of a function with 5 M-long arguments)
    h = hashlib.sha256(Path(__file__).read_bytes())
    h.update(f"{fun.name()}|{ca.__version__}|{sys.platform}|{sys.implementation.cache_tag}".encode())
    # for this processor (its vector instructions), without fused multiply-adds: the values
    # stay those of the NumPy evaluator bit for bit
    return codegen.request(fun, f"maglev_{fun.name()}_{h.hexdigest()[:16]}",
                           f"irregularity evaluation, channel orders {tops}", native=True, fused=False)
