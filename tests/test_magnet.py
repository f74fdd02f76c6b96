"""The nonlinear magnet (Eqs. 18-19) beside the linear one (Eqs. 23-25) and its limits."""

import math

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.config.params import default_params
from maglev_ctrl.vehicle.magnet import MagnetLimits, field_constant, magnet_law
from maglev_ctrl.vehicle.model import EMSConstants, build_vehicle

KINDS = ("single_loop", "2d", "3d")


@pytest.fixture(scope="module")
def params():
    return default_params()


@pytest.mark.parametrize("kind", KINDS)
def test_linear_model_is_jacobian_of_nonlinear(params, kind):
    """A, B, C, D of the linear model = CasADi Jacobians of the nonlinear one at x = 0, u = 0."""
    lin, nl = build_vehicle(params, kind), build_vehicle(params, kind, "nonlinear")
    assert nl.state_names == lin.state_names and nl.input_names == lin.input_names
    rows = nl.index(list(lin.output_names))
    for name, a, b in (("A", lin.A, nl.A), ("B", lin.B, nl.B), ("C", lin.C, nl.C[rows]), ("D", lin.D, nl.D[rows])):
        scale = np.abs(a).max()
        assert np.abs(a - b).max() <= 1e-10 * scale, (kind, name)
    # the contact forces are zero near the levitated state: no first-order part either
    extra = [i for i, n in enumerate(nl.output_names) if n not in set(lin.output_names)]
    assert extra and all(nl.output_names[i].endswith("contact_force_z") for i in extra)
    assert not np.any(nl.C[extra]) and not np.any(nl.D[extra])


def test_eq25_constants_are_derivatives_of_eq18_19(params):
    """F_o, k_i, k_em and L_o of Eq. (25) are the derivatives of the model's force and flux laws."""
    ems = EMSConstants.from_params(params)
    law = magnet_law(params, ems, "nonlinear", limits=False)
    z_o = params["vehicle.magnet.nominal_gap"]
    i, z, zd, v = (ca.SX.sym(n) for n in ("i", "z", "zd", "v"))
    F, idot = law.force(i, z), law.current_rate(i, z, zd, v)
    J = ca.Function("J", [i, z, zd, v], [F, ca.gradient(F, i), ca.gradient(F, z), ca.gradient(idot, v),
                                         ca.gradient(idot, zd), idot])
    F_o, k_i, dFdz, inv_L, didzd, idot_o = (float(w) for w in J(ems.i_o, z_o, 0.0, ems.v_o))
    assert F_o == pytest.approx(ems.F_o, rel=1e-12)
    assert k_i == pytest.approx(ems.k_i, rel=1e-12)
    assert -dFdz == pytest.approx(ems.k_em, rel=1e-12)
    assert 1 / inv_L == pytest.approx(ems.L_o, rel=1e-12)
    assert didzd == pytest.approx(ems.k_em / ems.k_i, rel=1e-12)  # the back-EMF term of Eq. (24)
    assert abs(idot_o) < 1e-12 * ems.i_o  # v_o = R i_o holds the static current
    assert field_constant(params) / (2 * z_o) == pytest.approx(ems.L_o, rel=1e-12)


def test_nonlinear_2d_is_symmetric_3d(params):
    """Symmetric motion stays symmetric in the nonlinear 3D model: f3(T x2, S u2) = T f2(x2, u2)."""
    m3, m2 = build_vehicle(params, "3d", "nonlinear"), build_vehicle(params, "2d", "nonlinear")
    T, S, G = (m2.groups[k] for k in ("T", "S", "G"))
    rng = np.random.default_rng(3)
    for _ in range(5):
        x2 = rng.normal(scale=1e-3, size=m2.n_states)
        u2 = rng.normal(scale=1e-3, size=m2.n_inputs)
        g2 = rng.uniform(0, 1, size=m2.n_loops)
        f3 = np.asarray(m3.dynamics(T @ x2, S @ u2, G @ g2)).ravel()
        f2 = np.asarray(m2.dynamics(x2, u2, g2)).ravel()
        assert np.abs(f3 - T @ f2).max() <= 1e-12 * np.abs(f3).max()


@pytest.mark.parametrize("kind", KINDS)
def test_levitated_state_is_equilibrium(params, kind):
    """x = 0, u = 0 is an equilibrium of the nonlinear model: force residual < 1e-9 N."""
    m = build_vehicle(params, kind, "nonlinear")
    xdot = np.asarray(m.dynamics(np.zeros(m.n_states), np.zeros(m.n_inputs), 1.0)).ravel()
    y = np.asarray(m.outputs(np.zeros(m.n_states), np.zeros(m.n_inputs), 1.0)).ravel()
    ndof = len(m.groups["dof"])
    forces = np.asarray(m.groups["mass"]) * xdot[ndof:2 * ndof]  # generalised force residual, N (N*m)
    assert np.abs(forces).max() < 1e-9
    assert np.abs(xdot).max() < 1e-9
    fz = [i for i, n in enumerate(m.output_names) if n.endswith("force_z")]
    assert fz and np.abs(y[fz]).max() < 1e-9


def _rk4(m, x0, dt, n):
    x = ca.SX.sym("x", m.n_states)
    u = np.zeros(m.n_inputs)

    def f(s):
        return m.dynamics(s, u, 1.0)

    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    step = ca.Function("rk4", [x], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    return np.asarray(step.mapaccum(n)(x0))


@pytest.mark.parametrize("kind, state", [("single_loop", "mass.z"), ("2d", "bogie1.z")])
def test_small_amplitude_difference_is_second_order(params, kind, state):
    """Free response from a gap offset eps: nonlinear - linear = O(eps^2) (halving eps divides it by ~4).

    Plain Eqs. (18)-(19) (no limits: a 1 mm offset already drives the 2D loop to the 300 V limit).
    Fine RK4 (dt = 0.1 ms; the RK4 stability limit is 2.8/|lambda|max = 4.8 ms) over 0.5 s.
    """
    lin, nl = build_vehicle(params, kind), build_vehicle(params, kind, "nonlinear", limits=False)
    iz = lin.index(state, "states")[0]
    diffs = []
    for eps in (5e-4, 2.5e-4, 1.25e-4):
        x0 = np.zeros(lin.n_states)
        x0[iz] = eps
        d = _rk4(nl, x0, 1e-4, 5000) - _rk4(lin, x0, 1e-4, 5000)
        diffs.append(np.abs(d[iz]).max())
    ratios = [diffs[k] / diffs[k + 1] for k in range(2)]
    # measured: 3.88, 3.94 (both kinds); the next order (eps^3) makes the ratio approach 4 from below
    assert all(3.6 < r < 4.2 for r in ratios), ratios
    assert ratios[1] > ratios[0]  # converging towards 4 as eps -> 0
    assert diffs[-1] / 1.25e-4 < 0.02  # and the difference is small against the response itself


def _inactive_limit_params(p):
    return p.with_overrides({"vehicle.limits.contact": False, "vehicle.limits.voltage_max": math.inf,
                             "vehicle.limits.current_max": math.inf, "vehicle.limits.unidirectional_current": False})


@pytest.mark.parametrize("kind", KINDS)
def test_inactive_limits_change_nothing_bit_for_bit(params, kind):
    """Contact off, V_max = i_max = inf and no current floor: the limited model equals plain Eqs. (18)-(19) exactly."""
    p = _inactive_limit_params(params)
    plain, limited = build_vehicle(p, kind, "nonlinear", limits=False), build_vehicle(p, kind, "nonlinear")
    assert limited.model_hash != plain.model_hash
    rng = np.random.default_rng(12)
    X = rng.normal(scale=2e-3, size=(plain.n_states, 40))  # gaps and speeds of a few mm (mm/s)
    X[plain.index([n for n in plain.state_names if n.endswith("current")], "states")] *= 5e3  # currents of ~10 A
    U = rng.normal(scale=1e-3, size=(plain.n_inputs, 40))
    vo = [i for i, n in enumerate(plain.input_names) if n.endswith(".voltage")]
    U[vo] *= 2e5  # hundreds of volts: beyond the default limit, must pass unclipped here
    G = rng.uniform(0, 1, size=(plain.n_loops, 40))
    for f in ("dynamics", "outputs"):
        a = np.asarray(getattr(plain, f).map(40)(X, U, G))
        b = np.asarray(getattr(limited, f).map(40)(X, U, G))
        assert np.array_equal(a, b), f
    # the same points with the default limits do differ (the check above can fail)
    active = build_vehicle(params, kind, "nonlinear")
    b = np.asarray(active.dynamics.map(40)(X, U, G))
    assert not np.array_equal(np.asarray(plain.dynamics.map(40)(X, U, G)), b)


def test_limits_act_as_stated(params):
    """Voltage clipping, current limit and the two contacts on the single loop, in closed form."""
    m = build_vehicle(params, "single_loop", "nonlinear")
    lim, ems = MagnetLimits.from_params(params), m.ems

    def run(z=0.0, zd=0.0, di=0.0, v=0.0, gain=0.0):
        x = np.r_[z, zd, di, np.zeros(5)]
        u = np.r_[0.0, 0.0, 0.0, v]
        y = dict(zip(m.output_names, np.asarray(m.outputs(x, u, gain)).ravel()))
        return np.asarray(m.dynamics(x, u, gain)).ravel(), y

    _, y = run(v=1e4)  # far beyond +V_max
    assert y["loop1.voltage"] == lim.voltage_max - ems.v_o
    _, y = run(v=-1e4)
    assert y["loop1.voltage"] == -lim.voltage_max - ems.v_o
    xd, _ = run(di=lim.current_max - ems.i_o + 0.1, v=200.0)  # above i_max, driven up: held
    assert xd[2] == 0.0
    xd, _ = run(di=lim.current_max - ems.i_o + 0.1, v=-200.0)  # above i_max, driven down: free
    assert xd[2] < 0
    xd, _ = run(di=-ems.i_o - 0.1, v=-200.0)  # below zero current, driven down: held (two-quadrant chopper)
    assert xd[2] == 0.0
    xd, _ = run(di=-ems.i_o - 0.1, v=200.0)  # below zero, driven up: free
    assert xd[2] > 0
    # the field force reads the current clipped to [0, i_max]: beyond either bound it is the bound's force
    dyn = lambda di: np.asarray(m.dynamics(np.r_[0.0, 0.0, di, np.zeros(5)], np.zeros(4), 0.0)).ravel()[1]
    assert dyn(-ems.i_o - 0.5) == dyn(-ems.i_o)
    assert dyn(lim.current_max - ems.i_o + 3.0) == dyn(lim.current_max - ems.i_o)
    assert dyn(lim.current_max - ems.i_o - 3.0) != dyn(lim.current_max - ems.i_o)
    z_o = params["vehicle.magnet.nominal_gap"]
    _, y = run(z=-z_o - 1e-3)  # 1 mm into the rail, at rest
    assert y["loop1.contact_force_z"] == pytest.approx(lim.rail_stiffness * 1e-3, rel=1e-12)
    _, y = run(z=-z_o - 1e-3, zd=-0.01)  # moving further in (up is -z): damper adds
    assert y["loop1.contact_force_z"] == pytest.approx(lim.rail_stiffness * 1e-3 + lim.rail_damping * 0.01)
    _, y = run(z=lim.skid_gap - z_o + 2e-3)  # skid 2 mm into the landing surface
    assert y["loop1.contact_force_z"] == pytest.approx(-lim.skid_stiffness * 2e-3, rel=1e-12)
    _, y = run(z=-z_o - 1e-3, zd=10.0)  # leaving the rail fast (down): a contact never pulls
    assert y["loop1.contact_force_z"] == 0.0
    _, y = run(z=1e-3)
    assert y["loop1.contact_force_z"] == 0.0


def test_flux_equation_reads_the_held_gap(params):
    """Eq. (19) with the field gap held at ``field_gap_floor``: the flux (c/2) i / max(z, z_f)
    obeys d/dt = v - R i on both sides of the floor (1e-9 relative), so below the floor the
    current does not follow the contact penetration rate."""
    m = build_vehicle(params, "single_loop", "nonlinear")
    lim, ems = MagnetLimits.from_params(params), m.ems
    c, z_o, R = field_constant(params), params["vehicle.magnet.nominal_gap"], params["vehicle.magnet.resistance"]
    for z_abs in (3e-3, 0.8e-3, 0.3e-3, -1e-3):  # above the 0.5 mm floor, and below it (into the rail contact)
        for zd in (-0.5, 0.5):
            x = np.r_[z_abs - z_o, zd, 2.0, np.zeros(5)]
            u = np.r_[0.0, 0.0, 0.0, 50.0]
            xd = np.asarray(m.dynamics(x, u, 0.0)).ravel()
            y = dict(zip(m.output_names, np.asarray(m.outputs(x, u, 0.0)).ravel()))
            i, v = ems.i_o + 2.0, ems.v_o + y["loop1.voltage"]
            zf = max(z_abs, lim.field_gap_floor)
            zfd = zd if z_abs > lim.field_gap_floor else 0.0
            flux_rate = 0.5 * c * (xd[2] / zf - i * zfd / zf**2)
            assert flux_rate == pytest.approx(v - R * i, rel=1e-9), (z_abs, zd)
    # below the floor the current rate does not depend on the gap rate at all
    rates = [np.asarray(m.dynamics(np.r_[-1e-3 - z_o, zd, 2.0, np.zeros(5)], np.zeros(4), 0.0)).ravel()[2]
             for zd in (-1.0, 1.0)]
    assert rates[0] == rates[1]
