"""Where the linear design stops being true: the full nonlinear-limits studies (README
'Nonlinear limits'; notebook 07 runs reduced versions).

    python docs/figures/make_limits.py [--only compare,train,step] [--tol-mm 0.1]

Writes to docs/figures/limits/:

- ``compare.csv``, ``compare.png``, ``scaling.csv``: (a) the base case (3D, 300 km/h,
  normal irregularity) with linear and nonlinear magnets (default limits): peaks, RMS and
  their relative differences; the O(eps^2) check on a rigid track (irregularity x 4, 2, 1,
  no limits);
- ``train.csv``, ``train.png``: (b) the Sec. 5.3 train with d_v = 24.2 m at 420..470 km/h:
  smallest and largest gap, contact / divergence, contact force and voltage saturation,
  linear and nonlinear (voltage limit on and off);
- ``steps.csv``, ``steps.png``, ``step_runs.csv``: (c) the largest rail step at the girder
  joint at 300 km/h each controller (Table 3, models/redesigned_controller_3d.toml) rides
  over without contact, voltage limit on and off, both directions, by bisection to
  ``--tol-mm``.

Cost on the shared 2-core machine: about 2 min (a), 6 min (b), 8 min (c) with the compiled
code in the cache.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from maglev_ctrl.analysis import limits_study as ls  # noqa: E402
from maglev_ctrl.config.params import default_params  # noqa: E402
from maglev_ctrl.simulation.atomic import atomic_write  # noqa: E402

OUT = Path(__file__).resolve().parent / "limits"


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def compare() -> None:
    c = ls.compare_models()
    c.table.to_csv(OUT / "compare.csv")
    ls.plot_comparison(c, OUT / "compare.png")
    S = c.nonlinear.summary
    log(f"(a) saturation {S['voltage_saturation_time_s']} s, contact events {S['contact_events']}, linear run's "
        f"validity figure {c.linear.summary['magnet_linearisation_error_max']:.4f}")
    log("(a)\n" + c.table.markdown({k: ".4g" for k in c.table.columns}))
    sc = ls.amplitude_scaling(factors=(4.0, 2.0, 1.0))
    sc.to_csv(OUT / "scaling.csv")
    log("(a) O(eps^2)\n" + sc.markdown({k: ".4g" for k in sc.columns}))


def train() -> None:
    p = default_params()
    t = ls.train_study(range(420, 471, 10), cases=(("linear", False), ("nonlinear", True), ("nonlinear", False)),
                       on_run=lambda s: log(f"(b) {s}"))
    t.to_csv(OUT / "train.csv")
    ls.plot_train(t, p["vehicle.magnet.nominal_gap"], p["vehicle.limits.skid_gap"], OUT / "train.png")
    log("(b)\n" + t.markdown({k: ".4g" for k in t.columns}))


def step(tol: float) -> None:
    t, cases = ls.step_study(tol=tol, on_run=lambda s: log(f"(c) {s}"))
    t.to_csv(OUT / "steps.csv")
    ls.plot_steps(t, OUT / "steps.png")
    with atomic_write(OUT / "step_runs.csv") as fh:
        fh.write("controller,voltage_limit,height [m],outcome,gap_min [m],gap_max [m]\n")
        for (ctl, vlim, _sign), b in cases.items():
            for h, o, gmin, gmax in b.runs:
                fh.write(f"{ctl},{'on' if vlim else 'off'},{h!r},{o},{gmin!r},{gmax!r}\n")
    log("(c)\n" + t.markdown({k: ".4g" for k in t.columns}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="compare,train,step")
    ap.add_argument("--tol-mm", type=float, default=0.1, help="bisection tolerance on the step height (mm)")
    a = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    parts = set(a.only.split(","))
    if "compare" in parts:
        compare()
    if "train" in parts:
        train()
    if "step" in parts:
        step(a.tol_mm * 1e-3)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
