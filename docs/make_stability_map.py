"""Regenerate docs/figures/stability_map/: the levitation stability study over the guideway
design space (maglev_ctrl.analysis.stability_map; README 'Where is the stability
boundary?').

    python docs/make_stability_map.py [--coarse]

Writes map.csv (one row per grid point), summary.json (the findings and the mode-count
convergence of the boundary), abscissa.png (spectral abscissa over f1 x mass ratio per
delay and damping) and critical_delay.png."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from maglev_ctrl.analysis import stability_map as sm  # noqa: E402
from maglev_ctrl.config.params import default_params  # noqa: E402
from maglev_ctrl.simulation.atomic import atomic_write  # noqa: E402

OUT = Path(__file__).resolve().parent / "figures" / "stability_map"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--coarse", action="store_true", help="the coarse grid (MapSpec.coarse)")
    a = ap.parse_args()
    spec = sm.MapSpec.coarse() if a.coarse else sm.MapSpec()
    p = default_params()
    res = sm.stability_map(spec, p)
    OUT.mkdir(parents=True, exist_ok=True)
    res.write_csv(OUT / "map.csv")
    s = res.summary()
    worst = s["critical_delay_min_at"]
    pts = [(worst["f1_hz"], worst["mass_ratio"], worst["zeta"]), (spec.f1_hz[len(spec.f1_hz) // 2],
                                                                   spec.mass_ratio[0], spec.zeta[-1])]
    conv = sm.mode_convergence(p, pts, (1, 3, 10, 20), spec.delay_s, spec.pade_order, spec.rtol)
    s["mode_convergence"] = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                              for k, v in r.items()} for r in conv]
    s["f1_crossing_list"] = [list(c) for c in res.f1_crossings]
    with atomic_write(OUT / "summary.json") as fh:
        json.dump(s, fh, indent=1)
    for name, fig in (("abscissa.png", sm.plot_abscissa_map(res, [d for d in spec.delay_s if d in
                                                                  (0.0, 2e-4, 4e-4, 5e-4)] or None)),
                      ("critical_delay.png", sm.plot_critical_delay(res))):
        fig.savefig(OUT / name, dpi=110, bbox_inches="tight")
    print(json.dumps({k: v for k, v in s.items() if k not in ("f1_crossing_list",)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
