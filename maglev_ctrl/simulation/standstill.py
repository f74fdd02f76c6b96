"""A parked vehicle on the flexible girder: the free response of the coupled system at
standstill, integrated by the simulation's own compiled RK4 steps
(:class:`~maglev_ctrl.simulation.kernel.CoupledModel` at speed 0, no irregularity).

The run starts from the static equilibrium of the parked vehicle on the deflected girder
(:meth:`~maglev_ctrl.simulation.kernel.CoupledModel.static_state`) plus an initial disturbance: a modal displacement ``q0`` and
velocity ``qd0`` of the girder and/or a vehicle state offset ``x0``.  What it returns are
the deviations from that equilibrium.

:func:`gap_offset_state` is the vehicle state of an initial gap offset at one loop (the
scenario keys ``initial_gap_loop``/``initial_gap_offset_m`` of a parked run).

This is the kernel-level free response (girder coordinates only); a parked run of a
scenario (``scenario.speed_kmh = 0``) goes through :class:`~maglev_ctrl.simulation.simulate.Simulation`
and gives the usual result object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..guideway.modal import ModalModel
from ..vehicle.model import VehicleModel
from .kernel import coupled_model

__all__ = ["StandstillResponse", "standstill_response", "gap_offset_state", "parked_vehicle_offsets",
           "split_loop_name"]


def split_loop_name(name: str) -> tuple[int, str]:
    """``'vehicle2.bogie1.loop3'`` -> ``(1, 'bogie1.loop3')`` (0-based vehicle index; no
    ``vehicleN.`` prefix is vehicle 1)."""
    head, _, rest = name.partition(".")
    if head.startswith("vehicle") and head[7:].isdigit() and rest:
        return int(head[7:]) - 1, rest
    return 0, name


def gap_offset_state(model: VehicleModel, loop: str, offset_m: float) -> np.ndarray:
    """The vehicle state deviation that displaces the sensor gap of ``loop``
    (``bogie1.loop1``) by ``offset_m`` (m, + opens it) with the bogie at rest and every
    current and observer state at its static value.

    The bogie is moved rigidly (its position states: heave, roll, pitch in 3D; heave, pitch
    in 2D).  A rigid bogie cannot move one of its four 3D gaps alone, so of all the rigid
    displacements that give this loop's gap the offset, the one with the least sum of
    squares of the bogie's other sensor gaps is taken: the gap vector is
    ``offset P e_k / (P e_k)_k`` with ``P`` the projector on the gaps a rigid bogie can
    make (3D, rectangular sensor layout: the other gaps move by offset/3; 2D: they stay)."""
    if loop not in model.loop_names():
        raise ValueError(f"{loop!r} is not a loop of the {model.kind} model (e.g. {model.loop_names()[:2]})")
    bogie = loop.split(".")[0]
    sensors = [n for n in model.output_names if n.startswith(bogie + ".sensor") and n.endswith(".gap")]
    k = sensors.index(loop.replace(".loop", ".sensor") + ".gap")
    C = model.linearize(1.0)[2][model.index(sensors, "outputs")]
    cols = [i for i, n in enumerate(model.state_names)
            if n.startswith(bogie + ".") and not n.endswith("_dot") and np.any(C[:, i])]
    G = C[:, cols]  # sensor gaps per bogie position state (exact: the gap is linear in them)
    P = G @ np.linalg.pinv(G)
    g = offset_m * P[:, k] / P[k, k]
    x = np.zeros(model.n_states)
    x[cols] = np.linalg.lstsq(G, g, rcond=None)[0]
    return x


def parked_vehicle_offsets(sc, model: VehicleModel) -> dict[int, np.ndarray]:
    """``{vehicle index: state deviation}`` of a parked scenario's initial gap offset
    (``scenario.initial_gap_loop``, ``initial_gap_offset_m``); empty without one."""
    if not sc.initial_gap_loop or not sc.initial_gap_offset_m:
        return {}
    i, loop = split_loop_name(sc.initial_gap_loop)
    return {i: gap_offset_state(model, loop, sc.initial_gap_offset_m)}


@dataclass(frozen=True)
class StandstillResponse:
    t: np.ndarray  # s, (n,)
    q: np.ndarray  # modal coordinate deviations at the step starts (n, n_modes)
    q_ddot: np.ndarray  # modal accelerations (n, n_modes)
    x_end: np.ndarray  # vehicle state deviations after the last step (n_states,)
    equilibrium: np.ndarray  # the coupled static state [x; q; q'] the run starts from


def standstill_response(model: VehicleModel, modes: ModalModel, position: float, duration_s: float, dt_s: float,
                        q0=None, qd0=None, x0=None, torsion_coupling: str = "consistent",
                        compiled: bool | None = None) -> StandstillResponse:
    """Free response of one vehicle parked with its centre at ``position`` (global x, m)
    for ``duration_s`` with RK4 steps of ``dt_s``."""
    cm = coupled_model(model, 1, modes, torsion_coupling, ())
    nx, nm = model.n_states, modes.n_modes
    P = cm.parameter_vector(0.0, [position], modes.runtime_parameters())
    X_eq = cm.static_state(P)
    d = np.zeros(cm.n_state)
    for vec, sl in ((x0, slice(0, nx)), (q0, slice(nx, nx + nm)), (qd0, slice(nx + nm, None))):
        if vec is not None:
            d[sl] = vec
    n = int(round(duration_s / dt_s))
    chunk = cm.chunk(n, compiled)
    t = np.arange(n) * dt_s
    U = np.zeros((model.n_inputs, n))
    X_end, _, G = chunk(X_eq + d, t[None, :], np.full((1, n), dt_s), U, U, U, P)
    G = np.asarray(G)
    x_end = np.asarray(X_end).ravel()[:nx] - X_eq[:nx]
    return StandstillResponse(t, G[:nm].T - X_eq[nx:nx + nm], G[nm:].T, x_end, X_eq)
