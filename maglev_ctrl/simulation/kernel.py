"""Coupling of vehicles and modal girders: the CasADi right-hand side and integrators.

The coupled system (Sec. 4.1) is linear and time-varying with the linear magnet: each
vehicle is the locked LTI model of :mod:`maglev_ctrl.vehicle` (or its nonlinear-magnet
model, see below), each girder a set of mass-normalised modes, and the
two meet at the magnets and sensors through the mode shapes at the moving positions
``x_p(t) = X_i + V t + offset_p``.

The girder side is the layout's :class:`~maglev_ctrl.guideway.modal.ModalModel`: its
section shapes, evaluated symbolically at the magnets and sensors of
``model.interface`` (:mod:`maglev_ctrl.vehicle.interface`), give through
:func:`~maglev_ctrl.guideway.modal.rail_maps` the rail motion under a point at lateral
position ``e_y`` (``w + e_y theta`` vertically, ``v - H_g theta`` laterally, notes item 5);
the transpose of the same maps turns the magnet forces into modal loads (Eq. 33),
``Q = Z^T F_z + Y^T F_y`` with ``F_z = F_o + dF`` (the static weight rides on the girder).
With ``guideway.torsion_coupling = "paper"`` the twist is loaded but not fed back (Eq. 32a).

The sensors see the girder through the chain rule of Eqs. (32b)-(32c):
``z' = phi q' + V phi' q`` and ``z'' = phi q'' + 2 V phi' q' + V^2 phi'' q`` (plus the
irregularity's ``V r'`` and ``V^2 r''``, given as inputs).  The right-hand side is
explicit: forces depend on states and rail displacements only, so the modal
accelerations ``q''`` are computed first and then fed to the sensors.

Evaluation order inside one RK4 step:

1. ``vehicle_kinematics`` mapped over the vehicles, once per distinct time of the step
   (t, t + h/2, t + h: the second and third stages share theirs): the mode shapes at every
   magnet and sensor, the *rows* of :class:`RailRows` (they depend on the position only);
2. at every stage, ``vehicle_forces`` mapped over the vehicles: from the rows and
   ``q, q'`` the rail displacement/velocity at every point, the vehicle inputs (the sensor
   accelerations without their ``phi q''`` term), the magnet forces and their modal loads
   (the products of the rows with ``q``, ``q'`` and the loads' transposed products are
   dense blocks, one straight-line function per block shape that every unit and family
   of that shape calls: :meth:`RailRows.dense_blocks`);
3. ``q'' = sum(loads) - 2 zeta omega q' - omega^2 q``;
4. ``vehicle_rates`` mapped over the vehicles: the sensors' ``phi q''``, ``x' = f(x, u)``
   (the vehicle's dynamics at the controller entries ``kappa``) and the inputs it read,
   from which, at the first stage, ``vehicle_record`` gives the recorded outputs.

Which slots hold a vehicle is runtime data (one ``occupied`` flag per slot, the occupied
slots first): the step, the right-hand side and the recorder are switches on the number
``n`` of occupied slots.  Cases 0 to 4 (:data:`DEDICATED_COUNTS`) map the per-vehicle
functions over the first ``n`` slots only, with the RK4 stage combinations over their
states alone; any larger number is one case (:data:`ANY_COUNT`) over every slot, in which
each per-vehicle function is behind its slot's flag (``Function.conditional``: an empty
slot evaluates nothing and gives zeros).  Either way an empty slot's state passes through
the step unchanged (its rates are exactly zero), its recorded outputs are zeros and it
puts no load on the girder, so one kernel serves any number of vehicles up to its slots,
and a 16-slot kernel has six step functions, not seventeen (each case is a C function
called by every step of a block).

Everything that changes between runs of one model (speed, time step, positions of the
vehicles and spans, which slots hold a vehicle, modal frequencies, damping, shape
coefficients, and the controller: its entries ``kappa``, :func:`~maglev_ctrl.vehicle.model.controller_vector`) is a runtime
parameter, so one compiled function serves a whole speed sweep or controller-gain sweep.

The vehicle enters only through a :class:`VehicleFunction`: the vehicle's
``dynamics_k``/``outputs_k`` expressions with the controller entries ``kappa`` a
symbol, the same for the linear magnet and the nonlinear one
(``scenario.magnet_model = "nonlinear"``, :mod:`maglev_ctrl.vehicle.magnet`).  A coupled
model is built once per vehicle structure (``VehicleModel.structure_hash``) and bound to
each vehicle model of that structure by :meth:`CoupledModel.with_vehicle`, which puts
that model's ``kappa`` into the parameter vector.  With a loop delay
(``delay_capacity > 0``, :class:`DelayLine`) every loop is opened and its voltage input
fed from a buffer of past controller voltages carried in the state.
"""

from __future__ import annotations

import copy
import hashlib
import sys
from typing import Sequence

import casadi as ca
import numpy as np

from ..guideway.modal import CASADI, ModalModel, on_unit, rail_maps
from ..vehicle.model import VehicleModel
from . import codegen
from .codegen import compiler_available
from .numpy_call import numpy_call
from .window import SlotMaps

__all__ = ["CoupledModel", "GroundSolver", "CompiledGround", "VehicleFunction", "DelayLine", "delay_capacity",
           "rail_terms", "coupled_model", "ground_solver", "HalfStepInputs", "TORSION_COUPLINGS", "INTERPOLATION_POINTS"]
__all__ += ["RailRows", "STEP_BLOCK", "DEDICATED_COUNTS", "ANY_COUNT"]  # the coupled step's parts

TORSION_COUPLINGS = ("consistent", "paper")  # guideway.torsion_coupling: twist fed back to the rail, or not


# Common-subexpression elimination: the expressions of the vehicle functions share their
# repeated terms (measured before RailRows evaluated each distinct point once: vehicle_loads
# 12121 -> 7191 instructions for the 3D vehicle).
_SX_OPTS = {"cse": True}


# --------------------------------------------------------------------------- vehicle function
class VehicleFunction:
    """The vehicle as the coupled kernel evaluates it (SX expressions).

    ``rates`` and ``outputs`` are the model's ``dynamics_k`` / ``outputs_k`` at the
    controller entries :attr:`kappa`, an SX symbol (length ``model.n_kappa``) that the
    kernel's functions take as an input: no controller constant is part of the expressions.
    For the linear magnet this costs fewer operations than the exact matrices ``A x + B u``
    (3D: 2456 against 4149 SX instructions for the vehicle's rates, 2273 against 4970 for
    all its outputs).  ``open_loops`` sets every loop gain to 0, so that each loop's
    applied voltage is its input ``<loop>.voltage`` (the delay line feeds it); otherwise
    the loops are closed (gain 1)."""

    def __init__(self, model: VehicleModel, open_loops: bool = False):
        self.model, self.open_loops = model, bool(open_loops)
        self.linear = model.magnet == "linear"
        self.gain = ca.DM.zeros(model.n_loops) if open_loops else ca.DM.ones(model.n_loops)
        self.kappa = ca.SX.sym("kappa", model.n_kappa)

    def rates(self, x, u):
        """``x' = f(x, u)``."""
        return self.model.dynamics_k(x, u, self.gain, self.kappa)

    def outputs(self, x, u, rows, offset=None):
        """The output rows ``rows`` (a list of indices) at ``x``, ``u``, plus ``offset`` if
        given."""
        y = self.model.outputs_k(x, u, self.gain, self.kappa)[[int(r) for r in rows]]
        return y if offset is None else offset + y


# --------------------------------------------------------------------------- delay line
NEWTON_MAX_ITERATIONS = 50  # static state of a nonlinear vehicle (Newton converges in a few)
INTERPOLATION_POINTS = 4  # cubic Lagrange interpolation of the stored samples: error O(h^4)


def delay_capacity(tau: float, h: float) -> int:
    """Samples the delay line stores per loop for a delay ``tau`` at step ``h``: the next
    power of two >= ceil(tau / h) + 3 (at least 4), so that delays sweep without
    recompiling within each power of two; 0 for no delay."""
    if tau <= 0:
        return 0
    need = int(np.ceil(tau / h - 1e-9)) + INTERPOLATION_POINTS - 1
    return max(4, 1 << (need - 1).bit_length())


class DelayLine:
    """The loop delay of the time simulation (``controller.loop_delay_s``): the applied
    voltage of every loop is its controller voltage ``tau`` earlier.

    Each vehicle state carries a buffer of ``capacity`` past controller voltages per loop,
    sampled at the grid times ``n h`` (newest first; a step that starts on the grid pushes
    its start value).  At every RK4 stage, at time ``s``, the delayed voltage is the cubic
    Lagrange interpolant at ``s - tau`` through the four nodes nearest to it among the
    stored samples, the step's start value and the stage's own value (so a delay shorter
    than a step is also served); its error is O(h^4).  The weights of the nodes are runtime
    data of every step (:meth:`weights`), so neither the delay nor the step length is
    compiled in.  The history before t = 0 is the initial state's controller voltage.

    Per step the weights are ``W = [w(s = t); w(s = t + h/2); w(s = t + h); push]``, each
    ``w`` over the nodes ``[stage value, step-start value, buffer 1..capacity]``."""

    def __init__(self, tau: float, h: float, capacity: int):
        if capacity < delay_capacity(tau, h):
            raise ValueError(f"delay line of {capacity} samples is too short for tau = {tau} s at h = {h} s")
        self.tau, self.h, self.capacity = float(tau), float(h), int(capacity)

    @property
    def n_weights(self) -> int:
        return 3 * (self.capacity + 2) + 1

    @staticmethod
    def _lagrange(times: np.ndarray, d: float) -> np.ndarray:
        """Weights of the nodes ``times`` (distinct) in the interpolant at ``d``."""
        w = np.ones(len(times))
        for j in range(len(times)):
            for m in range(len(times)):
                if m != j:
                    w[j] *= (d - times[m]) / (times[j] - times[m])
        return w

    def _stage(self, t0: float, s: float, grid: np.ndarray) -> np.ndarray:
        """Node weights of one stage at time ``s`` of a step starting at ``t0``."""
        times = np.concatenate([[s, t0], grid])
        use = [0] + ([1] if s - t0 > 1e-9 * self.h else []) + list(range(2, len(times)))
        use = [j for j in use if j < 2 or times[j] < t0 - 1e-9 * self.h]  # distinct nodes, oldest last
        order = sorted(use, key=lambda j: times[j])
        ts = times[order]
        d = s - self.tau
        k = int(np.searchsorted(ts, d))  # ts[k-1] < d <= ts[k]
        lo = min(max(k - INTERPOLATION_POINTS // 2, 0), len(ts) - INTERPOLATION_POINTS)
        pick = order[lo:lo + INTERPOLATION_POINTS]
        w = np.zeros(self.capacity + 2)
        w[pick] = self._lagrange(times[pick], d)
        return w

    def weights(self, t: np.ndarray, h: np.ndarray, on_grid: np.ndarray) -> np.ndarray:
        """``W`` ((n_weights) x n) for steps starting at ``t`` with lengths ``h`` (0: a
        padding step, which neither moves the state nor pushes); ``on_grid`` marks the
        steps that start on a grid time ``n h``."""
        n, M, hg = len(t), self.capacity, self.h
        W = np.zeros((self.n_weights, n))
        cache: dict = {}
        for k in range(n):
            if h[k] <= 0:
                W[0, k] = W[M + 2, k] = W[2 * (M + 2), k] = 1.0
                continue
            n_g = int(np.floor(t[k] / hg + 1e-6))
            off = t[k] - n_g * hg
            key = (round(off / hg, 9), round(h[k] / hg, 9), bool(on_grid[k]))
            if key not in cache:
                # buffer node times relative to the grid start n_g h: before a push the newest
                # sample is (n_g - 1) h, after it (off the grid) n_g h
                first = 1 if on_grid[k] else 0
                grid = -hg * np.arange(first, first + M)
                col = [self._stage(off, off + c * h[k], grid) for c in (0.0, 0.5, 1.0)]
                cache[key] = np.concatenate(col + [[1.0 if on_grid[k] else 0.0]])
            W[:, k] = cache[key]
        return W


# --------------------------------------------------------------------------- coupled model
SHARED_MIN = 1024  # values of an argument all vehicle slots share above which it is not repeated per slot
# the cases of the switch on the number of occupied slots: 0 to 4 each a function of its
# own (no slot evaluated in vain: every kernel of at most 4 slots, the default, is all such
# cases), any larger number one function of every slot, each behind its occupied flag
# (a 16-slot kernel: 6 step functions, not 17).  An empty slot there still costs its zero
# outputs and its share of the stage arithmetic: measured on the base case's vehicle
# (3D, 30 modes, 4 slots with 2 vehicles), 1.65-2.2 us per step against 5-6 us for a
# vehicle, so the cases of few vehicles, the common ones, keep their own functions
DEDICATED_COUNTS = 4
ANY_COUNT = "any"
STEP_BLOCK = 8  # steps per block of a compiled chunk (consecutive steps share the rows at their common time)


class CoupledModel:
    """Vehicles x girder modes, built once for a vehicle model, a number of vehicles, a
    modal structure and a list of recorded vehicle outputs.

    Functions (all named, inputs/outputs named):

    * ``rhs(X, t, U, P) -> Xdot`` the coupled ODE; ``U`` holds each vehicle's
      irregularity inputs (columns stacked), ``P`` the runtime parameters;
    * ``rhs_on(X, t, t_on, U, P) -> Xdot`` the same right-hand side with "on a span"
      decided at the time ``t_on`` (``rhs`` is ``rhs_on`` with ``t_on = t``): held fixed
      over an interval between support crossings it makes the right-hand side smooth
      there, up to and including the crossings at its ends;
    * ``record(X, t, U, P) -> (Y, G)`` the recorded vehicle outputs and ``[q; q'']``;
    * ``step(X, t, h, U0, Uh, U1, P) -> (Xn, Y, G)`` one RK4 step of length h (``U`` at t,
      t+h/2, t+h), recording at the start of the step (``G = [q; q'']``); a step with
      ``h = 0`` leaves the state unchanged, which pads a chunk to its compiled length;
    * ``chunk(n)`` the step chained n times (blocks of :data:`STEP_BLOCK` steps that pass
      their rows on, called one after another), compiled when a C compiler exists
      (cached on disk by a hash of the model), otherwise run by CasADi's VM.

    The vehicle is ``model`` as a :class:`VehicleFunction` (linear or nonlinear magnet).
    With ``delay_capacity > 0`` (:class:`DelayLine`) every vehicle state is followed by
    its delay buffer (``n_loops * delay_capacity`` values, :attr:`nx_ext` per vehicle in
    all), the loops are open, and ``step``/``chunk`` take one more per-step input ``W``
    (:meth:`DelayLine.weights`); ``rhs`` and ``record`` are then those of the undelayed
    loops (the buffers unused), for the static state.
    """

    def __init__(self, model: VehicleModel, n_vehicles: int, modes: ModalModel, torsion_coupling: str,
                 record_outputs: Sequence[str], delay_capacity: int = 0, *, vehicle_units: int | None = None,
                 single_unit: bool = False, steps_only: bool = False):
        """``vehicle_units`` J: each vehicle slot sees only J consecutive units of ``modes``
        (identical units), chosen at run time by the ``first`` parameters (each slot's
        first unit, :class:`~.window.SlotMaps`); None: every slot sees every unit.
        ``single_unit``: the chunks also hold the case of a window whose units after the
        first are phantoms (the runtime ``present`` flags, :mod:`.window`): the steps of
        the coupled model of the first unit alone (:attr:`single`), the phantoms' modes
        kept at rest, so that one span runs at the cost of one span in the compiled code
        of a window of two.  ``steps_only``: only the per-slot functions and RK4 steps
        (no ``rhs``, ``record`` or ``step``: the model of such a case)."""
        if torsion_coupling not in TORSION_COUPLINGS:
            raise ValueError(f"torsion_coupling {torsion_coupling!r}; expected one of {TORSION_COUPLINGS}")
        self.model = model
        self.n_vehicles = int(n_vehicles)
        self.modes = modes
        self.vehicle_units = vehicle_units
        # the modes one vehicle slot evaluates: all of them, or its own J units
        self.vmodes = modes if vehicle_units is None else \
            ModalModel(modes.units[:vehicle_units], modes.starts[:vehicle_units], modes.families)
        self.torsion_coupling = torsion_coupling
        self.record_outputs = tuple(record_outputs)
        self.rec_rows = np.array(model.index(list(record_outputs), "outputs"), dtype=int)
        self.nx = model.n_states
        self.nu = model.n_inputs
        self.nm = modes.n_modes
        self.n_delay = int(delay_capacity)
        self.n_buf = model.n_loops * self.n_delay  # delay buffer values per vehicle
        self.nx_ext = self.nx + self.n_buf
        self.n_state = self.nx_ext * self.n_vehicles + 2 * self.nm
        self.n_rec = len(self.rec_rows)
        self.vehicle = VehicleFunction(model, open_loops=self.n_delay > 0)
        nS = modes.n_units
        # the runtime parameter vector: name and length of each block
        # the girder data every slot reads (gp: V, start, length, H_g, shape_data) come first,
        # so that the kernel reads them in place, a slice of P (large tabulated shapes too)
        self._p_blocks = [("V", 1), ("start", nS), ("length", nS), ("H_g", nS), ("shape_data", sum(modes.data_sizes)),
                          ("X0", self.n_vehicles), ("omega", self.nm), ("zeta", self.nm)]
        self.n_gp = sum(n for _, n in self._p_blocks[:5])
        if vehicle_units is not None:
            self._p_blocks.append(("first", self.n_vehicles))
        if single_unit and (vehicle_units is not None or nS < 2):
            raise ValueError("internal error: the single-unit case needs a window of 2 units or more seen by every "
                             "slot")
        self.single = CoupledModel(model, n_vehicles, ModalModel(modes.units[:1], modes.starts[:1], modes.families),
                                   torsion_coupling, record_outputs, delay_capacity, steps_only=True) \
            if single_unit else None
        if single_unit:
            self._p_blocks.append(("present", nS))  # per unit: 1 a unit of the layout, 0 a phantom
        self._p_blocks.append(("kappa", model.n_kappa))  # the controller entries, one set for every vehicle
        self._p_blocks.append(("occupied", self.n_vehicles))  # 1: a vehicle in the slot, 0: the slot is empty
        self.n_p = sum(n for _, n in self._p_blocks)
        if self.single is not None:
            self._single_maps()
        self._rk4_functions: dict = {}  # one RK4 step of n occupied slots (or ANY_COUNT)
        self._switches: dict[str, ca.Function] = {}  # per-slot functions behind their occupied flag
        self._build(coupled=not steps_only)
        self._chunks: dict[int, ca.Function] = {}

    @property
    def iface(self):
        """The vehicle's interface (read only on a girder: a vehicle-only model needs none)."""
        return self.model.interface

    def output_rows(self, names: Sequence[str]) -> np.ndarray:
        """Rows of the outputs ``names`` within one slot's block of ``Y`` (``n_rec`` rows per
        slot, in the order of :attr:`record_outputs`); raises ``KeyError`` for an output the
        model does not return."""
        where = {n: r for r, n in enumerate(self.record_outputs)}
        missing = [n for n in names if n not in where]
        if missing:
            raise KeyError(f"internal error: the coupled model does not return the outputs {missing}")
        return np.array([where[n] for n in names], dtype=int)

    # ------------------------------------------------------------ parameters
    def with_vehicle(self, model: VehicleModel) -> "CoupledModel":
        """This coupled model (its functions and compiled chunks, shared) for another vehicle
        model of the same structure (``structure_hash``): only :attr:`model`, whose
        ``kappa`` :meth:`parameter_vector` puts in, differs."""
        if model.structure_hash != self.model.structure_hash:
            raise ValueError(f"internal error: {model!r} has another structure than the coupled model's "
                             f"{self.model!r}")
        if model is self.model:
            return self
        self.model_hash()  # computed once, for every binding
        bound = copy.copy(self)
        bound.model = model
        return bound

    def parameter_vector(self, speed: float, X0: Sequence[float], modal: dict, first=None,
                         occupied: Sequence[float] | None = None) -> np.ndarray:
        """The runtime parameters: speed (m/s), vehicle start positions (m), the modes'
        :meth:`~maglev_ctrl.guideway.modal.ModalModel.runtime_parameters`, with vehicle
        windows each slot's ``first`` unit (:meth:`~.window.GirderWindow.selection`), the
        controller entries ``kappa`` of :attr:`model` and each slot's ``occupied`` flag
        (1 or 0; None: every slot holds a vehicle).  An empty slot's vehicle functions are
        not evaluated: it puts no load on the girder and its state keeps its value."""
        occupied = np.ones(self.n_vehicles) if occupied is None else np.asarray(occupied, float)
        if not np.all((occupied == 0.0) | (occupied == 1.0)) or np.any(np.diff(occupied) > 0):
            raise ValueError(f"parameter occupied: {list(occupied)}, expected 0 or 1 per slot, the occupied "
                             f"slots first")
        modal = dict(modal, first=[] if first is None else first, kappa=self.model.kappa, occupied=occupied)
        modal.setdefault("present", np.ones(self.modes.n_units))  # no phantom unit
        vals = {"V": [speed], "X0": list(X0),
                **{k: list(np.reshape(modal[k], -1)) for k, _ in self._p_blocks if k not in ("V", "X0")}}
        out = []
        for name, n in self._p_blocks:
            v = vals[name]
            if len(v) != n:
                raise ValueError(f"parameter {name}: {len(v)} values, expected {n}")
            out += v
        return np.array(out, float)

    def girder_parameters(self, speed: float, modal: dict) -> np.ndarray:
        """The per-vehicle runtime parameters ``gp`` of ``vehicle_kinematics``/``vehicle_loads``:
        speed and the modes' span and shape data."""
        return np.concatenate([[speed], *(np.reshape(modal[k], -1) for k in ("start", "length", "H_g", "shape_data"))])

    @property
    def vehicle_loads(self) -> ca.Function:
        """``(x, Xc, Xc_on, q, qd, u_irr, gp) -> (Q, u)``: the modal loads and inputs of one
        vehicle (:meth:`girder_parameters` gives ``gp``) with the controller entries of
        :attr:`model`; the kernel's ``vehicle_loads_k`` takes them as a last input ``kappa``."""
        f = self.vehicle_loads_k
        ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in() - 1)]
        return ca.Function("vehicle_loads", ins, f(*ins, ca.DM(self.model.kappa)), f.name_in()[:-1], f.name_out())

    def _split_p(self, P):
        res, i = {}, 0
        for name, n in self._p_blocks:
            res[name] = P[i:i + n]
            i += n
        return res

    # ------------------------------------------------------------ symbolic build
    def _forces(self, xv, Pq, Pqd, ui, D):
        """``(G, u)`` of one vehicle at one stage (SX): the sensitivities of its modal loads
        to the block products ``Pq`` (:meth:`RailRows.block_loads` makes the loads of them)
        and its inputs, the sensor accelerations without their ``phi q''`` term, from the
        block products ``Pq``, ``Pqd`` of ``q``, ``q'`` (symbols) and the span data ``D``
        (:class:`RailRows`); the magnet forces read the inputs without sensor accelerations."""
        iface, vf, rows = self.iface, self.vehicle, self.rows
        Sq, Sqd = rows.scatter(Pq, self.blocks), rows.scatter(Pqd, self.blocks)
        rz_m, ry_m, rz_s, rzd_s, acc_s, rzd_m = rows.motion_of(D, Sq, Sqd)
        g_disp = ca.SX.zeros(self.nu, 1)
        g_disp[iface.in_mag_z.tolist()] = rz_m
        g_disp[iface.in_sen_z.tolist()] = rz_s
        g_disp[iface.in_sen_zd.tolist()] = rzd_s
        if iface.lateral:
            g_disp[iface.in_mag_y.tolist()] = ry_m
        if rows.rate:
            g_disp[iface.in_mag_zd.tolist()] = rzd_m
        u = ui + g_disp
        Fz = vf.outputs(xv, u, iface.out_force_z, ca.DM(iface.magnet_weight))  # the weight rides on the girder
        Fy = vf.outputs(xv, u, iface.out_force_y) if iface.lateral else None
        G = rows.load_sensitivities(D, Pq, Sq, Fz, Fy, (rz_m, ry_m))
        g_acc = ca.SX.zeros(self.nu, 1)
        g_acc[iface.in_sen_zdd.tolist()] = acc_s
        return G, u + g_acc

    def _rates(self, xv, Pqdd, up, D, dsym):
        """``[x' (, v_ctrl), u]`` of one vehicle at one stage (SX) from its inputs ``up`` of
        :meth:`_forces` completed by the sensors' ``phi q''`` (from the block products
        ``Pqdd`` of ``q''``): ``u`` the inputs the rates read (with a delay line, the
        delayed voltages in), from which ``vehicle_record`` gives the recorded outputs."""
        uf = up
        if self.nm > 0 and len(self.iface.in_sen_zdd):
            g_acc = ca.SX.zeros(self.nu, 1)
            g_acc[self.iface.in_sen_zdd.tolist()] = self.rows.sensor_acc_of(D, self.rows.scatter(Pqdd, self.blocks))
            uf = up + g_acc
        ufull, vc = self._delayed_input(xv, uf, dsym)
        return [self.vehicle.rates(xv, ufull)] + ([vc] if dsym else []) + [ufull]

    def _delay_symbols(self):
        """Inputs of the delayed vehicle functions: buffer, step-start controller voltage,
        stage weights (empty without a delay)."""
        if not self.n_delay:
            return []
        nl = self.model.n_loops
        return [ca.SX.sym("buf", self.n_buf), ca.SX.sym("v0", nl), ca.SX.sym("w", self.n_delay + 2)]

    def _delayed_input(self, xv, uf, dsym):
        """``(u, v_ctrl)``: the inputs with the delayed controller voltages added to the
        voltage inputs (open loops), and the controller voltages at ``xv``."""
        if not dsym:
            return uf, None
        m, vf = self.model, self.vehicle
        buf, v0, w = dsym
        nl = m.n_loops
        vc = vf.outputs(xv, uf, m.index([f"{lp}.voltage_ctrl" for lp in m.loop_names()], "outputs"))
        if ca.depends_on(vc, uf[m.index([f"{lp}.voltage" for lp in m.loop_names()], "inputs")]):
            raise RuntimeError("internal error: the controller voltage depends on the applied voltage")
        vd = w[0] * vc + w[1] * v0 + ca.mtimes(ca.reshape(buf, nl, self.n_delay), w[2:])
        E = np.zeros((self.nu, nl))
        E[m.index([f"{lp}.voltage" for lp in m.loop_names()], "inputs"), np.arange(nl)] = 1.0
        return uf + ca.mtimes(ca.DM(E), vd), vc

    def _build(self, coupled: bool = True) -> None:
        nx, nu, nm = self.nx, self.nu, self.vmodes.n_modes  # a vehicle sees the modes of vmodes
        nS = self.vmodes.n_units

        # symbols of one vehicle
        xv = ca.SX.sym("x", nx)
        Xc = ca.SX.sym("Xc")
        Xon = ca.SX.sym("Xc_on")  # position at which "on a span" is decided (mid-step)
        ui = ca.SX.sym("u_irr", nu)
        V = ca.SX.sym("V")
        prm = {"start": ca.SX.sym("start", nS), "length": ca.SX.sym("length", nS), "H_g": ca.SX.sym("H_g", nS),
               "shape_data": ca.SX.sym("shape_data", sum(self.vmodes.data_sizes))}
        gp = ca.vertcat(V, prm["start"], prm["length"], prm["H_g"], prm["shape_data"])
        # once per distinct time: the rows; once per step: the span data; at every stage:
        # their products with q, q', q''
        self.rows = RailRows(self.iface, self.vmodes, self.torsion_coupling) if nm > 0 else None
        rows = self.rows.evaluate(Xc, prm) if nm > 0 else ca.SX(0, 1)
        data = self.rows.span_data(V, Xon, prm) if nm > 0 else ca.SX(0, 1)
        self.vehicle_kinematics = ca.Function("vehicle_kinematics", [Xc, gp], [rows], ["Xc", "gp"], ["R"], _SX_OPTS)
        self.vehicle_span = ca.Function("vehicle_span", [Xon, gp], [data], ["Xc_on", "gp"], ["D"], _SX_OPTS)
        kap = self.vehicle.kappa
        self._stage_functions(xv, ui, rows.sparsity(), ca.SX.sym("D", data.numel()), kap)
        # the recorded outputs, needed at the first stage of a step only, from the inputs
        # the rates read (one function apart: the rates are compiled once, not twice)
        uu = ca.SX.sym("u", nu)
        y = self.vehicle.outputs(xv, uu, self.rec_rows)
        self.vehicle_record = ca.Function("vehicle_record", [xv, uu, kap], [y], ["x", "u", "kappa"], ["y"], _SX_OPTS)
        for fun in (self.vehicle_kinematics, self.vehicle_span, self.vehicle_forces, self.vehicle_rates,
                    self.vehicle_record, *self._cores):
            if fun.has_free():
                raise RuntimeError(f"internal error: {fun.name()} has free variables")
        if coupled:
            self._build_coupled()

    def _stage_functions(self, xv, ui, sp: ca.Sparsity, D, kap) -> None:
        """``vehicle_forces`` and ``vehicle_rates``: their SX cores (:meth:`_forces`,
        :meth:`_rates`) read the rows through the products of their dense blocks
        (:meth:`RailRows.dense_blocks`) with ``q``, ``q'`` and ``q''`` at the rows they use,
        computed around them in MX by one straight-line product function per block shape
        (:meth:`RailRows.product_function`), which every unit and family of that shape
        shares: unrolled per nonzero inside ``vehicle_forces``, the products' code grew
        with the modes a vehicle sees (10.8 thousand lines for 60 modes); the loads are the
        transposed products at the magnets' rows."""
        nu, nm = self.nu, self.vmodes.n_modes
        self.blocks = blocks = self.rows.dense_blocks(sp) if nm else []
        npb = sum(len(b[3]) for b in blocks)
        Pq, Pqd, Pqdd = (ca.SX.sym(n, npb) for n in ("Pq", "Pqd", "Pqdd"))
        up, dsym = ca.SX.sym("u_part", nu), self._delay_symbols()
        dnames = ["buf", "v0", "w"][:len(dsym)]
        rates = self._rates(xv, Pqdd, up, D, dsym)
        if not nm:  # on a rigid track (the ground phase): no loads, the irregularity is the input
            R0, none = ca.SX.sym("R", sp), ca.SX.sym("q", 0)
            self._cores = []
            self.vehicle_forces = ca.Function("vehicle_forces", [xv, none, none, ui, R0, D, kap], [ca.SX(0, 1), ui],
                                              ["x", "q", "qd", "u_irr", "R", "D", "kappa"], ["Q", "u_part"], _SX_OPTS)
            self.vehicle_rates = ca.Function("vehicle_rates", [xv, Pqdd, up, R0, D, kap] + dsym, rates,
                                             ["x", "qdd", "u_part", "R", "D", "kappa"] + dnames,
                                             ["xdot"] + (["v_ctrl"] if dsym else []) + ["u"], _SX_OPTS)
            return
        G, u_f = self._forces(xv, Pq, Pqd, ui, D)
        # the rows each product is needed at (the others are never read), the loads' rows
        used = [ca.which_depends(ca.vertcat(G, u_f), Pq, 1, False), ca.which_depends(ca.vertcat(G, u_f), Pqd, 1, False),
                ca.which_depends(ca.vertcat(*rates), Pqdd, 1, False), [not G[i].is_zero() for i in range(npb)]]
        Pu = [ca.SX.sym(n, sum(f)) for n, f in zip(("Pq", "Pqd", "Pqdd"), used)]
        full = []
        for P, f in zip(Pu, used):
            e, i = ca.SX.zeros(npb), 0
            for r in np.flatnonzero(f):
                e[int(r)], i = P[i], i + 1
            full.append(e)
        G, u_f, *rates = ca.substitute([G[np.flatnonzero(used[3]).tolist()], u_f, *rates], [Pq, Pqd, Pqdd], full)
        outs = ["xdot"] + (["v_ctrl"] if dsym else []) + ["u"]
        rates_core = ca.Function("vehicle_rates_core", [xv, Pu[2], up, D, kap] + dsym, rates,
                                 ["x", "Pqdd", "u_part", "D", "kappa"] + dnames, outs, _SX_OPTS)
        sym, rows = ca.MX.sym, self.rows
        x, q, qd, qdd, U, R = sym("x", self.nx), sym("q", nm), sym("qd", nm), sym("qdd", nm), sym("u_irr", nu), \
            sym("R", sp)
        Dm, K, UP, ds = sym("D", D.numel()), sym("kappa", kap.numel()), sym("u_part", nu), \
            [sym(n, a.sparsity()) for n, a in zip(dnames, dsym)]
        forces_core = ca.Function("vehicle_forces_core", [xv, Pu[0], Pu[1], ui, D, kap], [G, u_f],
                                  ["x", "Pq", "Pqd", "u_irr", "D", "kappa"], ["G", "u_part"], _SX_OPTS)
        Gm, u_part = forces_core(x, rows.block_products(R, blocks, q, used[0]),
                                 rows.block_products(R, blocks, qd, used[1]), U, Dm, K)
        Q, Pdd = rows.block_loads(R, blocks, Gm, used[3]), rows.block_products(R, blocks, qdd, used[2])
        self._cores = [rates_core, forces_core]
        self.vehicle_forces = ca.Function("vehicle_forces", [x, q, qd, U, R, Dm, K], [Q, u_part],
                                          ["x", "q", "qd", "u_irr", "R", "D", "kappa"], ["Q", "u_part"])
        self.vehicle_rates = ca.Function("vehicle_rates", [x, qdd, UP, R, Dm, K] + ds,
                                         rates_core(x, Pdd, UP, Dm, K, *ds), ["x", "qdd", "u_part", "R", "D", "kappa"]
                                         + dnames, rates_core.name_out())

    @property
    def vehicle_loads_k(self) -> ca.Function:
        """``(x, Xc, Xc_on, q, qd, u_irr, gp, kappa) -> (Q, u)``: one vehicle's modal loads
        and inputs (:meth:`_forces`) at centre ``Xc``, "on a span" decided at ``Xc_on``, for
        the girder data ``gp`` (:meth:`girder_parameters`) and controller entries ``kappa``:
        the rows, the span data and the forces of one stage in one function."""
        if not hasattr(self, "_vehicle_loads_k"):
            names = ["x", "q", "qd", "u_irr"]
            ins = [ca.MX.sym(n, *self.vehicle_forces.size_in(i)) for i, n in enumerate(names)]
            Xc, Xon = ca.MX.sym("Xc"), ca.MX.sym("Xc_on")
            gp = ca.MX.sym("gp", *self.vehicle_kinematics.size_in(1))
            kap = ca.MX.sym("kappa", *self.vehicle_forces.size_in(6))
            out = self.vehicle_forces(*ins, self.vehicle_kinematics(Xc, gp), self.vehicle_span(Xon, gp), kap)
            x, q, qd, ui = ins
            self._vehicle_loads_k = ca.Function("vehicle_loads", [x, Xc, Xon, q, qd, ui, gp, kap], list(out),
                                                ["x", "Xc", "Xc_on", "q", "qd", "u_irr", "gp", "kappa"], ["Q", "u"])
        return self._vehicle_loads_k

    def _split_state(self, X, n: int):
        """``(x, buffers, rest, q, q')`` of the coupled state with ``n`` occupied slots (the
        first ones): x (nx x n) and buffers (n_buf x n) of those, ``rest`` the states of the
        empty slots (passed through)."""
        nxe, Nv, nm = self.nx_ext, self.n_vehicles, self.nm
        Xe = ca.reshape(X[:nxe * n], nxe, n)
        return Xe[:self.nx, :], Xe[self.nx:, :], X[nxe * n:nxe * Nv], X[nxe * Nv:nxe * Nv + nm], X[nxe * Nv + nm:]

    def _join_state(self, xv, bv, rest, q, qd):
        """The coupled state vector of :meth:`_split_state`'s parts."""
        return ca.vertcat(ca.vec(ca.vertcat(xv, bv)), rest, q, qd)

    def _pad(self, M, rows: int):
        """``vec(M)`` of the ``n`` occupied slots' columns followed by the zeros of the empty
        slots (``rows`` per slot)."""
        n = M.size2()
        return ca.vertcat(ca.vec(M), ca.MX.zeros(rows * (self.n_vehicles - n)))

    def counts(self) -> list:
        """The cases of :meth:`_by_count`: 0 to :data:`DEDICATED_COUNTS` occupied slots, each
        a case of its own, then (with more slots) :data:`ANY_COUNT` for any larger number."""
        dedicated = list(range(min(self.n_vehicles, DEDICATED_COUNTS) + 1))
        return dedicated + ([ANY_COUNT] if self.n_vehicles > DEDICATED_COUNTS else [])

    def _by_count(self, name: str, ins: list, names: list, outs: list, case, alone: bool = False,
                  idle=None) -> ca.Function:
        """``name(*ins) -> outs``: a switch on the number of occupied slots (the sum of the
        ``occupied`` flags of ``P``, an input), case ``n`` of :meth:`counts` being
        ``case(n)`` (MX outputs of ``ins``, a function of the n first slots, or, for
        :data:`ANY_COUNT`, of every slot, each evaluated only when occupied): only the
        occupied slots' vehicle functions are evaluated.  With ``alone``, a second set of
        cases, ``case(n, True)``, runs when the second unit is a phantom (its ``present``
        flag 0): each case writes its outputs in place, so the switch copies nothing.
        ``idle`` (an MX flag of ``ins``) selects case 0, no slot evaluated, where it is 1."""
        counts = self.counts()
        cases = [ca.Function(f"{name}_{n}", ins, case(n), names, outs) for n in counts]
        pp = self._split_p(ins[names.index("P")])
        index = ca.sum1(pp["occupied"])
        if alone:
            cases += [ca.Function(f"{name}_alone_{n}", ins, case(n, True), names, outs) for n in counts]
            # every count past the dedicated ones is the last case of its set
            index = ca.fmin(index, len(counts) - 1) + len(counts) * (1 - pp["present"][1])
        if idle is not None:
            index = ca.if_else(idle, 0, index)
        switch = ca.Function.conditional(name + "_by_count", cases[:-1], cases[-1])
        return ca.Function(name, ins, switch.call([index, *ins]), names, outs)

    def _context(self, P, n) -> dict:
        """What every stage of a step with ``n`` occupied slots reads from the runtime
        parameters ``P`` (MX): the blocks ``pp``, the slots' girder data ``gp`` and the
        ``gather``/``scatter`` maps between the window's modes and the slots'; for
        :data:`ANY_COUNT`, every slot (``n`` all of them) with its ``occupied`` flag
        (``mask``, a row), by which :meth:`_per_slot` evaluates it or not."""
        pp, mask = self._split_p(P), None
        if n == ANY_COUNT:
            n, mask = self.n_vehicles, pp["occupied"].T
        gather, scatter, gpv = None, None, None
        if n == 0:  # no vehicle: the girder alone
            pass
        elif self.vehicle_units is None:  # every slot sees every mode
            gather, scatter = (lambda v: v), ca.sum2
            gpv = P[:self.n_gp]  # [V; start; length; H_g; shape_data], read in place
        else:  # each slot sees its own units (runtime selection)
            J = self.vehicle_units
            maps = SlotMaps(self.modes, J, n, pp["first"][:n])
            gather, scatter = maps.gather, maps.scatter
            gpv = maps.unit_data(pp["V"], pp["start"], pp["length"], pp["H_g"], pp["shape_data"])
        return {"pp": pp, "gp": gpv, "gather": gather, "scatter": scatter, "n": n, "mask": mask}

    def _per_slot(self, ctx: dict, name: str, *args):
        """The per-vehicle function ``name`` mapped over the context's occupied slots; a
        large argument of one column (the girder data every slot shares, with the splines
        of tabulated modes as runtime data: 115685 values for a 3-span FE girder) is passed
        to every slot as it is instead of being repeated per slot (a small one is repeated,
        by the plain map, as before)."""
        n, mask = ctx["n"], ctx["mask"]
        fun = getattr(self, name)
        if mask is not None:  # every slot, through the switch of its occupied flag
            fun, args = self._when_occupied(fun), (mask, *args)
        shared = [n > 1 and a.size2() == 1 and a.numel() > SHARED_MIN for a in args]
        return (fun.map(n, shared, [False] * fun.n_out()) if any(shared) else fun.map(n, "serial"))(*args)

    def _when_occupied(self, fun: ca.Function) -> ca.Function:
        """``(occupied, *args) -> fun(*args)`` for a slot that holds a vehicle (flag 1),
        zeros of ``fun``'s outputs for an empty one (flag 0, nothing evaluated)."""
        key = fun.name()
        if key not in self._switches:
            # straight-line stores of the zeros (SX), one pass (an MX zero is cleared, then copied)
            ins = [ca.SX.sym(fun.name_in(i), fun.sparsity_in(i)) for i in range(fun.n_in())]
            empty = ca.Function(f"{key}_empty", ins, [ca.SX.zeros(fun.sparsity_out(i)) for i in range(fun.n_out())],
                                fun.name_in(), fun.name_out())
            self._switches[key] = ca.Function.conditional(f"{key}_when_occupied", [empty], fun)
        return self._switches[key]

    def _rows_at(self, ctx: dict, t):
        """The occupied slots' rows (:class:`RailRows`) at time ``t`` (no columns without any)."""
        pp, n = ctx["pp"], ctx["n"]
        if not n:
            return ca.MX(self.vehicle_kinematics.size1_out(0), 0)
        return self._per_slot(ctx, "vehicle_kinematics", (pp["X0"][:n] + pp["V"] * t).T, ctx["gp"])

    def _span_at(self, ctx: dict, t_on):
        """The occupied slots' span data (:meth:`RailRows.span_data`), "on a span" decided
        at ``t_on`` (None without any)."""
        pp, n = ctx["pp"], ctx["n"]
        return self._per_slot(ctx, "vehicle_span", (pp["X0"][:n] + pp["V"] * t_on).T, ctx["gp"]) if n else None

    def _stage(self, ctx: dict, S, U, R, D, v0=None, w=None, record: bool = False):
        """The coupled right-hand side at one RK4 stage of the state parts ``S = (x,
        buffers, q, q')`` of the occupied slots (:meth:`_split_state`), from their rows
        ``R`` and span data ``D`` (MX), ``U`` their inputs (nu x n): ``(x', q'', Y, v_ctrl)``;
        ``Y`` (the recorded outputs, n_rec x n) only with ``record``."""
        nm, n = self.nm, ctx["n"]
        Xv, Bv, qm, qdm = S
        pp = ctx["pp"]
        if n == 0:
            qddm = - 2 * pp["zeta"] * pp["omega"] * qdm - pp["omega"] ** 2 * qm if nm > 0 else ca.MX(0, 1)
            return ca.MX(self.nx, 0), qddm, ca.MX(self.n_rec, 0) if record else None, None
        gather = ctx["gather"]
        kap = pp["kappa"]
        Qall, Upart = self._per_slot(ctx, "vehicle_forces", Xv, gather(qm), gather(qdm), U, R, D, kap)
        if nm > 0:
            qddm = ctx["scatter"](Qall) - 2 * pp["zeta"] * pp["omega"] * qdm - pp["omega"] ** 2 * qm
        else:
            qddm = ca.MX(0, 1)
        extra = []
        if self.n_delay:
            v0 = ca.MX.zeros(self.model.n_loops, n) if v0 is None else v0
            w = ca.DM(np.eye(self.n_delay + 2)[:, 0]) if w is None else w  # the undelayed loop
            extra = [Bv, v0, w]
        outs = self._per_slot(ctx, "vehicle_rates", Xv, gather(qddm), Upart, R, D, kap, *extra)
        Y = self._per_slot(ctx, "vehicle_record", Xv, outs[-1], kap) if record else None
        return outs[0], qddm, Y, (outs[1] if self.n_delay else None)

    def _rhs_case(self, n: int, X, t, t_on, U, P, v0=None, w=None, record: bool = False):
        """The coupled right-hand side with ``n`` occupied slots: ``(Xdot, Y, G, v_ctrl)``
        (MX; an empty slot's rates, outputs and controller voltages are zeros)."""
        ctx = self._context(P, n)
        n = ctx["n"]
        xv, bv, _, qm, qdm = self._split_state(X, n)
        v0 = None if v0 is None else v0[:, :n]
        xdot, qddm, Y, vc = self._stage(ctx, (xv, bv, qm, qdm), ca.reshape(U[:self.nu * n], self.nu, n),
                                        self._rows_at(ctx, t), self._span_at(ctx, t_on), v0, w, record)
        Xdot = self._pad(ca.vertcat(xdot, ca.MX.zeros(self.n_buf, n)), self.nx_ext)
        nl = self.model.n_loops
        vc = ca.horzcat(vc if n else ca.MX(nl, 0), ca.MX.zeros(nl, self.n_vehicles - n)) if self.n_delay else None
        return ca.vertcat(Xdot, qdm, qddm), (self._pad(Y, self.n_rec) if record else None), \
            ca.vertcat(qm, qddm), vc

    def _build_coupled(self) -> None:
        """The coupled right-hand side (MX, vehicles mapped), the recorder and one RK4 step."""
        nu, Nv, M = self.nu, self.n_vehicles, self.n_delay
        X = ca.MX.sym("X", self.n_state)
        t, t_on = ca.MX.sym("t"), ca.MX.sym("t_on")
        U = ca.MX.sym("U", nu * Nv)
        P = ca.MX.sym("P", self.n_p)
        dl = [ca.MX.sym("v0", self.model.n_loops, Nv), ca.MX.sym("w", M + 2)] if M else []
        ins, names = [X, t, t_on, U, P] + dl, ["X", "t", "t_on", "U", "P"] + ["v0", "w"][:len(dl)]

        def rhs_case(n: int) -> list:
            Xdot, _, _, vc = self._rhs_case(n, *ins)
            return [Xdot] + ([vc] if M else [])

        self._rhs_on = self._by_count("coupled_rhs_on", ins, names, ["Xdot"] + (["v_ctrl"] if M else []), rhs_case)
        self._rec_on = self._by_count("coupled_record_on", ins, names, ["Y", "G"],
                                      lambda n: list(self._rhs_case(n, *ins, record=True)[1:3]))
        # without a delay the loops are closed; with one, the undelayed loop (weight 1 on the
        # stage's own controller voltage): the same equilibrium, for the static state
        undelayed = [ca.DM.zeros(self.model.n_loops, Nv), ca.DM(np.eye(M + 2)[:, 0])] if M else []
        on = self._rhs_on(X, t, t_on, U, P, *undelayed)
        self.rhs_on = ca.Function("coupled_rhs_on_undelayed", [X, t, t_on, U, P], [on[0] if M else on],
                                  ["X", "t", "t_on", "U", "P"], ["Xdot"])
        self.rhs = ca.Function("coupled_rhs", [X, t, U, P], [self.rhs_on(X, t, t, U, P)], ["X", "t", "U", "P"],
                               ["Xdot"])
        self.record = ca.Function("coupled_record", [X, t, U, P], self._rec_on(X, t, t, U, P, *undelayed),
                                  ["X", "t", "U", "P"], ["Y", "G"])
        if M:
            v_on = self._rhs_on(X, t, t, U, P, *undelayed)[1]  # "on a span" decided at t itself
            self.controller_voltage = ca.Function("coupled_v_ctrl", [X, t, U, P], [v_on], ["X", "t", "U", "P"],
                                                  ["v_ctrl"])
        self.step = self._build_step()
        if self.step.has_free():
            raise RuntimeError("internal error: coupled_step has free variables")

    def _build_step(self, n_block: int = 1) -> ca.Function:
        """``n_block`` RK4 steps chained (``coupled_step`` for one), with the delay line's
        per-step weights ``W`` when there is one: inputs ``X``, ``t``, ``h`` (1 x n_block),
        ``U0``, ``Uh``, ``U1`` ((nu*Nv) x n_block), ``P`` (, ``W``); outputs the state after
        the last step and ``Y``, ``G`` at the start of each.  A switch on the number of
        occupied slots (:meth:`_by_count`) runs the vehicles of those only: the states of
        the empty slots pass through the block untouched and their ``Y`` are zeros.  The
        rows are evaluated once per distinct time: a step's second and third stages share
        theirs, and a step starts from the rows its predecessor in the block ended with."""
        nu, Nv, M = self.nu, self.n_vehicles, self.n_delay
        X = ca.MX.sym("X", self.n_state)
        t, h = ca.MX.sym("t", 1, n_block), ca.MX.sym("h", 1, n_block)
        P = ca.MX.sym("P", self.n_p)
        Us = [ca.MX.sym(n, nu * Nv, n_block) for n in ("U0", "Uh", "U1")]
        W = ca.MX.sym("W", 3 * (M + 2) + 1, n_block) if M else None
        ins, names = [X, t, h, *Us, P], ["X", "t", "h", "U0", "Uh", "U1", "P"]
        if M:
            ins, names = ins + [W], names + ["W"]

        def case(count, alone: bool = False) -> list:
            # alone: the first unit by itself (self.single), on its entries of X and P
            m, Pm, put = (self.single, P[self._single_p], self._single_put) if alone else (self, P, None)
            ctx = m._context(Pm, count)
            n = ctx["n"]
            xv, bv, rest, qm, qdm = self._split_state(X, n)
            if alone:
                qm, qdm = qm[self._single_modes], qdm[self._single_modes]
            S, R, Ys, Gs = (xv, bv, qm, qdm), m._rows_at(ctx, t[0]), [], []
            for k in range(n_block):
                Uk = [ca.reshape(Ux[:nu * n, k], nu, n) for Ux in Us]
                Rm, R1 = m._rows_at(ctx, t[k] + 0.5 * h[k]), m._rows_at(ctx, t[k] + h[k])
                args = [*S, t[k], h[k], *Uk, R, Rm, R1, Pm] + ([W[:, k]] if M else [])
                *S, Y, G = m._rk4_function(count)(*args)
                R = R1
                Ys.append(self._pad(Y, self.n_rec))
                Gs.append(G if put is None else ca.vertcat(put(G[:m.nm]), put(G[m.nm:])))
            q, qd = (S[2], S[3]) if put is None else (put(S[2]), put(S[3]))
            return [self._join_state(S[0], S[1], rest, q, qd), ca.horzcat(*Ys), ca.horzcat(*Gs)]

        # a block of padding steps only (h = 0: the last call of a segment) moves nothing and
        # records nothing: case 0, the girder alone, takes its steps without the vehicles
        return self._by_count("coupled_step" if n_block == 1 else f"coupled_steps_{n_block}", ins, names,
                              ["Xn", "Y", "G"], case, alone=self.single is not None, idle=ca.sum2(h) == 0)

    def _rk4_function(self, count) -> ca.Function:
        """One RK4 step of ``count`` occupied slots (:meth:`counts`) and the girder
        (:meth:`_rk4`) as a function (one C function per case, called by every step of a
        block): ``(x, buffers, q, q', t, h, U0, Uh, U1, R0, Rm, R1, P (, w)) -> (x, buffers,
        q, q', Y, G)``."""
        if count not in self._rk4_functions:
            n = self.n_vehicles if count == ANY_COUNT else count
            nu, M, R = self.nu, self.n_delay, self.vehicle_kinematics.sparsity_out(0)
            sym = ca.MX.sym
            ins = [sym("x", self.nx, n), sym("buf", self.n_buf, n), sym("q", self.nm), sym("qd", self.nm), sym("t"),
                   sym("h"), *(sym(u, nu, n) for u in ("U0", "Uh", "U1")),
                   *(sym(r, ca.repmat(R, 1, n)) for r in ("R0", "Rm", "R1")), sym("P", self.n_p)]
            ins += [sym("w", 3 * (M + 2) + 1)] if M else []
            names = ["x", "buf", "q", "qd", "t", "h", "U0", "Uh", "U1", "R0", "Rm", "R1", "P"] + ["w"] * bool(M)
            ctx = self._context(ins[12], count)
            outs = self._rk4(ctx, *ins[:12], *ins[13:])
            self._rk4_functions[count] = ca.Function(f"coupled_rk4_{count}", ins, outs, names,
                                                     ["x_next", "buf_next", "q_next", "qd_next", "Y", "G"])
        return self._rk4_functions[count]

    def _rk4(self, ctx: dict, xv, bv, q, qd, t, h, U0, Uh, U1, R0, Rm, R1, W=None):
        """One RK4 step of the state parts ``(x, buffers, q, q')`` (:meth:`_stage`) of the
        occupied slots from their rows at ``t``, ``t + h/2``, ``t + h``: ``(x, buffers, q,
        q', Y, G)`` after the step; the empty slots take no part."""
        M, n = self.n_delay, ctx["n"]
        ws = [W[k * (M + 2):(k + 1) * (M + 2)] for k in range(3)] if M else [None] * 3
        # every stage decides "on a span" at mid-step: with the support crossings made step
        # boundaries (simulation.timeline) the right-hand side is then smooth over each
        # step, and a crossing that falls exactly on a step start is on the right side
        D = self._span_at(ctx, t + 0.5 * h)
        S = (xv, bv, q, qd)

        def at(c, slope):  # the stage state S + c slope, slope = (x', q', q'')
            return xv + c * slope[0], bv, q + c * slope[1], qd + c * slope[2]

        def slopes(Sx, Us, Rs, v0, w, record=False):
            xdot, qdd, Y, vc = self._stage(ctx, Sx, Us, Rs, D, v0, w, record)
            return (xdot, Sx[3], qdd), Y, vc

        s1, Y0, vc1 = slopes(S, U0, R0, ca.MX.zeros(self.model.n_loops, n) if M else None, ws[0], record=True)
        s2 = slopes(at(0.5 * h, s1), Uh, Rm, vc1, ws[1])[0]
        s3 = slopes(at(0.5 * h, s2), Uh, Rm, vc1, ws[1])[0]
        s4 = slopes(at(h, s3), U1, R1, vc1, ws[2])[0]
        xn, _, qn, qdn = at(h / 6.0, [s1[i] + 2 * s2[i] + 2 * s3[i] + s4[i] for i in range(3)])
        bn = self._push(bv, vc1, W[-1]) if M and n else bv
        if M and ctx["mask"] is not None:  # an empty slot's buffer stays as it is
            bn = ca.if_else(ca.repmat(ctx["mask"], self.n_buf, 1), bn, bv)
        return [xn, bn, qn, qdn, Y0, ca.vertcat(q, s1[2])]

    def _push(self, buf, vc1, push):
        """Each delay buffer (columns of ``buf``) shifted by the step-start controller
        voltages ``vc1`` (when ``push`` is 1; unchanged when 0)."""
        shifted = ca.vertcat(vc1, buf[:self.n_buf - self.model.n_loops, :])
        return push * shifted + (1 - push) * buf

    def static_state(self, P: np.ndarray) -> np.ndarray:
        """The coupled state at rest for the runtime parameters ``P`` at speed 0 without
        irregularity: the parked vehicles levitating on the girder sagging under their
        weight (each delay buffer holds the controller voltage of that state).  For the
        linear vehicle the right-hand side is affine in the state, so it is one linear
        solve with its exact Jacobian; the nonlinear one is solved by Newton's method from
        the same start."""
        X = ca.MX.sym("X", self.n_state)
        zero_u = np.zeros(self.nu * self.n_vehicles)
        f = self.rhs(X, 0.0, zero_u, P)
        F = ca.Function("affine_rhs", [X], [f, ca.jacobian(f, X)])
        keep = np.ones(self.n_state, bool)  # the buffer rows have no dynamics: solved apart
        occupied = np.asarray(self._split_p(np.asarray(P, float))["occupied"]) == 1.0
        # the rows of a vehicle (an empty slot's stay zero)
        keep[:self.nx_ext * self.n_vehicles] = np.concatenate(
            [np.r_[np.full(self.nx, o), np.zeros(self.n_buf, bool)] for o in occupied])
        Xs = np.zeros(self.n_state)
        for _ in range(1 if self.vehicle.linear else NEWTON_MAX_ITERATIONS):
            f0, J = (np.asarray(v) for v in F(Xs))
            dX = np.linalg.solve(J[np.ix_(keep, keep)], f0.ravel()[keep])
            Xs[keep] = Xs[keep] - dX
            if np.abs(dX).max() <= 1e-14 * (1.0 + np.abs(Xs).max()):  # converged (quadratically)
                break
        return self.with_history(Xs, P)

    def with_history(self, X: np.ndarray, P: np.ndarray) -> np.ndarray:
        """``X`` with every delay buffer filled with the controller voltages of the state
        ``X`` itself (a constant history; at rest without irregularity)."""
        if not self.n_delay:
            return X
        X = np.array(X, float)
        vc = np.asarray(self.controller_voltage(X, 0.0, np.zeros(self.nu * self.n_vehicles), P))  # nl x Nv
        for s in range(self.n_vehicles):
            X[s * self.nx_ext + self.nx:(s + 1) * self.nx_ext] = np.tile(vc[:, s], self.n_delay)
        return X

    # ------------------------------------------------------------ hashing / compiling
    def model_hash(self) -> str:
        """Hash of the exact step function (its serialised CasADi graph holds every constant
        of the vehicle but the controller entries, which are runtime data, and the
        structure), the steps per block of a chunk, the CasADi version and the platform."""
        if not hasattr(self, "_hash"):
            h = hashlib.sha256(self.step.serialize().encode())
            h.update(f"{ca.__version__}|{sys.platform}|{sys.implementation.cache_tag}|block {STEP_BLOCK}|chain"
                     .encode())
            self._hash = h.hexdigest()[:20]
        return self._hash

    def chunk(self, n_steps: int, compiled: bool | None = None) -> ca.Function:
        """``n_steps`` RK4 steps chained (blocks of :data:`STEP_BLOCK`
        steps, or of the largest power of two below it that divides ``n_steps``, in which
        each step starts from the rows its predecessor ended with): inputs ``X`` (initial state),
        ``t`` and ``h`` (1 x n), ``U0, Uh, U1`` ((nu*Nv) x n), ``P`` (and with a delay line
        ``W``, (3 (capacity + 2) + 1) x n); outputs ``X_end`` (state after the last step),
        ``Y`` (recorded vehicle outputs) and ``G`` (``[q; q'']`` of the girder), both at the
        start of each step.  Waits for its compile (:meth:`request_chunk` does not)."""
        got = self.request_chunk(n_steps, compiled)
        if isinstance(got, codegen.Build):
            got = self._chunks[(n_steps, compiled)] = got.result()
        return got

    def request_chunk(self, n_steps: int, compiled: bool | None = None) -> "ca.Function | codegen.Build":
        """:meth:`chunk` without waiting: the function, or the :class:`~.codegen.Build` whose
        compiler runs in the background (``.result()`` gives the function; :meth:`chunk`
        then returns it too), so that the kernels of several girder windows compile side
        by side, each while the next one is being built."""
        key = (n_steps, compiled)
        if key in self._chunks:
            return self._chunks[key]
        name = f"maglev_{self.model_hash()}_{n_steps}"
        acc = self._chained(n_steps, name)
        want = compiler_available() is not None if compiled is None else compiled
        what = f"{self.model.kind} vehicle ({self.model.magnet} magnet) x {self.n_vehicles}, {self.nm} girder modes" + \
            (f", delay line of {self.n_delay}" if self.n_delay else "")
        fun = codegen.request(acc, name, what, native=True) if want else acc  # for this processor
        self._chunks[key] = fun
        return fun

    def _chained(self, n_steps: int, name: str) -> ca.Function:
        """The chunk of :meth:`chunk` as a CasADi function (not compiled)."""
        n_block = next(b for b in (STEP_BLOCK, 4, 2, 1) if n_steps % b == 0)
        block = self.step if n_block == 1 else self._build_step(n_block)
        ins = [ca.MX.sym(n, *self.step.size_in(i)) if i in (0, 6) else
               ca.MX.sym(n, self.step.size_in(i)[0], n_steps)
               for i, n in enumerate(self.step.name_in())]
        # the blocks one after another, each reading its columns of t, h, U (and W) and the
        # runtime parameters P in place (a mapaccum would copy P for every block: with the
        # splines of tabulated modes as runtime data, 16 x 115681 values per call)
        X, Ys, Gs = ins[0], [], []
        for b in range(n_steps // n_block):
            cols = slice(b * n_block, (b + 1) * n_block)
            X, Y, G = block(*[v if i in (0, 6) else v[:, cols] for i, v in enumerate([X, *ins[1:]])])
            Ys.append(Y)
            Gs.append(G)
        return ca.Function(name, ins, [X, ca.horzcat(*Ys), ca.horzcat(*Gs)], self.step.name_in(), ["X_end", "Y", "G"])

    def _single_maps(self) -> None:
        """How the first unit alone (:attr:`single`) reads this window's state and
        parameters: ``_single_modes``, its modes' entries in the window's modal vector;
        ``_single_p``, its parameter vector's entries in this one's (the first unit's of
        every per-unit and per-mode block); ``_single_put``, its modal vector back in place
        (the phantoms' entries 0: a product with a 0/1 matrix of one entry per row, exact)."""
        local = np.array([m.index for m in self.modes.modes if m.span == 0], dtype=int)
        E = ca.DM(ca.Sparsity.triplet(self.nm, len(local), local.tolist(), list(range(len(local)))), 1.0)
        at, ip = self._split_p(np.arange(self.n_p)), []  # each block's entries of P
        for name, n in self.single._p_blocks:
            ip += at[name][local if name in ("omega", "zeta") else np.arange(n)].tolist()
        self._single_modes, self._single_p = local.tolist(), ip
        self._single_put = lambda v: ca.mtimes(E, v)


_PRODUCTS: dict = {}  # (block rows, block columns, rows read, transposed) -> RailRows.product_function


class RailRows:
    """The kinematic rows of one vehicle on girder modes, split by what they depend on.

    The mode shapes at the vehicle's points depend on its position only, not on the state:
    :meth:`evaluate` gives them once per distinct time (an RK4 step has three: t, t + h/2,
    t + h) as one packed matrix ``R``, the *rows*: the section shapes ``w, v, theta`` of
    every mode and their x-derivatives (orders 1, 2 where the chain rule of Eqs.
    (32b)-(32c) needs them) at the *distinct* positions of the magnets and of the sensors
    (paired left and right points share one), unmasked.  What holds for a whole step is the
    *span data* ``D`` of :meth:`span_data`: the speed, the units' ``H_g`` and the span
    locator of every distinct point on every unit, decided at ``Xon``.

    Every stage computes the products of the rows with ``q`` and ``q'`` unit by unit
    (:meth:`products`; in the compiled kernel from the dense blocks of :meth:`dense_blocks`)
    and from them (:meth:`motion_of`, :meth:`sensor_acc_of`) each unit's section motion at
    each distinct point (e.g. ``on (w q)`` over the unit's modes, ``V on (w' q)``), then the
    rail motion of every point by :func:`~maglev_ctrl.guideway.modal.rail_maps` applied to
    those (the map is linear; its columns are then units, ``H_g`` the unit's).  The modal
    loads ``Q = Z^T F_z + Y^T F_y`` (Eq. 33) are the exact transpose of the same
    computation (:meth:`load_sensitivities`: reverse-mode differentiation of ``F . r`` in
    the products of ``q``, then the transposed products of :meth:`block_loads`).  With
    ``torsion_coupling = "paper"`` the rail motion leaves the twist out and the loads keep
    it (Eq. 32a)."""

    def __init__(self, iface, modes: ModalModel, torsion_coupling: str):
        self.modes = modes
        self.twist = torsion_coupling == "consistent"
        self.lateral = bool(iface.lateral)
        self.rate = len(iface.in_mag_zd) > 0  # kinds that read the rail velocity at the magnets
        x_m, idx_m = np.unique(np.asarray(iface.magnet_x, float), return_inverse=True)
        x_s, idx_s = np.unique(np.asarray(iface.sensor_x, float), return_inverse=True)
        self.x = {"m": x_m, "s": x_s}
        self.ey = {"m": np.asarray(iface.magnet_y, float), "s": np.asarray(iface.sensor_y, float)}
        self.idx = {"m": idx_m.tolist(), "s": idx_s.tolist()}
        self.units = [[m.index for m in modes.modes if m.span == u] for u in range(modes.n_units)]
        # the blocks of R: "<points><component><order>"; theta only where it acts
        twist = {"m": self.lateral or bool(np.any(self.ey["m"] != 0)), "s": bool(np.any(self.ey["s"] != 0))}
        comps = {"m": "W" + "V" * self.lateral, "s": "W"}
        self.orders = {"m": (0, 1) if self.rate else (0,), "s": (0, 1, 2) if len(x_s) else ()}
        self._at, i = {}, 0
        for pts in ("m", "s"):
            for o in self.orders[pts]:
                for c in comps[pts][:1 if o else None] + "T" * twist[pts]:
                    self._at[f"{pts}{c}{o}"] = slice(i, i + len(self.x[pts]))
                    i += len(self.x[pts])
        self.n_rows = i
        nS = modes.n_units
        self.n_data = 1 + nS + (len(x_m) + len(x_s)) * nS  # V, H_g, the locators

    # ------------------------------------------------------------ per time, per step
    def evaluate(self, Xc, prm):
        """The packed rows ``R`` (n_rows x n_modes, SX, structurally sparse) of a vehicle
        whose centre is at ``Xc``, for the modes' runtime parameters ``prm`` (``start``,
        ``length``, ``H_g``, ``shape_data``): each unit's shapes, unmasked, of the section
        components the blocks hold (the sensors need no lateral shapes)."""
        out: dict = {}
        for pts, orders in self.orders.items():
            comps = [c for c, name in enumerate("WVT") if any(f"{pts}{name}{o}" in self._at for o in orders)]
            for u in range(self.modes.n_units):
                S = self.modes.unit_shapes(CASADI, u, Xc + ca.DM(self.x[pts]) - prm["start"][u], orders, prm,
                                           comps)
                for o in orders:
                    for c, M in zip("WVT", S[o]):
                        key = f"{pts}{c}{o}"
                        out[key] = M if key not in out else out[key] + M
        return ca.vertcat(*(out[name] for name in self._at))

    def span_data(self, V, Xon, prm):
        """The span data ``D`` of a step: ``[V; H_g (per unit); on]``, ``on`` the span
        locator (:func:`~maglev_ctrl.guideway.modal.on_unit`) of every distinct magnet and
        sensor position on every unit, decided with the vehicle centre at ``Xon``."""
        on = [on_unit(Xon + ca.DM(self.x[pts]), prm["start"][u], prm["length"][u])
              for pts in ("m", "s") for u in range(self.modes.n_units)]
        return ca.vertcat(V, prm["H_g"], *on)

    def _unpack(self, D):
        """``(V, H_g, {points: on (n_points x n_units)})`` of the span data."""
        nS, n_m, n_s = self.modes.n_units, len(self.x["m"]), len(self.x["s"])
        on_m = ca.reshape(D[1 + nS:1 + nS + n_m * nS], n_m, nS)
        on_s = ca.reshape(D[1 + nS + n_m * nS:], n_s, nS)
        return D[0], D[1:1 + nS], {"m": on_m, "s": on_s}

    def block(self, R, name: str):
        """One block of the packed rows (None when the rows leave it out)."""
        return R[self._at[name], :] if name in self._at else None

    # ------------------------------------------------------------ products with the modes
    def products(self, R, v):
        """The rows times a modal vector, unit by unit: ``S[:, u] = R[:, modes of u] v[modes
        of u]`` (n_rows x n_units); every section motion of a stage is a combination of the
        products of ``q`` and ``q'`` (and, for the sensors' ``phi q''``, of ``q''``)."""
        return ca.horzcat(*[ca.mtimes(R[:, iu], v[iu]) for iu in self.units])

    def dense_blocks(self, sp: ca.Sparsity) -> list[tuple[int, int, int, tuple[int, ...], int]]:
        """The nonzeros of packed rows of sparsity ``sp`` as dense blocks: runs of consecutive
        modes of one unit with the same nonzero rows (a family's modes on a unit: its
        shapes at the points it moves), ``(first mode, end mode, unit, rows, offset)`` in mode
        order; block ``b`` is the column-major ``len(rows) x (end - first)`` matrix at
        ``offset`` of the nonzeros (a mode with no nonzero row is in no block)."""
        unit_of = np.empty(sp.size2(), int)
        for u, iu in enumerate(self.units):
            unit_of[iu] = u
        ci, ri, out = sp.colind(), sp.row(), []
        for m in range(sp.size2()):
            rows = tuple(ri[ci[m]:ci[m + 1]])
            if not rows:
                continue
            if out and out[-1][1] == m and out[-1][2] == unit_of[m] and out[-1][3] == rows:
                out[-1][1] = m + 1
            else:
                out.append([m, m + 1, int(unit_of[m]), rows, ci[m]])
        return [tuple(b) for b in out]

    def _dense(self, R, block):
        first, end, _, rows, offset = block
        return ca.reshape(R.nz[offset:offset + len(rows) * (end - first)], len(rows), end - first)

    @staticmethod
    def product_function(k: int, n: int, rows: tuple[int, ...], transposed: bool = False) -> ca.Function:
        """``(A (k x n), v) -> A[rows, :] v`` (``A[rows, :]^T v`` when ``transposed``, ``v``
        then one value per row of ``rows``) as straight-line code (SX), one function per
        shape and rows: the blocks of every unit and family alike call the same one."""
        key = (k, n, rows, transposed)
        if key not in _PRODUCTS:
            A = ca.SX.sym("A", k, n)
            v = ca.SX.sym("v", len(rows) if transposed else n)
            M = A[list(rows), :]
            # named by its content (the rows it reads), not by the order of creation: the
            # graph's serialisation, so the cache entry of a kernel, holds the names
            tag = hashlib.sha256(repr(rows).encode()).hexdigest()[:8]
            name = f"dense_{'t' * transposed}product_{k}x{n}_{tag}"
            _PRODUCTS[key] = ca.Function(name, [A, v], [ca.mtimes(M.T if transposed else M, v)], ["A", "v"], ["Av"],
                                         _SX_OPTS)
        return _PRODUCTS[key]

    @staticmethod
    def _rows_used(blocks, used):
        """Per block, the rows (within it) whose entry of the stacked products is ``used``."""
        out, i = [], 0
        for b in blocks:
            k = len(b[3])
            out.append(tuple(r for r in range(k) if used[i + r]))
            i += k
        return out

    def block_products(self, R, blocks, v, used):
        """The products of ``v`` with the dense blocks of ``R`` (MX: a call of
        :meth:`product_function` each) at the entries ``used`` (a flag per stacked row of
        the blocks), stacked: :meth:`scatter` makes :meth:`products` of them."""
        parts = [self.product_function(len(b[3]), b[1] - b[0], rows)(self._dense(R, b), v[b[0]:b[1]])
                 for b, rows in zip(blocks, self._rows_used(blocks, used)) if rows]
        return ca.vertcat(*parts) if parts else ca.MX(0, 1)

    def scatter(self, P, blocks):
        """:meth:`products` (n_rows x n_units) from the stacked block products ``P``."""
        S, i = type(P)(self.n_rows, self.modes.n_units), 0
        for _, _, u, rows, _ in blocks:
            S[list(rows), u] = S[list(rows), u] + P[i:i + len(rows)]
            i += len(rows)
        return S

    def block_loads(self, R, blocks, G, used):
        """``Q = R^T G`` restricted to each block (MX), ``G`` the sensitivities of the block
        products at the entries ``used`` (the others are zero): the modal loads, zero for a
        mode in no block."""
        parts, i, done = [], 0, 0
        for b, rows in zip(blocks, self._rows_used(blocks, used)):
            if b[0] > done:
                parts.append(ca.MX.zeros(b[0] - done))
            f = self.product_function(len(b[3]), b[1] - b[0], rows, True)
            parts.append(f(self._dense(R, b), G[i:i + len(rows)]) if rows else ca.MX.zeros(b[1] - b[0]))
            i, done = i + len(rows), b[1]
        if done < self.modes.n_modes:
            parts.append(ca.MX.zeros(self.modes.n_modes - done))
        return ca.vertcat(*parts)

    # ------------------------------------------------------------ per stage
    def _sections(self, D, pts: str, comp: str, terms):
        """Per point of ``pts`` (rows, each point of the interface) and unit (columns) the
        section motion ``on sum_o c_o V^o (R_o v)_o`` of component ``comp`` over the ``(order,
        products of v[, factor c])`` entries of ``terms`` (:meth:`products`); None when the
        rows hold no such block."""
        V, _, on = self._unpack(D)
        name = [f"{pts}{comp}{o}" for o, *_ in terms]
        if not any(n in self._at for n in name):
            return None
        cols = []
        for u in range(self.modes.n_units):
            acc = type(D)(len(self.x[pts]), 1)
            for n, (o, S, *c) in zip(name, terms):
                if n in self._at:
                    term = S[self._at[n], u]
                    factor = c[0] * V ** o if c else V ** o
                    acc = acc + (term if o == 0 and not c else factor * term)
            cols.append(on[pts][:, u] * acc)
        return ca.horzcat(*cols)[self.idx[pts], :]

    def _rail(self, D, pts: str, terms, twist: bool):
        """Rail motion ``(vertical, lateral)`` at every magnet (``pts`` "m") or sensor ("s")
        from the section motions of ``terms``, through ``rail_maps``."""
        w = self._sections(D, pts, "W", terms)
        zero = type(D)(*w.shape)
        v, T = (self._sections(D, pts, c, terms) for c in "VT")
        Z, Y = rail_maps(CASADI, w, zero if v is None else v, zero if T is None else T, ca.DM(self.ey[pts]),
                         self._unpack(D)[1], twist)
        return ca.sum2(Z), ca.sum2(Y)

    def motion_of(self, D, Sq, Sqd):
        """The rail motion of one stage that needs no ``q''`` from the :meth:`products` of
        ``q`` and ``q'``: ``(rz_m, ry_m, rz_s, rzd_s, acc_s, rzd_m)``: the vertical and
        lateral rail displacement under the magnets, the vertical displacement and velocity
        under the sensors, the sensors' acceleration without its ``phi q''`` term
        (``2 V phi' q' + V^2 phi'' q``) and, for kinds that read it, the rail velocity
        under the magnets (else None)."""
        twist = self.twist
        rz_m, ry_m = self._rail(D, "m", [(0, Sq)], twist)
        rzd_m = self._rail(D, "m", [(0, Sqd), (1, Sq)], twist)[0] if self.rate else None
        if not self.orders["s"]:
            none = type(D)(0, 1)
            return rz_m, ry_m, none, none, none, rzd_m
        rz_s = self._rail(D, "s", [(0, Sq)], twist)[0]
        rzd_s = self._rail(D, "s", [(0, Sqd), (1, Sq)], twist)[0]
        acc_s = self._rail(D, "s", [(1, Sqd, 2.0), (2, Sq)], twist)[0]
        return rz_m, ry_m, rz_s, rzd_s, acc_s, rzd_m

    def motion(self, R, D, q, qd):
        """:meth:`motion_of` the rows ``R`` and ``q``, ``q'``."""
        return self.motion_of(D, self.products(R, q), self.products(R, qd))

    def sensor_acc_of(self, D, Sqdd):
        """The ``phi q''`` term of the sensors' rail acceleration from the :meth:`products` of
        ``q''``."""
        if not self.orders["s"]:
            return type(D)(0, 1)
        return self._rail(D, "s", [(0, Sqdd)], self.twist)[0]

    def sensor_acc(self, R, D, qdd):
        """:meth:`sensor_acc_of` the rows ``R`` and ``q''``."""
        return self.sensor_acc_of(D, self.products(R, qdd))

    def load_sensitivities(self, D, Pq, Sq, Fz, Fy, motion=None):
        """The modal loads ``Q = Z^T F_z + Y^T F_y`` of the magnet forces (Eq. 33, the twist
        always loaded) before the rows: the gradient of ``F_z . r_z + F_y . r_y`` in the
        block products ``Pq`` of ``q`` (a symbol; ``Sq`` their :meth:`scatter`), which
        :meth:`block_loads` turns into ``Q`` (the exact transpose of the rail map at the
        magnets; ``motion``: the ``(rz_m, ry_m)`` of :meth:`motion_of`, reused when the
        rail motion keeps the twist)."""
        rz, ry = motion if motion is not None and self.twist else self._rail(D, "m", [(0, Sq)], True)
        if self.lateral:
            return ca.jtimes(ca.vertcat(rz, ry), Pq, ca.vertcat(Fz, Fy), True)
        return ca.jtimes(rz, Pq, Fz, True)

    def load_maps(self, R, D, mode_hg):
        """The maps ``(load_z, load_y)`` (n_magnets x n_modes) whose transposes turn magnet
        forces into modal loads (the twist always in; ``mode_hg`` the H_g of each mode's
        unit, a row): the matrices of the loads :meth:`load_sensitivities` and
        :meth:`block_loads` give."""
        _, _, on = self._unpack(D)
        mask = ca.SX(len(self.x["m"]), self.modes.n_modes)
        for u, iu in enumerate(self.units):
            mask[:, iu] = ca.repmat(on["m"][:, u], 1, len(iu))
        S = {c: None if self.block(R, f"m{c}0") is None else (mask * self.block(R, f"m{c}0"))[self.idx["m"], :]
             for c in "WVT"}
        zero = ca.SX(len(self.idx["m"]), self.modes.n_modes)
        return rail_maps(CASADI, S["W"], zero if S["V"] is None else S["V"], zero if S["T"] is None else S["T"],
                         ca.DM(self.ey["m"]), mode_hg)


def rail_terms(iface, modes: ModalModel, torsion_coupling: str, V, Xc, Xon, q, qd, qdd, prm):
    """The kinematic rows of one vehicle on the girder modes (SX expressions): the rail
    displacement under its magnets (vertical, lateral), the rail displacement, velocity and
    acceleration under its sensors (chain rule of Eqs. 32b-32c at speed ``V``), and the
    maps ``load_z``, ``load_y`` whose transposes turn magnet forces into modal loads.
    ``Xc`` is the vehicle centre, ``Xon`` the position at which "on a span" is decided,
    ``prm`` the modes' runtime ``start``, ``length``, ``H_g``, ``shape_data`` symbols.
    The compiled kernel and the coupled linear analysis both read this one definition:
    the kernel through its parts (:class:`RailRows`: the rows once per distinct time, their
    products at every stage), the analysis through this composition of them."""
    rows = RailRows(iface, modes, torsion_coupling)
    R, D = rows.evaluate(Xc, prm), rows.span_data(V, Xon, prm)
    rz_m, ry_m, rz_s, rzd_s, acc_s, _ = rows.motion(R, D, q, qd)
    load_z, load_y = rows.load_maps(R, D, ca.vertcat(*modes.mode_hg(prm)).T)
    return rz_m, ry_m, rz_s, rzd_s, acc_s + rows.sensor_acc(R, D, qdd), load_z, load_y


# --------------------------------------------------------------------------- ground solver
class HalfStepInputs:
    """``run_half_steps(x0, U, t0)``: a ground phase's ``run`` with the inputs of n steps
    given once at the 2n + 1 half steps ``t0 + j h / 2`` (U: nu x (2n + 1)), as the run
    loop evaluates them; the inputs of step k are columns 2k, 2k + 1 and 2k + 2.
    :attr:`rest_is_exact`: a state exactly zero with zero inputs stays exactly zero, and so
    do its outputs (a linear map; not claimed by the nonlinear or delayed vehicle's step).
    :attr:`input_rows`: the input rows :meth:`run_half_steps` takes, when it takes only
    those (None: all nu); the others must be zero."""

    rest_is_exact = False
    input_rows: np.ndarray | None = None

    def run_half_steps(self, x0: np.ndarray, U: np.ndarray, t0: float = 0.0):
        return self.run(x0, U[:, 0:-1:2], U[:, 1::2], U[:, 2::2], t0)

    def wait_built(self) -> None:
        """Wait until the compiled code of this ground phase is built and loaded (its first
        run would wait otherwise); nothing to wait for here."""


class GroundSolver(HalfStepInputs):
    """Classical RK4 for one vehicle on rigid ground, evaluated exactly as the compiled
    step but in the vehicle's modal coordinates.

    On the ground the vehicle is LTI with known inputs, so one RK4 step is the linear map
    ``x+ = M x + G0 u(t) + Gh u(t + h/2) + G1 u(t + h)`` with
    ``M = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24``,
    ``G0 = h/6 (B + hAB + h^2 A^2 B/2 + h^3 A^3 B/4)``,
    ``Gh = h/6 (4B + 2hAB + h^2 A^2 B/2)``, ``G1 = h B/6``.
    Diagonalising A turns the recursion into independent scalar ones, and the inputs into
    one matrix product for all steps.  In modal coordinates ``Vinv A^k = Lambda^k Vinv``, so
    ``Vinv G0``, ``Vinv Gh``, ``Vinv G1`` are ``Vinv B`` (:attr:`VB`) scaled row by row by
    the :attr:`stage_weights` ``c0, ch, c1`` (the same polynomials in ``z = h lambda``).
    ``compiled`` is kept for the maps built on it
    (:func:`~maglev_ctrl.simulation.ground_map.half_modal_map`): None compiles when a C
    compiler is available, False never.
    """

    rest_is_exact = True  # a linear map: zero state and inputs give zeros

    def __init__(self, model: VehicleModel, h: float, rec_rows: Sequence[int], compiled: bool | None = None):
        A, B = model.A, model.B
        C, D = model.C[list(rec_rows)], model.D[list(rec_rows)]
        lam, Vm = np.linalg.eig(A)
        Vinv = np.linalg.inv(Vm)
        z = h * lam
        self.mu = 1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24
        AB = A @ B
        A2B = A @ AB
        A3B = A @ A2B
        G0 = h / 6 * (B + h * AB + h ** 2 / 2 * A2B + h ** 3 / 4 * A3B)
        Gh = h / 6 * (4 * B + 2 * h * AB + h ** 2 / 2 * A2B)
        G1 = h / 6 * B
        self.G = np.hstack([G0, Gh, G1])  # real: one product with the stacked inputs
        self.V, self.Vinv, self.CV, self.D = Vm, Vinv, C @ Vm, D
        self.h, self.compiled = h, compiled
        self.VB = Vinv @ B
        self.stage_weights = (h / 6 * (1 + z + z ** 2 / 2 + z ** 3 / 4), h / 6 * (4 + 2 * z + z ** 2 / 2),
                              np.full(len(z), h / 6, complex))

    def run(self, x0: np.ndarray, U0: np.ndarray, Uh: np.ndarray, U1: np.ndarray, t0: float = 0.0):
        """Steps with inputs U0, Uh, U1 (nu x n): returns (x_end, Y (n_rec x n)) where Y is
        recorded at the start of each step, as in the compiled step (``t0``, the time of
        the first step, does not matter to an LTI vehicle)."""
        from scipy.signal import lfilter

        W = self.Vinv @ (self.G @ np.vstack([U0, Uh, U1]))  # (nx, n) complex, modal
        z0 = self.Vinv @ x0
        # z_{k+1} = mu z_k + W_k for every mode: a first-order recursive filter per mode
        Znext = np.empty_like(W)
        for i, mu in enumerate(self.mu):
            Znext[i] = lfilter([1.0], [1.0, -mu], W[i], zi=[mu * z0[i]])[0]
        Z = np.hstack([z0[:, None], Znext[:, :-1]])  # state at the start of each step
        Y = (self.CV @ Z).real + self.D @ U0
        return (self.V @ Znext[:, -1]).real, Y


class CompiledGround(HalfStepInputs):
    """One vehicle alone on rigid ground through the compiled RK4 step of the vehicle-only
    coupled model (no girder modes): the ground phase of a nonlinear vehicle or of one
    with a delay line, where the exact LTI map of :class:`GroundSolver` does not apply.
    ``run`` has :meth:`GroundSolver.run`'s contract; the state carries the delay buffer.
    The compiled step returns the outputs ``outputs`` (default ``record``; a superset shared
    by every run's selection of recorded channels, so that they share one library) and
    ``run`` returns the rows of ``record``."""

    CHUNK = 512  # steps per compiled call (the last call of a run is padded with h = 0)

    def __init__(self, model: VehicleModel, h: float, record: tuple, delay: DelayLine | None,
                 compiled: bool | None = None, outputs: tuple | None = None):
        self.cm = coupled_model(model, 1, ModalModel([], [], ()), TORSION_COUPLINGS[0],
                                tuple(record) if outputs is None else tuple(outputs), delay.capacity if delay else 0)
        self.rows = self.cm.output_rows(record)
        self._all_rows = np.array_equal(self.rows, np.arange(self.cm.n_rec))
        self.h, self.delay = h, delay
        # the chunk's graph is named after its cache entry; its build runs in the background
        # (beside the coupled kernel's) until the first run needs it
        chunk = self.cm.chunk(self.CHUNK, False)
        want = compiler_available() is not None if compiled is None else compiled
        what = f"ground phase of the {model.kind} vehicle ({model.magnet} magnet)" + \
            (f", delay line of {self.cm.n_delay}" if self.cm.n_delay else "")
        self._chunk = codegen.request(chunk, chunk.name(), what, native=True) if want else chunk
        self._fun = None
        self.P = self.cm.parameter_vector(0.0, [0.0], ModalModel([], [], ()).runtime_parameters())

    @property
    def fun(self):
        """The compiled chunk called with NumPy arrays in and out (no DM conversions,
        :func:`~.numpy_call.numpy_call`); the first use waits for its build."""
        if self._fun is None:
            done = self._chunk.result() if isinstance(self._chunk, codegen.Build) else self._chunk
            self._fun = numpy_call(done)
        return self._fun

    def wait_built(self) -> None:
        _ = self.fun  # the first use waits for the build

    def run(self, x0: np.ndarray, U0: np.ndarray, Uh: np.ndarray, U1: np.ndarray, t0: float = 0.0):
        n, K, h = U0.shape[1], self.CHUNK, self.h
        x, Ys = np.asarray(x0, float), []
        for j in range(0, n, K):
            k = min(K, n - j)
            hh = np.zeros((1, K))
            hh[0, :k] = h
            tt = t0 + h * (j + np.minimum(np.arange(K), k))[None, :]
            pad = [np.pad(Ux[:, j:j + k], ((0, 0), (0, K - k))) for Ux in (U0, Uh, U1)]
            extra = [self.delay.weights(tt[0], hh[0], hh[0] > 0)] if self.delay else []
            Xe, Y, _ = self.fun(x, tt, hh, *pad, self.P, *extra)
            x = Xe.ravel()
            Ys.append(Y[:, :k] if self._all_rows else Y[self.rows, :k])
        return x, np.hstack(Ys) if Ys else np.zeros((len(self.rows), 0))


_COUPLED: dict = {}  # one coupled model per structure
_BOUND: dict = {}  # ... bound to each vehicle model (its controller entries)


def coupled_model(model: VehicleModel, slots: int, modes: ModalModel, torsion_coupling: str,
                  record: tuple, delay_capacity: int = 0, *, vehicle_units: int | None = None,
                  single_unit: bool = False) -> CoupledModel:
    """The coupled model of a vehicle model with ``slots`` vehicle slots on ``modes``, built
    once per process for each (vehicle structure, slots, modal structure, torsion coupling,
    recorded outputs, delay-line capacity, units a slot sees) and bound to ``model``
    (:meth:`CoupledModel.with_vehicle`); everything else (speed, positions, spans, omega,
    zeta, shape data, the delay itself, which units a slot sees, the controller entries) is
    runtime data.  The vehicle's structure hash names its magnet model.  ``single_unit``:
    see :class:`CoupledModel`."""
    key = (model.structure_hash, slots, modes.structure_key(), torsion_coupling, record, int(delay_capacity),
           vehicle_units, bool(single_unit))
    if key not in _COUPLED:
        _COUPLED[key] = CoupledModel(model, slots, modes, torsion_coupling, record, delay_capacity,
                                     vehicle_units=vehicle_units, single_unit=single_unit)
    bound = key + (model.model_hash,)
    if bound not in _BOUND:
        _BOUND[bound] = _COUPLED[key].with_vehicle(model)
    return _BOUND[bound]


_GROUND: dict = {}


def ground_solver(model: VehicleModel, h: float, record: tuple, delay: DelayLine | None = None,
                  compiled: bool | None = None, outputs: tuple | None = None):
    """The ground phase of a vehicle model for step h, built once per process: the exact
    RK4 map :class:`GroundSolver` of the linear vehicle without a delay, else the compiled
    vehicle-only step :class:`CompiledGround` (compiled with the outputs ``outputs``, a
    superset of ``record`` such as the coupled kernel's, so that runs recording other
    channels share its library)."""
    key = (model.model_hash, h, record, delay.capacity if delay else 0, delay.tau if delay else 0.0, compiled,
           outputs)
    if key not in _GROUND:
        if model.magnet == "linear" and delay is None:
            _GROUND[key] = GroundSolver(model, h, model.index(list(record), "outputs"), compiled)
        else:
            _GROUND[key] = CompiledGround(model, h, record, delay, compiled, outputs)
    return _GROUND[key]
