"""Tests of maglev_ctrl.guideway.mode_file: tabulated modes against the analytic span
(interpolation error and order), the provider protocol, bit-for-bit files, strict errors."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from maglev_ctrl.config.params import ParameterError, default_params
from maglev_ctrl.guideway.girder import GirderProperties
from maglev_ctrl.guideway.modal import NUMPY
from maglev_ctrl.guideway.mode_file import TabulatedModes, read_modes, write_modes

FIELDS = ("x", "omega", "zeta", "lumped_fraction", "w", "v", "theta", "My", "Mz")


@pytest.fixture(scope="module")
def g() -> GirderProperties:
    return GirderProperties.from_params(default_params())


@pytest.fixture(scope="module")
def tab(g) -> TabulatedModes:
    return TabulatedModes.from_girder(g, 201)


def _errors(g, t, x):
    """Max error / peak over the first 10 modes of each family, for phi, phi', phi''."""
    out = np.zeros(3)
    for c, fam in enumerate(("vertical", "lateral", "torsion")):
        idx = t.family_indices(fam)
        for nu in range(3):
            ref = g.shapes_local(x, fam)[nu]
            got = t.shapes(x, nu)[c][:, idx]
            out[nu] = max(out[nu], np.max(np.max(np.abs(got - ref), axis=0) / np.max(np.abs(ref), axis=0)))
    return out


def test_cubic_spline_interpolation_error_and_order(g):
    """On 201 points (h = L/200) the cubic spline of the 10th mode is within 3e-6 (phi),
    1.1e-4 (phi') and 2.5e-3 (phi'') of the analytic sine, relative to the peak; halving h
    divides the errors by about 2^4, 2^3 and 2^2 (the orders of a cubic spline)."""
    x = np.linspace(0, g.length, 2001)[:-1]
    e1 = _errors(g, TabulatedModes.from_girder(g, 201), x)
    e2 = _errors(g, TabulatedModes.from_girder(g, 401), x)
    assert np.all(e1 < [3e-6, 1.1e-4, 2.5e-3]), e1
    ratio = e1 / e2
    assert 14 < ratio[0] < 40 and 7 < ratio[1] < 20 and 3.5 < ratio[2] < 5, ratio


def test_provider_protocol_matches_the_analytic_span(g, tab):
    """section_shapes (the mode-provider protocol, NumPy back end) of the tabulated copy of
    the analytic span gives the analytic shapes; the specs carry the analytic frequencies."""
    specs = tab.mode_specs(("vertical", "torsion"))
    assert [s.family for s in specs] == ["vertical"] * 10 + ["torsion"] * 10
    assert [s.label for s in specs[:3]] == [1, 2, 3]
    np.testing.assert_allclose([s.omega for s in specs[:10]], g.omega_vertical(np.arange(1, 11)), rtol=1e-15)
    xi = np.linspace(0.1, g.length - 0.1, 97)
    res = tab.section_shapes(NUMPY, xi, g.length, tab.shape_data(), specs, (0, 1, 2))
    for o, tol in ((0, 3e-6), (1, 1.1e-4), (2, 2.5e-3)):
        w, v, th = res[o]
        assert all(c is None for c in v)  # no lateral component in vertical or torsion modes
        assert all(c is None for c in th[:10]) and all(c is None for c in w[10:])
        ref_w = g.shapes_local(xi, "vertical")[o]
        ref_t = g.shapes_local(xi, "torsion")[o]
        got_w, got_t = np.column_stack(w[:10]), np.column_stack(th[10:])
        assert np.max(np.abs(got_w - ref_w)) < tol * np.max(np.abs(ref_w))
        assert np.max(np.abs(got_t - ref_t)) < tol * np.max(np.abs(ref_t))
    # with runtime shapes the shapes come from the runtime data: doubled coefficients (the
    # grid head too: a uniform grid's head is n / L, which doubles nothing but the interval
    # index; so scale the coefficient blocks only), doubled shapes
    rt = dataclasses.replace(tab, runtime_shapes=True)
    data = rt.shape_data()
    assert tab.shape_data().size == 0 and data.size == 1 + 200 * (1 + 4 * 30)
    twice = data.copy()
    twice[1:] *= 2
    twice[1::1 + 4 * 30] = data[1::1 + 4 * 30]  # each block's first entry is its grid point x_k
    res2 = rt.section_shapes(NUMPY, xi, g.length, twice, specs[:1], (0,))
    np.testing.assert_allclose(res2[0][0][0], 2 * res[0][0][0], rtol=1e-12)
    assert tab.stiffness() == {"EI_y": g.EI_y, "EI_z": g.EI_z, "GJ": g.GJ}


def _fe_modes(g, spans=(20.0, 25.0)):
    from maglev_ctrl.guideway.fe_beam import FEUnit, Support, fe_modes

    sup = tuple(Support(k_vertical=1e9) if 0 < j < len(spans) else Support() for j in range(len(spans) + 1))
    return fe_modes(FEUnit(g, spans, supports=sup, elements_per_span=20, torsion_refinement=2,
                           n_modes={"vertical": 4, "lateral": 3, "torsion": 3}))


@pytest.mark.parametrize("spans", [(20.0, 25.0), (25.0, 25.0)])
def test_spline_evaluator_is_scipys_cubic_spline(g, spans):
    """The one spline evaluator (interval located once per point, each mode's cubic by
    Horner from the interval's coefficients) gives scipy's not-a-knot CubicSpline of the
    table, values and the first three derivatives, within 1e-14 of each column's peak, at
    random points, at the grid points and just left of them; on a non-uniform grid (a
    20 + 25 m girder: searched intervals) and a uniform one (25 + 25 m: floor(x n / L))."""
    m = _fe_modes(g, spans)
    assert m._shapes.uniform == (spans[0] == spans[1])
    x = np.concatenate([np.random.default_rng(7).uniform(0, m.length, 2000), m.x[:-1], m.x[1:-1] - 1e-12])
    for nu in range(4):
        ours = np.stack(m.shapes(x, nu))
        ref = np.stack([CubicSpline(m.x, getattr(m, k), axis=0, bc_type="not-a-knot")(x, nu)
                        for k in ("w", "v", "theta")])
        scale = np.maximum(np.max(np.abs(ref), axis=1, keepdims=True), 1e-300)
        assert np.max(np.abs(ours - ref) / scale) < 1e-14, nu


def test_spline_round_off_below_double_precision_is_zero(g, monkeypatch):
    """A torsion mode of a three-span girder is exactly zero outside its span, where scipy's
    spline of it rings down to below 1e-100 of its peak (products of two such numbers
    underflow).  In ours every coefficient term |c_p| h^p is zero or at least TINY (2^-104)
    of its column's peak, the ringing far from the span is exactly zero, and the values and
    derivatives of order o differ from those of the spline kept whole by at most
    8 TINY peak / h^o (the flushed terms' bound)."""
    from maglev_ctrl.guideway import mode_file
    from maglev_ctrl.guideway.fe_beam import FEUnit, fe_modes

    m = fe_modes(FEUnit(g, (25.0, 25.0, 25.0), elements_per_span=40,
                        n_modes={"vertical": 2, "lateral": 0, "torsion": 3}))
    j = int(np.argmax(np.abs(m.theta[m.x < 25.0]).max(axis=0)))  # the torsion mode of span 1
    peak = np.max(np.abs(m.theta[:, j]))
    far = np.array([62.55, 70.03])  # between grid points (the values at them are exactly 0)
    ref = CubicSpline(m.x, m.theta[:, j], bc_type="not-a-knot")
    assert np.all((np.abs(ref(far)) > 0) & (np.abs(ref(far)) < 1e-100 * peak))
    np.testing.assert_array_equal(m.shapes(far)[2][:, j], 0.0)
    ours, tiny = mode_file.PiecewiseCubic(m.x, m.theta[:, j:j + 1]), mode_file.TINY
    monkeypatch.setattr(mode_file, "TINY", 0.0)
    whole = mode_file.PiecewiseCubic(m.x, m.theta[:, j:j + 1])
    assert np.count_nonzero(whole.data) > np.count_nonzero(ours.data)
    x = np.concatenate([np.linspace(0.0, 75.0, 3001), m.x])
    h = float(m.x[1])
    for o in range(4):
        a, b = (s.evaluate(NUMPY, x, m.length, s.data, (o,))[o] for s in (ours, whole))
        assert np.max(np.abs(a - b)) <= 8 * tiny * peak / h ** o, o
    blocks = ours.data[ours.head:].reshape(ours.n_int, ours.block)[:, 1:]
    term = np.abs(blocks) * h ** np.arange(4)[None, :]
    assert np.all((term == 0) | (term >= tiny * peak))


@pytest.mark.parametrize("runtime", [False, True])
@pytest.mark.parametrize("spans", [(20.0, 25.0), (22.5, 22.5)])
def test_casadi_back_end_is_the_numpy_spline(g, runtime, spans):
    """The CasADi evaluation (compiled-kernel path) of a continuous girder's FE modes equals
    the NumPy evaluation, values and both derivatives, to 1e-14 of the peak (the same
    operations), with the coefficients compiled in as constants or passed as runtime data,
    on a non-uniform and a uniform grid; the columns that are zero in the table are None in
    both."""
    ca = pytest.importorskip("casadi")
    from maglev_ctrl.guideway.modal import CASADI

    m = dataclasses.replace(_fe_modes(g, spans), runtime_shapes=runtime)
    assert m._shapes.uniform == (spans[0] == spans[1])
    specs = m.mode_specs(("vertical", "lateral", "torsion"))[::2]
    xi_sym = ca.SX.sym("xi", 5)
    data = m.shape_data()
    d_sym = ca.SX.sym("d", data.size)
    res = m.section_shapes(CASADI, xi_sym, m.length, d_sym, specs, (0, 1, 2))
    xi = np.array([0.3, 7.77, 20.0, 44.1, 45.0])
    ref = m.section_shapes(NUMPY, xi, m.length, data, specs, (0, 1, 2))
    for o in (0, 1, 2):
        for c in range(3):
            for j, expr in enumerate(res[o][c]):
                assert (expr is None) == (ref[o][c][j] is None)
                if expr is None:
                    continue
                got = np.array(ca.Function("f", [xi_sym, d_sym], [expr])(xi, data)).ravel()
                scale = np.max(np.abs(m.shapes(m.x, o)[c]))
                np.testing.assert_allclose(got, ref[o][c][j], atol=1e-14 * scale, rtol=0)


@pytest.mark.parametrize("runtime", [False, True])
@pytest.mark.parametrize("spans", [(20.0, 25.0), (22.5, 22.5)])
def test_numpy_shapes_of_some_modes_are_the_bits_of_the_whole_table(g, runtime, spans):
    """In NumPy only the spline columns of the asked modes are evaluated; every value and
    derivative (orders 0 to 3) of one family, or of every other mode, is bit for bit the
    same column of the evaluation of all the modes, on a non-uniform and a uniform grid,
    with the coefficients compiled in or passed as runtime data; a zero column stays None."""
    m = dataclasses.replace(_fe_modes(g, spans), runtime_shapes=runtime)
    every = m.mode_specs()
    xi = np.concatenate([np.random.default_rng(3).uniform(0, m.length, 300), m.x, [-1.0, m.length + 1.0]])
    data = m.shape_data()
    whole = m.section_shapes(NUMPY, xi, m.length, data, every, (0, 1, 2, 3))
    subsets = [m.mode_specs(("vertical",)), m.mode_specs(("torsion",)), every[1::2]]
    for specs in subsets:
        part = m.section_shapes(NUMPY, xi, m.length, data, specs, (0, 1, 2, 3))
        for o in range(4):
            for c in range(3):
                for j, sp in enumerate(specs):
                    ref = whole[o][c][every.index(sp)]
                    assert (part[o][c][j] is None) == (ref is None)
                    if ref is not None:
                        np.testing.assert_array_equal(part[o][c][j], ref)


@pytest.mark.parametrize("back_end", ["numpy", "casadi"])
def test_unit_shapes_of_some_components_evaluate_only_their_modes(g, back_end):
    """ModalModel.unit_shapes asked for w and theta (the sensors' components) hands the
    provider the vertical and torsion modes only, returns their shapes bit for bit as the
    evaluation of every component does (NumPy and CasADi), and v as zeros."""
    from maglev_ctrl.guideway import modal

    m = _fe_modes(g)
    model = modal.ModalModel([m], [0.0])
    seen = []
    real = m.section_shapes
    object.__setattr__(m, "section_shapes", lambda *a: seen.append(a[4]) or real(*a))
    xi = np.array([0.3, 7.77, 20.0, 33.1])
    if back_end == "numpy":
        ops, run = modal.NUMPY, (lambda M: M)
    else:
        ca = pytest.importorskip("casadi")
        ops, run = modal.CASADI, (lambda M: np.array(ca.Function("f", [], [M])()["o0"]))
    every = model.unit_shapes(ops, 0, xi, (0, 1, 2))
    some = model.unit_shapes(ops, 0, xi, (0, 1, 2), components=(0, 2))
    assert {sp.family for sp in seen[1]} == {"vertical", "torsion"} and len(seen[0]) == m.n_modes
    for o in (0, 1, 2):
        np.testing.assert_array_equal(run(some[o][0]), run(every[o][0]))
        np.testing.assert_array_equal(run(some[o][2]), run(every[o][2]))
        np.testing.assert_array_equal(run(some[o][1]), 0.0)
        assert np.any(run(every[o][1]) != 0.0)


def test_content_key_is_the_tables_value(g):
    """Tables built twice from the same girder have one content key (another source label
    too); another frequency or another shape value gives another key."""
    a, b = _fe_modes(g), _fe_modes(g)
    assert a is not b and a.content_key() == b.content_key() == a.with_source("elsewhere").content_key()
    omega = a.omega.copy()
    omega[0] *= 1.0 + 1e-15
    assert dataclasses.replace(a, omega=omega).content_key() != a.content_key()
    w = a.w.copy()
    w[5, 0] = np.nextafter(w[5, 0], np.inf)  # one ulp
    assert dataclasses.replace(a, w=w).content_key() != a.content_key()


def test_runtime_shapes_share_the_structure_and_constants_do_not(g):
    """Two FE girders on one mesh with different bearings: with runtime shapes they have one
    structure key (one compiled kernel) and different shape data; with the coefficients
    compiled in, different keys and no runtime data."""
    from maglev_ctrl.guideway.fe_beam import FEUnit, Support, fe_modes

    def unit(k, runtime):
        m = fe_modes(FEUnit(g, (25.0,), supports=(Support(k_vertical=k), Support(k_vertical=k)),
                            elements_per_span=10, n_modes={"vertical": 3, "lateral": 0, "torsion": 0}))
        return dataclasses.replace(m, runtime_shapes=runtime)

    a, b = unit(1e9, True), unit(2e9, True)
    assert a.structure_key() == b.structure_key()
    assert a.shape_data().size == b.shape_data().size > 0 and not np.array_equal(a.shape_data(), b.shape_data())
    a, b = unit(1e9, False), unit(2e9, False)
    assert a.structure_key() != b.structure_key() and a.shape_data().size == 0


def test_rail_point_kinematics(tab):
    x = np.array([3.0, 12.5])
    e_y = 0.5
    zr, yr = tab.rail_shapes(x, e_y)
    w, v, th = tab.shapes(x)
    np.testing.assert_array_equal(zr, w + e_y * th)
    np.testing.assert_array_equal(yr, v - tab.H_g * th)
    # outside [0, L) every shape is zero
    assert not np.any(tab.shapes([-0.1, tab.length, 30.0])[0])


def test_modal_mass_of_the_analytic_copy(tab):
    np.testing.assert_allclose(tab.modal_mass(), 1.0, atol=2e-6)


@pytest.mark.parametrize("suffix", ["csv", "npz"])
def test_write_read_is_bit_for_bit(tab, tmp_path, suffix):
    path = write_modes(tab, tmp_path / f"span.{suffix}")
    back = read_modes(path, mass_tol=1e-5)
    for k in FIELDS:
        assert np.array_equal(getattr(back, k), getattr(tab, k)), k
    assert back.family == tab.family
    for k in ("length", "H_g", "mass_per_length", "torsional_inertia_per_length", "EI_y", "EI_z", "GJ"):
        assert getattr(back, k) == getattr(tab, k), k
    again = write_modes(back, tmp_path / f"again.{suffix}")
    if suffix == "csv":
        assert again.read_bytes() == path.read_bytes()
        padded = tmp_path / "padded.csv"
        padded.write_text(path.read_text() + "\n\n")  # blank lines at the end are accepted
        assert np.array_equal(read_modes(padded, 1e-5).w, tab.w)


# ----------------------------------------------------------------------------- bad CSV files
def _csv_lines(tab, tmp_path):
    path = write_modes(tab, tmp_path / "good.csv")
    return path.read_text().splitlines()


def _write(tmp_path, lines, name="bad.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _first_data_line(lines):
    return next(i for i, ln in enumerate(lines) if ln.startswith("x [m]")) + 1  # 0-based index of row 0


def _edit_cell(lines, row, col, value):
    i = _first_data_line(lines) + row
    parts = lines[i].split(", ")
    parts[col] = value
    out = list(lines)
    out[i] = ", ".join(parts)
    return out, i + 1  # 1-based line number


def _col(lines, name):
    return [c.strip() for c in lines[_first_data_line(lines) - 1].split(",")].index(name)


def _assert_names(exc, *parts):
    msg = str(exc.value)
    for p in parts:
        assert p in msg, (p, msg)
    assert "expected" in msg


def test_non_monotonic_x(tab, tmp_path):
    lines = _csv_lines(tab, tmp_path)
    bad, ln = _edit_cell(lines, 5, 0, "0.5")  # x_5 = 0.625 in the good file, x_4 = 0.5
    path = _write(tmp_path, bad)
    with pytest.raises(ParameterError) as e:
        read_modes(path, 1e-3)
    _assert_names(e, str(path), f"line {ln}", "column 'x'", "0.5", "strictly increasing")


def test_nan_and_inf(tab, tmp_path):
    lines = _csv_lines(tab, tmp_path)
    c = _col(lines, "theta_12 [1/sqrt(kg*m^2)]")
    bad, ln = _edit_cell(lines, 17, c, "nan")
    with pytest.raises(ParameterError) as e:
        read_modes(_write(tmp_path, bad), 1e-3)
    _assert_names(e, "bad.csv", f"line {ln}", "column 'theta_12'", "nan", "finite")
    bad, ln = _edit_cell(lines, 3, _col(lines, "w_2 [1/sqrt(kg)]"), "inf")
    with pytest.raises(ParameterError) as e:
        read_modes(_write(tmp_path, bad), 1e-3)
    _assert_names(e, f"line {ln}", "column 'w_2'", "inf")


def test_missing_shape_column_and_plate_height(tab, tmp_path):
    lines = _csv_lines(tab, tmp_path)
    c = _col(lines, "v_3 [1/sqrt(kg)]")
    first = _first_data_line(lines) - 1
    bad = [", ".join(p for j, p in enumerate(ln.split(", ")) if j != c) if i >= first else ln
           for i, ln in enumerate(lines)]
    with pytest.raises(ParameterError) as e:
        read_modes(_write(tmp_path, bad), 1e-3)
    _assert_names(e, f"line {first + 1}", "'v_3 [1/sqrt(kg)]'", "missing")
    bad = [ln for ln in lines if not ln.startswith("# H_g")]
    with pytest.raises(ParameterError) as e:
        read_modes(_write(tmp_path, bad), 1e-3)
    _assert_names(e, "line 4", "# H_g [m] = ")


@pytest.mark.parametrize("field, value, words", [
    (2, "-3.0", ("mode 4", "'omega'", "-3.0", "> 0")),
    (2, "0.0", ("mode 4", "'omega'", "0.0", "> 0")),
    (3, "1.0", ("mode 4", "'zeta'", "1.0", "[0, 1)")),
    (3, "-0.01", ("mode 4", "'zeta'", "-0.01", "[0, 1)")),
    (1, "bending", ("mode 4", "'family'", "'bending'", "'vertical'", "'coupled'")),
])
def test_bad_mode_table_entries(tab, tmp_path, field, value, words):
    lines = _csv_lines(tab, tmp_path)
    i = next(k for k, ln in enumerate(lines) if ln.startswith("# 4, "))
    parts = lines[i][2:].split(", ")
    parts[field] = value
    bad = list(lines)
    bad[i] = "# " + ", ".join(parts)
    with pytest.raises(ParameterError) as e:
        read_modes(_write(tmp_path, bad), 1e-3)
    _assert_names(e, "bad.csv", *words)


def test_not_mass_normalised(g, tab, tmp_path):
    """Shape 7 scaled by 1.01 has modal mass 1.0201: rejected at tolerance 1e-3, accepted
    at 0.05."""
    t = TabulatedModes(**{**{k: getattr(tab, k) for k in TabulatedModes.__dataclass_fields__},
                          "w": tab.w * np.where(np.arange(tab.n_modes) == 6, 1.01, 1.0)})
    path = write_modes(t, tmp_path / "scaled.csv")
    with pytest.raises(ParameterError) as e:
        read_modes(path, mass_tol=1e-3)
    _assert_names(e, "scaled.csv", "mode 7 (vertical)", "modal mass 1.020", "within 0.001")
    assert read_modes(path, mass_tol=0.05).n_modes == tab.n_modes


def test_wrong_header_and_number(tab, tmp_path):
    lines = _csv_lines(tab, tmp_path)
    bad = list(lines)
    bad[0] = "# some other file"
    with pytest.raises(ParameterError) as e:
        read_modes(_write(tmp_path, bad), 1e-3)
    _assert_names(e, "line 1", "mode file")
    bad, ln = _edit_cell(lines, 2, 1, "abc")
    with pytest.raises(ParameterError) as e:
        read_modes(_write(tmp_path, bad), 1e-3)
    _assert_names(e, f"line {ln}", "'abc'", "not a number")
    with pytest.raises(ParameterError, match=re.escape("expected .csv or .npz")):
        read_modes(tmp_path / "modes.txt", 1e-3)


# ----------------------------------------------------------------------------- bad NPZ files
def test_bad_npz(tab, tmp_path):
    good = write_modes(tab, tmp_path / "good.npz")
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}

    def bad(**changes):
        a = {**arrays, **changes}
        a = {k: v for k, v in a.items() if v is not None}
        p = tmp_path / "bad.npz"
        np.savez(p, **a)
        return p

    with pytest.raises(ParameterError) as e:
        read_modes(bad(theta=None), 1e-3)
    _assert_names(e, "bad.npz", "array 'theta'", "missing")
    w = arrays["w"].copy()
    w[9, 2] = np.nan
    with pytest.raises(ParameterError) as e:
        read_modes(bad(w=w), 1e-3)
    _assert_names(e, "bad.npz", "row 9", "array 'w' column 2 (mode 3)", "nan", "finite")
    x = arrays["x"].copy()
    x[[3, 4]] = x[[4, 3]]
    with pytest.raises(ParameterError) as e:
        read_modes(bad(x=x), 1e-3)
    _assert_names(e, "row 4", "array 'x'", "strictly increasing")
    om = arrays["omega"].copy()
    om[0] = -1.0
    with pytest.raises(ParameterError) as e:
        read_modes(bad(omega=om), 1e-3)
    _assert_names(e, "mode 1", "'omega'", "-1.0", "> 0")


def test_tabulated_span_in_the_modal_model_matches_the_analytic_provider(g):
    """Through the layout's modal model (the mode-provider protocol), a tabulated copy of the
    analytic span has the analytic frequencies and, between the grid points, its shapes and
    their derivatives (NumPy and CasADi back ends)."""
    modal = pytest.importorskip("maglev_ctrl.guideway.modal")
    layout = pytest.importorskip("maglev_ctrl.guideway.layout")
    ca = pytest.importorskip("casadi")
    tab = TabulatedModes.from_girder(g, 401)
    assert isinstance(tab, modal.ModeProvider)
    fams = ("vertical", "lateral", "torsion", "coupled")
    a = layout.Layout([layout.Ground(10.0), layout.Span(g), layout.Ground(10.0)]).modal_model(fams)
    b = layout.Layout([layout.Ground(10.0), layout.Span(tab), layout.Ground(10.0)]).modal_model(fams)
    np.testing.assert_allclose(b.omegas, a.omegas, rtol=1e-15)
    x = np.linspace(5.0, 40.0, 123)  # off the grid points, and on the ground on both sides
    ra, rb = a.shapes(modal.NUMPY, x, orders=(0, 1, 2)), b.shapes(modal.NUMPY, x, orders=(0, 1, 2))
    for o, tol in ((0, 1e-6), (1, 3e-5), (2, 7e-4)):
        for pa, pb in zip(ra[o], rb[o]):
            assert np.max(np.abs(pa - pb)) <= tol * max(np.max(np.abs(pa)), 1e-300), o
    xs = ca.SX.sym("x", 3)
    rc = b.shapes(modal.CASADI, xs, orders=(2,))
    xx = np.array([12.0, 20.03, 33.3])
    got = np.array(ca.Function("f", [xs], [rc[2][0]])(xx))
    ref = b.shapes(modal.NUMPY, xx, orders=(2,))[2][0]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.max(np.abs(rb[2][0])))  # round-off of the fits


@pytest.mark.slow
def test_runtime_and_compiled_in_coefficients_give_the_identical_run(g):
    """A two-span girder's FE modes (20 + 25 m, non-uniform grid, vertical and torsion
    modes) under the 2D vehicle: the run with the spline coefficients as runtime data and
    the run with them compiled in as constants agree bit for bit (the same evaluator and
    the same operations on the same numbers), in the compiled kernel."""
    from maglev_ctrl.config.load import load_config
    from maglev_ctrl.guideway.fe_beam import FEUnit, fe_modes
    from maglev_ctrl.guideway.layout import Ground, Layout, Span
    from maglev_ctrl.simulation.simulate import Simulation

    cfg = load_config(None, overrides={"scenario.model": "2d"})
    modes = fe_modes(FEUnit(g, (20.0, 25.0), elements_per_span=20, n_modes={"vertical": 6, "lateral": 0,
                                                                             "torsion": 2}))
    runs = []
    for runtime in (False, True):
        unit = dataclasses.replace(modes, runtime_shapes=runtime)
        layout = Layout([Ground(30.0), Span(unit, (20.0, 25.0)), Ground(10.0)])
        runs.append(Simulation(cfg.scenario, cfg.params, layout=layout).run())
    a, b = runs
    assert np.max(np.abs(a["span1.c1.deflection"])) > 1e-4
    assert set(a.channels) == set(b.channels)
    for name in a.channels:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
