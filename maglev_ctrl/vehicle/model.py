"""The symbolic UTM vehicle in CasADi: 3D (146 states) and its 2D symmetric reduction (68).

Conventions (paper notes): x along the track, y lateral, z positive **downward**.
All vehicle states are deviations from the levitated static state at the nominal gap
z_o, where every magnet carries F_o = (m_c + n_b m_b) g / n_magnets (Eq. 12).

Generalised coordinates, per body, in the paper's order (Eq. 35a):
``y, z, roll (theta_x), pitch (theta_y), yaw (theta_z)``.

Every interface is one kinematic map (a constant matrix):

* secondary suspension *i* of bogie *j*: ``z_cb = Gz q``, ``y_cb = Gy q`` (Eqs. 3, 10);
  generalised forces ``-Gz^T (k z_cb + c z_cb') - Gy^T (...)``, Eqs. (5)-(17);
* magnet *k* of bogie *j*: vertical gap ``Jz q - z_rail`` (Eq. 20) and lateral offset
  ``Jy q - y_rail`` (Eq. 26).  The magnet's attraction dF = k_i di - k_em gap (Eq. 23)
  acts on the bogie as ``-Jz^T dF`` and on the rail as ``+dF`` (down); the guidance
  force ``-K_ey dy`` acts on the bogie as ``Jy^T (-K_ey dy)`` and on the rail as
  ``+K_ey dy`` (erratum 2: restoring on the magnet, equal and opposite on the rail);
* sensor *s*: gap ``Jsz q - z_rail`` (Eq. 21).

Each sensor closes one loop (current Eq. 24 driven by the sensor gap rate; UTM observer
Eqs. 27-28 with the 5x2 L_s of erratum 1); the loop's current flows in the magnets that
``vehicle.magnet.loop`` assigns to it.

The model is built once and locked: :class:`VehicleModel` holds named
``casadi.Function`` objects (``dynamics``, ``outputs``) with inputs ``x``, ``u``,
``loop_gain`` and the exact Jacobians ``A, B, C, D`` (``loop_gain`` scales each
controller's voltage; 1 = closed, 0 = that loop broken, see :mod:`maglev_ctrl.analysis.linear`).

The controller of every loop enters only through its entries ``kappa``
(:func:`controller_vector`: ``A_s``, ``L_s``, ``c``, ``k1`` of Eqs. 27-28, one set for all
loops).  The UTM kinds are built with ``kappa`` symbolic: ``dynamics_k`` / ``outputs_k``
take it as a fourth input, and ``dynamics`` / ``outputs`` are the same expressions with the
model's own ``kappa`` substituted (the constants folded in), so a compiled kernel that reads
``kappa`` as runtime data serves every controller of one vehicle structure
(``structure_hash``).

The magnet law is the one place where the linear and the nonlinear vehicle differ
(``build_vehicle(..., magnet="nonlinear")``, :mod:`maglev_ctrl.vehicle.magnet`): Eqs. (23)-(24)
or Eqs. (18)-(19) in the same deviation coordinates; ``A, B, C, D`` of the nonlinear model
are its Jacobians at the levitated static state ``x = 0, u = 0``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

import casadi as ca
import numpy as np

from ..config.params import ParameterError, Params, default_params
from .interface import VehicleInterface, interface_points
from .kinds import KindParts, moving_forces_parts, sprung_mass_parts
from .magnet import MAGNET_MODELS, magnet_law

__all__ = ["EMSConstants", "VehicleModel", "build_vehicle", "controller_matrices", "controller_vector",
           "utm_magnet_loads", "VEHICLE_KINDS", "SIMPLE_KINDS", "GUIDEWAY_KINDS", "CONTROLLER_CONSTANTS"]

DOF_NAMES = ("y", "z", "roll", "pitch", "yaw")
DOFS_PER_BODY = len(DOF_NAMES)  # generalised coordinates of each rigid body (cabin, bogies)
OBSERVER_ORDER = 5  # states of one UTM observer (Eq. 28)
IY, IZ, IRX, IRY, IRZ = range(DOFS_PER_BODY)
# the constants of the UTM controller (Table 3): they enter a model only through kappa
CONTROLLER_CONSTANTS = ("k1", "k2", "k3", "k4", "k5", "T1", "T2", "T3", "T4", "T5", "V1", "V2", "V3")


@dataclass(frozen=True)
class EMSConstants:
    """Linearised electromagnet constants at the static state (Eqs. 12, 25, 26)."""

    F_o: float  # static force per magnet, N
    i_o: float  # static current, A
    k_i: float  # current gain dF/di, N/A
    k_em: float  # negative stiffness dF/d(gap) magnitude, N/m (k_z of Eq. 25; renamed, erratum 3)
    L_o: float  # inductance, H
    K_ey: float  # lateral guidance stiffness per magnet, N/m (Eq. 26)
    v_o: float  # static voltage R i_o, V

    @classmethod
    def from_params(cls, p: Params) -> "EMSConstants":
        n_mag = p["vehicle.n_bogies"] * p["vehicle.magnets_per_bogie"]
        weight = (p["vehicle.cabin.mass"] + p["vehicle.n_bogies"] * p["vehicle.bogie.mass"]) * p["vehicle.gravity"]
        F_o = weight / n_mag
        c = p["vehicle.magnet.mu0"] * p["vehicle.magnet.turns"] ** 2 * p["vehicle.magnet.pole_area"]
        z_o = p["vehicle.magnet.nominal_gap"]
        i_o = z_o * math.sqrt(4.0 * F_o / c)
        return cls(
            F_o=F_o,
            i_o=i_o,
            k_i=c * i_o / (2 * z_o**2),
            k_em=c * i_o**2 / (2 * z_o**3),
            L_o=c / (2 * z_o),
            K_ey=2 * F_o / (math.pi * p["vehicle.magnet.pole_width"]),
            v_o=p["vehicle.magnet.resistance"] * i_o,
        )


def controller_matrices(p: Params, values: dict | None = None) -> tuple:
    """UTM observer (Eq. 28) and voltage law (Eq. 27) of one loop.

    Returns ``(A_s, L_s, c, k1)`` with ``xhat' = A_s xhat + L_s [gap'', gap]`` and
    ``dv = k1 gap'' + c . xhat``.  ``L_s`` is the 5x2 reading of erratum 1.  ``values``
    replaces constants of the ``[controller]`` section by name (``{"T1": ..., "k4": ...}``);
    with CasADi symbols among them the four are CasADi matrices of those symbols (the
    exact controller as a function of its constants, for the redesign), else numpy arrays.
    """
    c = {**p.section("controller"), **(values or {})}
    T1, T2, T3, T4, T5 = (c[f"T{i}"] for i in range(1, 6))
    V1, V2, V3 = c["V1"], c["V2"], c["V3"]
    k1, k2, k3, k4, k5 = (c[f"k{i}"] for i in range(1, 6))
    symbolic = any(isinstance(v, (ca.SX, ca.MX)) for v in (values or {}).values())
    mat = (lambda rows: ca.vertcat(*[ca.horzcat(*r) for r in rows])) if symbolic else np.array  # noqa: E731
    A_s = mat([
        [0, 1 / T3, 0, -1 / T3, 0],
        [-1 / T1, -V1 / T3, 0, V1 / T1, 0],
        [0, 1 / T2, -V2 / T2, 0, V2 / T2],
        [0, 0, 0, -V3 / T4, -1 / T4],
        [0, 0, 0, 1 / T5, 0],
    ])
    L_s = mat([[0, 0], [1 / T1, 0], [0, 0], [0, 1 / T4], [0, 0]])
    cvec = mat([[-k1, -k1 * V1 + k2, k3, k1 * V1 + k4, k5]]).T if symbolic else \
        np.array([-k1, -k1 * V1 + k2, k3, k1 * V1 + k4, k5])
    return A_s, L_s, cvec, k1


def controller_vector(p: Params, values: dict | None = None):
    """``kappa``: the entries of ``A_s`` (row by row), ``L_s`` (row by row), ``c`` and ``k1``
    of :func:`controller_matrices` (numpy, or a CasADi column when ``values`` holds symbols)."""
    A_s, L_s, c, k1 = controller_matrices(p, values)
    if isinstance(A_s, np.ndarray):
        return np.concatenate([A_s.ravel(), L_s.ravel(), c, [k1]])
    return ca.vertcat(ca.vec(A_s.T), ca.vec(L_s.T), c, k1)


def _controller_blocks(p: Params, kappa: ca.SX) -> tuple:
    """``(A_s, L_s, c, k1)`` as SX of the symbolic entries ``kappa`` (the layout of
    :func:`controller_vector`), with the structural zeros of Eqs. 27-28 (those that are 0
    whatever the constants) left out, so that the expressions built from them are those of
    the numeric matrices."""
    generic = controller_vector(p, {n: ca.SX.sym(n) for n in CONTROLLER_CONSTANTS})
    n = OBSERVER_ORDER

    def block(first: int, rows: int, cols: int) -> ca.SX:
        M = ca.SX(rows, cols)
        for r in range(rows):
            for c in range(cols):
                i = first + r * cols + c
                if not generic[i].is_zero():
                    M[r, c] = kappa[i]
        return M

    return block(0, n, n), block(n * n, n, 2), block(n * n + 2 * n, n, 1), kappa[n * n + 3 * n]


def _controlled_functions(names: tuple[str, str], sym: tuple, kappa_value: np.ndarray, xdot, y) -> tuple:
    """``(dynamics, outputs, dynamics_k, outputs_k)`` of a model built with the symbolic
    controller entries ``sym[3]``: the ``_k`` functions take them as input ``kappa``; the
    others have ``kappa_value`` substituted (its constants folded into the expressions)."""
    x, u, g, kap = sym
    fixed = ca.substitute([xdot, y], [kap], [ca.DM(kappa_value)])
    io = ["x", "u", "loop_gain"]
    return (ca.Function(names[0], [x, u, g], [fixed[0]], io, ["xdot"]),
            ca.Function(names[1], [x, u, g], [fixed[1]], io, ["y"]),
            ca.Function(names[0] + "_k", [x, u, g, kap], [xdot], io + ["kappa"], ["xdot"]),
            ca.Function(names[1] + "_k", [x, u, g, kap], [y], io + ["kappa"], ["y"]))


@dataclass
class _Kinematics:
    """Constant kinematic maps of the 3D vehicle (rows: interface points, cols: 25 DOF)."""

    Gz: np.ndarray  # suspension vertical relative displacement z_cb (Eq. 3)
    Gy: np.ndarray  # suspension lateral relative displacement y_cb (Eq. 10)
    Jz: np.ndarray  # magnet vertical gap from body motion (Eq. 20)
    Jy: np.ndarray  # magnet lateral offset from body motion (Eq. 26)
    Jsz: np.ndarray  # sensor gap from body motion (Eq. 21)
    Pz: np.ndarray  # cabin points vertical position
    Py: np.ndarray  # cabin points lateral position


def _bogie_point_vertical(points, ndof: int) -> np.ndarray:
    """Rows (one per point) of the vertical motion of bogie points from the 3D DOFs."""
    J = np.zeros((len(points), ndof))
    for r, (j, _, x_l, y_l) in enumerate(points):
        b = DOFS_PER_BODY * (j + 1)
        J[r, b + IZ], J[r, b + IRY], J[r, b + IRX] = 1.0, -x_l, y_l
    return J


def _kinematics(p: Params) -> _Kinematics:
    nb = p["vehicle.n_bogies"]
    ndof = DOFS_PER_BODY * (nb + 1)
    ax = p["vehicle.bogie.x"]
    bx, by = p["vehicle.spring.x"], p["vehicle.spring.y"]
    Hc, Hb = p["vehicle.cabin.height"], p["vehicle.bogie.height"]
    ni = len(bx)
    Gz = np.zeros((nb * ni, ndof))
    Gy = np.zeros((nb * ni, ndof))
    Jy = np.zeros((len(interface_points(p, "magnet")), ndof))
    for j in range(nb):
        b = DOFS_PER_BODY * (j + 1)  # bogie j's first DOF
        for i in range(ni):
            r = j * ni + i
            # Eq. (3): {z_c - (a_jx + b_ix) th_cy + b_iy th_cx} - {z_bj - b_ix th_bjy + b_iy th_bjx}
            Gz[r, IZ] = 1.0
            Gz[r, IRY] = -(ax[j] + bx[i])
            Gz[r, IRX] = by[i]
            Gz[r, b + IZ] = -1.0
            Gz[r, b + IRY] = bx[i]
            Gz[r, b + IRX] = -by[i]
            # Eq. (10): {y_c + H_c th_cx + (a_jx + b_ix) th_cz} - {y_bj - H_b th_bjx + b_ix th_bjz}
            Gy[r, IY] = 1.0
            Gy[r, IRX] = Hc
            Gy[r, IRZ] = ax[j] + bx[i]
            Gy[r, b + IY] = -1.0
            Gy[r, b + IRX] = Hb
            Gy[r, b + IRZ] = -bx[i]
    # Eqs. (20), (21): a bogie point at (x, y) from the bogie centre moves vertically by
    # z_bj - x th_bjy + y th_bjx (the gap is that minus the rail's z_r + z_g)
    Jz = _bogie_point_vertical(interface_points(p, "magnet"), ndof)
    Jsz = _bogie_point_vertical(interface_points(p, "sensor"), ndof)
    for r, (j, _, x_l, _) in enumerate(interface_points(p, "magnet")):
        b = DOFS_PER_BODY * (j + 1)
        # Eq. (26): y_bj + H_b th_bjx + e_kx th_bjz  (- y_r - y_g)
        Jy[r, b + IY] = 1.0
        Jy[r, b + IRX] = Hb
        Jy[r, b + IRZ] = x_l
    npnt = p["vehicle.cabin_points.count"]
    px, py = p["vehicle.cabin_points.x"], p["vehicle.cabin_points.y"]
    Pz = np.zeros((npnt, ndof))
    Py = np.zeros((npnt, ndof))
    for r in range(npnt):
        # same sign pattern as the cabin side of Eq. (3)
        Pz[r, IZ], Pz[r, IRY], Pz[r, IRX] = 1.0, -px[r], py[r]
        # lateral at floor level (centre of gravity height): y_c + x th_cz
        Py[r, IY], Py[r, IRZ] = 1.0, px[r]
    return _Kinematics(Gz, Gy, Jz, Jy, Jsz, Pz, Py)


# the controller keys that do not shape a model built with kappa as an input: the constants
# (they enter through kappa) and the loop delay (read by the analyses and the delay line only)
_RUNTIME_CONTROLLER_KEYS = tuple(f"controller.{n}" for n in CONTROLLER_CONSTANTS) + \
    ("controller.loop_delay_s", "controller.loop_delay_pade_order")


def _hash_params(p: Params, kind: str, magnet: str = "linear", runtime_controller: bool = False) -> str:
    """Hash of the parameters a model of ``kind`` reads; with ``runtime_controller`` without
    the controller constants and the loop delay (the hash of the model's structure)."""
    # the linear model does not read vehicle.limits.*: its hash (and compiled-code cache) ignores them
    keep = ("vehicle.", "controller.") + (("vehicle_kinds.",) if kind in SIMPLE_KINDS else ())  # UTM: hash kept
    drop = (("vehicle.limits.",) if magnet == "linear" else ()) + (_RUNTIME_CONTROLLER_KEYS if runtime_controller
                                                                   else ())
    tag = kind if magnet == "linear" else f"{kind}:{magnet}"
    blob = json.dumps({"kind": tag, "params": {k: v for k, v in sorted(p.to_dict().items())
                                                 if k.startswith(keep) and not (drop and k.startswith(drop))}},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class SignalNames:
    """Names and index groups of one model's states, inputs and outputs."""

    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    groups: dict = field(default_factory=dict)


class NamedModel:
    """Sizes and name lookup of a model with ``state_names``, ``input_names`` and
    ``output_names`` (a vehicle, or vehicles coupled with girder modes); ``describe`` says
    what the model is in error messages."""

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]

    @property
    def describe(self) -> str:
        return f"{self.kind} vehicle"

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    @property
    def n_outputs(self) -> int:
        return len(self.output_names)

    def index(self, names: str | Sequence[str], where: str = "outputs") -> list[int]:
        """Indices of named states/inputs/outputs (``where``); a clear error for unknown names."""
        table = {"states": self.state_names, "inputs": self.input_names, "outputs": self.output_names}[where]
        lut = {n: i for i, n in enumerate(table)}
        names = [names] if isinstance(names, str) else list(names)
        missing = [n for n in names if n not in lut]
        if missing:
            raise KeyError(f"{self.describe} has no {where[:-1]} named {missing[0]!r}; e.g. "
                           f"{list(table[:3])} ... ({len(table)} in all)")
        return [lut[n] for n in names]


class VehicleModel(NamedModel):
    """A locked, named CasADi model of one vehicle on rigid or moving rails.

    Attributes
    ----------
    kind : a key of :data:`VEHICLE_KINDS` (``"3d"``, ``"2d"``, ``"single_loop"``, ``"moving_forces"``,
        ``"sprung_mass"``)
    state_names, input_names, output_names : tuple of str
    dynamics : casadi.Function ``(x, u, loop_gain) -> (xdot)``
    outputs : casadi.Function ``(x, u, loop_gain) -> (y)``
    dynamics_k, outputs_k : the same with a fourth input ``kappa``, the controller entries
        (:func:`controller_vector`); a model whose controller is not an input (the simple
        kinds, a model made from given functions) has ``kappa`` of length 0
    kappa : numpy array, the model's own controller entries (what ``dynamics`` holds)
    model_hash : hash of every parameter the model reads; ``structure_hash`` leaves out
        what ``kappa`` carries (and the loop delay), so it is the same for every controller
    A, B, C, D : numpy arrays, exact Jacobians at ``loop_gain = 1`` (and, for the nonlinear
        magnet, at the levitated static state ``x = 0, u = 0``)
    ems : :class:`EMSConstants` (``None`` for the simple kinds, which have no magnets)
    magnet : ``"linear"`` (Eqs. 23-24) or ``"nonlinear"`` (Eqs. 18-19, :mod:`maglev_ctrl.vehicle.magnet`)
    """

    def __init__(self, params: Params, kind: str, dynamics: ca.Function, outputs: ca.Function,
                 names: SignalNames, ems: EMSConstants, kin: _Kinematics, n_loops: int, magnet: str = "linear",
                 controlled: tuple | None = None):
        """``controlled``: ``(dynamics_k, outputs_k, kappa)`` of a model built with its
        controller entries as an input (``dynamics``/``outputs`` are those at ``kappa``);
        None: the controller, if any, is part of ``dynamics``/``outputs``."""
        self.params = params
        self.kind = kind
        self.dynamics = dynamics
        self.outputs = outputs
        if controlled is None:
            self.dynamics_k, self.outputs_k = (_without_kappa(f) for f in (dynamics, outputs))
            self.kappa = np.zeros(0)
        else:
            self.dynamics_k, self.outputs_k, kappa = controlled
            self.kappa = np.array(kappa, float)
            self.kappa.setflags(write=False)
        self.state_names = names.states
        self.input_names = names.inputs
        self.output_names = names.outputs
        self.groups = names.groups
        self.ems = ems
        self.kinematics = kin
        self.n_loops = n_loops
        self.magnet_tag = magnet  # 'linear', 'nonlinear' or 'nonlinear-unlimited' (no vehicle.limits)
        self.magnet = magnet.split("-")[0]
        self.model_hash = _hash_params(params, kind, magnet)
        # without loops, or with kappa an input, the controller constants do not shape the model
        self.structure_hash = _hash_params(params, kind, magnet, controlled is not None or n_loops == 0)
        for f in (dynamics, outputs):
            if f.has_free():
                raise RuntimeError(f"internal error: {f.name()} has free variables {f.get_free()}")
        x, u, g = ca.SX.sym("x", self.n_states), ca.SX.sym("u", self.n_inputs), ca.SX.sym("g", n_loops)
        xd = dynamics(x, u, g)
        y = outputs(x, u, g)
        jacs = [ca.jacobian(xd, x), ca.jacobian(xd, u), ca.jacobian(y, x), ca.jacobian(y, u)]
        if self.magnet == "linear":
            # the linearised model is affine in x and u: its Jacobians must not depend on them
            if ca.depends_on(ca.vertcat(*[ca.vec(J) for J in jacs]), ca.vertcat(x, u)):
                raise RuntimeError("internal error: the vehicle model is not linear in its states and inputs")
        else:  # linearise about the levitated static state
            jacs = ca.substitute(jacs, [x, u], [ca.SX.zeros(x.shape), ca.SX.zeros(u.shape)])
        self._jac = ca.Function(f"{dynamics.name()}_linear", [g], jacs, ["loop_gain"], ["A", "B", "C", "D"])
        A, B, C, D = self.linearize()
        self.A, self.B, self.C, self.D = A, B, C, D

    @property
    def n_kappa(self) -> int:
        """Length of the controller input ``kappa`` of ``dynamics_k`` / ``outputs_k``."""
        return int(self.kappa.size)

    def linearize(self, loop_gain: Sequence[float] | float = 1.0):
        """Exact ``(A, B, C, D)`` at the given per-loop gain(s)."""
        g = np.broadcast_to(np.asarray(loop_gain, float), (self.n_loops,))
        A, B, C, D = self._jac(g)
        return tuple(np.asarray(ca.DM(M)) for M in (A, B, C, D))

    @cached_property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A`` (read-only; computed once per model, and
        :func:`build_vehicle` returns one model per parameter hash, kind and magnet)."""
        ev = np.linalg.eigvals(self.A) if self.n_states else np.zeros(0, complex)
        ev.setflags(write=False)
        return ev

    # ------------------------------------------------------------------ names
    def loop_names(self) -> list[str]:
        return list(self.groups["loops"])

    @cached_property
    def interface(self) -> VehicleInterface:
        """The magnets (or contact points) and sensors, their plates and their input/output
        columns (:mod:`maglev_ctrl.vehicle.interface`)."""
        return VehicleInterface.of(self)

    def __repr__(self) -> str:
        tag = "" if self.magnet == "linear" else f" {self.magnet} magnet,"
        return (f"VehicleModel({self.kind}:{tag} {self.n_states} states, {self.n_inputs} inputs, "
                f"{self.n_outputs} outputs, hash {self.model_hash})")


def _without_kappa(f: ca.Function) -> ca.Function:
    """``f(x, u, loop_gain)`` with an unused fourth input ``kappa`` of length 0."""
    x, u, g = (ca.SX.sym(n, f.sparsity_in(i)) for i, n in enumerate(("x", "u", "loop_gain")))
    return ca.Function(f.name() + "_k", [x, u, g, ca.SX.sym("kappa", 0)], [f(x, u, g)],
                       ["x", "u", "loop_gain", "kappa"], [f.name_out(0)])


def _outputs_3d(e: dict, names: dict, kin: "_Kinematics", nb: int) -> tuple[list[str], ca.SX]:
    """The named outputs of the 3D model from its signals ``e`` (SX expressions by name)."""
    sensors, loops, magnets, springs = names["sensors"], names["loops"], names["magnets"], names["springs"]
    gap_s, gapd_s, gapdd_s, acc_abs_s = e["gap_s"], e["gapd_s"], e["gapdd_s"], e["acc_abs_s"]
    cur, v_ctrl, v_applied, gap_m, dF = e["cur"], e["v_ctrl"], e["v_applied"], e["gap_m"], e["dF"]
    sign_y, Fy_mag, dy_m, qdd, zcb, ycb = e["sign_y"], e["Fy_mag"], e["dy_m"], e["qdd"], e["zcb"], e["ycb"]
    Pz, Py = ca.DM(kin.Pz), ca.DM(kin.Py)
    npnt = kin.Pz.shape[0]
    out_list: list[tuple[str, ca.SX]] = []
    out_list += [(f"{s}.gap", gap_s[i]) for i, s in enumerate(sensors)]
    out_list += [(f"{s}.gap_dot", gapd_s[i]) for i, s in enumerate(sensors)]
    out_list += [(f"{s}.gap_ddot", gapdd_s[i]) for i, s in enumerate(sensors)]
    out_list += [(f"{s}.acc_z", acc_abs_s[i]) for i, s in enumerate(sensors)]
    out_list += [(f"{l}.current", cur[i]) for i, l in enumerate(loops)]
    out_list += [(f"{l}.voltage_ctrl", v_ctrl[i]) for i, l in enumerate(loops)]
    out_list += [(f"{l}.voltage", v_applied[i]) for i, l in enumerate(loops)]
    out_list += [(f"{m}.gap", gap_m[i]) for i, m in enumerate(magnets)]
    out_list += [(f"{m}.force_z", dF[i]) for i, m in enumerate(magnets)]
    out_list += [(f"{m}.force_y", sign_y * Fy_mag[i]) for i, m in enumerate(magnets)]
    out_list += [(f"{m}.rail_force_z", dF[i]) for i, m in enumerate(magnets)]
    out_list += [(f"{m}.rail_force_y", -Fy_mag[i]) for i, m in enumerate(magnets)]
    out_list += [(f"{m}.lateral_offset", dy_m[i]) for i, m in enumerate(magnets)]
    out_list += [(f"cabin.acc_{d}", qdd[i]) for i, d in enumerate(DOF_NAMES)]
    out_list += [(f"bogie{j + 1}.acc_{d}", qdd[DOFS_PER_BODY * (j + 1) + i]) for j in range(nb)
                 for i, d in enumerate(DOF_NAMES)]
    out_list += [(f"cabin.point{r + 1}.acc_z", ca.mtimes(Pz[r, :], qdd)) for r in range(npnt)]
    out_list += [(f"cabin.point{r + 1}.acc_y", ca.mtimes(Py[r, :], qdd)) for r in range(npnt)]
    out_list += [(f"{s}.stroke_z", zcb[i]) for i, s in enumerate(springs)]
    out_list += [(f"{s}.stroke_y", ycb[i]) for i, s in enumerate(springs)]
    if e.get("contact") is not None:  # nonlinear magnet: + = the rail or skid pushes the magnet down
        out_list += [(f"{m}.contact_force_z", e["contact"][i]) for i, m in enumerate(magnets)]
    return [n for n, _ in out_list], ca.vertcat(*[x for _, x in out_list])


# --------------------------------------------------------------------------- 3D build
def _names_3d(nb: int, ns: int, nk: int, ni: int) -> tuple[list[str], ...]:
    """Names of the 3D model's DOFs, loops, sensors, magnets, springs, states and inputs."""
    bodies = ["cabin"] + [f"bogie{j + 1}" for j in range(nb)]
    dof = [f"{b}.{d}" for b in bodies for d in DOF_NAMES]
    loops = [f"bogie{j + 1}.loop{s + 1}" for j in range(nb) for s in range(ns)]
    sensors = [f"bogie{j + 1}.sensor{s + 1}" for j in range(nb) for s in range(ns)]
    magnets = [f"bogie{j + 1}.magnet{k + 1}" for j in range(nb) for k in range(nk)]
    springs = [f"bogie{j + 1}.spring{i + 1}" for j in range(nb) for i in range(ni)]
    states = dof + [d + "_dot" for d in dof] + [f"{l}.current" for l in loops] + \
        [f"{l}.obs{m + 1}" for l in loops for m in range(OBSERVER_ORDER)]
    inputs = [f"{m}.rail_z" for m in magnets] + [f"{m}.rail_y" for m in magnets] + \
        [f"{s}.rail_{q}" for s in sensors for q in ("z", "z_dot", "z_ddot")] + [f"{l}.voltage" for l in loops]

    return dof, loops, sensors, magnets, springs, states, inputs


def _build_3d(p: Params, magnet: str = "linear", limits: bool = True) -> VehicleModel:
    """The 3D vehicle with the magnet law ``magnet`` (:func:`maglev_ctrl.vehicle.magnet.magnet_law`)."""
    ems = EMSConstants.from_params(p)
    law = magnet_law(p, ems, magnet, limits)
    kin = _kinematics(p)
    nb = p["vehicle.n_bogies"]
    nk = p["vehicle.magnets_per_bogie"]
    ns = p["vehicle.sensors_per_bogie"]
    ni = p["vehicle.springs_per_bogie"]
    ndof = DOFS_PER_BODY * (nb + 1)
    nl = nb * ns
    nm = nb * nk
    loop_of = [j * ns + (p["vehicle.magnet.loop"][k] - 1) for j in range(nb) for k in range(nk)]
    kappa0 = controller_vector(p)
    kap = ca.SX.sym("kappa", kappa0.size)
    A_s, L_s, cvec, k1 = _controller_blocks(p, kap)
    mode = p["controller.acceleration_signal"]
    guid = p["vehicle.magnet.guidance_sign"]

    mass = np.zeros(ndof)
    mass[:DOFS_PER_BODY] = [p["vehicle.cabin.mass"]] * 2 + list(p["vehicle.cabin.inertia"])
    for j in range(nb):
        mass[DOFS_PER_BODY * (j + 1):DOFS_PER_BODY * (j + 2)] = \
            [p["vehicle.bogie.mass"]] * 2 + list(p["vehicle.bogie.inertia"])
    kz, ky = p["vehicle.suspension.k_vertical"], p["vehicle.suspension.k_lateral"]
    cz, cy = p["vehicle.suspension.c_vertical"], p["vehicle.suspension.c_lateral"]

    dof, loops, sensors, magnets, springs, states, inputs = _names_3d(nb, ns, nk, ni)

    # ---- symbols
    x = ca.SX.sym("x", len(states))
    u = ca.SX.sym("u", len(inputs))
    g = ca.SX.sym("loop_gain", nl)
    q, qd = x[:ndof], x[ndof:2 * ndof]
    cur = x[2 * ndof:2 * ndof + nl]
    obs = ca.reshape(x[2 * ndof + nl:], OBSERVER_ORDER, nl)  # column l = observer of loop l
    zr_m, yr_m = u[:nm], u[nm:2 * nm]
    su = ca.reshape(u[2 * nm:2 * nm + 3 * nl], 3, nl)
    zr_s, zrd_s, zrdd_s = su[0, :].T, su[1, :].T, su[2, :].T
    v_ext = u[2 * nm + 3 * nl:]

    DM = ca.DM
    Gz, Gy, Jz, Jy, Jsz = (DM(M) for M in (kin.Gz, kin.Gy, kin.Jz, kin.Jy, kin.Jsz))
    # secondary suspension
    zcb, ycb = ca.mtimes(Gz, q), ca.mtimes(Gy, q)
    f_sz = kz * zcb + cz * ca.mtimes(Gz, qd)
    f_sy = ky * ycb + cy * ca.mtimes(Gy, qd)
    # magnets: loop current in each magnet through a constant incidence matrix
    Minc = np.zeros((nm, nl))
    Minc[np.arange(nm), loop_of] = 1.0
    gap_m = ca.mtimes(Jz, q) - zr_m
    dF, contact = law.forces(ca.mtimes(DM(Minc), cur), gap_m, ca.mtimes(Jz, qd))  # Eq. (23) or (18)
    if contact is not None:
        dF = dF - contact  # net vertical interface force deviation (attraction minus contact push)
    dy_m = ca.mtimes(Jy, q) - yr_m
    Fy_mag = -ems.K_ey * dy_m  # guidance force on the magnet, restoring (erratum 2)
    sign_y = 1.0 if guid == "restoring" else -1.0  # 'paper': printed sign of Eqs. (13), (15), (17)
    Q = -ca.mtimes(Gz.T, f_sz) - ca.mtimes(Gy.T, f_sy) - ca.mtimes(Jz.T, dF) + sign_y * ca.mtimes(Jy.T, Fy_mag)
    qdd = Q / DM(mass)
    # sensors
    gap_s = ca.mtimes(Jsz, q) - zr_s
    gapd_s = ca.mtimes(Jsz, qd) - zrd_s
    acc_abs_s = ca.mtimes(Jsz, qdd)
    gapdd_s = acc_abs_s - zrdd_s
    meas_acc = gapdd_s if mode == "gap" else acc_abs_s
    # controller (Eqs. 27-28), one column per loop
    v_ctrl = k1 * meas_acc + ca.mtimes(cvec.T, obs).T
    obs_dot = ca.mtimes(A_s, obs) + ca.mtimes(L_s[:, 0], meas_acc.T) + ca.mtimes(L_s[:, 1], gap_s.T)
    cur_dot, v_applied = law.current(cur, gap_s, gapd_s, g * v_ctrl + v_ext)  # Eq. (24) or (19)
    xdot = ca.vertcat(qd, qdd, cur_dot, ca.vec(obs_dot))

    # ---- outputs
    e = dict(gap_s=gap_s, gapd_s=gapd_s, gapdd_s=gapdd_s, acc_abs_s=acc_abs_s, cur=cur, v_ctrl=v_ctrl,
             v_applied=v_applied, gap_m=gap_m, dF=dF, sign_y=sign_y, Fy_mag=Fy_mag, dy_m=dy_m, qdd=qdd, zcb=zcb,
             ycb=ycb, contact=contact)
    names = dict(sensors=sensors, loops=loops, magnets=magnets, springs=springs)
    outputs, y = _outputs_3d(e, names, kin, nb)

    f, h, fk, hk = _controlled_functions(("vehicle3d_dynamics", "vehicle3d_outputs"), (x, u, g, kap), kappa0, xdot, y)
    groups = {
        "dof": dof, "loops": loops, "sensors": sensors, "magnets": magnets, "springs": springs,
        "mass": mass, "magnet_loop": loop_of,
    }
    return VehicleModel(p, "3d", f, h, SignalNames(tuple(states), tuple(inputs), tuple(outputs), groups), ems, kin, nl,
                        law.tag, (fk, hk, kappa0))


# --------------------------------------------------------------------------- 2D reduction
def _mirror_pairs(xs: Sequence[float], ys: Sequence[float], what: str) -> list[tuple[int, int]]:
    """Pair each +y item with the -y item at the same x (the 2D model merges them)."""
    pairs = []
    used = set()
    for a in range(len(xs)):
        if ys[a] <= 0 or a in used:
            continue
        partner = [b for b in range(len(xs)) if b not in used and b != a and abs(xs[b] - xs[a]) < 1e-9
                   and abs(ys[b] + ys[a]) < 1e-9]
        if not partner:
            raise ParameterError(f"vehicle.{what}: item {a + 1} at x={xs[a]}, y={ys[a]} has no mirror image "
                                 f"at y={-ys[a]}; expected a left/right symmetric vehicle for the 2D model")
        used.update((a, partner[0]))
        pairs.append((a, partner[0]))
    if len(used) != len(xs):
        raise ParameterError(f"vehicle.{what}: items {sorted(set(range(len(xs))) - used)} are not mirrored; "
                             f"expected a left/right symmetric vehicle for the 2D model")
    return pairs


def _state_selection_2d(nb, ns, kept_dof, loops2, spairs, n3x, n2x) -> tuple[np.ndarray, np.ndarray]:
    """T (3D states from 2D states: both members of a mirrored pair) and its left inverse P."""
    ndof3 = DOFS_PER_BODY * (nb + 1)
    nl3 = nb * ns
    T = np.zeros((n3x, n2x))
    Pm = np.zeros((n2x, n3x))
    col = 0
    for off in (0, ndof3):
        for b, d in kept_dof:
            T[off + DOFS_PER_BODY * b + d, col] = 1.0
            Pm[col, off + DOFS_PER_BODY * b + d] = 1.0
            col += 1
    for (j, pa) in loops2:
        a, bb = spairs[pa]
        for s in (a, bb):
            T[2 * ndof3 + j * ns + s, col] = 1.0
        Pm[col, 2 * ndof3 + j * ns + a] = 1.0
        col += 1
    for (j, pa) in loops2:
        a, bb = spairs[pa]
        for m in range(OBSERVER_ORDER):
            for s in (a, bb):
                T[2 * ndof3 + nl3 + OBSERVER_ORDER * (j * ns + s) + m, col] = 1.0
            Pm[col, 2 * ndof3 + nl3 + OBSERVER_ORDER * (j * ns + a) + m] = 1.0
            col += 1
    return T, Pm


def _input_selection_2d(nb, ns, nk, loops2, mag2, spairs, mpairs, n3u, n2u) -> tuple[np.ndarray, np.ndarray]:
    """S (3D inputs from 2D inputs) and G (3D loop gains from 2D loop gains)."""
    nl3, nl2 = nb * ns, len(loops2)
    nm3 = nb * nk
    S = np.zeros((n3u, n2u))
    col = 0
    for (j, pa) in mag2:
        for k in mpairs[pa]:
            S[j * nk + k, col] = 1.0
        col += 1
    for (j, pa) in loops2:
        for qq in range(3):
            for s in spairs[pa]:
                S[2 * nm3 + 3 * (j * ns + s) + qq, col] = 1.0
            col += 1
    for (j, pa) in loops2:
        for s in spairs[pa]:
            S[2 * nm3 + 3 * nl3 + j * ns + s, col] = 1.0
        col += 1
    G = np.zeros((nl3, nl2))
    for c2, (j, pa) in enumerate(loops2):
        for s in spairs[pa]:
            G[j * ns + s, c2] = 1.0

    return S, G


def _outputs_2d(p, m3, y3, loops2, mag2, spairs, mpairs, names2) -> tuple[list[str], ca.SX]:
    """The 2D outputs: the representative (+y) member of each pair; forces of a 2D magnet
    are the pair's sum."""
    nb, ns, nk = p["vehicle.n_bogies"], p["vehicle.sensors_per_bogie"], p["vehicle.magnets_per_bogie"]
    sname, lname, mname = names2
    sel: list[tuple[str, ca.SX]] = []
    idx3 = {n: i for i, n in enumerate(m3.output_names)}
    sname3 = m3.groups["sensors"]
    lname3 = m3.groups["loops"]
    mname3 = m3.groups["magnets"]
    for q3 in ("gap", "gap_dot", "gap_ddot", "acc_z"):
        for c2, (j, pa) in enumerate(loops2):
            sel.append((f"{sname[c2]}.{q3}", y3[idx3[f"{sname3[j * ns + spairs[pa][0]]}.{q3}"]]))
    for q3 in ("current", "voltage_ctrl", "voltage"):
        for c2, (j, pa) in enumerate(loops2):
            sel.append((f"{lname[c2]}.{q3}", y3[idx3[f"{lname3[j * ns + spairs[pa][0]]}.{q3}"]]))
    per_magnet = [("gap", False), ("force_z", True), ("rail_force_z", True)]
    if f"{mname3[0]}.contact_force_z" in idx3:
        per_magnet.append(("contact_force_z", True))
    for q3, summed in per_magnet:
        for c2, (j, pa) in enumerate(mag2):
            ks = mpairs[pa] if summed else mpairs[pa][:1]
            sel.append((f"{mname[c2]}.{q3}", sum(y3[idx3[f"{mname3[j * nk + k]}.{q3}"]] for k in ks)))
    for d in ("z", "pitch"):
        sel.append((f"cabin.acc_{d}", y3[idx3[f"cabin.acc_{d}"]]))
    for j in range(nb):
        for d in ("z", "pitch"):
            sel.append((f"bogie{j + 1}.acc_{d}", y3[idx3[f"bogie{j + 1}.acc_{d}"]]))
    for r in range(m3.kinematics.Pz.shape[0]):
        sel.append((f"cabin.point{r + 1}.acc_z", y3[idx3[f"cabin.point{r + 1}.acc_z"]]))
    bpairs = _mirror_pairs(p["vehicle.spring.x"], p["vehicle.spring.y"], "spring")
    for j in range(nb):
        for pa, (a, _) in enumerate(bpairs):
            sel.append((f"bogie{j + 1}.spring{pa + 1}.stroke_z", y3[idx3[f"bogie{j + 1}.spring{a + 1}.stroke_z"]]))
    return [n for n, _ in sel], ca.vertcat(*[x for _, x in sel])


def _build_2d(p: Params, m3: VehicleModel) -> VehicleModel:
    """Restrict the 3D model to left/right symmetric motion.

    Symmetric states and inputs form an invariant subspace of the 3D dynamics; the 2D
    model is ``f2(x2, u2) = P f3(T x2, S u2)`` with selection matrices T, S and a left
    inverse P.  Nothing is re-derived, so the two models cannot disagree.
    """
    nb, ns, nk = p["vehicle.n_bogies"], p["vehicle.sensors_per_bogie"], p["vehicle.magnets_per_bogie"]
    spairs = _mirror_pairs(p["vehicle.sensor.x"], p["vehicle.sensor.y"], "sensor")
    mpairs = _mirror_pairs(p["vehicle.magnet.x"], p["vehicle.magnet.y"], "magnet")
    loops_of_m = p["vehicle.magnet.loop"]
    for a, b in mpairs:  # the loops of mirrored magnets must themselves be mirrored sensors
        if (loops_of_m[a] - 1, loops_of_m[b] - 1) not in spairs:
            raise ParameterError("vehicle.magnet.loop: mirrored magnets are driven by sensors that are not mirror "
                                 "images; expected a left/right symmetric vehicle for the 2D model")
    n3x, n3u = m3.n_states, m3.n_inputs
    kept_dof = [(0, IZ), (0, IRY)] + [(b, d) for b in range(1, nb + 1) for d in (IZ, IRY)]
    names2_dof = [f"{'cabin' if b == 0 else f'bogie{b}'}.{DOF_NAMES[d]}" for b, d in kept_dof]
    loops2 = [(j, pa) for j in range(nb) for pa in range(len(spairs))]
    nl2 = len(loops2)
    n2x = 2 * len(kept_dof) + nl2 + OBSERVER_ORDER * nl2
    T, Pm = _state_selection_2d(nb, ns, kept_dof, loops2, spairs, n3x, n2x)
    # inputs: vertical rail at each magnet pair, sensor pair signals, loop voltage; no lateral
    mag2 = [(j, pa) for j in range(nb) for pa in range(len(mpairs))]
    n2u = len(mag2) + 3 * nl2 + nl2
    S, G = _input_selection_2d(nb, ns, nk, loops2, mag2, spairs, mpairs, n3u, n2u)

    lname = [f"bogie{j + 1}.loop{pa + 1}" for (j, pa) in loops2]
    sname = [f"bogie{j + 1}.sensor{pa + 1}" for (j, pa) in loops2]
    mname = [f"bogie{j + 1}.magnet{pa + 1}" for (j, pa) in mag2]
    states = names2_dof + [n + "_dot" for n in names2_dof] + [f"{l}.current" for l in lname] + \
        [f"{l}.obs{m + 1}" for l in lname for m in range(OBSERVER_ORDER)]
    inputs = [f"{m}.rail_z" for m in mname] + [f"{s}.rail_{q}" for s in sname for q in ("z", "z_dot", "z_ddot")] + \
        [f"{l}.voltage" for l in lname]

    x2, u2, g2 = ca.SX.sym("x", n2x), ca.SX.sym("u", n2u), ca.SX.sym("loop_gain", nl2)
    kap = ca.SX.sym("kappa", m3.n_kappa)  # the same controller in every loop
    x3, u3, g3 = ca.mtimes(ca.DM(T), x2), ca.mtimes(ca.DM(S), u2), ca.mtimes(ca.DM(G), g2)
    xdot2 = ca.mtimes(ca.DM(Pm), m3.dynamics_k(x3, u3, g3, kap))
    y3 = m3.outputs_k(x3, u3, g3, kap)
    outputs, y2 = _outputs_2d(p, m3, y3, loops2, mag2, spairs, mpairs, (sname, lname, mname))
    f, h, fk, hk = _controlled_functions(("vehicle2d_dynamics", "vehicle2d_outputs"), (x2, u2, g2, kap), m3.kappa,
                                         xdot2, y2)
    mass3 = m3.groups["mass"]
    groups = {
        "dof": names2_dof, "loops": lname, "sensors": sname, "magnets": mname,
        "mass": np.array([mass3[DOFS_PER_BODY * b + d] for b, d in kept_dof]),
        "magnet_loop": [j * len(spairs) + spairs.index(next(sp for sp in spairs if loops_of_m[mpairs[pa][0]] - 1
                                                               == sp[0])) for (j, pa) in mag2],
        "T": T, "S": S, "P": Pm, "G": G, "magnet_pairs": mpairs, "sensor_pairs": spairs,
    }
    kin2 = _Kinematics(*(np.zeros((0, 0)) for _ in range(7)))
    return VehicleModel(p, "2d", f, h, SignalNames(tuple(states), tuple(inputs), tuple(outputs), groups), m3.ems,
                        kin2, nl2, m3.magnet_tag, (fk, hk, m3.kappa))


# --------------------------------------------------------------------------- single loop
def _build_single_loop(p: Params, magnet: str = "linear", limits: bool = True) -> VehicleModel:
    """One levitation loop carrying its share of the vehicle on a rigid rail.

    A point mass ``(m_c + n_b m_b) / n_loops`` hangs on the magnets of one loop
    (``magnets_per_bogie / sensors_per_bogie`` of them) with the Eq. (23)-(28) loop.
    It is the textbook check of the controller: open-loop unstable (negative EMS
    stiffness), stable when closed with the Table 3 constants.  ``magnet`` selects the law
    (:func:`maglev_ctrl.vehicle.magnet.magnet_law`); the nonlinear one adds the output
    ``loop1.contact_force_z``.
    """
    ems = EMSConstants.from_params(p)
    law = magnet_law(p, ems, magnet, limits)
    nb, ns, nk = p["vehicle.n_bogies"], p["vehicle.sensors_per_bogie"], p["vehicle.magnets_per_bogie"]
    m = (p["vehicle.cabin.mass"] + nb * p["vehicle.bogie.mass"]) / (nb * ns)
    n_mag = nk / ns
    kappa0 = controller_vector(p)
    kap = ca.SX.sym("kappa", kappa0.size)
    A_s, L_s, cvec, k1 = _controller_blocks(p, kap)
    x = ca.SX.sym("x", 8)
    u = ca.SX.sym("u", 4)
    g = ca.SX.sym("loop_gain", 1)
    z, zd, i, obs = x[0], x[1], x[2], x[3:]
    zr, zrd, zrdd, v_ext = u[0], u[1], u[2], u[3]
    gap, gapd = z - zr, zd - zrd
    dF, contact = law.forces(i, gap, zd)  # per magnet, Eq. (23) or (18)
    if contact is not None:
        dF = dF - contact
    zdd = -n_mag * dF / m
    acc = zdd - zrdd if p["controller.acceleration_signal"] == "gap" else zdd
    v_ctrl = k1 * acc + ca.mtimes(cvec.T, obs)
    idot, v = law.current(i, gap, gapd, g * v_ctrl + v_ext)  # Eq. (24) or (19)
    obs_dot = ca.mtimes(A_s, obs) + L_s[:, 0] * acc + L_s[:, 1] * gap
    xdot = ca.vertcat(zd, zdd, idot, obs_dot)
    y = ca.vertcat(gap, zdd - zrdd, i, v_ctrl, v, dF, zdd)
    states = ("mass.z", "mass.z_dot", "loop1.current") + tuple(f"loop1.obs{k + 1}" for k in range(OBSERVER_ORDER))
    inputs = ("loop1.rail_z", "loop1.rail_z_dot", "loop1.rail_z_ddot", "loop1.voltage")
    outputs = ("loop1.gap", "loop1.gap_ddot", "loop1.current", "loop1.voltage_ctrl", "loop1.voltage",
               "loop1.force_z", "mass.acc_z")
    if contact is not None:
        y, outputs = ca.vertcat(y, contact), outputs + ("loop1.contact_force_z",)
    f, h, fk, hk = _controlled_functions(("single_loop_dynamics", "single_loop_outputs"), (x, u, g, kap), kappa0,
                                         xdot, y)
    kin = _Kinematics(*(np.zeros((0, 0)) for _ in range(7)))
    groups = {"dof": ["mass.z"], "loops": ["loop1"], "sensors": ["loop1"], "magnets": ["loop1"],
              "mass": np.array([m])}
    return VehicleModel(p, "single_loop", f, h, SignalNames(states, inputs, outputs, groups), ems, kin, 1, law.tag,
                        (fk, hk, kappa0))


# --------------------------------------------------------------------------- simple kinds
def _simple_model(p: Params, kind: str, parts: KindParts) -> VehicleModel:
    names = SignalNames(parts.states, parts.inputs, parts.output_names, parts.groups)
    return VehicleModel(p, kind, parts.dynamics, parts.outputs, names, None, _empty_kinematics(), 0)


def _empty_kinematics() -> _Kinematics:
    return _Kinematics(*(np.zeros((0, 0)) for _ in range(7)))


def utm_magnet_loads(p: Params) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (m, from the vehicle centre) and static forces F_o (N, Eq. 12) of the UTM
    car's magnets, bogie by bogie."""
    pts = interface_points(p, "magnet")
    x = np.array([p["vehicle.bogie.x"][j] + xl for j, _, xl, _ in pts])
    return x, np.full(len(pts), EMSConstants.from_params(p).F_o)


def _build_moving_forces(p: Params) -> VehicleModel:
    if p["vehicle_kinds.moving_forces.loads"] == "utm_magnets":
        x, force = utm_magnet_loads(p)
    else:
        x, force = p["vehicle_kinds.moving_forces.x"], p["vehicle_kinds.moving_forces.force"]
    return _simple_model(p, "moving_forces", moving_forces_parts(x, force))


def _build_sprung_mass(p: Params) -> VehicleModel:
    s = "vehicle_kinds.sprung_mass."
    parts = sprung_mass_parts(p[s + "x"], p[s + "mass"], p[s + "stiffness"], p[s + "damping"], p["vehicle.gravity"])
    return _simple_model(p, "sprung_mass", parts)


_CACHE: dict[str, VehicleModel] = {}

# the one registry of vehicle kinds: name -> builder(params, magnet, limits)
VEHICLE_KINDS = {
    "3d": _build_3d,
    "2d": lambda p, magnet, limits: _build_2d(p, build_vehicle(p, "3d", magnet, limits)),
    "single_loop": _build_single_loop,
    "moving_forces": lambda p, magnet, limits: _build_moving_forces(p),
    "sprung_mass": lambda p, magnet, limits: _build_sprung_mass(p),
}
SIMPLE_KINDS = ("moving_forces", "sprung_mass")  # no sensors, no control loops
GUIDEWAY_KINDS = ("3d", "2d") + SIMPLE_KINDS  # the kinds a simulation runs


def build_vehicle(params: Params | None = None, kind: str = "3d", magnet: str = "linear",
                  limits: bool = True) -> VehicleModel:
    """Build (or fetch from the in-process cache) the locked vehicle model of a kind of
    :data:`VEHICLE_KINDS`.

    ``magnet``: ``"linear"`` (Eqs. 23-24, the paper's model) or ``"nonlinear"`` (Eqs. 18-19 with
    the same states, inputs and outputs plus ``*.contact_force_z``; see
    :mod:`maglev_ctrl.vehicle.magnet`).  ``limits`` (nonlinear only): apply ``vehicle.limits.*``
    (voltage and current limits, contacts); ``False`` builds the plain Eqs. (18)-(19) model.
    The simple kinds (:data:`SIMPLE_KINDS`) have no magnets: only ``"linear"``.
    """
    p = params or default_params()
    if kind not in VEHICLE_KINDS:
        *head, last = map(repr, VEHICLE_KINDS)
        raise ParameterError(f"model: value {kind!r}; expected {', '.join(head)} or {last}")
    if magnet not in MAGNET_MODELS:
        raise ParameterError(f"magnet model: value {magnet!r}; expected one of {', '.join(map(repr, MAGNET_MODELS))}")
    if kind in SIMPLE_KINDS and magnet != "linear":
        raise ParameterError(f"magnet model: value {magnet!r} with the {kind} vehicle, which has no magnets; "
                             f"expected 'linear'")
    tag = magnet if magnet == "linear" or limits else "nonlinear-unlimited"
    key = _hash_params(p, kind, tag)
    if key not in _CACHE:
        _CACHE[key] = VEHICLE_KINDS[kind](p, magnet, limits)
    return _CACHE[key]
