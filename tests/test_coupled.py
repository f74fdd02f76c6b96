"""The vehicle frozen on the flexible girder: the coupled linear model against the
simulation kernel's Jacobian, its limits (a stiff girder, a vehicle off the span), the
fore-aft symmetry of the position scan, and the CLI."""

import json
import math

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.analysis import guideway_stability as gs
from maglev_ctrl.analysis import linear
from maglev_ctrl.config.scenario import default_scenario
from maglev_ctrl.simulation.kernel import CoupledModel
from maglev_ctrl.vehicle.model import build_vehicle

FEW_MODES = {"guideway.n_modes_vertical": 3, "guideway.n_modes_lateral": 2, "guideway.n_modes_torsion": 2}


@pytest.fixture(scope="module")
def few(params):
    return params.with_overrides(FEW_MODES)


def _match(expected, got):
    """Largest relative distance from each expected eigenvalue to the nearest one of ``got``
    (each of ``got`` used once)."""
    got = list(got)
    worst = 0.0
    for lam in sorted(expected, key=abs):
        k = int(np.argmin([abs(g - lam) for g in got]))
        worst = max(worst, abs(got.pop(k) - lam) / abs(lam))
    return worst


@pytest.mark.parametrize("kind,speed,positions", [("3d", 0.0, [10.3]), ("3d", 50.0, [10.3]),
                                                   ("2d", 30.0, [12.5]), ("3d", 20.0, [16.0, 3.9])])
def test_coupled_matrix_is_the_kernel_jacobian(few, m3, m2, kind, speed, positions):
    """The assembled A equals the exact Jacobian of the simulation's coupled right-hand side
    with the vehicles at the same positions (the kernel's rhs is affine in the state)."""
    model = m3 if kind == "3d" else m2
    sc = default_scenario().replace(model=kind)
    cm = gs.on_guideway_model(sc, few, positions, speed, model=model)
    nv = len(positions)
    kern = CoupledModel(model, nv, cm.modes, few["guideway.torsion_coupling"], ())
    P = kern.parameter_vector(speed, list(cm.positions), cm.modes.runtime_parameters())
    X = ca.MX.sym("X", kern.n_state)
    J = ca.Function("J", [X], [ca.jacobian(kern.rhs(X, 0.0, np.zeros(nv * model.n_inputs), P), X)])
    A_kernel = np.asarray(J(np.zeros(kern.n_state)))
    A = cm.linearize()[0]
    assert A.shape == A_kernel.shape
    assert np.max(np.abs(A - A_kernel)) <= 1e-9 * np.max(np.abs(A_kernel))
    nx = nv * model.n_states
    assert np.any(A[:nx, nx:] != 0)  # the girder does move the vehicles here
    if nv > 1:
        assert cm.loop_names()[0] == "vehicle1.bogie1.loop1" and cm.n_loops == nv * model.n_loops


def test_state_names_and_labels(few, m3):
    cm = gs.on_guideway_model(default_scenario(), few, 12.5, 0.0, model=m3)
    assert cm.state_names[m3.n_states] == "span1.vertical1.q"
    assert "span1.torsion2.q_dot" in cm.state_names
    labels = {p.label for p in linear.poles(cm)}
    assert {"span1 vertical 1", "span1 lateral 1", "span1 torsion 1"} <= labels


def test_parked_beyond_the_span_leaves_the_girder_poles_structural(few, m3):
    sc = default_scenario()
    lo, hi = m3.interface.extent
    L = few["guideway.span_length"]
    for x in (-hi - 0.01, L - lo + 0.01):
        cm = gs.on_guideway_model(sc, few, x, 0.0, model=m3)
        A = cm.linearize()[0]
        nx = m3.n_states
        assert not np.any(A[:nx, nx:]) and not np.any(A[nx:, :nx])  # no coupling at all
        w, z = cm.omega, cm.zeta
        bare = np.concatenate([-z * w + 1j * w * np.sqrt(1 - z ** 2), -z * w - 1j * w * np.sqrt(1 - z ** 2)])
        got = np.linalg.eigvals(A[nx:, nx:])
        assert _match(bare, got) < 1e-12
        rep = gs.guideway_stability_report(cm, [x], 0.0, margins=False, multiloop=False)
        for g in rep.girder:
            assert g.zeta == pytest.approx(g.zeta_structural, rel=1e-12)
            assert g.freq_hz == pytest.approx(g.freq_hz_structural, rel=1e-12)


def _stiff_poles(params, model, factor):
    """(vehicle-pole error, girder-pole shifts) on a girder ``factor`` times stiffer (E, G)."""
    stiff = params.with_overrides({"guideway.elastic_modulus": params["guideway.elastic_modulus"] * factor,
                                   "guideway.shear_modulus": params["guideway.shear_modulus"] * factor})
    cm = gs.on_guideway_model(default_scenario(), stiff, 12.5, 0.0, model=model)
    got = list(np.linalg.eigvals(cm.linearize()[0]))
    w, z = cm.omega, cm.zeta
    bare = np.concatenate([-z * w + 1j * w * np.sqrt(1 - z ** 2), -z * w - 1j * w * np.sqrt(1 - z ** 2)])
    shifts = []
    for lam in bare:  # the girder poles first: they are far from every vehicle pole
        k = int(np.argmin([abs(g - lam) for g in got]))
        shifts.append(got.pop(k) - lam)
    return _match(np.linalg.eigvals(model.A), got), np.array(shifts), bare


@pytest.mark.parametrize("k1", [None, 0.0])
def test_stiff_girder_gives_rigid_track_plus_bare_girder_poles(few, k1):
    """A girder 10^6, 10^8 times stiffer (E and G): the vehicle poles tend to the rigid-track
    ones as the compliance (error / 100 for 100x the stiffness; 1e-6 relative at 10^8).
    The girder poles tend to the bare ones only without the controller's acceleration
    feedback (k1 = 0, an unstable vehicle, which the eigenvalues do not mind): with it the
    sensed rail acceleration drives the voltage, the current follows its integral, and the
    magnet acts on the rail as a damper whose modal rate does not fall with the stiffness
    (a constant real-part shift, -21.4 1/s on span1 vertical 1)."""
    p = few if k1 is None else few.with_overrides({"controller.k1": k1})
    model = build_vehicle(p, "3d")
    e6, s6, bare = _stiff_poles(p, model, 1e6)
    e8, s8, _ = _stiff_poles(p, model, 1e8)
    assert e8 < 1e-6
    assert 70 < e6 / e8 < 130
    if k1 == 0.0:
        assert np.max(np.abs(s8) / np.abs(bare)) < 1e-6
    else:
        assert np.max(np.abs(s8) / np.abs(bare)) > 1e-5  # the bare girder poles are not reached
        big = np.abs(s8.real) > 1.0
        assert big.sum() >= 2 and np.allclose(s6.real[big], s8.real[big], rtol=0.01)
        assert np.min(s8.real[big]) < -20.0


def test_position_scan_is_symmetric_about_midspan(few):
    """The UTM vehicle is fore-aft symmetric (bogies, magnets and sensors at +-x): at
    standstill, positions x and L - x give the same coupled spectrum figures."""
    L = few["guideway.span_length"]
    xs = [3.0, 7.4, L / 2, L - 7.4, L - 3.0]
    scan = gs.position_scan(default_scenario(), few, xs, [0.0], multiloop=False)
    sa, zm = scan.spectral_abscissa[:, 0], scan.least_girder_damping[:, 0]
    assert np.allclose(sa, sa[::-1], rtol=1e-8, atol=0)
    assert np.allclose(zm, zm[::-1], rtol=1e-8, atol=0)
    assert np.ptp(zm) > 1e-6 and np.ptp(sa) > 0  # the figures do vary along the span
    tables = []
    for x in (3.0, L - 3.0, L / 2):
        cm = gs.on_guideway_model(default_scenario(), few, x, 0.0)
        tables.append(np.array([(g.freq_hz, g.zeta) for g in
                                gs.guideway_stability_report(cm, [x], 0.0, margins=False, multiloop=False).girder]))
    assert np.allclose(tables[0], tables[1], rtol=1e-8, atol=0)  # every girder mode, not only the least damped
    assert abs(tables[2][0, 1] - tables[0][0, 1]) > 1e-3  # span1 vertical 1: more damping at midspan


def test_cli_on_guideway_json_and_bad_positions(tmp_path):
    from maglev_ctrl.cli import main
    import io

    out = io.StringIO()

    class Args(list):
        pass

    argv = ["stability", "--on-guideway", "--position", "12.5", "--json", "--quiet", "--no-disk-margin",
            *sum((["--set", f"{k}={v}"] for k, v in FEW_MODES.items()), [])]
    import contextlib

    with contextlib.redirect_stdout(out):
        rc = main(argv)
    doc = json.loads(out.getvalue())
    assert rc == 0
    for key in ("stable", "poles", "loops", "multiloop_disk_margin", "spectral_abscissa", "girder_modes"):
        assert key in doc
    row = doc["girder_modes"][0]
    assert row["label"] == "span1 vertical 1" and math.isclose(row["zeta_structural"], 0.02)
    assert main(["stability", "--on-guideway", "--positions", "0:25", "--quiet"]) == 2


def test_coupled_matrix_on_a_tabulated_unit_is_the_kernel_jacobian(few, m3):
    """A continuous FE unit (tabulated shapes read through look-up calls): the coupled model
    builds, and its A equals the exact Jacobian of the simulation's right-hand side."""
    unit = {"type": "continuous", "spans": [25.0, 25.0], "elements_per_span": 20,
            "n_modes": {"vertical": 3, "lateral": 2, "torsion": 2}}
    sc = default_scenario().replace(model="3d", units=(unit,))
    cm = gs.on_guideway_model(sc, few, [31.0], 20.0, model=m3)
    kern = CoupledModel(m3, 1, cm.modes, few["guideway.torsion_coupling"], ())
    P = kern.parameter_vector(20.0, list(cm.positions), cm.modes.runtime_parameters())
    X = ca.MX.sym("X", kern.n_state)
    J = ca.Function("J", [X], [ca.jacobian(kern.rhs(X, 0.0, np.zeros(m3.n_inputs), P), X)])
    A_kernel = np.asarray(J(np.zeros(kern.n_state)))
    A = cm.linearize()[0]
    nx = m3.n_states
    assert np.any(A[:nx, nx:] != 0)
    assert np.max(np.abs(A - A_kernel)) <= 1e-9 * np.max(np.abs(A_kernel))


@pytest.mark.slow
def test_disk_margin_search_equals_the_full_computation(params, m3):
    """DiskMarginSearch (lower bounds sigma_max(D M D^-1) with the ab13md scalings found so
    far, ab13md only where a bound is below the smallest margin found) gives the disk margin
    of linear.disk_margin (ab13md at all 65 frequencies) to 1e-9 relative, and the worst
    frequency, along a warm-started scan (entry, quarter, midspan, with a 0.3 ms delay on
    every loop, and the rigid-track vehicle after them: the critical frequency moves from
    14.9 Hz to 744 Hz and back), with at most 4 ab13md calls per model (measured 2) against
    65."""
    from maglev_ctrl.analysis.delay import with_loop_delay

    p = params.with_overrides({"guideway.n_modes_vertical": 3, "guideway.n_modes_lateral": 2,
                               "guideway.n_modes_torsion": 2})
    sc = default_scenario()
    models = [gs.on_guideway_model(sc, p, x, 0.0, model=m3) for x in (0.0, 6.25, 12.5)]
    models.append(with_loop_delay(models[-1], 3e-4, 4))
    models.append(m3)
    search = gs.DiskMarginSearch()
    freqs = set()
    for mdl in models:
        fast, full = search(mdl), linear.disk_margin(mdl)
        assert fast.disk_margin == pytest.approx(full.disk_margin, rel=1e-9)
        assert fast.worst_freq_hz == pytest.approx(full.worst_freq_hz, rel=1e-9)
        freqs.add(round(full.worst_freq_hz, 3))
    assert len(freqs) >= 2  # the critical frequency did move along the scan
    assert search.calls <= 4 * len(models)
