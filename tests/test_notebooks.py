"""Every notebook under ``notebooks/`` runs from top to bottom, and the key numbers it
shows are the documented ones.

Each notebook runs with its reduced settings (``MAGLEV_NB_FAST=1``) in its own temporary
working directory.  After the last cell the test appends one cell that prints, as JSON,
the values the notebook has shown (the variables it leaves behind); the test then checks
them against their references: the README's *Model facts* table (each with the tolerance
of the README's rounding, half a unit of its last digit, unless stated), the paper, or a
closed form, or an independent recomputation in this process.  A number the notebook
shows that moves beyond its tolerance fails the test, not only a cell that raises.

The kernel is this interpreter: a ``python3`` kernel spec that points at
``sys.executable`` is written to a temporary directory and put first on ``JUPYTER_PATH``.
Notebooks are stored without outputs; a test checks that too.
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import nbformat
import numpy as np
import pytest
from ipykernel.kernelspec import write_kernel_spec
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
KERNEL = "python3"
CELL_TIMEOUT_S = 600
MARKER = "NOTEBOOK-FACTS "

# notebook -> {fact: expression evaluated in the notebook's kernel after its last cell}
SHOWN = {
    "01_stability.ipynb": {
        "3D states": "m3.n_states", "2D states": "m2.n_states",
        "3D stable": "bool(report3.stable)", "2D stable": "bool(report2.stable)",
        "3D cabin heave [Hz]": "heave3.freq_hz", "3D cabin pitch [Hz]": "pitch3.freq_hz",
        "2D cabin heave [Hz]": "heave2.freq_hz", "2D cabin pitch [Hz]": "pitch2.freq_hz",
        "F_o [N]": "e.F_o", "i_o [A]": "e.i_o", "L_o [H]": "e.L_o",
        "single loop open-loop unstable poles": "int(sum(q.re > 0 for q in open1))",
        "single loop closed-loop abscissa [1/s]": "max(q.re for q in closed1)",
        "k4 variants, largest abscissa [1/s]": "float(k4_table['spectral abscissa [1/s]'].max())",
    },
    "02_time_simulation.ipynb": {
        "impact factor deflection": "results['3d'].summary['impact_factor_deflection']",
        "impact factor moment": "results['3d'].summary['impact_factor_moment']",
        "peak midspan deflection [mm]": "1e3 * results['3d'].summary['girder_midspan_deflection_max_m']",
        "quasi-static peak deflection [mm]": "1e3 * results['3d'].summary['girder_midspan_deflection_static_max_m']",
        "2D / 3D peak deflection": "results['2d'].summary['girder_midspan_deflection_max_m'] / "
                                   "results['3d'].summary['girder_midspan_deflection_max_m']",
        "max gap deviation [mm]": "1e3 * results['3d'].summary['gap_deviation_max_m']",
        "max current deviation [A]": "results['3d'].summary['current_deviation_max_A']",
        "max cabin acceleration [m/s^2]": "results['3d'].summary['cabin_acceleration_max_ms2']",
        "3D physically valid": "bool(results['3d'].summary['physically_valid'])",
        "dt/2 change of the peak deflection": "float(abs(results['2d'].summary['girder_midspan_deflection_max_m'] "
                                              "/ half.summary['girder_midspan_deflection_max_m'] - 1))",
    },
    "03_resonance.ipynb": {
        "girder f_z1 [Hz]": "girder.frequency('vertical', 1)",
        "girder f_y1 [Hz]": "girder.frequency('lateral', 1)",
        "predicted resonance [km/h]": "v_pred",
        "speed of the largest midspan acceleration [km/h]": "float(v[acc.argmax()])",
        "midspan acceleration at 300 km/h / largest": "float(acc[v == 300][0] / acc.max())",
        "build-up ratio, 25 m": "b[25.0]", "build-up ratio, 30.26 m": "b[30.26]",
        "build-up ratio, 42.36 m": "b[42.36]",
    },
    "04_gain_redesign.ipynb": {
        "model": "MODEL", "sigma_min [1/s]": "SIGMA_MIN", "ms_max": "MS_MAX",
        "objective before": "res.objective_before", "objective after": "res.objective_after",
        "gains after": "res.gains_after",
        "redesigned run physically valid": "bool(r1.summary['physically_valid'])",
        "redesign by plates": "{f'{m}/{pl}': {'gains after': r.gains_after, 'objective before': r.objective_before, "
                              "'objective after': r.objective_after, **{f'{k} {w}': r.table[k][w] for k in RMS_ROWS "
                              "for w in ('before', 'after')}} for (m, pl), r in by_plates.items()}",
    },
    "05_guideway_stability.ipynb": {
        "stable without delay": "stable_without_delay", "rigid critical delay [ms]": "rigid_tc_ms",
        "least critical delay [ms]": "min_tc_ms", "mode convergence [ms]": "conv_tc_ms",
        "case critical delay [ms]": "tc_case_ms", "rigid abscissa at 0.3 ms [1/s]": "rigid_at_03",
        "checks": "checks", "run rate errors": "run_rate_errors", "run frequency errors": "run_freq_errors",
    },
    "06_real_guideways.ipynb": {
        "two-span f_1 [Hz]": "two_span_f1", "switch beam f_1 [Hz]": "switch_f1",
        "largest mode-file / built-in FE frequency difference [%]": "max_freq_difference_pct",
        "openseespy used": "OPENSEES", "all runs ok": "all_runs_ok", "verdicts consistent": "verdicts_consistent",
        "deck acceleration, two-span [m/s^2]": "deck_acc['two-span girder']",
        "deck acceleration, switch beam [m/s^2]": "deck_acc['switch beam']",
        "checks per run": "min(len(checks_from_summary(r)) for rs in rows.values() for r in rs)",
        "runs": "sum(len(rs) for rs in rows.values())",
    },
}

# (fact, expected value, absolute tolerance, source); bool/int facts must be equal
README = "README, Model facts"
EXPECTED = {
    "01_stability.ipynb": [
        ("3D states", 146, 0, README), ("2D states", 68, 0, README),
        ("3D stable", True, 0, README), ("2D stable", True, 0, README),
        ("3D cabin heave [Hz]", 0.653, 5e-4, README), ("3D cabin pitch [Hz]", 0.766, 5e-4, README),
        # the 2D poles are 3D poles (the 2D model is the 3D one's symmetric part)
        ("2D cabin heave [Hz]", 0.653, 5e-4, README), ("2D cabin pitch [Hz]", 0.766, 5e-4, README),
        ("F_o [N]", 7069.0, 0.5, README), ("i_o [A]", 15.8, 0.05, README), ("L_o [H]", 0.452, 5e-4, README),
        ("single loop open-loop unstable poles", 1, 0, "EMS: the open magnet is unstable (one real pole)"),
    ],
    "02_time_simulation.ipynb": [
        ("impact factor deflection", 0.266, 5e-4, README), ("impact factor moment", 0.258, 5e-4, README),
        ("peak midspan deflection [mm]", 6.05, 5e-3, README),
        ("quasi-static peak deflection [mm]", 4.78, 5e-3, README),
        ("2D / 3D peak deflection", 0.999, 5e-4, README),
        ("max gap deviation [mm]", 1.19, 5e-3, README), ("max current deviation [A]", 2.52, 5e-3, README),
        ("max cabin acceleration [m/s^2]", 0.117, 5e-4, README),
        ("3D physically valid", True, 0, "the base case keeps its gaps"),
    ],
    "03_resonance.ipynb": [
        ("girder f_z1 [Hz]", 5.154, 5e-4, README), ("girder f_y1 [Hz]", 3.945, 5e-4, README),
        # Eq. (46) with i = 1: V = 3.6 f_z1 d_v = 3.6 x 5.1536 Hz x 12.1 m (the paper quotes 223.5 with 5.13 Hz)
        ("predicted resonance [km/h]", 224.5, 0.05, "Eq. (46), README girder frequency"),
    ],
    "05_guideway_stability.ipynb": [
        ("stable without delay", True, 0, "the study's finding (docs/figures/stability_map, README)"),
        ("rigid critical delay [ms]", 0.436, 5e-4, "README, Stability on the guideway (all 16 loops delayed)"),
    ],
    "06_real_guideways.ipynb": [
        # equal spans: the antisymmetric first mode is the simple span's first mode
        ("two-span f_1 [Hz]", 5.154, 5e-3, "README Model facts girder f_z1 (two equal continuous spans)"),
        ("all runs ok", True, 0, "the train keeps its gaps on both guideways"),
        ("verdicts consistent", True, 0, "each verdict follows from its value and limit"),
        ("checks per run", 7, 0, "2D: deck acceleration, span/delta, amplification, b_v, W_k, W_z, gap margin"),
        ("runs", 4, 0, "MAGLEV_NB_FAST: two guideways x two speeds"),
    ],
}


def _check_expected(name: str, facts: dict) -> list[str]:
    bad = []
    for key, want, tol, source in EXPECTED.get(name, []):
        got = facts[key]
        ok = got == want if isinstance(want, (bool, int)) and tol == 0 else abs(got - want) <= tol
        if not ok:
            bad.append(f"{key}: notebook shows {got!r}, expected {want!r} +- {tol:g} ({source})")
    return bad


def _check_resonance(f: dict) -> list[str]:
    """Notebook 03: the sweep peaks within 5 % of the predicted speed and is below 60 % of
    its peak at 300 km/h; the girder of L_b/d_v = 2.5 (Eq. 45 met) shows no build-up
    (ratio < 1.5) while the 25 m girder builds up (> 2)."""
    bad = []
    if abs(f["speed of the largest midspan acceleration [km/h]"] / f["predicted resonance [km/h]"] - 1) > 0.05:
        bad.append(f"sweep peak at {f['speed of the largest midspan acceleration [km/h]']} km/h, "
                   f"predicted {f['predicted resonance [km/h]']:.1f} km/h (tolerance 5 %)")
    if not f["midspan acceleration at 300 km/h / largest"] < 0.6:
        bad.append(f"at 300 km/h the acceleration is {f['midspan acceleration at 300 km/h / largest']:.2f} of the "
                   "peak (expected < 0.6)")
    if not (f["build-up ratio, 25 m"] > 2.0 and f["build-up ratio, 30.26 m"] < 1.5
            and f["build-up ratio, 42.36 m"] < 1.5):
        bad.append(f"build-up ratios 25 / 30.26 / 42.36 m: {f['build-up ratio, 25 m']:.2f} / "
                   f"{f['build-up ratio, 30.26 m']:.2f} / {f['build-up ratio, 42.36 m']:.2f} "
                   "(expected > 2, < 1.5, < 1.5)")
    return bad


def _check_redesign(f: dict) -> list[str]:
    """Notebook 04: the objective falls and the redesigned gains meet the constraints,
    recomputed here by the linear-analysis code (not the optimiser's numbers)."""
    from maglev_ctrl.analysis import linear
    from maglev_ctrl.config.params import default_params
    from maglev_ctrl.vehicle.model import build_vehicle

    bad = []
    if not f["objective after"] < f["objective before"]:
        bad.append(f"objective {f['objective before']} -> {f['objective after']} did not fall")
    p1 = default_params().with_overrides({f"controller.{g}": v for g, v in f["gains after"].items()})
    abscissa = np.linalg.eigvals(build_vehicle(p1, f["model"]).A).real.max()
    if abscissa > -f["sigma_min [1/s]"] + 1e-9:
        bad.append(f"redesigned spectral abscissa {abscissa:.4g} 1/s > -{f['sigma_min [1/s]']}")
    ms = linear.loop_margins(build_vehicle(p1, "single_loop"))[0].sensitivity_peak
    if ms > f["ms_max"]:
        bad.append(f"redesigned single-loop sensitivity peak {ms:.4f} > {f['ms_max']}")
    if not f["redesigned run physically valid"]:
        bad.append("the time run with the redesigned gains is not physically valid")
    return bad


GROUP_ROWS = ("RMS cabin vertical acceleration [m/s^2]", "RMS gap deviation (mean over sensors) [mm]",
              "RMS current deviation (mean over loops) [A]")  # the redesign table's RMS rows


def _group_rms(model, p, plates: str) -> dict[str, float]:
    """The redesign table's three RMS rows (SI; the gap in mm) by the random response."""
    from maglev_ctrl.analysis.random_response import random_response

    sensors = [f"{s}.gap" for s in model.groups["sensors"]]
    loops = [f"{lp}.current" for lp in model.loop_names()]
    rr = random_response(model, 300 / 3.6, ["cabin.acc_z", *sensors, *loops], "normal", p, plates=plates)
    return dict(zip(GROUP_ROWS, (rr.rms["cabin.acc_z"], 1e3 * math.sqrt(np.mean([rr.rms[o] ** 2 for o in sensors])),
                                 math.sqrt(np.mean([rr.rms[o] ** 2 for o in loops])))))


def _check_redesign_plates(f: dict) -> list[str]:
    """Notebook 04, section 6 (300 km/h, normal grade): every redesign under either plate
    description lowers its objective and meets its constraints, and its before/after RMS
    values are the random response with the same plates, all recomputed here (1e-9).
    The 2D vehicle sees one plate, whose spectrum is the same in both descriptions: equal
    RMS before (1e-9).  In 3D, coherent plates have no long-wave twist for the loops to
    fight: less RMS current than independent ones, before and after."""
    from maglev_ctrl.analysis import linear
    from maglev_ctrl.config.params import default_params
    from maglev_ctrl.vehicle.model import build_vehicle

    bad, by = [], f["redesign by plates"]
    for key, r in by.items():
        model, plates = key.split("/")
        if not r["objective after"] < r["objective before"]:
            bad.append(f"{key}: objective {r['objective before']} -> {r['objective after']} did not fall")
        for when, gains in (("before", {}), ("after", r["gains after"])):
            p = default_params().with_overrides({f"controller.{g}": v for g, v in gains.items()})
            m = build_vehicle(p, model)
            if when == "after":
                if np.linalg.eigvals(m.A).real.max() > -f["sigma_min [1/s]"] + 1e-9:
                    bad.append(f"{key}: redesigned spectral abscissa above -{f['sigma_min [1/s]']} 1/s")
                if linear.loop_margins(build_vehicle(p, "single_loop"))[0].sensitivity_peak > f["ms_max"]:
                    bad.append(f"{key}: redesigned single-loop sensitivity peak above {f['ms_max']}")
            for row, want in _group_rms(m, p, plates).items():
                if not math.isclose(r[f"{row} {when}"], want, rel_tol=1e-9):
                    bad.append(f"{key}: {row} {when} {r[f'{row} {when}']!r}, random response {want!r}")
    cur = GROUP_ROWS[2]
    for row in GROUP_ROWS:
        a, b = by["2d/independent"][f"{row} before"], by["2d/coherent"][f"{row} before"]
        if not math.isclose(a, b, rel_tol=1e-9):
            bad.append(f"2D {row} before: independent {a!r} != coherent {b!r}")
    if "3d/coherent" in by:
        for when in ("before", "after"):
            if not by["3d/coherent"][f"{cur} {when}"] < by["3d/independent"][f"{cur} {when}"]:
                bad.append(f"3D {cur} {when}: coherent not below independent")
    return bad


def _check_stability(f: dict) -> list[str]:
    bad = []
    if not f["single loop closed-loop abscissa [1/s]"] < 0:
        bad.append(f"single loop closed: abscissa {f['single loop closed-loop abscissa [1/s]']}")
    if not f["k4 variants, largest abscissa [1/s]"] < 0:
        bad.append("a k4 variant of the sensitivity study is unstable")
    return bad


def _check_time_simulation(f: dict) -> list[str]:
    # RK4 is fourth order: halving dt changes the peak deflection by far less than 0.1 %
    c = f["dt/2 change of the peak deflection"]
    return [] if c < 1e-3 else [f"peak deflection changes by {c:.2e} when dt is halved (expected < 1e-3)"]


def _check_real_guideways(f: dict) -> list[str]:
    """Notebook 06: the mode files' frequencies (openseespy when importable) are the built-in
    FE provider's within 0.5 %; the switch beam's f_1 recomputed here by the FE provider from
    the notebook's stated data; the light steel beam has the larger deck acceleration."""
    from maglev_ctrl.config.params import default_params
    from maglev_ctrl.guideway.fe_beam import FEUnit, Support, fe_modes
    from maglev_ctrl.guideway.girder import GirderProperties

    bad = []
    if not f["largest mode-file / built-in FE frequency difference [%]"] < 0.5:
        bad.append(f"mode-file frequencies differ by {f['largest mode-file / built-in FE frequency difference [%]']:.3f} "
                   "% from the built-in FE provider (expected < 0.5 %)")
    sw = GirderProperties.from_params(default_params(), length=25.0, elastic_modulus=2.1e11, shear_modulus=8.1e10,
                                      density=7850.0, area=0.12, I_y=0.060, I_z=0.040, J=0.050, I_p=0.10)
    f1 = fe_modes(FEUnit(sw, (25.0,), (Support(k_vertical=2e9),) * 2, elements_per_span=60,
                         n_modes={"vertical": 1, "lateral": 0, "torsion": 0})).omega[0] / (2 * math.pi)
    if abs(f["switch beam f_1 [Hz]"] / f1 - 1) > 5e-3:
        bad.append(f"switch beam f_1 {f['switch beam f_1 [Hz]']:.4f} Hz, FE provider {f1:.4f} Hz (tolerance 0.5 %)")
    if not f["deck acceleration, switch beam [m/s^2]"] > f["deck acceleration, two-span [m/s^2]"] > 0:
        bad.append("the steel switch beam (942 kg/m) should see the larger filtered deck acceleration")
    return bad


def _check_guideway_stability(f: dict) -> list[str]:
    """Notebook 05: the parked time runs (exact delay line) grow and decay at the Pade
    eigenvalue's rate and frequency within 2 % (issue 11); the confirmed point is stable
    below and unstable above its critical delay, which lies below the rigid-track one (the
    vehicle alone is stable at 0.3 ms), recomputed here with Pade order 8 (1 %); the
    guideway lowers the least critical delay of the map; more modes lower the critical
    delay of the map's worst point (the boundary is not converged in the mode count)."""
    from maglev_ctrl.analysis import stability_map as sm
    from maglev_ctrl.config.params import default_params

    bad = []
    for key in ("run rate errors", "run frequency errors"):
        if not max(f[key]) < 0.02:
            bad.append(f"{key} {f[key]} (expected < 2 %)")
    c = f["checks"]
    if not c["stable"]["run_rate"] < 0 < c["unstable"]["run_rate"]:
        bad.append(f"run rates stable {c['stable']['run_rate']}, unstable {c['unstable']['run_rate']}")
    if not c["stable"]["delay_ms"] < f["case critical delay [ms]"] < c["unstable"]["delay_ms"] \
            < f["rigid critical delay [ms]"] or not f["rigid abscissa at 0.3 ms [1/s]"] < 0:
        bad.append(f"critical delay of the confirmed point {f['case critical delay [ms]']} ms is not between the "
                   f"run delays below the rigid-track {f['rigid critical delay [ms]']} ms")
    p = default_params().with_overrides({f"guideway.n_modes_{m}": 1 for m in ("vertical", "lateral", "torsion")})
    tc8 = 1e3 * sm.critical_delay(sm.design_model(p, 150.0, 0.1, 0.002), (0.0, 2e-4, 5e-4), 8)
    if abs(tc8 / f["case critical delay [ms]"] - 1) > 0.01:
        bad.append(f"critical delay with Pade 8 {tc8:.5f} ms, notebook (order 4) {f['case critical delay [ms]']:.5f}")
    if not f["least critical delay [ms]"] < f["rigid critical delay [ms]"]:
        bad.append("no design point limits the delay below the rigid-track value")
    if not all(b < a for a, b in zip(f["mode convergence [ms]"], f["mode convergence [ms]"][1:])):
        bad.append(f"critical delay against the mode count {f['mode convergence [ms]']} does not fall")
    return bad


CHECKS = {"01_stability.ipynb": _check_stability, "02_time_simulation.ipynb": _check_time_simulation,
          "03_resonance.ipynb": _check_resonance,
          "04_gain_redesign.ipynb": lambda f: _check_redesign(f) + _check_redesign_plates(f),
          "05_guideway_stability.ipynb": _check_guideway_stability,
          "06_real_guideways.ipynb": _check_real_guideways}


# ---- notebook 07 (nonlinear limits, maglev_ctrl.analysis.limits_study)
SHOWN["07_nonlinear_limits.ipynb"] = {
    "peak rel diff": "peak_rel_diff", "rms rel diff": "rms_rel_diff", "history diff": "history_diff",
    "base outcome": "base_outcome", "base saturation [s]": "S_nl['voltage_saturation_time_s']",
    "validity figure": "S_lin['magnet_linearisation_error_max']", "scaling ratio": "scaling_ratio",
    "train outcome": "train_outcome", "train gap min [mm]": "train_gap_min_mm",
    "train gap max [mm]": "train_gap_max_mm", "step ok [mm]": "step_ok_mm", "step fail [mm]": "step_fail_mm",
    "step tol [mm]": "step_tol_mm", "step runs": "step_runs", "step 1 mm, no voltage limit": "step_1mm_no_limit",
    "elapsed [s]": "elapsed_s",
}
# the full study's brackets (docs/figures/make_limits.py, tolerance 0.1 mm, dt = 0.1 ms;
# docs/figures/limits/steps.csv): case -> (largest step ridden over, smallest step with contact), mm
STEP_FINE_MM = {"table3 on +1": (4.1875, 4.25), "redesigned on +1": (4.25, 4.3125)}


def _check_limits(f: dict) -> list[str]:
    """Notebook 07: (a) the two magnet models agree on the base case (peaks within 1.5 %:
    the relative nonlinear terms are of the order of the squares of the largest relative
    deviations, gap 1.19/8 and current 2.5/15.8; RMS within 0.1 %), no limit is reached, and
    the linear run's validity figure is the README's 1.44 %; halving the amplitude divides
    the difference by about 4 (O(eps^2): 3.5..4.5).  (b) at the resonance (440 km/h) the
    linear model leaves [0, 2 z_o] (README, Fig. 17), each linear outcome follows from the
    gaps shown, and the nonlinear model with the voltage limit does not ride through either
    but runs through at the base step: contact, with its smallest gap within the contact
    springs' range (-z_o, limits_study.gap_bounds).  (c) every bisection bracket is a
    contact-free run and a failed one no wider than the tolerance, and it holds the full
    study's finer bracket; without the voltage limit a 1 mm step (rail lower) rides through
    (the current floor: the full study's bracket is 1.44 / 1.50 mm, README)."""
    bad = []
    for q, d in f["peak rel diff"].items():
        if not abs(d) < 0.015:
            bad.append(f"(a) peak of {q}: nonlinear/linear - 1 = {d:.4f} (expected within 1.5 %)")
    for q, d in f["rms rel diff"].items():
        if not abs(d) < 1e-3:
            bad.append(f"(a) RMS of {q}: nonlinear/linear - 1 = {d:.2e} (expected within 0.1 %)")
    if f["base outcome"] != "ok" or f["base saturation [s]"] != 0:
        bad.append(f"(a) the nonlinear base case: {f['base outcome']}, saturated {f['base saturation [s]']} s")
    if abs(f["validity figure"] - 0.0144) > 5e-4:
        bad.append(f"(a) validity figure {f['validity figure']:.5f} (README: 1.44 %)")
    if not 3.5 <= f["scaling ratio"] <= 4.5:
        bad.append(f"(a) halving the amplitude divides the difference by {f['scaling ratio']:.3f} (O(eps^2): ~4)")
    z_o_mm, skid_mm = 8.0, 16.0
    for case, o in f["train outcome"].items():
        gmin, gmax = f["train gap min [mm]"][case], f["train gap max [mm]"][case]
        if " linear " in f" {case} " and o != ("ok" if 0 < gmin and gmax < 2 * z_o_mm else "contact"):
            bad.append(f"(b) {case}: outcome {o} with gaps {gmin:.2f}..{gmax:.2f} mm")
        if "nonlinear" in case and o == "ok" and not (0 < gmin and gmax < skid_mm):
            bad.append(f"(b) {case}: no contact reported with gaps {gmin:.2f}..{gmax:.2f} mm")
    if f["train outcome"].get("440 linear -") != "contact":
        bad.append(f"(b) linear model at 440 km/h: {f['train outcome'].get('440 linear -')} (README: contact)")
    o440 = f["train outcome"].get("440 nonlinear on")
    if o440 != "contact" or not f["train gap min [mm]"]["440 nonlinear on"] > -z_o_mm:
        bad.append(f"(b) nonlinear model with the voltage limit at 440 km/h: {o440}, "
                   f"smallest gap {f['train gap min [mm]'].get('440 nonlinear on')} mm (README 'Nonlinear limits': "
                   "contact, within the contact springs' range)")
    tol = f["step tol [mm]"]
    for case, runs in f["step runs"].items():
        ok, fail = f["step ok [mm]"][case], f["step fail [mm]"][case]
        outcomes = {round(abs(h), 9): o for h, o in runs}
        if not (fail - ok <= tol + 1e-9 and outcomes.get(round(ok, 9)) == "ok" and
                outcomes.get(round(fail, 9), "ok") != "ok"):
            bad.append(f"(c) {case}: bracket [{ok}, {fail}] mm, tolerance {tol} mm, runs {runs}")
        fine = STEP_FINE_MM.get(case)
        if fine and not (ok <= fine[0] + 1e-9 and fail >= fine[1] - 1e-9):
            bad.append(f"(c) {case}: bracket [{ok}, {fail}] mm does not hold the full study's {fine} mm")
    if f["step 1 mm, no voltage limit"] != "ok":
        bad.append(f"(c) Table 3 without the voltage limit at a 1 mm step: {f['step 1 mm, no voltage limit']} "
                   "(README: rides over up to 1.44 mm with the current floor)")
    return bad


CHECKS["07_nonlinear_limits.ipynb"] = _check_limits
# ---- end notebook 07


@pytest.fixture(scope="module")
def jupyter_path(tmp_path_factory) -> str:
    """A data directory holding a ``python3`` kernel spec that launches this interpreter."""
    root = tmp_path_factory.mktemp("jupyter")
    write_kernel_spec(root / "kernels" / KERNEL)
    return str(root)


def test_notebooks_exist():
    assert NOTEBOOKS, f"no notebooks found in {NOTEBOOK_DIR.name}/"
    assert sorted(SHOWN) == [p.name for p in NOTEBOOKS], "every notebook needs its shown numbers listed"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    dirty = [i for i, c in enumerate(nb.cells)
             if c.cell_type == "code" and (c.get("outputs") or c.get("execution_count") is not None)]
    assert not dirty, (f"{path.name}: code cells {dirty} hold outputs or execution counts; "
                       "clear all outputs before saving")


def _facts_cell(exprs: dict[str, str]) -> str:
    body = ", ".join(f"{k!r}: ({e})" for k, e in exprs.items())
    return ("import json as _json\n"
            f"print({MARKER!r} + _json.dumps({{{body}}}, default=float))\n")


def _run(path: Path, tmp_path: Path) -> dict:
    nb = nbformat.read(path, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell(_facts_cell(SHOWN[path.name])))
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name=KERNEL,
                            resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()
    except CellExecutionError as err:
        message = re.sub(r"\x1b\[[0-9;]*m", "", str(err))  # drop the terminal colour codes
        pytest.fail(f"{path.name} failed (kernel {sys.executable}):\n{message}", pytrace=False)
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs if o.get("output_type") == "stream")
    line = next(ln for ln in text.splitlines() if ln.startswith(MARKER))
    return json.loads(line[len(MARKER):])


def _params(name: str, *marks):
    return pytest.param(NOTEBOOK_DIR / name, id=name, marks=[pytest.mark.notebook, *marks])


# measured with MAGLEV_NB_FAST=1 on the 2-core machine under load: 01 46 s, 02 4 s, 03 180 s, 04 27 s
# (04 with its section 6, the 2D redesign under coherent plates and the checks: 118 s, load 8)
@pytest.mark.parametrize("path", [
    _params("01_stability.ipynb", pytest.mark.slow),
    _params("02_time_simulation.ipynb"),
    _params("03_resonance.ipynb", pytest.mark.slow),
    _params("04_gain_redesign.ipynb", pytest.mark.slow),
    _params("05_guideway_stability.ipynb", pytest.mark.slow),
    _params("06_real_guideways.ipynb", pytest.mark.slow),
    _params("07_nonlinear_limits.ipynb", pytest.mark.slow),
])
def test_notebook_runs_and_shows_the_documented_numbers(path, tmp_path, monkeypatch, jupyter_path):
    monkeypatch.setenv("MAGLEV_NB_FAST", "1")
    monkeypatch.setenv("JUPYTER_PATH", jupyter_path)
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's own inline backend shows the figures
    facts = _run(path, tmp_path)
    assert all(not isinstance(v, float) or math.isfinite(v) for v in facts.values()), facts
    bad = _check_expected(path.name, facts) + CHECKS[path.name](facts)
    assert not bad, f"{path.name}:\n  " + "\n  ".join(bad)
