"""Wall time of the on-guideway stability analysis of the base case (one 3D vehicle, one
25 m span with 30 modes): (1) the coupled linearisation and the eigen-analysis with mode
labels at midspan (the rows function is built once beforehand, as in a scan); (2) a scan
of N positions from the span's entry to its exit at standstill (spectral abscissa, least
girder-mode damping and, with --disk, the multiloop disk margin by the warm-started
search, analysis.guideway_stability.DiskMarginSearch); with --disk also (3) the full
disk-margin computation (linear.disk_margin, every grid frequency) at --check positions
of the scan, its time per position and the largest difference from the scan's margins.

    python benchmarks/bench_guideway_stability.py [--positions 100] [--disk] [--check 3]

Prints the wall times against the targets (< 2 s, < 60 s) and their ratios; everything runs
with one BLAS thread."""

from __future__ import annotations

import argparse
import time

import numpy as np

from maglev_ctrl.analysis import guideway_stability as gs
from maglev_ctrl.analysis import linear
from maglev_ctrl.config.params import default_params
from maglev_ctrl.config.scenario import default_scenario
from maglev_ctrl.vehicle.model import build_vehicle


@linear.one_blas_thread  # every part measured with one BLAS thread, as the scan runs
def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--positions", type=int, default=100)
    ap.add_argument("--disk", action="store_true", help="include the multiloop disk margin in the scan")
    ap.add_argument("--check", type=int, default=3, help="positions checked against the full disk margin")
    a = ap.parse_args()
    sc, p = default_scenario(), default_params()
    model = build_vehicle(p, sc.model)
    gs.on_guideway_model(sc, p, 0.0, 0.0, model=model)  # builds the CasADi rows function once
    t0 = time.perf_counter()
    cm = gs.on_guideway_model(sc, p, 12.5, 0.0, model=model)
    pl = linear.poles(cm)
    girder = gs.girder_damping(cm, pl)
    t_one = time.perf_counter() - t0
    print(f"linearisation + eigen-analysis, {cm.modes.n_modes} modes, {cm.n_states} states: {t_one:.3f} s "
          f"= {t_one / 2.0:.3f} of the 2 s target (abscissa {max(q.re for q in pl):.4f} 1/s, least girder damping "
          f"{min(g.zeta for g in girder):.5f})")
    lo, hi = model.interface.extent
    xs = np.linspace(-hi, p["guideway.span_length"] - lo, a.positions)
    t0 = time.perf_counter()
    scan = gs.position_scan(sc, p, xs, [0.0], multiloop=a.disk)
    t_scan = time.perf_counter() - t0
    print(f"{a.positions}-position scan{' with disk margin' if a.disk else ''}: {t_scan:.2f} s = "
          f"{t_scan / 60.0:.3f} of the 60 s target (max abscissa {np.nanmax(scan.spectral_abscissa):.4f} 1/s, "
          f"min girder damping {np.nanmin(scan.least_girder_damping):.5f}" +
          (f", min disk margin {np.nanmin(scan.disk_margin):.6f})" if a.disk else ")"))
    if a.disk and a.check > 0:
        idx = np.unique(np.linspace(0, a.positions - 1, a.check).round().astype(int))
        t0 = time.perf_counter()
        full = [linear.disk_margin(gs.on_guideway_model(sc, p, xs[i], 0.0, model=model)).disk_margin for i in idx]
        t_full = (time.perf_counter() - t0) / len(idx)
        diff = max(abs(f / scan.disk_margin[i, 0] - 1) for f, i in zip(full, idx))
        print(f"full disk margin (every grid frequency): {t_full:.2f} s per position, {a.positions} positions "
              f"would take {t_full * a.positions:.0f} s = {t_full * a.positions / t_scan:.1f} x the scan; largest "
              f"relative difference from the scan at {len(idx)} positions: {diff:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
