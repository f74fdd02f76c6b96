"""The pure delay of each levitation loop in the linear analyses.

Each loop's applied voltage is ``g_k D(s) v_ctrl,k + v_ext,k`` with ``D(s) = exp(-s tau)``
(``controller.loop_delay_s``) replaced by its Pade approximation of order
``controller.loop_delay_pade_order``.  :class:`DelayedModel` wraps any model with the
names and ``linearize(loop_gain)`` of a vehicle model (a
:class:`~maglev_ctrl.vehicle.model.VehicleModel` or a
:class:`~maglev_ctrl.analysis.coupled.CoupledLinearModel`): it opens every loop of the
wrapped model (``loop_gain = 0``: the applied voltage is the external one) and closes it
again through the Pade filter, so the poles, margins and disk margin of
:mod:`maglev_ctrl.analysis.linear` see the delay.  With ``tau = 0`` the matrices are the
wrapped model's.
"""

from __future__ import annotations

from functools import cached_property
from typing import Sequence

import control
import numpy as np

__all__ = ["pade_statespace", "DelayedModel", "with_loop_delay"]


def pade_statespace(tau: float, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(a, b, c, d)`` of the order-``order`` Pade approximation of ``exp(-s tau)``
    (``d = 1`` and no state for ``tau = 0``)."""
    if tau == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
    num, den = control.pade(tau, order)
    ss = control.tf2ss(control.tf(num, den))
    return tuple(np.asarray(M, float) for M in (ss.A, ss.B, ss.C, ss.D))


class DelayedModel:
    """``model`` with the delay ``tau`` (s) on every loop, Pade order ``order``; the same
    names plus the filter states ``<loop>.delay1`` ... (grouped with their loop); the output
    ``<loop>.voltage_ctrl`` is the delayed controller voltage."""

    def __init__(self, model, tau: float, order: int):
        self.base, self.tau, self.order = model, float(tau), int(order)
        self.kind, self.params = model.kind, model.params
        self.input_names, self.output_names = model.input_names, model.output_names
        self.n_loops = model.n_loops
        self._pade = pade_statespace(self.tau, self.order)
        n_p = self._pade[0].shape[0]
        self.state_names = tuple(model.state_names) + tuple(
            f"{lp}.delay{k + 1}" for lp in model.loop_names() for k in range(n_p))
        self._iv = model.index([f"{lp}.voltage" for lp in model.loop_names()], "inputs")
        self._ic = model.index([f"{lp}.voltage_ctrl" for lp in model.loop_names()], "outputs")

    n_states = property(lambda self: len(self.state_names))
    n_inputs = property(lambda self: len(self.input_names))
    n_outputs = property(lambda self: len(self.output_names))

    def loop_names(self) -> list[str]:
        return self.base.loop_names()

    @cached_property
    def closed(self):
        """``(A, B, C, D)`` with every loop closed (``linearize(1.0)``)."""
        return self.linearize(1.0)

    # what the frequency-domain analyses read of a vehicle model (random_response)
    A = property(lambda self: self.closed[0])
    B = property(lambda self: self.closed[1])
    C = property(lambda self: self.closed[2])
    D = property(lambda self: self.closed[3])

    @property
    def interface(self):
        """The wrapped model's rail interface (the delay changes no input)."""
        return self.base.interface

    def index(self, names, where: str = "outputs") -> list[int]:
        if where == "states":
            lut = {n: i for i, n in enumerate(self.state_names)}
            return [lut[n] for n in ([names] if isinstance(names, str) else names)]
        return self.base.index(names, where)

    def linearize(self, loop_gain: Sequence[float] | float = 1.0):
        """Exact ``(A, B, C, D)`` of the delayed model (Pade filter in every loop)."""
        A, B, C, D = self.base.linearize(0.0)
        nl, nu, nx = self.n_loops, B.shape[1], A.shape[0]
        g = np.broadcast_to(np.asarray(loop_gain, float), (nl,))
        a, b, c, d = self._pade
        Ap, Bp = np.kron(np.eye(nl), a), np.kron(np.eye(nl), b)
        Cp, dp = np.kron(np.eye(nl), c), float(d[0, 0])
        Cv, Dv = C[self._ic], D[self._ic]
        if np.any(Dv[:, self._iv]):
            raise ValueError("the controller voltage depends directly on the applied voltage: the delay loop "
                             "would be algebraic")
        E = np.zeros((nu, nl))
        E[self._iv, np.arange(nl)] = 1.0
        EG = E * g[None, :]
        Kx, Kp, Ku = dp * EG @ Cv, EG @ Cp, np.eye(nu) + dp * EG @ Dv
        AA = np.block([[A + B @ Kx, B @ Kp], [Bp @ Cv, Ap]])
        BB = np.vstack([B @ Ku, Bp @ Dv])
        CC, DD = np.hstack([C + D @ Kx, D @ Kp]), D @ Ku
        # <loop>.voltage_ctrl is the controller voltage as it reaches the magnet (delayed), so
        # that a loop broken at its voltage has the delay in its loop transfer
        CC[self._ic] = np.hstack([dp * Cv, Cp])
        DD[self._ic] = dp * Dv
        return AA, BB, CC, DD

    def __repr__(self) -> str:
        return f"DelayedModel({self.base!r}, tau={self.tau:g} s, Pade order {self.order})"


def with_loop_delay(model, tau: float | None = None, order: int | None = None):
    """``model`` itself without a delay, else a :class:`DelayedModel`; ``tau``/``order``
    default to ``controller.loop_delay_s`` / ``controller.loop_delay_pade_order``."""
    tau = model.params["controller.loop_delay_s"] if tau is None else tau
    order = model.params["controller.loop_delay_pade_order"] if order is None else order
    return model if tau == 0 else DelayedModel(model, tau, order)
