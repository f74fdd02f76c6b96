"""The adaptive reference path: the whole coupled system (every vehicle and every girder
mode at once) integrated by CVODES through ``casadi.integrator``.

It shares the right-hand side with the fixed-step path (``CoupledModel.rhs_on``, the
``rhs`` with "on a span" decided at a given time) but nothing of its time stepping.
What makes it affordable:

* **Smooth inputs.** The irregularity enters as B-splines of the profile inside the
  CasADi graph (:mod:`.smooth_inputs`): C^2 inputs, with the rate and acceleration
  inputs the exact derivatives of the displacement input.
* **Restarts at support crossings.** A magnet or sensor passing a span end makes the
  right-hand side jump (the girder slope under it drops from ``phi'(0) q`` to 0).  The
  time line is cut at every crossing (:meth:`~.timeline.Timeline.crossing_times`) and
  every event-free piece is one integrator call over its own output grid, with "on a
  span" decided at the piece's middle, so the right-hand side is smooth on the closed
  piece and CVODES never steps across a jump.
* **Options for the problem** (:func:`cvodes_options`): BDF up to order 5 with Newton
  iterations on the exact Jacobian in the state (symbolic, :func:`_state_functions`),
  evaluated and factorised by a sparse LU (CSparse) at CVODES's linear-solver setups
  (about one per 12 steps) and reused in between; ``reltol`` from
  ``scenario.cvodes_rtol``, ``abstol = reltol * 1e-4``, no step-size limits.

The result is assembled exactly as the fixed-step path's (:mod:`.assemble`).
"""

from __future__ import annotations

import logging
import time as _time
import weakref
from typing import TYPE_CHECKING, Callable

import casadi as ca
import numpy as np

from .assemble import Recorder, assemble_result
from .kernel import coupled_model
from .results import SimulationResult
from .run_loop import sigint_deferred
from .smooth_inputs import SplineRailInputs, spline_range

log = logging.getLogger("maglev_ctrl.simulation")

if TYPE_CHECKING:  # pragma: no cover
    from .simulate import Simulation

__all__ = ["run_cvodes", "cvodes_options", "restart_times"]

MIN_PIECE_S = 1e-9  # crossings closer than this are one event (a piece that short holds no step)


def cvodes_options(rtol: float) -> dict:
    """The CVODES options of the reference path for a relative tolerance ``rtol``."""
    return {"reltol": rtol, "abstol": rtol * 1e-4, "max_num_steps": 10 ** 7, "max_multistep_order": 5,
            "linear_multistep_method": "bdf", "newton_scheme": "direct", "linear_solver": "csparse",
            "always_recalculate_jacobian": False}


def restart_times(crossings: np.ndarray, t_end: float) -> np.ndarray:
    """The piece boundaries of [0, t_end]: 0, every crossing strictly inside (crossings
    within :data:`MIN_PIECE_S` of each other or of an end merged), t_end."""
    inner = np.sort(crossings[(crossings > MIN_PIECE_S) & (crossings < t_end - MIN_PIECE_S)])
    keep = [0.0]
    for t in inner:
        if t - keep[-1] > MIN_PIECE_S:
            keep.append(float(t))
    keep.append(float(t_end))
    return np.array(keep)


_STATE_JACOBIANS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _state_functions(cm) -> tuple[ca.Function, ca.Function]:
    """``f(X, t, t_on, U, P)`` and its exact Jacobian in the state ``J(X, t, t_on, U, P)``
    (SX, common subexpressions eliminated), built once per coupled model and process:
    the symbolic Jacobian is the expensive part (seconds), everything run-specific
    (parameters, inputs) is an argument."""
    got = _STATE_JACOBIANS.get(cm)
    if got is None:
        X, t, t_on = ca.SX.sym("X", cm.n_state), ca.SX.sym("t"), ca.SX.sym("t_on")
        U, P = ca.SX.sym("U", cm.nu * cm.n_vehicles), ca.SX.sym("P", cm.n_p)
        f = cm.rhs_on(X, t, t_on, U, P)
        names = ["X", "t", "t_on", "U", "P"]
        got = (ca.Function("coupled_rhs_sx", [X, t, t_on, U, P], [f], names, ["Xdot"], {"cse": True}),
               ca.Function("coupled_rhs_state_jacobian", [X, t, t_on, U, P], [ca.jacobian(f, X)], names, ["J"],
                           {"cse": True}))
        _STATE_JACOBIANS[cm] = got
    return got


def _dae(cm, inputs: SplineRailInputs, P: np.ndarray) -> ca.Function:
    """The ODE in CasADi's integrator form: state X, time t, parameter t_on (the time at
    which "on a span" is decided), the inputs from the splines inside the graph.

    The right-hand side for the parameters ``P`` is one SX function of (X, t, t_on) (the
    spline look-ups are its only call nodes) whose Jacobian is given as its exact
    symbolic Jacobian in the state (:func:`_state_functions`, fed the same spline
    inputs: they do not depend on the state).  The blocks for t and t_on are structural
    zeros: CVODES's Newton iteration asks for d f / d X only."""
    f, J = _state_functions(cm)
    X, t, t_on = ca.SX.sym("X", cm.n_state), ca.SX.sym("t"), ca.SX.sym("t_on")
    U = inputs.expressions(t)
    out = ca.SX.sym("out", cm.n_state)
    zero = ca.SX(cm.n_state, 1)
    jac = ca.Function("jac_coupled_rhs_state", [X, t, t_on, out], [J(X, t, t_on, U, P), zero, zero])
    rhs = ca.Function("coupled_rhs_state", [X, t, t_on], [f(X, t, t_on, U, P)],
                      {"custom_jacobian": jac, "jac_penalty": 0})
    Xm, tm, t_onm, none = ca.MX.sym("X", cm.n_state), ca.MX.sym("t"), ca.MX.sym("t_on"), ca.MX(0, 1)
    return ca.Function("coupled_dae", [tm, Xm, none, t_onm, none], [rhs(Xm, tm, t_onm), none, none, none],
                       ca.dyn_in(), ca.dyn_out())


def _integrate(dae: ca.Function, x: np.ndarray, bounds: np.ndarray, grid: np.ndarray, h: float, opts: dict,
               on_progress: Callable[[float], None] | None, flag: list[bool]) -> tuple[np.ndarray, int]:
    """The states on ``grid`` (n_state x len(grid)) and the number of grid points done,
    one integrator call per piece between consecutive ``bounds``, each with its own output
    grid ending at the piece's end.  ``flag[0]`` set (SIGINT) or a ``KeyboardInterrupt``
    from ``on_progress`` stops it after the current piece."""
    Xs = np.zeros((len(x), len(grid)))
    Xs[:, 0] = x
    n_done = 1
    counts = dict.fromkeys(("nsteps", "nfevals", "n_call_jacF", "netfails"), 0)
    for ta, tb in zip(bounds[:-1], bounds[1:]):
        if flag[0]:
            break
        k0 = int(np.floor(ta / h + 1e-9)) + 1  # first grid point after ta
        k1 = int(np.floor(tb / h + 1e-9))  # last grid point at or before tb
        out = grid[k0:k1 + 1]
        if k1 < k0 or tb > grid[k1] + 1e-12 * h:
            out = np.append(out, tb)
        F = ca.integrator("coupled_cvodes", "cvodes", dae, ta, out, opts)
        xf = F(x0=x, p=0.5 * (ta + tb))["xf"].full()
        Xs[:, k0:k1 + 1] = xf[:, :k1 + 1 - k0]
        x, n_done = xf[:, -1], max(n_done, k1 + 1)
        stats = F.stats()
        for key in counts:
            counts[key] += int(stats.get(key, 0))
        try:
            if on_progress:
                on_progress(min(1.0, tb / bounds[-1]))
        except KeyboardInterrupt:
            flag[0] = True
    log.info("CVODES: %d pieces, %d steps, %d right-hand sides, %d Jacobians, %d error-test failures",
             len(bounds) - 1, *counts.values())
    return Xs, n_done


def run_cvodes(sim: "Simulation", on_progress: Callable[[float], None] | None = None,
               interrupted_message: str = "interrupted") -> SimulationResult:
    """Integrate a prepared :class:`~.simulate.Simulation` with CVODES (all vehicles and
    modes at once) and assemble the result as the fixed-step path does;
    ``on_progress(fraction)`` is called after every piece.  SIGINT (or a
    ``KeyboardInterrupt`` from ``on_progress``) stops the run after the current piece:
    the result holds the finished part (``complete=False``, ``interrupted_message``)."""
    plan, sc = sim.plan, sim.sc
    h, N, Nv = sc.dt_s, plan.n_steps, sc.n_vehicles
    t0 = _time.perf_counter()
    # nothing of this model is compiled: it returns just the outputs the run reads
    cm = coupled_model(sim.model, Nv, plan.modes, plan.p["guideway.torsion_coupling"], plan.read_outputs)
    P = cm.parameter_vector(sc.speed, plan.X0, plan.modal_parameters())
    grid = h * np.arange(N)  # the states at the start of every step
    inputs = SplineRailInputs(sim.profile, sim.iface, sim.model.n_inputs, plan.X0, sc.speed,
                              spline_range(plan.X0, sim.iface.extent, sc.speed, grid[-1]))
    bounds = restart_times(plan.timeline.crossing_times(range(Nv)), grid[-1])
    dae = _dae(cm, inputs, P)
    t1 = _time.perf_counter()
    log.info("CVODES reference run over %.3f s in %d pieces", grid[-1], len(bounds) - 1)
    # every run starts at the levitated static state (parked runs take the fixed-step path, plan.check_run)
    with sigint_deferred() as flag:
        Xs, n = _integrate(dae, np.zeros(cm.n_state), bounds, grid, h, cvodes_options(sc.cvodes_rtol), on_progress,
                           flag)
    Y, G = (v.full() for v in cm.record.map(n)(Xs[:, :n], grid[None, :n], inputs(grid[:n]), P))
    t2 = _time.perf_counter()
    rec = Recorder(plan, sim.girder.maps())
    n_rec = cm.n_rec  # the recorded outputs, then the tracked ones (Recorder keeps what it needs)
    for i in range(Nv):
        rec.store_vehicle(i, 0, Y[i * n_rec:(i + 1) * n_rec])
    rec.store_girder(0, G[:cm.nm], G[cm.nm:])
    complete = n == N
    return assemble_result(plan, rec, sim.girder, n, complete, [] if complete else [interrupted_message],
                           {"build_s": t1 - t0, "run_s": t2 - t1})
