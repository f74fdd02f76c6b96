"""The smooth (spline) irregularity inputs of the CVODES path against the sampled profile
the fixed-step path reads."""

import casadi as ca
import numpy as np
import pytest
from scipy.interpolate import BSpline

from maglev_ctrl.simulation.simulate import Simulation
from maglev_ctrl.simulation.smooth_inputs import BASIS, DEGREE, SplineRailInputs, spline_range


@pytest.fixture(scope="module")
def sim(short):
    return Simulation(short.scenario(**{"layout.run_in_m": 60.0}))


def _spline(sim, dx=0.05):
    t_end = sim.n_steps * sim.sc.dt_s
    rng = spline_range(sim.X0, sim.iface.extent, sim.sc.speed, t_end)
    return SplineRailInputs(sim.profile, sim.iface, sim.model.n_inputs, sim.X0, sim.sc.speed, rng, dx)


def test_basis_is_the_cardinal_quintic_bspline():
    """BASIS holds the six pieces of the uniform quintic B-spline on one knot interval:
    it agrees with scipy's B-spline basis to rounding."""
    knots = np.arange(-DEGREE, DEGREE + 2, dtype=float)
    tau = np.linspace(0.0, 1.0, 41)[:-1]
    powers = np.vander(tau, DEGREE + 1, increasing=True)
    for r in range(DEGREE + 1):
        c = np.zeros(len(knots) - DEGREE - 1)
        c[r] = 1.0
        np.testing.assert_allclose(powers @ BASIS[:, r], BSpline(knots, c, DEGREE)(tau), atol=1e-14)
    np.testing.assert_allclose(powers @ BASIS.sum(axis=1), 1.0, atol=1e-14)  # partition of unity


def test_spline_interpolates_the_profile_and_its_end_derivatives(sim):
    """At every knot the spline equals the profile; at both ends its slope and curvature
    are the profile's (the end conditions)."""
    s = _spline(sim)
    ref = sim.profile.evaluate_many(s.x, {ch: 2 for ch in s.channels})
    vals = np.column_stack([ref[(ch, 0)] for ch in s.channels])
    scale = np.abs(vals).max()
    assert scale > 1e-4  # the profile is there
    np.testing.assert_allclose(s.spline(s.x), vals, atol=1e-12 * scale)
    for k in (1, 2):
        ends = np.column_stack([ref[(ch, k)] for ch in s.channels])[[0, -1]]
        np.testing.assert_allclose(s.spline(s.x[[0, -1]], k), ends, rtol=1e-9, atol=1e-12)


def test_rate_and_acceleration_inputs_are_the_exact_time_derivatives(sim):
    """Inside the graph the rate input V s' is d/dt of the displacement input s and the
    acceleration input V^2 s'' is d/dt of the rate input, to rounding (CasADi's exact
    derivative of the same expressions), at every sensor."""
    s = _spline(sim)
    t = ca.SX.sym("t")
    u = s.expressions(t)
    f = ca.Function("f", [t], [u, ca.jacobian(u, t)])
    found = 0
    for tt in (0.31, 0.7234, 1.05):
        U, dU = (np.asarray(v).ravel() for v in f(tt))
        for items in sim.iface.rail_input_groups().values():
            by = {}
            for r in items:
                by.setdefault(r.channel, {})[r.order] = r.column
            for cols in by.values():
                if {0, 1, 2} <= set(cols):
                    found += 1
                    for lo, hi in ((0, 1), (1, 2)):
                        assert dU[cols[lo]] == pytest.approx(U[cols[hi]], rel=1e-9, abs=1e-12 * abs(U).max())
    assert found >= 3 * 8


def test_spline_error_bound_and_its_order(sim):
    """The difference to the sampled profile past the fade-in: s'' within 1e-5 of the
    largest |r''| with 0.05 m knots (s' 1e-7, s 1e-9), and it falls as dx^4 (a quintic's
    second derivative): halving dx divides it by 12 or more."""
    fine, coarse = _spline(sim, 0.05), _spline(sim, 0.1)
    past = (sim.profile.x0 + sim.profile.length + 1.0, fine.x[-10])
    e_f, e_c = fine.difference(x_range=past), coarse.difference(x_range=past)
    for k, bound in ((0, 1e-9), (1, 1e-7), (2, 1e-5)):
        assert e_f[k][0] < bound * e_f[k][1], (k, e_f[k])
    assert e_c[2][0] / e_f[2][0] > 12, (e_c[2], e_f[2])


def test_fade_in_edges_carry_the_largest_difference(sim):
    """The raised-cosine fade-in has a curvature jump at its two ends (C^1); the spline
    (C^4) rounds it off over a few knots: there, and only there, s'' differs by a few
    per cent of the largest |r''|."""
    s = _spline(sim)
    err = s.difference()
    edges = (sim.profile.x0, sim.profile.x0 + sim.profile.length)
    assert min(abs(err[2][2] - e) for e in edges) < 4 * s.dx
    assert err[2][0] < 0.06 * err[2][1]


def test_spline_inputs_against_the_fixed_step_inputs(sim):
    """On a time grid past the fade-in, every input of the spline path is within 2e-5 of
    the largest input of the fixed-step path (which samples the profile itself)."""
    V = sim.sc.speed
    t0 = (sim.profile.x0 + sim.profile.length - sim.X0[0] - sim.iface.extent[0]) / V + 0.01
    t = t0 + np.linspace(0.0, 0.3, 301)
    U_rk4, U_spline = sim.inputs(t), _spline(sim)(t)
    assert np.abs(U_rk4 - U_spline).max() < 2e-5 * np.abs(U_rk4).max()
