"""Eigenvalue functions of a parametric matrix ``A(s) = A0 + sum_i s_i dA_i`` as CasADi
callbacks with their exact first-order derivatives (``d lambda = w^H dA v`` with ``w`` the
left eigenvector normalised by ``w^H v = 1``): the rightmost real parts (the spectral
abscissa constraint) and the damping ratio of the pole that carries each girder mode.

The argument ``s`` is any CasADi expression of the design variables (in the redesign the
changes of the controller entries, :meth:`~maglev_ctrl.design.parametric.ControllerFamily.delta`),
so the chain rule through CasADi gives the derivatives with respect to the gains and the
observer constants."""

from __future__ import annotations

from typing import Sequence

import casadi as ca
import numpy as np
import scipy.linalg as sla

__all__ = ["EigenFunction", "RightmostEigenvalues", "GirderModeDampingRatios"]


class EigenFunction(ca.Callback):
    """Base: ``evaluate(s, jacobian)`` -> (values, Jacobian or None) of ``A(s)``."""

    def __init__(self, name: str, A0: np.ndarray, dA: Sequence[np.ndarray], n_out: int):
        ca.Callback.__init__(self)
        self.A0, self.dA, self.n_out = np.asarray(A0, float), list(dA), int(n_out)
        self._jac_cb = None
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(len(self.dA), 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.n_out, 1)

    def eig(self, s):
        """Eigenvalues, right eigenvectors (columns) and left ones (rows ``w_k^H``, scaled to
        ``w_k^H v_k = 1``; computed as left eigenvectors, not as rows of ``V^-1``, which
        repeated eigenvalues elsewhere in the spectrum make inaccurate)."""
        A = self.A0 + sum(si * Ai for si, Ai in zip(np.asarray(s, float).ravel(), self.dA))
        lam, vl, V = sla.eig(A, left=True, right=True)
        W = vl.conj().T
        W = W / np.einsum("ki,ik->k", W, V)[:, None]
        return lam, V, W

    def dlambda(self, V, W, k: int) -> np.ndarray:
        """``d lambda_k / d s_i`` for every i (complex)."""
        return np.array([W[k] @ Ai @ V[:, k] for Ai in self.dA])

    def evaluate(self, s, jacobian: bool):
        raise NotImplementedError

    def eval(self, arg):
        return [ca.DM(self.evaluate(np.asarray(arg[0]).ravel(), False)[0])]

    def has_jacobian(self, *args):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac_cb = _EigenJacobian(name, self)  # kept alive with its parent
        return self._jac_cb


class _EigenJacobian(ca.Callback):
    def __init__(self, name, parent: EigenFunction):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return 2  # (s, nominal output)

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(len(self.parent.dA), 1) if i == 0 else ca.Sparsity.dense(self.parent.n_out, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.parent.n_out, len(self.parent.dA))

    def eval(self, arg):
        return [ca.DM(self.parent.evaluate(np.asarray(arg[0]).ravel(), True)[1])]


class RightmostEigenvalues(EigenFunction):
    """The ``n`` largest real parts of the eigenvalues of ``A(s)``, sorted."""

    def __init__(self, name: str, A0: np.ndarray, dA: Sequence[np.ndarray], n: int):
        super().__init__(name, A0, dA, min(n, np.asarray(A0).shape[0]))

    def evaluate(self, s, jacobian: bool):
        lam, V, W = self.eig(s)
        order = np.argsort(-lam.real, kind="stable")[: self.n_out]
        J = np.array([self.dlambda(V, W, k).real for k in order]) if jacobian else None
        return lam.real[order], J


class GirderModeDampingRatios(EigenFunction):
    """For each girder mode (its state indices ``groups[m]``: q and q'), the damping ratio
    ``-Re lambda / |lambda|`` of the oscillatory pole in which that mode's states take the
    largest share (participation ``|w_ik v_ik|``, as the stability analysis labels its
    poles)."""

    def __init__(self, name: str, A0: np.ndarray, dA: Sequence[np.ndarray], groups: Sequence[Sequence[int]]):
        self.groups = [list(g) for g in groups]
        super().__init__(name, A0, dA, len(self.groups))

    def carriers(self, lam, V, W) -> list[int]:
        P = np.abs(W.T * V)
        P = P / P.sum(axis=0, keepdims=True)
        upper = lam.imag >= 0
        return [int(np.argmax(np.where(upper, P[g].sum(axis=0), -1.0))) for g in self.groups]

    def evaluate(self, s, jacobian: bool):
        lam, V, W = self.eig(s)
        ks = self.carriers(lam, V, W)
        zeta = np.array([-lam[k].real / abs(lam[k]) for k in ks])
        if not jacobian:
            return zeta, None
        J = np.zeros((len(ks), len(self.dA)))
        for r, k in enumerate(ks):
            a, b, mag = lam[k].real, lam[k].imag, abs(lam[k])
            d = self.dlambda(V, W, k)
            J[r] = -(b * b * d.real - a * b * d.imag) / mag ** 3
        return zeta, J
