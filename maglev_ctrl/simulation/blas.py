"""One BLAS thread for a run's small dense products.

The products of a run are small (the 146-state vehicle: 146 x 146 eigenproblems, 146 x 384
times 384 x 2048 input maps), far too small for OpenBLAS's threads to pay: on the 2-core
development machine the vehicle's eigenvalues take 3 ms on one thread and 12 ms on two
when it is quiet, and with other work on the machine the spinning threads made a whole
base-case run 5x slower (3.1 s against 0.56 s).  :func:`single_blas_thread` limits every
BLAS library loaded in the process to one thread for the duration of a block and restores
the previous setting afterwards (through ``threadpoolctl``; without it, a block that
changes nothing).
"""

from __future__ import annotations

from contextlib import nullcontext
from typing import Any, ContextManager

__all__ = ["single_blas_thread"]

_CONTROLLER: list[Any] = []


def single_blas_thread() -> ContextManager:
    """A context manager: BLAS on one thread inside the block (NumPy's and SciPy's
    libraries, each its own OpenBLAS in the wheels)."""
    if not _CONTROLLER:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - threadpoolctl is a dependency
            return nullcontext()
        # the controller knows the libraries loaded when it is made: SciPy's BLAS is loaded
        # with scipy.linalg, which a run may import only later (its expm, its solves); left
        # out, each of its calls ran two threads, whose spinning then took the other core
        # (in a sweep: the other worker's)
        import scipy.linalg  # noqa: F401
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1, user_api="blas")
