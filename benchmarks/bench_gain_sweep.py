"""A sweep over a controller constant in one process, from an empty compiled-code cache:
how many libraries it compiles and what it costs.

    python benchmarks/bench_gain_sweep.py [--key controller.k4] [--values 20000,23000,26400,30000,34000]
                                          [--speed-kmh 300] [--model 3d]

Runs ``maglev-ctrl sweep``'s engine (:func:`maglev_ctrl.simulation.sweep.run_sweep`, one
worker) over the base case at one speed with ``--key`` taking ``--values``, in a fresh
cache folder (``MAGLEV_CTRL_CACHE`` is set to a temporary folder for the run).  Prints, as
JSON: the number of runs, the libraries compiled (the cache's build counters), the CPU
time of this process and of the C compiler (its child processes), the wall time, and the
peak midspan deflection of each run.  Wall times on a shared machine are unreliable; the
CPU times are the figures to compare."""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path


def _cpu() -> tuple[float, float]:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--key", default="controller.k4")
    ap.add_argument("--values", default="20000,23000,26400,30000,34000")
    ap.add_argument("--speed-kmh", type=float, default=300.0)
    ap.add_argument("--model", default="3d")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        os.environ["MAGLEV_CTRL_CACHE"] = str(cache)
        from maglev_ctrl.simulation import sweep

        values = tuple(float(v) for v in a.values.split(","))
        spec = sweep.SweepSpec((a.speed_kmh,), base_overrides=(f'scenario.model="{a.model}"',),
                               axes=((a.key, values),), channels=("span1.mid.deflection",))
        c0, w0 = _cpu(), time.perf_counter()
        rows = sweep.run_sweep(spec, Path(tmp) / "out", workers=1)
        c1, wall = _cpu(), time.perf_counter() - w0
        builds = sum(json.loads(p.read_text())["builds"] for p in cache.glob("*.json"))
    print(json.dumps({"key": a.key, "values": list(values), "runs": len(rows), "libraries_compiled": builds,
                      "cpu_process_s": round(c1[0] - c0[0], 2), "cpu_compiler_s": round(c1[1] - c0[1], 2),
                      "cpu_total_s": round(c1[0] + c1[1] - c0[0] - c0[1], 2), "wall_s": round(wall, 2),
                      "peak_midspan_deflection_m": [r["max_abs:span1.mid.deflection"] for r in rows],
                      "status": [r["status"] for r in rows]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
