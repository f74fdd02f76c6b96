"""Tests of maglev_ctrl.guideway.girder: Sec. 3.1 (Eqs. 29-33, Table 4) and Sec. 4.2 (Eqs. 42-45)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from maglev_ctrl.guideway.girder import (
    GirderProperties,
    eq43_modal_coordinate,
    moving_forces_modal_response,
    point_load_static_response,
)
from maglev_ctrl.config.params import ParameterError, default_params
from maglev_ctrl.guideway.layout import Ground, Layout, Span


@pytest.fixture(scope="module")
def g() -> GirderProperties:
    return GirderProperties.from_params(default_params())


# ----------------------------------------------------------------------------- Table 4
def test_frequencies_table4(g):
    n = np.arange(1, 11)
    fz, fy, ft = g.frequency("vertical", n), g.frequency("lateral", n), g.frequency("torsion", n)
    # exact n^2 / n scaling of the closed forms (Eq. 30)
    np.testing.assert_allclose(fz / n ** 2, fz[0], rtol=1e-14)
    np.testing.assert_allclose(fy / n ** 2, fy[0], rtol=1e-14)
    np.testing.assert_allclose(ft / n, ft[0], rtol=1e-14)
    # independent evaluation of f_1 = pi / (2 L^2) sqrt(EI / m), f_t1 = 1/(2L) sqrt(GJ / (rho I_p))
    L, m = 25.0, 3000.0 * 1.12
    assert fz[0] == pytest.approx(math.pi / (2 * L ** 2) * math.sqrt(3e10 * 0.471 / m), rel=1e-14)
    assert fy[0] == pytest.approx(math.pi / (2 * L ** 2) * math.sqrt(3e10 * 0.276 / m), rel=1e-14)
    assert ft[0] == pytest.approx(1 / (2 * L) * math.sqrt(1.5e10 * 0.514 / (3000.0 * 0.747)), rel=1e-14)
    # Table 4: the torsional 37.1 n Hz is reproduced to the paper's 3 significant figures.
    np.testing.assert_array_equal(np.round(ft[0], 1), 37.1)
    # Table 4 prints 5.13 n^2 and 3.94 n^2 Hz; Table 4's own data give 5.154 and 3.945 Hz
    # (0.47 % and 0.14 % higher).  The printed values are NOT reproduced to 3 s.f.; we check the
    # size of the discrepancy so that a change of data or formula is noticed.
    assert fz[0] == pytest.approx(5.154, abs=5e-4)
    assert fy[0] == pytest.approx(3.945, abs=5e-4)
    assert abs(fz[0] / 5.13 - 1) < 0.005 and abs(fy[0] / 3.94 - 1) < 0.002


def test_table6_girders_share_frequency():
    """Table 6: four spans whose E was scaled to keep the natural frequencies identical."""
    p = default_params()
    f = [GirderProperties.from_params(p, length=L, elastic_modulus=E).frequency("vertical", 1)
         for L, E in ((25.0, 3.00e10), (30.26, 6.44e10), (35.0, 1.15e11), (42.36, 2.47e11))]
    np.testing.assert_allclose(f, f[0], rtol=2e-3)
    # the parameter key span_length is accepted as an alias of the field length
    assert GirderProperties.from_params(p, span_length=30.26).length == 30.26


def test_mode_specs_follow_the_girder_values(g):
    """The mode list (kept per girder value in a process) is the closed form of the girder
    asked for: Eq. (30) for a girder equal to one seen before and for changed ones."""
    from dataclasses import replace

    for props in (g, replace(g), replace(g, length=30.0), replace(g, damping_vertical=0.05), g):
        specs = props.mode_specs(("vertical", "torsion"))
        assert [(s.family, s.label) for s in specs] == [("vertical", n) for n in range(1, props.n_modes_vertical + 1)] \
            + [("torsion", n) for n in range(1, props.n_modes_torsion + 1)]
        for s in specs:
            assert s.omega == float(props.omega(s.family, s.label)) and s.zeta == props.damping(s.family)
        w1 = math.pi ** 2 / props.length ** 2 * math.sqrt(props.EI_y / props.mass_per_length)
        assert specs[0].omega == pytest.approx(w1, rel=1e-14)
    assert replace(g, length=30.0).mode_specs()[0].omega == pytest.approx(g.mode_specs()[0].omega * (25 / 30) ** 2,
                                                                         rel=1e-14)


def test_mode_shapes_mass_normalised(g):
    xg, wg = np.polynomial.legendre.leggauss(80)
    xi = 0.5 * g.length * (xg + 1)
    wq = 0.5 * g.length * wg
    for fam, mass in (("vertical", g.mass_per_length), ("lateral", g.mass_per_length),
                      ("torsion", g.torsional_inertia_per_length)):
        phi, dphi, d2 = g.shapes_local(xi, fam)
        gram = (phi * (mass * wq)[:, None]).T @ phi
        np.testing.assert_allclose(gram, np.eye(phi.shape[1]), atol=1e-12)
        # stiffness orthogonality: int EI phi''^2 = omega^2 (bending) / int GJ phi'^2 = omega^2 (torsion)
        if fam == "torsion":
            K = g.GJ * (dphi * wq[:, None]).T @ dphi
        else:
            EI = g.EI_y if fam == "vertical" else g.EI_z
            K = EI * (d2 * wq[:, None]).T @ d2
        np.testing.assert_allclose(K, np.diag(g.omega(fam, np.arange(1, 11)) ** 2), rtol=1e-10,
                                   atol=1e-10 * g.omega(fam, 10) ** 2)


def test_shape_derivatives_match_finite_differences(g):
    xi = np.linspace(0.3, g.length - 0.3, 37)
    h = 1e-4
    for fam in ("vertical", "torsion"):
        p0, d0, s0 = g.shapes_local(xi, fam)
        pp, _, _ = g.shapes_local(xi + h, fam)
        pm, _, _ = g.shapes_local(xi - h, fam)
        np.testing.assert_allclose((pp - pm) / (2 * h), d0, atol=1e-6 * np.abs(d0).max())
        np.testing.assert_allclose((pp - 2 * p0 + pm) / h ** 2, s0, atol=1e-5 * np.abs(s0).max())


def test_girder_validation_messages():
    p = default_params()
    with pytest.raises(ParameterError, match=r"'length'.*-1\.0.*> 0"):
        GirderProperties.from_params(p, length=-1.0)
    with pytest.raises(ParameterError, match=r"'damping_lateral'.*1\.0.*\[0, 1\)"):
        GirderProperties.from_params(p, damping_lateral=1.0)
    with pytest.raises(ParameterError, match=r"'n_modes_torsion'.*2\.5.*integer"):
        GirderProperties.from_params(p, n_modes_torsion=2.5)
    with pytest.raises(ParameterError, match=r"'n_modes_vertical'.*0.*>= 1"):
        GirderProperties.from_params(p, n_modes_vertical=0)
    with pytest.raises(ParameterError, match=r"'I_y'.*nan"):
        GirderProperties.from_params(p, I_y=float("nan"))
    with pytest.raises(ParameterError, match=r"override 'span'"):
        GirderProperties.from_params(p, span=30.0)


# ----------------------------------------------------------------------------- layout
def test_layout_bookkeeping(g):
    g2 = GirderProperties.from_params(default_params(), length=30.0, n_modes_lateral=3, n_modes_torsion=0)
    lay = Layout([Ground(50.0), Span(g), Span(g2), Ground(275.0)])
    np.testing.assert_allclose(lay.span_starts, [50.0, 75.0])
    assert lay.total_length == pytest.approx(380.0)
    assert lay.n_modes == 10 + 10 + 10 + 3 + 10
    assert lay.family_slice("vertical") == slice(0, 20)
    assert lay.family_slice("lateral") == slice(20, 33)
    assert lay.family_slice("torsion") == slice(33, 43)
    assert lay.span_slice(1, "lateral") == slice(30, 33)
    m = lay.modes[31]
    assert (m.span, m.family, m.n) == (1, "lateral", 2)
    assert m.omega == pytest.approx(float(g2.omega_lateral(2)), rel=1e-15)
    np.testing.assert_allclose(lay.zetas, 0.02)
    rep = Layout.repeated_spans(g, 10, run_in=50.0, run_out=0.0)
    assert rep.n_spans == 10 and rep.total_length == pytest.approx(300.0) and len(rep.elements) == 11
    one = Layout.single_span(g, 0.0, 275.0)
    assert one.n_spans == 1 and one.span_starts[0] == 0.0


def test_layout_errors(g):
    with pytest.raises(ParameterError, match="empty"):
        Layout([])
    with pytest.raises(ParameterError, match=r"element 1 \(Ground\).*0\.0"):
        Layout([Span(g), Ground(0.0)])
    with pytest.raises(ParameterError, match=r"element 0 .*-5"):
        Layout([Ground(-5.0)])
    with pytest.raises(ParameterError, match="not a Ground or a Span"):
        Layout([25.0])
    with pytest.raises(ParameterError, match="run_in"):
        Layout.repeated_spans(g, 2, run_in=-1.0)


def test_shapes_on_layout_zero_off_span(g):
    lay = Layout([Ground(50.0), Span(g), Span(g), Ground(275.0)])
    x = np.array([-3.0, 0.0, 49.999, 50.0, 60.0, 74.9, 75.0, 80.0, 100.0, 120.0, 400.0])
    phi, dphi, d2 = lay.shapes(x, "vertical")
    assert phi.shape == (x.size, 20)
    off1 = (x < 50) | (x >= 75)
    off2 = (x < 75) | (x >= 100)
    assert np.all(phi[off1, :10] == 0) and np.all(dphi[off1, :10] == 0) and np.all(d2[off1, :10] == 0)
    assert np.all(phi[off2, 10:] == 0) and np.all(dphi[off2, 10:] == 0)
    ref = g.shapes_local(x[4:6] - 50.0, "vertical")
    np.testing.assert_array_equal(phi[4:6, :10], ref[0])
    np.testing.assert_array_equal(d2[4:6, :10], ref[2])
    # a shared support belongs to the following span: slope of span 2 there, span 1 gives 0
    assert dphi[6, 10] == pytest.approx(g.shape_coefficient("vertical") * math.pi / 25.0, rel=1e-14)


def test_shapes_casadi_match_numpy(g):
    g2 = GirderProperties.from_params(default_params(), length=30.0, n_modes_torsion=4)
    lay = Layout([Ground(10.0), Span(g), Span(g2), Ground(20.0)])
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-5, 90, 400), [0.0, 10.0, 35.0, 65.0, 85.0]])
    xs = ca.SX.sym("x")
    xv = ca.SX.sym("xv", x.size)
    for fam in ("vertical", "lateral", "torsion"):
        ref = lay.shapes(x, fam)
        # scalar symbol evaluated point by point, and a column symbol giving the (m x n) block
        f1 = ca.Function("f1", [xs], list(lay.shapes_casadi(xs, fam)))
        fv = ca.Function("fv", [xv], list(lay.shapes_casadi(xv, fam)))
        block = [np.array(v) for v in fv(x)]
        for i in (0, 3, 401, 402, 404):
            for r, v in zip(ref, f1(x[i])):
                np.testing.assert_allclose(np.array(v).ravel(), r[i], rtol=0, atol=1e-12 * max(np.abs(r).max(), 1))
        for r, got in zip(ref, block):
            assert got.shape == r.shape
            np.testing.assert_allclose(got, r, rtol=0, atol=1e-12 * max(np.abs(r).max(), 1.0))
        assert np.all(block[0][(x < 10.0) | (x >= 65.0)] == 0.0)


def test_recover_quantities(g):
    lay = Layout.single_span(g, 50.0, 275.0)
    rng = np.random.default_rng(7)
    q, qd, qdd = (rng.normal(size=(5, lay.n_modes)) for _ in range(3))
    xi = np.array([3.0, 12.5, 20.0])
    phi, dphi, d2 = g.shapes_local(xi, "vertical")
    tphi, tdphi, _ = g.shapes_local(xi, "torsion")
    V, Lt, T = lay.family_slice("vertical"), lay.family_slice("lateral"), lay.family_slice("torsion")
    np.testing.assert_allclose(lay.recover(q, span_index=0, xi=xi, quantity="deflection"), q[:, V] @ phi.T,
                               rtol=1e-14)
    np.testing.assert_allclose(lay.recover(q, qd, qdd, 0, xi, "acceleration"), qdd[:, V] @ phi.T, rtol=1e-14)
    np.testing.assert_allclose(lay.recover(q, None, None, 0, xi, "bending_moment"), -g.EI_y * q[:, V] @ d2.T,
                               rtol=1e-13)
    np.testing.assert_allclose(lay.recover(q, None, None, 0, xi, "lateral_moment"), -g.EI_z * q[:, Lt] @ d2.T,
                               rtol=1e-13)
    np.testing.assert_allclose(lay.recover(q, qd, None, 0, xi, "twist_velocity"), qd[:, T] @ tphi.T, rtol=1e-13)
    np.testing.assert_allclose(lay.recover(q, None, None, 0, xi, "torque"), g.GJ * q[:, T] @ tdphi.T, rtol=1e-13)
    assert lay.recover(q, quantity="deflection", xi=12.5).shape == (5,)
    with pytest.raises(ParameterError, match="needs qdot"):
        lay.recover(q, quantity="velocity")
    with pytest.raises(ParameterError, match="outside span 0"):
        lay.recover(q, xi=26.0)
    with pytest.raises(ParameterError, match="quantity 'shear'"):
        lay.recover(q, quantity="shear")


# ----------------------------------------------------------------------------- statics
def test_closed_form_beam_formulas(g):
    L, EI, P = g.length, g.EI_y, 1e5
    w, M = point_load_static_response(g, [L / 2], [P], [L / 2])
    assert w[0] == pytest.approx(P * L ** 3 / (48 * EI), rel=1e-14)
    assert M[0] == pytest.approx(P * L / 4, rel=1e-14)
    # Maxwell-Betti reciprocity w(x; a) = w(a; x)
    w1, _ = point_load_static_response(g, [4.0], [P], [17.0])
    w2, _ = point_load_static_response(g, [17.0], [P], [4.0])
    assert w1[0] == pytest.approx(w2[0], rel=1e-14)


def test_modal_static_converges_to_closed_form(g):
    """Midspan deflection under a midspan point load: modal sum of q_n = F phi_n / omega_n^2
    vs Euler-Bernoulli.  Relative error 1.61e-4 with 10 modes, 1.31e-6 with 50 (~ N^-3)."""
    L, P = g.length, 1e5
    exact = point_load_static_response(g, [L / 2], [P], [L / 2])[0][0]
    err = {N: abs(g.static_response_modal(L / 2, [L / 2], [P], N)[0][0] / exact - 1) for N in (10, 20, 50)}
    assert 1.5e-4 < err[10] < 1.7e-4
    assert 1.2e-6 < err[50] < 1.4e-6
    assert err[10] > err[20] > err[50]
    # layout version equals the single-girder version
    lay = Layout.single_span(g, 50.0, 10.0)
    q = lay.static_modal([50.0 + L / 2], [P])
    assert lay.recover(q, xi=L / 2) == pytest.approx(g.static_response_modal(L / 2, [L / 2], [P])[0][0],
                                                     rel=1e-14)


def test_deflection_ratio_under_one_vehicle(g):
    """Sec. 3.1 says I_y follows from a deflection ratio 1/3000 under one vehicle.  With the 32
    magnet forces F_o = (m_c + 4 m_b) g / 32 = 7069 N at a_jx + e_kx centred at midspan we get
    L/delta = 5232 (closed form; 50 modes agree to 1e-6): the paper's 3000 is NOT reproduced
    with Table 4's I_y (a midspan point load of the whole weight would give 4797)."""
    p = default_params()
    Fo = (p["vehicle.cabin.mass"] + 4 * p["vehicle.bogie.mass"]) * p["vehicle.gravity"] / 32
    assert Fo == pytest.approx(7069.33, abs=0.01)
    pos = np.array([aj + ek for aj in p["vehicle.bogie.x"] for ek in p["vehicle.magnet.x"]]) + g.length / 2
    assert pos.size == 32
    delta = point_load_static_response(g, pos, Fo, [g.length / 2])[0][0]
    modal = g.static_response_modal(g.length / 2, pos, Fo, 50)[0][0]
    assert modal == pytest.approx(delta, rel=1e-6)
    ratio = g.length / delta
    assert 5220 < ratio < 5245


# ----------------------------------------------------------------------------- moving loads
def test_undamped_moving_loads_equal_eq43(g):
    d, N = 12.1, 6
    for V in (62.0, 35.0, 110.0):
        t = np.linspace(0, (N * d + g.length) / V + 1.0, 4001)
        r = moving_forces_modal_response(g, [1e5] * N, d * np.arange(N), V, t, 10, damped=False)
        for n in range(1, 11):
            ref = eq43_modal_coordinate(g, 1e5, d, N, V, t, n) / g.shape_coefficient("vertical")
            assert np.max(np.abs(r.q[:, n - 1] - ref)) <= 1e-10 * np.max(np.abs(ref))


def _ivp_reference(g, forces, offsets, V, t, n_modes, zeta):
    """Integrate q'' + 2 zeta w q' + w^2 q = sum P c sin(n pi x_k / L) piecewise between the
    instants at which loads enter or leave (the forcing is smooth in between)."""
    L, c = g.length, g.shape_coefficient("vertical")
    w = g.omega_vertical(np.arange(1, n_modes + 1))
    kn = np.arange(1, n_modes + 1) * np.pi / L

    def rhs(tt, y):
        q, v = y[:n_modes], y[n_modes:]
        f = np.zeros(n_modes)
        for P, dk in zip(forces, offsets):
            x = V * tt - dk
            if 0 <= x <= L:
                f += P * c * np.sin(kn * x)
        return np.concatenate([v, f - 2 * zeta * w * v - w ** 2 * q])

    breaks = sorted({0.0, t[-1]} | {b for dk in offsets for b in (dk / V, (dk + L) / V) if 0 < b < t[-1]})
    y0 = np.zeros(2 * n_modes)
    out = np.zeros((t.size, n_modes))
    for a, b in zip(breaks[:-1], breaks[1:]):
        sel = (t >= a) & (t <= b)
        sol = solve_ivp(rhs, (a, b), y0, method="DOP853", rtol=1e-10, atol=1e-16, t_eval=t[sel],
                        first_step=1e-5)
        out[sel] = sol.y[:n_modes].T
        y0 = solve_ivp(rhs, (a, b), y0, method="DOP853", rtol=1e-10, atol=1e-16, first_step=1e-5).y[:, -1]
    return out


def test_damped_moving_loads_match_ode_solver(g):
    forces = [7e4, 7e4, 5e4, 9e4]
    offsets = [-3.0, 2.5, 10.0, 18.0]  # the first load is already on the span at t = 0
    V, n_modes = 45.0, 4
    t = np.linspace(0, 2.5, 1201)
    r = moving_forces_modal_response(g, forces, offsets, V, t, n_modes, damped=True)
    ref = _ivp_reference(g, forces, offsets, V, t, n_modes, 0.02)
    for n in range(n_modes):
        assert np.max(np.abs(r.q[:, n] - ref[:, n])) <= 1e-6 * np.max(np.abs(ref[:, n]))
    # velocities and accelerations are consistent with q: central differences (step 1e-6 s)
    # at instants away from those where a load enters or leaves (the acceleration jumps there)
    jumps = np.array([b for dk in offsets for b in (dk / V, (dk + g.length) / V)])
    tc = np.linspace(0.01, 2.4, 97)
    tc = tc[np.all(np.abs(tc[:, None] - jumps[None, :]) > 1e-3, axis=1)]
    dt = 1e-6
    rr = [moving_forces_modal_response(g, forces, offsets, V, tc + s, n_modes) for s in (-dt, 0.0, dt)]
    vel_fd = (rr[2].q - rr[0].q) / (2 * dt)
    acc_fd = (rr[2].qdot - rr[0].qdot) / (2 * dt)
    np.testing.assert_allclose(vel_fd, rr[1].qdot, rtol=0, atol=1e-6 * np.abs(rr[1].qdot).max())
    np.testing.assert_allclose(acc_fd, rr[1].qddot, rtol=0, atol=1e-6 * np.abs(rr[1].qddot).max())


def _peaks(g, d, N_list, damped=True):
    V = float(g.frequency("vertical", 1)) * d  # Eq. (44), i = 1
    out = []
    for N in N_list:
        t = np.linspace(0, (N * d + g.length) / V, 12001)
        r = moving_forces_modal_response(g, [1e5] * N, d * np.arange(N), V, t, 10, damped=damped)
        out.append(np.max(np.abs(r.midspan_deflection)))
    return np.array(out)


def test_resonance_and_cancellation(g):
    """Eq. (44): loads at spacing d with V = f_1 d build up (here L/d = 2.07, the paper's
    d_v = 12.1 m): peak(20)/peak(5) = 1.68 damped, 3.19 undamped.  Eq. (45): at
    L/d = 2.5 the peak stops growing once the span is fully loaded: peak(20)/peak(3) = 1.000."""
    res = _peaks(g, 12.1, [1, 5, 10, 20])
    assert np.all(np.diff(res) > 0)
    assert res[3] / res[1] > 1.6
    und = _peaks(g, 12.1, [10, 20], damped=False)
    assert und[1] / und[0] > 1.7
    can = _peaks(g, g.length / 2.5, [3, 10, 20])
    np.testing.assert_allclose(can / can[0], 1.0, atol=2e-3)


def test_moving_forces_errors(g):
    with pytest.raises(ParameterError, match="speed"):
        moving_forces_modal_response(g, [1.0], [0.0], 0.0, [0.0, 1.0])
    with pytest.raises(ParameterError, match="family"):
        moving_forces_modal_response(g, [1.0], [0.0], 10.0, [0.0, 1.0], family="axial")


def test_undamped_critical_speed_uses_secular_limit(g):
    """At V = omega_1 L / pi (wbar_1 = omega_1, beta = 1) Eq. (43) is 0/0; the closed form uses
    the secular solution, which matches the ODE solver and the neighbouring speeds."""
    V = float(g.omega_vertical(1)) * g.length / math.pi
    t = np.linspace(0, 2 * g.length / V, 801)
    r = moving_forces_modal_response(g, [1e5], [0.0], V, t, 1, damped=False)
    ref = _ivp_reference(g, [1e5], [0.0], V, t, 1, 0.0)
    assert np.max(np.abs(r.q[:, 0] - ref[:, 0])) <= 1e-6 * np.max(np.abs(ref[:, 0]))
    near = moving_forces_modal_response(g, [1e5], [0.0], V * (1 + 1e-6), t, 1, damped=False)
    assert np.max(np.abs(near.q[:, 0] - r.q[:, 0])) <= 1e-5 * np.max(np.abs(r.q[:, 0]))


# ----------------------------------------------------------------------------- modal model
def test_free_vibration_is_the_damped_oscillator(g):
    """ModalModel.free_vibration against an adaptive integration of q'' + 2 zeta w q' + w^2 q = 0
    (rtol 1e-10) for three modes of the layout, and q'' is the equation's acceleration."""
    from maglev_ctrl.guideway.modal import free_vibration

    w, z = np.array([32.4, 250.0, 2e3]), np.array([0.02, 0.05, 0.2])
    q0, v0 = np.array([1e-3, -2e-4, 3e-6]), np.array([0.05, 0.1, -0.02])
    tau = np.linspace(0.0, 0.4, 41)
    q, v, a = free_vibration(q0[:, None], v0[:, None], w[:, None], z[:, None], tau[None, :])
    for m in range(3):
        sol = solve_ivp(lambda t, y: [y[1], -2 * z[m] * w[m] * y[1] - w[m] ** 2 * y[0]], (0, 0.4), [q0[m], v0[m]],
                        t_eval=tau, rtol=1e-11, atol=1e-16, method="DOP853")
        np.testing.assert_allclose(q[m], sol.y[0], rtol=1e-7, atol=1e-9 * abs(q0[m]) + 1e-14)
        np.testing.assert_allclose(v[m], sol.y[1], rtol=1e-7, atol=1e-9 * abs(v0[m]) + 1e-12)
    np.testing.assert_allclose(a, -2 * z[:, None] * w[:, None] * v - w[:, None] ** 2 * q, rtol=1e-14)
    lay = Layout.single_span(g, 50.0, 10.0)
    mm = lay.modal_model()
    qq, vv, _ = mm.free_vibration(np.ones(mm.n_modes), np.zeros(mm.n_modes), 0.0)
    np.testing.assert_array_equal(qq, np.ones(mm.n_modes))


@pytest.mark.parametrize("n", [0, 1, 63, 64, 65, 1563])
def test_free_vibration_steps_are_the_closed_form(n):
    """free_vibration_steps (a uniform grid: two complex exponentials per time, in blocks)
    equals free_vibration at the same times to 1e-14 of each quantity's peak, for modes
    from 3 Hz to 1.6 kHz with 1-20 % damping; q'' is the equation's acceleration."""
    from maglev_ctrl.guideway.modal import free_vibration, free_vibration_steps

    rng = np.random.default_rng(n)
    w, z = np.geomspace(20.0, 1e4, 12), np.linspace(0.01, 0.2, 12)
    q0, v0 = rng.standard_normal(12) * 1e-3, rng.standard_normal(12) * 1e-3 * w
    h = 5e-4
    got = free_vibration_steps(q0, v0, w, z, h, n)
    ref = free_vibration(q0[:, None], v0[:, None], w[:, None], z[:, None], (np.arange(n) * h)[None, :])
    for x, r in zip(got, ref):
        assert x.shape == (12, n)
        if n:
            assert np.abs(x - r).max() <= 1e-14 * np.abs(r).max()
    if n:
        np.testing.assert_allclose(got[2], -2 * z[:, None] * w[:, None] * got[1] - w[:, None] ** 2 * got[0],
                                   rtol=0, atol=1e-14 * np.abs(got[2]).max())


def test_locator_is_half_open_in_numpy_and_casadi(g):
    """A point exactly at a support belongs to the span that starts there (x = start) and not
    to the one that ends there (x = end), in both back ends of the one locator."""
    from maglev_ctrl.guideway.modal import on_unit

    x = np.array([49.999, 50.0, 62.5, 75.0, 75.001])
    np.testing.assert_array_equal(on_unit(x, 50.0, 25.0), [0, 1, 1, 0, 0])
    xs = ca.SX.sym("x")
    f = ca.Function("on", [xs], [on_unit(xs, 50.0, 25.0)])
    np.testing.assert_array_equal([float(f(v)) for v in x], [0, 1, 1, 0, 0])
    lay = Layout([Ground(50.0), Span(g), Span(g), Ground(10.0)])
    phi, dphi, _ = lay.shapes(np.array([75.0]), "vertical")
    # at the shared support only the second span's modes are non-zero (slope c k_n of span 2)
    assert np.all(dphi[0, :10] == 0) and dphi[0, 10] == pytest.approx(g.shape_coefficient("vertical") * math.pi / 25.0)
