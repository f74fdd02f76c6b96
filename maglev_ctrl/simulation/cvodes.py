"""The adaptive reference path: the whole coupled system (every vehicle and every girder
mode at once) integrated by CVODES through ``casadi.integrator`` on the output time grid.

It shares the right-hand side with the fast path (the same ``CoupledModel.rhs``) but
nothing of its time stepping: no phases, no slots, no fixed step.  The irregularity
inputs are sampled on the half-step grid and interpolated linearly in time (a casadi
``interpolant``), so the two paths agree to the interpolation error of the inputs; with
``irregularity.grade = "none"`` they see identical inputs.  Slow: meant for checks.
"""

from __future__ import annotations

import logging
import time as _time
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .assemble import Recorder, assemble_result
from .kernel import coupled_model
from .results import SimulationResult

log = logging.getLogger("maglev_ctrl.simulation")

if TYPE_CHECKING:  # pragma: no cover
    from .simulate import Simulation

__all__ = ["run_cvodes"]


def run_cvodes(sim: "Simulation") -> SimulationResult:
    """Integrate a prepared :class:`~.simulate.Simulation` with CVODES (all vehicles and
    modes at once) and assemble the result as the fixed-step path does."""
    plan, sc = sim.plan, sim.sc
    h, N, Nv = sc.dt_s, plan.n_steps, sc.n_vehicles
    t0 = _time.perf_counter()
    cm = coupled_model(sim.model, Nv, plan.modes, plan.p["guideway.torsion_coupling"], plan.kernel_outputs)
    nm = cm.nm
    P = cm.parameter_vector(sc.speed, plan.X0, plan.modal_parameters())
    t_half = 0.5 * h * np.arange(2 * N + 1)
    U_half = sim.inputs(t_half)  # (nu*Nv, 2N+1)
    X = ca.MX.sym("X", cm.n_state)
    t = ca.MX.sym("t")
    if np.any(U_half):
        Uf = ca.interpolant("irregularity", "linear", [t_half], U_half.ravel(order="F"))
        U_t = Uf(t)
    else:
        U_t = ca.DM.zeros(U_half.shape[0], 1)
    ode = cm.rhs(X, t, U_t, P)
    grid = h * np.arange(N)  # the states at the start of every step (the grid includes t0: x0 itself)
    opts = {"reltol": sc.cvodes_rtol, "abstol": sc.cvodes_rtol * 1e-4, "max_num_steps": 10 ** 7}
    F = ca.integrator("coupled_cvodes", "cvodes", {"x": X, "t": t, "ode": ode}, 0.0, grid, opts)
    t1 = _time.perf_counter()
    log.info("CVODES reference run over %.3f s", N * h)
    Xs = F(x0=np.zeros(cm.n_state))["xf"].full()  # (n_state, N)
    Y, G = cm.record.map(N)(Xs, grid[None, :], U_half[:, 0:-1:2][:, :N], P)
    Y, G = Y.full(), G.full()
    t2 = _time.perf_counter()
    rec = Recorder(plan, sim.girder.maps())
    n_rec = cm.n_rec  # the recorded outputs and those the magnet summaries read
    for i in range(Nv):
        rec.store_vehicle(i, 0, Y[i * n_rec:(i + 1) * n_rec])
    rec.store_girder(0, G[:nm], G[nm:])
    return assemble_result(plan, rec, sim.girder, N, True, [], {"build_s": t1 - t0, "run_s": t2 - t1})
