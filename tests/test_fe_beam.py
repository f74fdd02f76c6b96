"""Tests of maglev_ctrl.guideway.fe_beam: the beam FE provider against closed forms
(simple span, continuous two-span girder, rigid-body modes on soft bearings) and against
independent codes (openseespy modal analysis, pycba static analysis)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from maglev_ctrl.config.params import ParameterError, default_params
from maglev_ctrl.guideway.fe_beam import FEUnit, Support, fe_modal_mass, fe_modes
from maglev_ctrl.guideway.girder import GirderProperties
from maglev_ctrl.guideway.mode_file import TabulatedModes, read_modes, write_modes

SHAPE_KEY = {"vertical": "w", "lateral": "v", "torsion": "theta"}


@pytest.fixture(scope="module")
def g() -> GirderProperties:
    return GirderProperties.from_params(default_params())


def _analytic(g, x, family, n=10):
    phi, _, d2 = g.shapes_local(np.minimum(x, np.nextafter(g.length, 0)), family, n)
    phi[x >= g.length], d2[x >= g.length] = 0.0, 0.0
    return phi, d2


# ----------------------------------------------------------------------------- simple span
@pytest.mark.parametrize("elements, refinement", [(40, 6), (100, 4)])
def test_one_span_reproduces_the_analytic_span(g, elements, refinement):
    """First 10 modes of each family within 0.1 % in frequency and shape (max error over the
    span / peak); 40 Hermite elements per span suffice for bending, 240 linear elements for
    torsion (the smallest meshes that do: see the element-count table in the report)."""
    m = fe_modes(FEUnit(g, (g.length,), elements_per_span=elements, torsion_refinement=refinement))
    for fam, key in SHAPE_KEY.items():
        idx = m.family_indices(fam)[:10]
        exact = g.omega(fam, np.arange(1, 11))
        np.testing.assert_allclose(m.omega[idx], exact, rtol=1e-3)
        phi, _ = _analytic(g, m.x, fam)
        err = np.max(np.abs(getattr(m, key)[:, idx] - phi), axis=0) / np.max(np.abs(phi), axis=0)
        assert err.max() < 1e-3, (fam, err)
        others = [k for k in SHAPE_KEY.values() if k != key]
        assert all(not np.any(getattr(m, k)[:, idx]) for k in others)


def test_convergence_orders(g):
    """Hermite bending: frequency error O(h^4), from above; linear torsion with lumped mass:
    O(h^2), from below, -(k h)^2 / 24."""
    errs = {}
    for ne in (20, 40):
        m = fe_modes(FEUnit(g, (g.length,), elements_per_span=ne, torsion_refinement=1,
                            n_modes={"vertical": 5, "lateral": 0, "torsion": 5}))
        errs[ne] = [m.omega[m.family_indices(f)][4] / g.omega(f, 5) - 1 for f in ("vertical", "torsion")]
    assert errs[20][0] > 0 and 15 < errs[20][0] / errs[40][0] < 17  # 2^4 = 16
    assert errs[20][1] < 0 and 3.8 < errs[20][1] / errs[40][1] < 4.2  # 2^2 = 4
    kh = 5 * math.pi / g.length * (g.length / 40)
    assert errs[40][1] == pytest.approx(-kh ** 2 / 24, rel=0.05)


def test_mass_normalisation_is_exact(g):
    unit = FEUnit(g, (20.0, 30.0, 20.0), supports=(
        Support(k_vertical=5e8, k_lateral=3e8), Support(pier_mass=2e5, pier_k_vertical=4e9, pier_k_lateral=2e8),
        Support(k_vertical=1e9, pier_mass=1e5, pier_k_vertical=3e9, pier_k_lateral=1e8), Support()),
        elements_per_span=30, torsion_refinement=2)
    for fam, mm in fe_modal_mass(unit).items():
        np.testing.assert_allclose(mm, 1.0, atol=1e-10, err_msg=fam)
    m = fe_modes(unit)
    assert np.all(m.lumped_fraction >= 0) and np.max(m.lumped_fraction) > 1e-3  # the piers carry modal mass
    # the distributed part on the spline interpolant plus the lumped part is 1 (first 10 modes
    # of each family; the higher ones have few grid points per half wave on this coarse mesh)
    mm = m.modal_mass()
    for fam in ("vertical", "lateral", "torsion"):
        np.testing.assert_allclose(mm[m.family_indices(fam)[:10]], 1.0, atol=1e-4, err_msg=fam)


def test_moment_recovery_matches_minus_EI_w2(g):
    m = fe_modes(FEUnit(g, (g.length,), elements_per_span=60, torsion_refinement=2,
                        n_modes={"vertical": 10, "lateral": 10, "torsion": 0}))
    x = np.linspace(0, g.length, 301)[:-1]
    My, Mz = m.moments(x)
    for fam, M, EI in (("vertical", My, g.EI_y), ("lateral", Mz, g.EI_z)):
        _, d2 = _analytic(g, x, fam)
        idx = m.family_indices(fam)
        ref = -EI * d2
        err = np.max(np.abs(M[:, idx] - ref), axis=0) / np.max(np.abs(ref), axis=0)
        assert err.max() < 1e-3, (fam, err)


# ----------------------------------------------------------------------------- closed forms
def test_two_span_continuous_girder_closed_forms(g):
    """Two equal continuous spans: mode 1 is the simple-span mode (antisymmetric about the
    middle support); mode 2 is the pinned-clamped span, lambda L = 3.92660231 (tan = tanh)."""
    L = g.length
    m = fe_modes(FEUnit(g, (L, L), elements_per_span=60, torsion_refinement=2))
    om = m.omega[m.family_indices("vertical")]
    assert om[0] == pytest.approx(g.omega_vertical(1), rel=1e-5)
    lam = 3.926602312047919
    assert om[1] == pytest.approx((lam / L) ** 2 * math.sqrt(g.EI_y / g.mass_per_length), rel=1e-5)
    # the twist is fixed at every support: the torsion modes are those of each span, twice
    ot = m.omega[m.family_indices("torsion")]
    np.testing.assert_allclose(ot[0:2], g.omega_torsion(1), rtol=1e-4)  # lumped-mass error 2.9e-5 here


def test_soft_bearings_give_rigid_body_bounce_and_pitch(g):
    """On very soft bearings k (both ends) the first two vertical modes are the rigid girder's
    bounce sqrt(2k/m) and pitch sqrt(6k/m), m = rho A L, to O((omega/omega_bend)^2)."""
    k = 1e4
    m = fe_modes(FEUnit(g, (g.length,), supports=(Support(k_vertical=k), Support(k_vertical=k)),
                        elements_per_span=30, torsion_refinement=1))
    om = m.omega[m.family_indices("vertical")]
    M = g.mass_per_length * g.length
    assert om[0] == pytest.approx(math.sqrt(2 * k / M), rel=1e-4)
    assert om[1] == pytest.approx(math.sqrt(6 * k / M), rel=1e-4)
    # a pier under a rigid bearing: girder, pier mass and pier spring; stiff piers give the rigid span
    stiff = fe_modes(FEUnit(g, (g.length,), supports=(Support(pier_mass=1e5, pier_k_vertical=1e13),) * 2,
                            elements_per_span=30, torsion_refinement=1))
    assert stiff.omega[0] == pytest.approx(g.omega_vertical(1), rel=1e-4)


def test_bad_units_are_rejected(g):
    with pytest.raises(ParameterError, match="2 supports for 2 spans"):
        FEUnit(g, (25.0, 25.0), supports=(Support(), Support()))
    with pytest.raises(ParameterError, match="k_vertical"):
        Support(k_vertical=-1.0)
    with pytest.raises(ParameterError, match="span_lengths"):
        FEUnit(g, (25.0, 0.0))
    with pytest.raises(ParameterError, match="modes asked"):
        fe_modes(FEUnit(g, (25.0,), elements_per_span=3, torsion_refinement=1))


def test_equal_units_are_solved_once_and_give_the_same_bits(g, monkeypatch):
    """A unit equal to one solved before (built anew, field by field) is not solved again:
    it gets a new TabulatedModes with the bits of a fresh solve and the same content key;
    another bearing stiffness is solved; the process keeps at most FE_CACHE_SIZE units."""
    from maglev_ctrl.guideway import fe_beam

    monkeypatch.setattr(fe_beam, "_SOLVED", fe_beam.OrderedDict())
    solves = []
    real = fe_beam._solve_unit
    monkeypatch.setattr(fe_beam, "_solve_unit", lambda unit: solves.append(unit) or real(unit))

    def unit(k):
        return FEUnit(g, (20.0, 25.0), supports=(Support(), Support(k_vertical=k), Support()), elements_per_span=8,
                      torsion_refinement=1, n_modes={"vertical": 3, "lateral": 2, "torsion": 2})

    a, b = fe_modes(unit(1e9)), fe_modes(unit(1e9))
    assert len(solves) == 1 and a is not b and a.content_key() == b.content_key()
    fresh = real(unit(1e9))
    for name in ("x", "omega", "zeta", "lumped_fraction", "w", "v", "theta", "My", "Mz"):
        np.testing.assert_array_equal(getattr(b, name), getattr(fresh, name), err_msg=name)
    xs = np.linspace(0.0, 45.0, 31)
    np.testing.assert_array_equal(b.shapes(xs, 2)[0], fresh.shapes(xs, 2)[0])
    c = fe_modes(unit(2e9))
    assert len(solves) == 2 and not np.array_equal(c.w, a.w)
    for j in range(fe_beam.FE_CACHE_SIZE + 2):
        fe_modes(unit(3e9 + j))
    assert len(fe_beam._SOLVED) == fe_beam.FE_CACHE_SIZE
    fe_modes(unit(1e9))  # pushed out by the newer ones: solved again
    assert len(solves) == 2 + fe_beam.FE_CACHE_SIZE + 2 + 1


# ----------------------------------------------------------------------------- openseespy
def _openseespy():
    """openseespy, skipped when not installed; an installed one that cannot load its binary
    (it needs the system BLAS/LAPACK) is a broken test environment, so that fails."""
    try:
        import openseespy.opensees as ops
    except ImportError as exc:
        pytest.skip(f"openseespy is not installed ({exc}); it comes with the test extra")
    except RuntimeError as exc:
        # CI installs the libraries (.ci/run), so there a binary that does not load is a
        # broken environment; on a developer's fresh machine the check is skipped with the fix.
        why = (f"openseespy is installed but does not load ({exc}); its Linux binary needs the system BLAS "
               f"and LAPACK (Debian/Ubuntu: apt-get install libblas3 liblapack3)")
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return ops


def _opensees_modes(g, spans, family, n_modes, k_bearing=None, elements_per_span=100):
    """Modal analysis of a plane girder in openseespy (consistent-mass elastic beam-columns),
    exported to TabulatedModes with its mass normalisation taken from OpenSees."""
    ops = _openseespy()
    inertia = g.I_y if family == "vertical" else g.I_z
    ops.wipe()
    ops.model("basic", "-ndm", 2, "-ndf", 3)
    xs = [0.0]
    for L in spans:
        xs += list(xs[-1] + L * np.arange(1, elements_per_span + 1) / elements_per_span)
    for i, x in enumerate(xs):
        ops.node(i + 1, float(x), 0.0)
    supports = [int(s) for s in np.cumsum([0] + [elements_per_span] * len(spans))]
    ops.geomTransf("Linear", 1)
    ops.uniaxialMaterial("Elastic", 1, 1.0 if k_bearing is None else float(k_bearing))
    rigid = set(supports) if k_bearing is None else set()
    for i in range(len(xs)):  # the axial DOF is fixed everywhere: bending modes only
        ops.fix(i + 1, 1, 1 if i in rigid else 0, 0)
    if k_bearing is not None:
        for j, s in enumerate(supports):
            ops.node(1000 + j, float(xs[s]), 0.0)
            ops.fix(1000 + j, 1, 1, 1)
            ops.element("zeroLength", 2000 + j, 1000 + j, s + 1, "-mat", 1, "-dir", 2)
    for e in range(len(xs) - 1):
        ops.element("elasticBeamColumn", e + 1, e + 1, e + 2, g.area, g.elastic_modulus, inertia, 1,
                    "-mass", g.mass_per_length, "-cMass")
    lam = np.array(ops.eigen("-fullGenLapack", n_modes))
    shapes = np.array([[ops.nodeEigenvector(i + 1, k + 1, 2) for k in range(n_modes)] for i in range(len(xs))])
    ops.wipe()
    zero = np.zeros_like(shapes)
    kw = dict(w=shapes, v=zero, theta=zero) if family == "vertical" else dict(w=zero, v=shapes, theta=zero)
    return TabulatedModes(name="opensees", length=float(sum(spans)), H_g=g.H_g, mass_per_length=g.mass_per_length,
                          torsional_inertia_per_length=g.torsional_inertia_per_length, EI_y=g.EI_y, EI_z=g.EI_z,
                          GJ=g.GJ, x=np.array(xs), family=(family,) * n_modes, omega=np.sqrt(lam),
                          zeta=np.full(n_modes, 0.02), lumped_fraction=np.zeros(n_modes), **kw)


def _mac(a, b):
    return (a @ b) ** 2 / ((a @ a) * (b @ b))


@pytest.mark.parametrize("case", ["two_span", "bearings"])
@pytest.mark.parametrize("family", ["vertical", "lateral"])
def test_openseespy_modes_through_the_mode_file(g, tmp_path, case, family):
    """openseespy's modes, written to and read from a mode file, have the FE provider's
    frequencies within 0.5 % and shapes with MAC > 0.999 (first 6 modes)."""
    spans, k = ((25.0, 25.0), None) if case == "two_span" else ((25.0,), 2e8)
    sup = None if k is None else (Support(k_vertical=k, k_lateral=k),) * 2
    n = 6
    raw = _opensees_modes(g, spans, family, n, k)
    # OpenSees normalises to its own mass matrix: on the shapes' spline that is 1 within 0.5 %
    # (0.3 % on 100 elements for the span on bearings, falling as h^2); the export rescales to
    # the continuum modal mass as the file requires
    mm = raw.modal_mass()
    assert np.max(np.abs(mm - 1)) < 5e-3
    scale = 1 / np.sqrt(mm)
    os_modes = TabulatedModes(**{**{k: getattr(raw, k) for k in TabulatedModes.__dataclass_fields__},
                                 "w": raw.w * scale, "v": raw.v * scale})
    path = write_modes(os_modes, tmp_path / f"{case}_{family}.csv")
    back = read_modes(path, mass_tol=1e-6)
    fe = fe_modes(FEUnit(g, spans, supports=sup, elements_per_span=60, torsion_refinement=1))
    idx = fe.family_indices(family)[:n]
    np.testing.assert_allclose(back.omega, fe.omega[idx], rtol=5e-3)
    key = SHAPE_KEY[family]
    x = np.linspace(0, sum(spans), 401)[:-1]
    a = back.shapes(x)[list(SHAPE_KEY).index(family)]
    b = fe.shapes(x)[list(SHAPE_KEY).index(family)][:, idx]
    for j in range(n):
        assert _mac(a[:, j], b[:, j]) > 0.999, (key, j)


# ----------------------------------------------------------------------------- pycba
def _magnet_loads(p, x_centre):
    """x positions (m) and forces (N) of the 32 static magnet loads of one UTM vehicle."""
    bx = np.asarray(p["vehicle.bogie.x"])
    ex = np.asarray(p["vehicle.magnet.x"])
    F_o = (p["vehicle.cabin.mass"] + p["vehicle.n_bogies"] * p["vehicle.bogie.mass"]) * p["vehicle.gravity"] / (
        p["vehicle.n_bogies"] * p["vehicle.magnets_per_bogie"])
    x = (x_centre + bx[:, None] + ex[None, :]).ravel()
    return x, np.full(x.size, F_o), F_o


def test_quasi_static_modal_response_against_pycba(g):
    """Static magnet loads of one vehicle (32 x F_o) on a two-span continuous girder:
    deflection sum F phi / omega^2 of 40 vertical FE modes within 0.1 % of pycba's (of the
    peak; measured 3.2e-4 from 10 modes on), the hogging moment over the middle support and the
    peak sagging moment within 0.1 % (measured 2.5e-4 and 2.2e-4 with 40 modes; 1.6e-2 with 10,
    1.8e-3 with 20: the moment series converges as 1/n^2)."""
    pycba = pytest.importorskip("pycba")
    p = default_params()
    L = g.length
    xl, F, F_o = _magnet_loads(p, x_centre=18.0)
    assert F_o == pytest.approx(7069, abs=1) and xl.size == 32
    m = fe_modes(FEUnit(g, (L, L), elements_per_span=80, torsion_refinement=1,
                        n_modes={"vertical": 40, "lateral": 0, "torsion": 0}))
    q = (F @ m.shapes(xl)[0]) / m.omega ** 2
    loads = []
    for xk, Fk in zip(xl, F):
        span = 1 if xk < L else 2
        loads.append([span, 2, Fk, xk - (span - 1) * L])
    ba = pycba.BeamAnalysis([L, L], g.EI_y, [-1, 0, -1, 0, -1, 0], loads)
    ba.analyze()
    r = ba.beam_results.results
    x = np.clip(np.asarray(r.x, dtype=float), 0, 2 * L - 1e-9)
    w_modal = m.shapes(x)[0] @ q
    w_ref = -np.asarray(r.D, dtype=float)  # pycba: deflection positive up
    assert np.max(np.abs(w_modal - w_ref)) < 1e-3 * np.max(np.abs(w_ref))
    M_modal = m.moments(np.array([L]))[0] @ q
    M_ref = np.asarray(r.M, dtype=float)
    M_support = M_ref[np.argmin(np.abs(x - L))]
    assert M_support < 0  # hogging over the middle support
    assert M_modal[0] == pytest.approx(M_support, rel=1e-3)
    assert np.max(m.moments(x)[0] @ q) == pytest.approx(np.max(M_ref), rel=1e-3)


def test_fe_unit_round_trip_through_a_mode_file(g, tmp_path):
    m = fe_modes(FEUnit(g, (25.0, 30.0), supports=(Support(), Support(pier_mass=1e5, pier_k_vertical=2e9),
                                                   Support(k_vertical=8e8)), elements_per_span=20,
                        torsion_refinement=2))
    for suffix in ("csv", "npz"):
        back = read_modes(write_modes(m, tmp_path / f"unit.{suffix}"), mass_tol=5e-3)
        for k in ("x", "omega", "zeta", "lumped_fraction", "w", "v", "theta", "My", "Mz"):
            assert np.array_equal(getattr(back, k), getattr(m, k)), (suffix, k)
        assert back.family == m.family
