"""The nonlinear magnet in the coupled time simulation (scenario.magnet_model) and the
magnet summaries: small-amplitude agreement with the linear run at second order, the limit
code unchanged below infinite limits (bit for bit), the static state an equilibrium, the
linear run's validity figure against an independent NumPy evaluation of Eq. (18), and the
saturation and contact summaries against the recorded channels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maglev_ctrl.config.params import default_params
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.guideway.irregularity import IrregularityProfile
from maglev_ctrl.simulation import plan as plan_module
from maglev_ctrl.simulation.kernel import CompiledGround, GroundSolver
from maglev_ctrl.simulation.simulate import Simulation, SimulationError
from maglev_ctrl.vehicle.model import build_vehicle

SHORT = {"scenario.model": "2d", "scenario.layout.run_in_m": 10.0, "scenario.layout.run_out_m": 5.0}


class Scaled:
    """An irregularity profile times a constant factor."""

    def __init__(self, profile, factor: float):
        self.profile, self.factor = profile, factor

    n_harmonics = property(lambda self: self.profile.n_harmonics)

    def evaluate(self, channel, x, order=0):
        return self.factor * self.profile.evaluate(channel, x, order)

    def evaluate_many(self, x, orders):
        return {k: self.factor * v for k, v in self.profile.evaluate_many(x, orders).items()}


def _run(overrides=None, params=None, profile=None):
    sc = load_scenario(overrides={**SHORT, **(overrides or {})})
    return Simulation(sc, params or default_params(), profile=profile).run()


def test_nonlinear_and_linear_agree_to_second_order_in_the_amplitude():
    """On a rigid track (no static sag: the whole response is driven by the irregularity
    of amplitude eps) the nonlinear and linear gap histories differ by O(eps^2): halving
    eps divides the largest difference by 3.5..4.5 (measured 3.98 and 3.99; at 1x normal
    grade the difference is 0.33 % of the 18 um peak gap)."""
    p = default_params()
    base = IrregularityProfile.synthesize(p, "normal", 1, "independent")
    over = {"scenario.layout.rigid_track": True, "scenario.layout.run_in_m": 60.0}
    diff = []
    for eps in (2.0, 1.0, 0.5):
        runs = {mm: _run({**over, "scenario.magnet_model": mm}, p, Scaled(base, eps)) for mm in ("linear", "nonlinear")}
        assert runs["nonlinear"].summary["voltage_saturation_time_s"] == 0.0
        gaps = [n for n in runs["linear"].names() if n.endswith(".gap")]
        diff.append(max(np.abs(runs["nonlinear"][n] - runs["linear"][n]).max() for n in gaps))
    ratios = np.array(diff[:-1]) / np.array(diff[1:])
    assert np.all((ratios > 3.5) & (ratios < 4.5)), ratios


def test_infinite_limits_without_contact_are_the_unlimited_model_bit_for_bit(monkeypatch):
    """With contact off and V_max = i_max = inf the limit code changes nothing: the run
    equals the run of the plain Eqs. (18)-(19) model (built without limits) exactly.  Both
    compiled portable (``MAGLEV_CTRL_NATIVE=0``): for this processor the compiler fuses
    multiplies and adds where it finds them, differently in the two codes, which then
    agree to rounding only."""
    monkeypatch.setenv("MAGLEV_CTRL_NATIVE", "0")
    p = default_params().with_overrides({"vehicle.limits.contact": False, "vehicle.limits.voltage_max": math.inf,
                                         "vehicle.limits.current_max": math.inf})
    limited = _run({"scenario.magnet_model": "nonlinear"}, p)
    plain = build_vehicle(p, "2d", "nonlinear", limits=False)
    assert plain.magnet_tag == "nonlinear-unlimited"
    monkeypatch.setattr(plan_module, "build_vehicle", lambda params, kind, magnet: plain)
    unlimited = _run({"scenario.magnet_model": "nonlinear"}, p)
    assert limited.names() == unlimited.names()
    for n in limited.names():
        assert np.array_equal(limited[n], unlimited[n]), n


def _body_forces(model, f: np.ndarray) -> np.ndarray:
    """Mass times acceleration of every degree of freedom (N, N*m) from a state rate."""
    mass = model.groups["mass"]
    n = len(mass)
    return f[n:2 * n] * mass


def test_nonlinear_static_states_are_equilibria():
    """The moving run's start x = 0 and the parked run's static state on the sagging
    girder (Newton's method) are equilibria of the nonlinear coupled system: every
    body's and every girder mode's force residual < 1e-9 N."""
    sc = load_scenario(overrides={**SHORT, "scenario.magnet_model": "nonlinear", "scenario.speed_kmh": 0.0,
                                  "scenario.duration_s": 0.01, "scenario.irregularity.grade": "none"})
    sim = Simulation(sc)
    m = sim.model
    f0 = np.asarray(m.dynamics(np.zeros(m.n_states), np.zeros(m.n_inputs), np.ones(m.n_loops))).ravel()
    assert np.abs(_body_forces(m, f0)).max() < 1e-9
    cm = sim.coupled_model()
    P = cm.parameter_vector(0.0, sim.plan.X0, sim.modal_parameters)
    X = cm.static_state(P)
    f = np.asarray(cm.rhs(X, 0.0, np.zeros(cm.nu), P)).ravel()
    assert np.abs(_body_forces(m, f[:cm.nx])).max() < 1e-9
    assert np.abs(f[cm.nx + cm.nm:]).max() < 1e-9  # modal forces (mass-normalised modes)
    assert X[m.index("bogie1.z", "states")[0]] > 1e-4  # it does sit on the sagging girder


def test_validity_figure_is_eq18_on_the_recorded_channels():
    """The validity figure of a linear run equals |F_lin - F_nl| / F_o evaluated here with
    NumPy on the recorded magnet gaps and loop currents (every step recorded), with
    F_nl = (mu_o N^2 A / 4) (i / z)^2 (Eq. 18) and F_lin = F_o + k_i di - k_em dz (Eq. 23)."""
    model = build_vehicle(default_params(), "2d")
    mags, loops = model.groups["magnets"], model.loop_names()
    chans = ["gaps", "currents"] + [f"{g}.gap" for g in mags]
    r = _run({"scenario.output.vehicle_channels": chans})
    p = default_params()
    c = p["vehicle.magnet.mu0"] * p["vehicle.magnet.turns"] ** 2 * p["vehicle.magnet.pole_area"]
    z_o = p["vehicle.magnet.nominal_gap"]
    F_o = (p["vehicle.cabin.mass"] + p["vehicle.n_bogies"] * p["vehicle.bogie.mass"]) * p["vehicle.gravity"] / \
        (p["vehicle.n_bogies"] * p["vehicle.magnets_per_bogie"])
    i_o = z_o * np.sqrt(4 * F_o / c)
    k_i, k_em = c * i_o / (2 * z_o ** 2), c * i_o ** 2 / (2 * z_o ** 3)
    best = (-1.0, None, None)
    for g, lp in zip(mags, model.groups["magnet_loop"]):
        dz, di = r[f"vehicle1.{g}.gap"], r[f"vehicle1.{loops[lp]}.current"]
        rel = np.abs(F_o + k_i * di - k_em * dz - c / 4 * ((i_o + di) / (z_o + dz)) ** 2) / F_o
        j = int(np.argmax(rel))
        if rel[j] > best[0]:
            best = (rel[j], r.time[j], f"vehicle1.{g}")
    s = r.summary
    assert s["magnet_linearisation_error_max"] == pytest.approx(best[0], rel=1e-9)
    assert s["magnet_linearisation_error_time_s"] == pytest.approx(best[1], abs=1e-12)
    assert s["magnet_linearisation_error_name"] == best[2]
    assert 1e-4 < best[0] < 0.1
    assert math.isnan(s["voltage_saturation_time_s"]) and math.isnan(s["contact_events"])


def test_validity_figure_over_blocks_is_that_of_the_whole_chunk():
    """The tracker takes a chunk's steps in blocks (a block at rest once): its figure, time,
    position and magnet are those of |F_lin - F_nl| / F_o (Eqs. 18, 23, written out here)
    evaluated on the whole chunk at once, the first in magnet-major order among equal
    errors; a chunk whose error is NaN somewhere changes nothing."""
    from maglev_ctrl.simulation.magnet_summary import VALIDITY_BLOCK, MagnetTracker

    plan = plan_module.check_run(load_scenario().replace(grade="none"))
    p, ems = plan.p, plan.model.ems
    c, z_o = p["vehicle.magnet.mu0"] * p["vehicle.magnet.turns"] ** 2 * p["vehicle.magnet.pole_area"], \
        p["vehicle.magnet.nominal_gap"]
    tr = MagnetTracker(plan)
    n, first = 5 * VALIDITY_BLOCK + 17, 2 * VALIDITY_BLOCK + 40  # at rest before step `first`
    rng = np.random.default_rng(3)
    Y = np.zeros((len(plan.read_outputs), n))
    Y[tr.r_gap, first:] = rng.uniform(-2e-3, 2e-3, (len(tr.r_gap), n - first))
    Y[tr.r_cur, first:] = rng.uniform(-1.0, 1.0, (len(tr.r_cur), n - first))
    ties = [(5, first + 7), (2, first + 300), (2, n - 3)]  # (magnet, step): the same, largest error in 3 blocks
    for k, j in ties:
        Y[tr.r_gap[k], j], Y[tr.r_cur[k], j] = 4e-3, 0.0

    def direct(Y):  # the whole chunk at once: (error, step, magnet)
        dz, di = Y[tr.r_gap], Y[tr.r_cur]
        rel = np.abs(ems.F_o + ems.k_i * di - ems.k_em * dz - c / 4 * ((ems.i_o + di) / (z_o + dz)) ** 2) / ems.F_o
        k, j = np.unravel_index(int(np.argmax(rel)), rel.shape)
        return rel[k, j], j, k

    e, j, k = direct(Y)
    assert (k, j) == ties[1]  # magnet-major order: the smallest magnet, then its earlier step
    n0 = 1000
    tr.store(0, n0, Y)
    t = (n0 + j) * plan.sc.dt_s
    assert tr.err[0] == pytest.approx(e, rel=1e-12) and tr.err[1] == t
    assert tr.err[2] == pytest.approx(plan.X0[0] + tr.mag_x[k] + plan.sc.speed * t, abs=1e-9)
    assert tr.err[3] == f"vehicle1.{tr.mags[k]}"
    before = list(tr.err)
    Z = np.zeros_like(Y)  # a chunk at rest: the error of the rest state (below the figure)
    tr.store(0, n0 + n, Z)
    assert tr.err == before and direct(Z)[0] < e
    W = Y.copy()  # a larger error in a chunk that has a NaN: not taken
    W[tr.r_gap[3], 5] = 6e-3
    W[tr.r_cur[1], -1] = np.nan
    tr.store(0, n0 + 2 * n, W)
    assert tr.err == before


def test_saturation_and_contact_summaries_are_those_of_the_channels():
    """A nonlinear run with a 60 V chopper, a 16 A current limit (i_o = 15.8 A) and the
    skid 0.9 mm beyond the nominal gap: the saturation times and the contact events in the summary are
    those counted on the recorded voltages, currents and contact forces."""
    p = default_params().with_overrides({"vehicle.limits.voltage_max": 60.0, "vehicle.limits.current_max": 16.0,
                                         "vehicle.limits.skid_gap": 0.0089})
    model = build_vehicle(p, "2d", "nonlinear")
    mags, loops = model.groups["magnets"], model.loop_names()
    chans = ["gaps", "currents", "voltages"] + [f"{g}.contact_force_z" for g in mags]
    r = _run({"scenario.magnet_model": "nonlinear", "scenario.output.vehicle_channels": chans}, p)
    s, h, ems = r.summary, r.summary["dt_s"], model.ems
    V = np.array([r[f"vehicle1.{lp}.voltage"] for lp in loops]) + ems.v_o
    I = np.array([r[f"vehicle1.{lp}.current"] for lp in loops]) + ems.i_o
    at_v, at_i = np.abs(V) >= 60.0 * (1 - 1e-9), I >= 16.0 * (1 - 1e-9)
    assert s["voltage_saturation_time_s"] == pytest.approx(at_v.any(axis=0).sum() * h, abs=1e-12)
    assert s["current_saturation_time_s"] == pytest.approx(at_i.any(axis=0).sum() * h, abs=1e-12)
    assert s["voltage_saturation_worst_loop_time_s"] == pytest.approx(at_v.sum(axis=1).max() * h, abs=1e-12)
    assert s["voltage_saturation_time_s"] > 0 and s["current_saturation_time_s"] > 0
    C = np.array([r[f"vehicle1.{g}.contact_force_z"] for g in mags])
    starts = [(int(np.flatnonzero(np.diff(np.r_[0, row != 0].astype(int)) == 1)[0]), k)
              for k, row in enumerate(C) if np.any(row != 0)]
    n_events = sum(int(np.sum(np.diff(np.r_[0, row != 0].astype(int)) == 1)) for row in C)
    assert s["contact_events"] == n_events > 0
    j, k = min(starts)
    assert s["contact_first_time_s"] == pytest.approx(r.time[j], abs=1e-12)
    assert s["contact_first_magnet_name"] == f"vehicle1.{mags[k]}"
    assert s["contact_peak_force_N"] == pytest.approx(np.abs(C).max(), rel=1e-12)
    assert any(m.startswith("contact: vehicle 1") for m in r.messages)


def test_simple_kinds_refuse_the_nonlinear_magnet():
    with pytest.raises(SimulationError, match="magnet_model"):
        Simulation(load_scenario(overrides={"scenario.model": "moving_forces", "scenario.magnet_model": "nonlinear"}))


def test_compiled_ground_step_is_the_exact_ground_map_for_the_linear_vehicle():
    """The vehicle-only compiled RK4 step (the ground phase of nonlinear or delayed runs)
    and the exact modal RK4 map of the linear vehicle give the same steps (1e-9)."""
    sim = Simulation(load_scenario(overrides=SHORT))
    m, rec, h = sim.model, sim.plan.kernel_outputs, sim.sc.dt_s
    n = 700  # more than one compiled call, the last one padded
    U = sim.inputs(0.5 * h * np.arange(2 * n + 1) + 0.3, [0])
    args = (np.zeros(m.n_states), U[:, 0:-1:2], U[:, 1::2], U[:, 2::2])
    x1, Y1 = GroundSolver(m, h, m.index(list(rec), "outputs")).run(*args)
    x2, Y2 = CompiledGround(m, h, rec, None).run(*args)
    assert np.abs(Y1).max() > 0
    np.testing.assert_allclose(Y2, Y1, rtol=0, atol=1e-9 * np.abs(Y1).max())
    np.testing.assert_allclose(x2, x1, rtol=0, atol=1e-9 * np.abs(x1).max())
