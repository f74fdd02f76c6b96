"""The controller constants are runtime data of the compiled kernel: the vehicle models take
the controller entries kappa as an input, a sweep over a gain or an observer constant
compiles the coupled step once, and every run of it equals a run with that controller
compiled in (the linear vehicle as its exact matrices A x + B u, as the kernel once held
it; the nonlinear one as its expressions with the constants folded in)."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.config.params import default_params
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation import plan as plan_module
from maglev_ctrl.simulation.kernel import CompiledGround, DelayLine, coupled_model, delay_capacity
from maglev_ctrl.simulation.simulate import Simulation
from maglev_ctrl.vehicle.model import SignalNames, VehicleModel, build_vehicle, controller_vector

CHANNELS = ("vehicle1.bogie1.sensor1.gap", "vehicle1.bogie1.loop1.current", "vehicle1.cabin.acc_z",
            "span1.mid.deflection", "span1.mid.acceleration")


def _compiled_in(m: VehicleModel, matrices: bool) -> VehicleModel:
    """``m`` with its controller compiled into the expressions (no ``kappa`` input): the
    linear vehicle as ``A x + B u``, ``C x + D u`` of its exact matrices (``matrices``), or
    its own ``dynamics``/``outputs``."""
    dyn, out = m.dynamics, m.outputs
    if matrices:
        x, u, g = ca.SX.sym("x", m.n_states), ca.SX.sym("u", m.n_inputs), ca.SX.sym("loop_gain", m.n_loops)
        A, B, C, D = (ca.DM(ca.sparsify(ca.DM(M))) for M in (m.A, m.B, m.C, m.D))
        io = ["x", "u", "loop_gain"]
        dyn = ca.Function("matrix_dynamics", [x, u, g], [ca.mtimes(A, x) + ca.mtimes(B, u)], io, ["xdot"])
        out = ca.Function("matrix_outputs", [x, u, g], [ca.mtimes(C, x) + ca.mtimes(D, u)], io, ["y"])
    names = SignalNames(m.state_names, m.input_names, m.output_names, m.groups)
    return VehicleModel(m.params, m.kind, dyn, out, names, m.ems, m.kinematics, m.n_loops, m.magnet_tag)


def _cache_builds(folder) -> int:
    """Compiled libraries built in a compiled-code cache folder (their metadata's counters)."""
    return sum(json.loads(p.read_text())["builds"] for p in folder.glob("*.json"))


@pytest.mark.parametrize("kind", ["3d", "2d", "single_loop"])
@pytest.mark.parametrize("magnet", ["linear", "nonlinear"])
def test_kappa_input_gives_the_model_built_with_those_constants(kind, magnet):
    """``dynamics_k``/``outputs_k`` of the Table 3 model at the entries kappa of other
    constants equal the model built with those constants (to rounding: 1e-14 of the
    largest value), for any loop gain; the model's own ``dynamics`` holds its kappa."""
    p0 = default_params()
    p1 = p0.with_overrides({"controller.k1": 41.0, "controller.k3": 120.0, "controller.k4": 31000.0,
                            "controller.T1": 0.25, "controller.V2": 1.2})
    m0, m1 = build_vehicle(p0, kind, magnet), build_vehicle(p1, kind, magnet)
    assert m0.structure_hash == m1.structure_hash and m0.model_hash != m1.model_hash
    np.testing.assert_array_equal(m1.kappa, controller_vector(p1))
    rng = np.random.default_rng(5)
    x, u = 1e-3 * rng.standard_normal(m0.n_states), 1e-3 * rng.standard_normal(m0.n_inputs)
    g = rng.uniform(0.0, 1.0, m0.n_loops)
    for fixed, fk in ((m1.dynamics, m0.dynamics_k), (m1.outputs, m0.outputs_k)):
        ref = np.asarray(fixed(x, u, g)).ravel()
        got = np.asarray(fk(x, u, g, m1.kappa)).ravel()
        assert np.abs(ref).max() > 0
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14 * np.abs(ref).max())
    np.testing.assert_array_equal(np.asarray(m0.dynamics_k(x, u, g, m0.kappa)), np.asarray(m0.dynamics(x, u, g)))


def test_compiled_step_hash_ignores_the_controller_not_the_mass():
    """The serialised step (its hash names the compiled library) is the same for any
    controller constants and differs when a vehicle mass changes."""
    sc = load_scenario()
    p = default_params()
    hashes = [Simulation(sc, p.with_overrides(ov)).coupled_model().model_hash()
              for ov in ({}, {"controller.k4": 30000.0}, {"controller.T1": 0.25, "controller.k3": 10.0})]
    assert len(set(hashes)) == 1
    heavier = Simulation(sc, p.with_overrides({"vehicle.cabin.mass": p["vehicle.cabin.mass"] + 500.0}))
    assert heavier.coupled_model().model_hash() != hashes[0]


@pytest.mark.parametrize("key,values,extra", [("controller.k4", (22000.0, 26400.0, 31000.0), "bogie2.loop2.voltage"),
                                              ("controller.T1", (0.2, 0.22, 0.25), "bogie1.loop2.voltage")])
def test_gain_sweep_compiles_once_and_equals_the_controller_compiled_in(key, values, extra, short, tmp_path,
                                                                         monkeypatch):
    """A sweep over a controller constant (2D, linear magnet, the short scenario) compiles
    the coupled step once and shares one compiled chunk; each run equals, within 1e-12 of
    each channel's peak, the run whose kernel holds that controller's exact matrices
    (built and compiled anew for every value)."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(cache))
    # recorded outputs no other test uses (``extra``): the coupled model is built here, its code compiled here
    sc = short.scenario(model="2d", **{"output.vehicle_channels": ["gaps", "currents", "cabin", extra]})
    p0 = default_params()
    runs, chunks = {}, set()
    for v in values:
        sim = Simulation(sc, p0.with_overrides({key: v}))
        chunks.update(id(chunk) for _, _, chunk in sim.window_kernels().values())
        runs[v] = sim.run()
    assert len(chunks) == 1 and _cache_builds(cache) == 1
    real_plan_vehicle = plan_module.plan_vehicle
    monkeypatch.setattr(plan_module, "plan_vehicle", lambda s, p: _compiled_in(real_plan_vehicle(s, p), True))
    for v in values:
        ref = Simulation(sc, p0.with_overrides({key: v})).run()
        for ch in CHANNELS:
            scale = np.abs(ref[ch]).max()
            assert scale > 0
            np.testing.assert_allclose(runs[v][ch], ref[ch], rtol=0, atol=1e-12 * scale)
    assert _cache_builds(cache) == 1 + len(values)  # the controller compiled in: one build per value
    peaks = [np.abs(runs[v]["span1.mid.deflection"]).max() for v in values]
    assert len(set(peaks)) == len(values)  # the constant does reach the run


@pytest.mark.parametrize("magnet,delay", [("nonlinear", 0.0), ("linear", 1.0e-3), ("nonlinear", 1.0e-3)])
def test_runtime_controller_step_equals_the_compiled_in_one(magnet, delay):
    """The coupled RK4 steps (2D vehicle on the base-case girder, from its static state,
    with random rail inputs) and the compiled vehicle-only ground step of a nonlinear or
    delayed vehicle, with kappa of k4 = 30000 as runtime data, equal those with that
    controller compiled in within 1e-12 of each output's peak (VM, no compiler needed)."""
    p = default_params().with_overrides({"controller.k4": 30000.0, "controller.loop_delay_s": delay})
    m = build_vehicle(p, "2d", magnet)
    fixed = _compiled_in(m, False)
    sim = Simulation(load_scenario(overrides={"scenario.model": "2d", "scenario.magnet_model": magnet}), p)
    h, n = sim.sc.dt_s, 200
    cap = delay_capacity(delay, h)
    rec = ("bogie1.sensor1.gap", "bogie1.loop1.current", "bogie1.loop1.voltage")
    rng = np.random.default_rng(2)
    U = [1e-4 * rng.standard_normal((m.n_inputs, n)) for _ in range(3)]
    x_mid = float(sim.layout.span_starts[0]) + 12.5
    out = []
    for model in (m, fixed):
        cm = coupled_model(model, 1, sim.modes, sim.p["guideway.torsion_coupling"], rec, cap)
        P = cm.parameter_vector(0.0, [x_mid], sim.modal_parameters)
        t = h * np.arange(n)[None, :]
        extra = [DelayLine(delay, h, cap).weights(t[0], np.full(n, h), np.ones(n, bool))] if cap else []
        Xe, Y, G = cm.chunk(n, compiled=False)(cm.static_state(P), t, np.full((1, n), h), *U, P, *extra)
        ground = CompiledGround(model, h, rec, DelayLine(delay, h, cap) if cap else None, compiled=False)
        out.append((np.asarray(Y), np.asarray(G), ground.run(np.zeros(cm.nx_ext), *U)[1]))
    for got, ref in zip(*out):
        scale = np.abs(ref).max(axis=1, keepdims=True)
        assert np.all(scale > 0)
        assert np.all(np.abs(got - ref) <= 1e-12 * scale), np.abs(got - ref).max(axis=1) / scale.ravel()
