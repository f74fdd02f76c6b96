"""The redesign's linear models as exact CasADi functions of the controller constants.

The UTM controller of every loop (Eqs. 27-28) enters a linear model through four things
only, :func:`~maglev_ctrl.vehicle.model.controller_matrices`: the observer matrices
``A_s``, ``L_s``, the voltage vector ``c`` and ``k1``.  With every loop broken at its
voltage (loop gain 0) the observer rows of ``A`` and ``B`` are ``A_s xhat + L_s m`` (``m``:
the two signals the observer reads, gap'' and gap) and the controller-voltage output row
is ``k1 m_acc + c . xhat``; nothing else depends on the controller.  The loops closed again
through the loop delay's Pade filter (:class:`~maglev_ctrl.analysis.delay.DelayedModel`;
a delay of 0 closes them directly) are therefore exactly affine in the entries ``kappa``
of ``(A_s, L_s, c, k1)``::

    M(theta) = M(kappa_0) + sum_j (kappa_j(theta) - kappa_0j) dM_j     (M = A, B, C, D)

with ``dM_j`` the exact change of ``M`` per unit of entry ``j`` and ``kappa(theta)`` the
controller matrices of the constants ``theta`` (any of k1..k5, T1..T5, V1..V3) as CasADi
expressions.  The gains enter ``kappa`` linearly, the observer constants do not; the
derivatives with respect to either are exact (chain rule through CasADi).

:class:`ControllerFamily` does this for any model with the vehicle models' names and
``linearize(loop_gain)`` (a :class:`~maglev_ctrl.vehicle.model.VehicleModel` or a
:class:`~maglev_ctrl.analysis.coupled.CoupledLinearModel`): the matrices are built once
per model, the constants are the symbols.
"""

from __future__ import annotations

from typing import Sequence

import casadi as ca
import numpy as np

from ..analysis.delay import DelayedModel
from ..config.params import ParameterError, Params
from ..vehicle.model import CONTROLLER_CONSTANTS, OBSERVER_ORDER, controller_matrices, controller_vector

__all__ = ["GAINS", "OBSERVER_CONSTANTS", "CONSTANTS", "ControllerFamily", "controller_vector"]

CONSTANTS = CONTROLLER_CONSTANTS  # k1..k5, then T1..T5, V1..V3
GAINS = CONSTANTS[:5]
OBSERVER_CONSTANTS = CONSTANTS[5:]
_N = OBSERVER_ORDER


def _unpack(kappa: np.ndarray):
    n = _N * _N
    return (kappa[:n].reshape(_N, _N), kappa[n:n + 2 * _N].reshape(_N, 2), kappa[n + 2 * _N:n + 3 * _N],
            float(kappa[-1]))


class _OpenLoops:
    """``model`` with every loop broken at its voltage and the controller ``kappa`` in
    place of the model's own: ``linearize(0)`` only (what DelayedModel reads)."""

    def __init__(self, family: "ControllerFamily", kappa: np.ndarray):
        self.f, self.kappa = family, kappa
        base = family.model
        self.kind, self.params = base.kind, family.params
        self.state_names, self.input_names, self.output_names = base.state_names, base.input_names, base.output_names
        self.n_loops = base.n_loops

    def loop_names(self):
        return self.f.model.loop_names()

    def index(self, names, where: str = "outputs"):
        return self.f.model.index(names, where)

    def linearize(self, loop_gain=0.0):
        if np.any(np.asarray(loop_gain) != 0):
            raise ValueError("internal error: the substituted open-loop model is defined at loop gain 0 only")
        A_s, L_s, c, k1 = _unpack(self.kappa)
        A, B, C, D = (M.copy() for M in self.f.open)
        for obs, ic, (ma, mb) in zip(self.f.obs, self.f.ic, self.f.meas):
            A[obs] = L_s @ ma
            A[np.ix_(obs, obs)] += A_s
            B[obs] = L_s @ mb
            C[ic] = k1 * ma[0]
            C[ic, obs] += c
            D[ic] = k1 * mb[0]
        return A, B, C, D


class ControllerFamily:
    """The linear model ``model`` (loops closed at ``loop_gain``, the loop delay of
    ``params`` as its Pade filter) as an exact function of the controller constants
    ``free`` (names among :data:`CONSTANTS`); the other constants keep their values in
    ``params`` (default the model's)."""

    def __init__(self, model, free: Sequence[str], params: Params | None = None, loop_gain: float = 1.0):
        bad = [n for n in free if n not in CONSTANTS]
        if bad or len(set(free)) != len(free):
            raise ParameterError(f"redesign: design variables {','.join(free)}; expected distinct names among "
                                 f"{','.join(CONSTANTS)}")
        self.model, self.free = model, tuple(free)
        self.params = model.params if params is None else params
        self.tau = float(self.params["controller.loop_delay_s"])
        self.order = int(self.params["controller.loop_delay_pade_order"])
        th = ca.SX.sym("theta", len(self.free))
        kap = controller_vector(self.params, {n: th[i] for i, n in enumerate(self.free)})
        self.kappa0 = controller_vector(self.params)
        dep = np.array(ca.DM(ca.jacobian(kap, th).sparsity(), 1)).any(axis=1)
        self.entries = np.flatnonzero(dep)  # the entries of kappa that the free constants move
        self._kappa = ca.Function("kappa", [th], [kap[self.entries.tolist()]])
        self._extract()
        self.base = self.matrices_at(self.kappa0, loop_gain)
        self.dM = []
        for j in self.entries:  # exact: the matrices are affine in kappa
            h = max(abs(self.kappa0[j]), 1.0)
            k = self.kappa0.copy()
            k[j] += h
            self.dM.append(tuple((M1 - M0) / h for M1, M0 in zip(self.matrices_at(k, loop_gain), self.base)))
        self.state_names = DelayedModel(_OpenLoops(self, self.kappa0), self.tau, self.order).state_names

    def _extract(self) -> None:
        """The observer's measured signals of every loop from the model at loop gain 0,
        checked to reproduce the model's observer and controller-voltage rows."""
        m = self.model
        A_s, L_s, c, k1 = controller_matrices(self.params)
        self.open = tuple(np.asarray(M, float) for M in m.linearize(0.0))
        A, B, C, D = self.open
        Lp = np.linalg.pinv(L_s)
        self.obs, self.ic, self.meas = [], [], []
        for lp in m.loop_names():
            obs = m.index([f"{lp}.obs{i + 1}" for i in range(_N)], "states")
            ic = m.index(f"{lp}.voltage_ctrl", "outputs")[0]
            Ra = A[obs].copy()
            Ra[:, obs] -= A_s
            ma, mb = Lp @ Ra, Lp @ B[obs]
            self.obs.append(obs), self.ic.append(ic), self.meas.append((ma, mb))
        rebuilt = _OpenLoops(self, self.kappa0).linearize(0.0)
        for M, R, what in zip(self.open, rebuilt, "ABCD"):
            if not np.allclose(M, R, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(M).max())):
                raise RuntimeError(f"internal error: the controller of {m.describe} does not enter its {what} matrix "
                                   f"as Eqs. 27-28 (observer rows and controller voltage)")

    def matrices_at(self, kappa: np.ndarray, loop_gain: float = 1.0):
        """Numeric ``(A, B, C, D)`` with the controller entries ``kappa``."""
        return DelayedModel(_OpenLoops(self, np.asarray(kappa, float)), self.tau, self.order).linearize(loop_gain)

    def delta(self, theta):
        """``kappa_j(theta) - kappa_0j`` of the entries the free constants move (CasADi)."""
        return self._kappa(theta) - ca.DM(self.kappa0[self.entries])

    def matrices(self, theta) -> tuple:
        """``(A, B, C, D)`` as CasADi expressions of the free constants ``theta`` (in the
        order of ``free``; values, not factors)."""
        d = self.delta(theta)
        out = []
        for i in range(4):
            M = ca.DM(self.base[i])
            for j in range(len(self.entries)):
                if np.any(self.dM[j][i]):
                    M = M + d[j] * ca.DM(self.dM[j][i])
            out.append(M)
        return tuple(out)

    @property
    def n_states(self) -> int:
        return self.base[0].shape[0]

    def dA(self) -> list[np.ndarray]:
        return [d[0] for d in self.dM]
