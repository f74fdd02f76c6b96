"""The guideway design-space study (maglev_ctrl.analysis.stability_map): the girder of a
design point, the critical delay, the map's table and its boundary."""

import csv
import io
import math

import numpy as np
import pytest

from maglev_ctrl.analysis import stability_map as sm
from maglev_ctrl.guideway.girder import GirderProperties

DELAYS = (0.0, 2e-4, 4e-4, 5e-4)


def test_design_point_girder_has_f1_and_modal_mass(params):
    """The span of (f1, mu, zeta): first vertical frequency f1 and modal mass rho A L / 2 =
    mu (m_c + 4 m_b) (closed forms of the simply supported beam, 1e-12), the lateral and
    torsional frequencies at the Table 4 girder's ratios to the vertical one, every damping
    zeta; the Table 4 girder is its own design point (E and rho to 1e-12)."""
    base = GirderProperties.from_params(params)
    for f1, mu, z in ((1.0, 0.05, 0.002), (200.0, 20.0, 0.05), (17.0, 0.7, 0.01)):
        g = GirderProperties.from_params(params.with_overrides(sm.design_overrides(params, f1, mu, z)))
        assert g.frequency("vertical", 1) == pytest.approx(f1, rel=1e-12)
        assert g.mass_per_length * g.length / 2 == pytest.approx(mu * sm.vehicle_mass(params), rel=1e-12)
        for fam in ("lateral", "torsion"):
            assert g.frequency(fam, 1) / f1 == pytest.approx(base.frequency(fam, 1) / base.frequency("vertical", 1),
                                                            rel=1e-12)
            assert g.damping(fam) == z
    f1, mu = base.frequency("vertical", 1), base.mass_per_length * base.length / 2 / sm.vehicle_mass(params)
    ov = sm.design_overrides(params, f1, mu, 0.02)
    assert ov["guideway.elastic_modulus"] == pytest.approx(params["guideway.elastic_modulus"], rel=1e-12)
    assert ov["guideway.density"] == pytest.approx(params["guideway.density"], rel=1e-12)
    with pytest.raises(ValueError, match="mass ratio"):
        sm.design_overrides(params, 5.0, -1.0, 0.02)


def test_critical_delay_brackets_the_sign_change(params, m3):
    """The rigid-track vehicle's critical delay (all 16 loops) is the README's 0.436 ms, and
    the abscissa changes sign across it: stable 0.5 % below, unstable 0.5 % above."""
    tc = sm.critical_delay(m3, DELAYS, 4, rtol=1e-4)
    assert tc == pytest.approx(0.436e-3, abs=0.5e-6)
    assert sm.abscissa(m3, tc * 0.995, 4)[0] < 0 < sm.abscissa(m3, tc * 1.005, 4)[0]
    assert sm.critical_delay(m3, (0.0, 1e-4), 4) == math.inf  # stable at every grid delay
    # a stiff heavy girder (200 Hz, 20 vehicle masses) leaves the vehicle's own boundary
    cm = sm.design_model(params, 200.0, 20.0, 0.05, model=m3)
    assert sm.critical_delay(cm, DELAYS, 4, rtol=1e-4) == pytest.approx(tc, rel=2e-3)


@pytest.mark.slow
def test_small_map_table_and_boundary(params, tmp_path):
    """A 2 x 2 x 1 x 3 map: the table has one row per point with the documented columns and
    is written atomically; every point is stable without delay (the study's finding) and
    the rigid-track critical delay bounds every design point's from above (to the
    bisection tolerance); a bisected f1 crossing (to 0.1 %) has opposite abscissa signs
    1 % on either side; the guideway-limited points got a position scan whose worst
    position is unstable just above the midspan's critical delay."""
    spec = sm.MapSpec(f1_hz=(5.0, 150.0), mass_ratio=(0.1, 10.0), zeta=(0.002,), delay_s=(0.0, 2e-4, 5e-4),
                      n_positions=3)
    res = sm.stability_map(spec, params)
    assert res.spectral_abscissa.shape == (2, 2, 1, 3)
    assert np.all(res.spectral_abscissa[..., 0] < 0)
    assert np.all(res.critical_delay_s <= res.rigid_critical_delay_s * (1 + 2 * spec.rtol))
    res.write_csv(tmp_path / "map.csv")
    rows = list(csv.DictReader(io.StringIO((tmp_path / "map.csv").read_text())))
    assert len(rows) == 12 and tuple(rows[0]) == sm.COLUMNS
    assert [p.name for p in tmp_path.iterdir()] == ["map.csv"]  # no temporary left behind
    assert float(rows[-1]["spectral_abscissa"]) == res.spectral_abscissa[1, 1, 0, 2]
    for mu, z, d, f, side in res.f1_crossings:
        j = spec.mass_ratio.index(mu)
        lo, hi = (sm.abscissa(sm.design_model(params, f * k, mu, z), d, spec.pade_order)[0] for k in (0.99, 1.01))
        assert (lo < 0 < hi) if side == "below" else (hi < 0 < lo), (mu, d, f)
        assert j >= 0
    limited = res.critical_delay_s < res.rigid_critical_delay_s * (1 - 2 * spec.rtol)
    assert limited.any()  # the light lightly damped girder at 150 Hz limits the delay
    assert np.all(np.isfinite(res.worst_position_m[limited]))
    for i, j, k in np.argwhere(limited):  # the worst position is unstable just above the midspan's critical delay
        cm = sm.design_model(params, spec.f1_hz[i], spec.mass_ratio[j], spec.zeta[k], res.worst_position_m[i, j, k])
        assert sm.abscissa(cm, res.critical_delay_s[i, j, k] * (1 + 2 * spec.rtol), spec.pade_order)[0] >= 0
    assert res.summary()["stable_without_delay"] is True


def test_cli_map_bad_input_exits_2_before_work(tmp_path, capsys):
    """maglev-ctrl stability --map: a 2D model, a CSV path that is a folder, and a bad --set
    are refused with one line on stderr and exit 2 before the study starts."""
    from maglev_ctrl.cli import main

    for argv, words in ((["--map", "coarse", "--model", "2d"], "--model 2d"),
                        (["--map", "coarse", "--map-csv", str(tmp_path)], "is a folder"),
                        (["--map", "coarse", "--set", "controller.k9=1"], "controller.k9")):
        assert main(["stability", *argv, "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
