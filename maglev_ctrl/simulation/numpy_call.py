"""Calling a CasADi function with NumPy arrays into NumPy arrays, without DM conversions.

A plain call ``f(a, b, ...)`` of a :class:`casadi.Function` with NumPy arguments converts
every argument to a ``DM`` and returns ``DM`` results, which ``.full()`` converts back
through Python lists of floats: for the coupled kernel's 128-step chunk of the base case
(three 128 x 128 input blocks, 105 x 128 and 60 x 128 outputs) those conversions took
about as long as the compiled steps themselves.  :class:`NumpyCall` goes through the
function's buffer interface instead: the inputs are read in place (column-major, copied
only when a view is not contiguous in that order) and the outputs are written straight
into fresh NumPy arrays.  The numbers are those of the plain call (the same compiled code
on the same inputs).  A function with a sparse input or output keeps the plain call.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

__all__ = ["NumpyCall", "numpy_call"]


class NumpyCall:
    """``NumpyCall(f)(*arrays)`` is ``tuple(r.full() for r in f(*arrays))`` for a CasADi
    function ``f`` with dense inputs and outputs (see the module text); thread-safe (one
    buffer per thread)."""

    def __init__(self, fun: Any):
        self.fun = fun
        self.n_in, self.n_out = fun.n_in(), fun.n_out()
        self.sizes_in = [int(fun.nnz_in(i)) for i in range(self.n_in)]
        self.shapes_out = [tuple(fun.size_out(i)) for i in range(self.n_out)]
        self.dense = all(fun.sparsity_in(i).is_dense() for i in range(self.n_in)) and \
            all(fun.sparsity_out(i).is_dense() for i in range(self.n_out))
        self._local = threading.local()

    def __call__(self, *args: Any) -> tuple[np.ndarray, ...]:
        if not self.dense:
            return tuple(r.full() for r in self.fun.call(list(args)))
        if len(args) != self.n_in:
            raise ValueError(f"{self.fun.name()}: {len(args)} arguments; expected {self.n_in}")
        buf = getattr(self._local, "buffer", None)
        if buf is None:
            buf = self._local.buffer = self.fun.buffer()
        fb, run = buf
        ins = [np.asarray(a, dtype=float).ravel(order="F") for a in args]  # kept alive until run() returns
        for i, (a, n) in enumerate(zip(ins, self.sizes_in)):
            if a.size != n:
                raise ValueError(f"{self.fun.name()}: argument {self.fun.name_in(i)} has {a.size} values; "
                                 f"expected {n} ({self.fun.size_in(i)})")
            fb.set_arg(i, memoryview(a))
        outs = [np.empty(r * c) for r, c in self.shapes_out]
        for i, o in enumerate(outs):
            fb.set_res(i, memoryview(o))
        run()
        if fb.ret() != 0:
            raise RuntimeError(f"{self.fun.name()}: evaluation failed (return code {fb.ret()})")
        return tuple(o.reshape(shape, order="F") for o, shape in zip(outs, self.shapes_out))


_CALLS: dict[int, tuple[Any, NumpyCall]] = {}  # id of the function -> (the function, its call)
_CALLS_LOCK = threading.Lock()


def numpy_call(fun: Any) -> NumpyCall:
    """The :class:`NumpyCall` of ``fun``, made once per function object in a process (its
    per-thread buffers are reused by every run; the entry keeps the function alive, as the
    cache of compiled kernels does)."""
    with _CALLS_LOCK:
        hit = _CALLS.get(id(fun))
        if hit is None or hit[0] is not fun:
            hit = _CALLS[id(fun)] = (fun, NumpyCall(fun))
        return hit[1]
