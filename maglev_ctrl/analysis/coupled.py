"""Levitation stability on the flexible guideway: the linear model of vehicles and girder
modes with every vehicle frozen at a position, and its stability analysis.

The coupled model is the time simulation's (:mod:`maglev_ctrl.simulation.kernel`) with the
vehicle positions frozen: the kinematic rows come from the kernel's one definition
:func:`~maglev_ctrl.simulation.kernel.rail_terms` (the interface points of the vehicle and
the modal model's section shapes), differentiated exactly by CasADi, and the vehicle's
``A, B, C, D`` from :meth:`VehicleModel.linearize <maglev_ctrl.vehicle.model.VehicleModel.linearize>`.
With ``u`` a vehicle's inputs, ``q`` the modal coordinates:

* rail under the points: ``u_rail = R_q q + R_qd q'`` (magnets, sensor displacement and
  rate ``phi q' + V phi' q``) plus the sensor accelerations ``phi q'' + 2 V phi' q' + V^2 phi'' q``;
* modal equation: ``q'' = -2 zeta omega q' - omega^2 q + sum_vehicles L^T (C_F x + D_F u)``
  (the forces beyond the static weight; the weight only shifts the equilibrium).

At speed ``V > 0`` this is the frozen-time model: the convective terms ``V phi'`` and
``V^2 phi''`` are those at that instant; the motion of the points along the span is not.

:class:`CoupledLinearModel` offers the names and ``linearize(loop_gain)`` of a vehicle
model, so the margin code of :mod:`maglev_ctrl.analysis.linear` (``poles``,
``loop_margins``, ``disk_margin``, ``common_gain_margin``) runs on it unchanged, with the
girder in every loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import casadi as ca
import numpy as np

from ..guideway.modal import ModalModel
from ..simulation.kernel import TORSION_COUPLINGS, rail_terms
from ..vehicle.model import NamedModel, VehicleModel

__all__ = ["CoupledLinearModel", "girder_state_names", "girder_mode_label", "coupled_rows"]


def girder_mode_label(mode) -> str:
    """``span1 vertical 3``: the label of a :class:`~maglev_ctrl.guideway.modal.Mode`."""
    return f"span{mode.span + 1} {mode.family} {mode.n}"


def girder_state_names(modes: ModalModel) -> list[str]:
    """``span1.vertical3.q`` ... then ``span1.vertical3.q_dot`` ...: the modal states in the
    flat modal order."""
    base = [f"span{m.span + 1}.{m.family}{m.n}" for m in modes.modes]
    return [f"{b}.q" for b in base] + [f"{b}.q_dot" for b in base]


_ROWS: dict = {}


def _rows_function(model: VehicleModel, modes: ModalModel, torsion_coupling: str) -> ca.Function:
    """CasADi function ``(Xc, V, start, length, H_g, shape_data)`` -> the exact Jacobians of
    the kernel's rail terms of one vehicle (cached per vehicle and modal structure)."""
    key = (model.model_hash, modes.structure_key(), torsion_coupling)
    if key in _ROWS:
        return _ROWS[key]
    iface, nm, nu, nS = model.interface, modes.n_modes, model.n_inputs, modes.n_units
    Xc, V = ca.SX.sym("Xc"), ca.SX.sym("V")
    q, qd, qdd = ca.SX.sym("q", nm), ca.SX.sym("qd", nm), ca.SX.sym("qdd", nm)
    prm = {"start": ca.SX.sym("start", nS), "length": ca.SX.sym("length", nS), "H_g": ca.SX.sym("H_g", nS),
           "shape_data": ca.SX.sym("shape_data", sum(modes.data_sizes))}
    rz_m, ry_m, rz_s, rzd_s, rzdd_s, load_z, load_y = rail_terms(iface, modes, torsion_coupling, V, Xc, Xc,
                                                                 q, qd, qdd, prm)
    disp, acc = ca.SX.zeros(nu, 1), ca.SX.zeros(nu, 1)
    disp[iface.in_mag_z.tolist()] = rz_m
    disp[iface.in_sen_z.tolist()] = rz_s
    disp[iface.in_sen_zd.tolist()] = rzd_s
    if iface.lateral:
        disp[iface.in_mag_y.tolist()] = ry_m
    acc[iface.in_sen_zdd.tolist()] = rzdd_s
    jacs = [ca.jacobian(disp, q), ca.jacobian(disp, qd), ca.jacobian(acc, q), ca.jacobian(acc, qd),
            ca.jacobian(acc, qdd)]
    # the rows are linear in the modal coordinates, so their Jacobians do not depend on them;
    # through the look-up calls of tabulated shapes the derivative graph still names them in
    # terms that vanish identically, which setting them to zero removes exactly
    zero = [ca.SX.zeros(v.shape) for v in (q, qd, qdd)]
    outs = ca.substitute(jacs, [q, qd, qdd], zero) + [load_z, load_y]
    fun = ca.Function("coupled_rows", [Xc, V, prm["start"], prm["length"], prm["H_g"], prm["shape_data"]], outs,
                      ["Xc", "V", "start", "length", "H_g", "shape_data"],
                      ["Rq", "Rqd", "Aq", "Aqd", "Aqdd", "load_z", "load_y"])
    _ROWS[key] = fun
    return fun


@dataclass(frozen=True)
class _Rows:
    Rq: np.ndarray  # rail displacement/rate inputs per q (nu x nm)
    Rqd: np.ndarray
    Aq: np.ndarray  # sensor-acceleration inputs per q, q', q''
    Aqd: np.ndarray
    Aqdd: np.ndarray
    load_z: np.ndarray  # (n_magnets x nm): Q = load_z^T F_z + load_y^T F_y
    load_y: np.ndarray


def coupled_rows(model: VehicleModel, modes: ModalModel, position: float, speed: float,
                 torsion_coupling: str = "consistent", modal: dict | None = None) -> _Rows:
    """The kinematic rows of one vehicle whose centre is at ``position`` (global x, m) at
    ``speed`` (m/s), evaluated from :func:`~maglev_ctrl.simulation.kernel.rail_terms`."""
    if torsion_coupling not in TORSION_COUPLINGS:
        raise ValueError(f"torsion_coupling {torsion_coupling!r}; expected one of {TORSION_COUPLINGS}")
    prm = modes.runtime_parameters() if modal is None else modal
    res = _rows_function(model, modes, torsion_coupling)(position, speed, prm["start"], prm["length"], prm["H_g"],
                                                         prm["shape_data"])
    return _Rows(*(np.asarray(ca.DM(M)) for M in res))


class CoupledLinearModel(NamedModel):
    """Vehicles frozen at ``positions`` (global x of each centre, m) on the girder modes
    ``modes``, at ``speed`` (m/s; 0 = standstill).

    It has the interface the linear analyses read from a vehicle model: ``kind``,
    ``state_names`` (vehicle states, then ``span1.vertical1.q`` ... and ``..q_dot``),
    ``input_names``, ``output_names`` (a vehicle's, prefixed ``vehicleN.`` when there are
    several), ``n_loops``, ``loop_names()``, ``index()``, ``params`` and
    ``linearize(loop_gain)`` -> exact ``(A, B, C, D)``.  ``omega``/``zeta`` replace the
    modes' natural frequencies and damping (e.g. a stiffened girder) without a new build;
    ``params`` (default the vehicle's) is where the analyses read the loop delay."""

    def __init__(self, model: VehicleModel, modes: ModalModel, positions: Sequence[float], speed: float = 0.0,
                 torsion_coupling: str = "consistent", omega: np.ndarray | None = None,
                 zeta: np.ndarray | None = None, params=None):
        self.vehicle, self.modes = model, modes
        self.positions = tuple(float(x) for x in np.atleast_1d(positions))
        self.speed = float(speed)
        self.params = model.params if params is None else params  # the analyses read controller.loop_delay_s
        self.kind = f"{model.kind}_on_guideway"
        prm = modes.runtime_parameters()
        self.omega = np.asarray(prm["omega"] if omega is None else omega, float)
        self.zeta = np.asarray(prm["zeta"] if zeta is None else zeta, float)
        self.rows = [coupled_rows(model, modes, x, self.speed, torsion_coupling, prm) for x in self.positions]
        nv = len(self.positions)
        pre = (lambda i: f"vehicle{i + 1}.") if nv > 1 else (lambda i: "")  # noqa: E731
        self.state_names = tuple([pre(i) + n for i in range(nv) for n in model.state_names]
                                 + girder_state_names(modes))
        self.input_names = tuple(pre(i) + n for i in range(nv) for n in model.input_names)
        self.output_names = tuple(pre(i) + n for i in range(nv) for n in model.output_names)
        self._loops = [pre(i) + n for i in range(nv) for n in model.loop_names()]
        self.n_loops = len(self._loops)

    def loop_names(self) -> list[str]:
        return list(self._loops)

    @property
    def describe(self) -> str:
        return "coupled model"

    def girder_modes(self) -> list[tuple[str, float, float]]:
        """``(label, omega, zeta)`` of every girder mode with its structural values."""
        return [(girder_mode_label(m), float(w), float(z)) for m, w, z in zip(self.modes.modes, self.omega, self.zeta)]

    def linearize(self, loop_gain: Sequence[float] | float = 1.0):
        """Exact ``(A, B, C, D)`` of the coupled model at the given per-loop gain(s)."""
        m, nv, nm = self.vehicle, len(self.positions), self.modes.n_modes
        nx, nu, ny, nl = m.n_states, m.n_inputs, m.n_outputs, m.n_loops
        g = np.broadcast_to(np.asarray(loop_gain, float), (self.n_loops,))
        iface = m.interface
        mats = [m.linearize(g[i * nl:(i + 1) * nl]) for i in range(nv)]
        # modal equation: q'' = Mq q + Mqd q' + sum_i (Mx_i x_i + Mu_i u_i)
        Mq, Mqd = -np.diag(self.omega ** 2), -np.diag(2 * self.zeta * self.omega)
        Mx, Mu = [], []
        for (A, B, C, D), r in zip(mats, self.rows):
            LC = r.load_z.T @ C[iface.out_force_z]
            LD = r.load_z.T @ D[iface.out_force_z]
            if iface.lateral:
                LC = LC + r.load_y.T @ C[iface.out_force_y]
                LD = LD + r.load_y.T @ D[iface.out_force_y]
            Mq, Mqd = Mq + LD @ r.Rq, Mqd + LD @ r.Rqd
            Mx.append(LC)
            Mu.append(LD)
        # rows of q'' over the whole state [x_1..x_nv, q, q'] and input [u_1..u_nv]
        Qx = np.hstack(Mx + [Mq, Mqd])
        Qu = np.hstack(Mu)
        n = nv * nx + 2 * nm
        AA, BB = np.zeros((n, n)), np.zeros((n, nv * nu))
        CC, DD = np.zeros((nv * ny, n)), np.zeros((nv * ny, nv * nu))
        for i, ((A, B, C, D), r) in enumerate(zip(mats, self.rows)):
            # a vehicle's inputs: its own u, the rail motion from q, q' and the sensor accelerations from q''
            Ux = r.Aqdd @ Qx
            Ux[:, nv * nx:nv * nx + nm] += r.Rq + r.Aq
            Ux[:, nv * nx + nm:] += r.Rqd + r.Aqd
            Uu = r.Aqdd @ Qu
            Uu[:, i * nu:(i + 1) * nu] += np.eye(nu)
            sx, su, sy = slice(i * nx, (i + 1) * nx), slice(i * nu, (i + 1) * nu), slice(i * ny, (i + 1) * ny)
            AA[sx] = B @ Ux
            AA[sx, sx] += A
            BB[sx] = B @ Uu
            CC[sy] = D @ Ux
            CC[sy, sx] += C
            DD[sy] = D @ Uu
        AA[nv * nx:nv * nx + nm, nv * nx + nm:] = np.eye(nm)
        AA[nv * nx + nm:] = Qx
        BB[nv * nx + nm:] = Qu
        return AA, BB, CC, DD

    def __repr__(self) -> str:
        return (f"CoupledLinearModel({self.vehicle.kind} x {len(self.positions)} at {self.positions} m, "
                f"{self.modes.n_modes} girder modes, {self.speed:g} m/s)")

