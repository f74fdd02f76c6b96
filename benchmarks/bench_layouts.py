"""Cost of long layouts and trains: compile once per window structure, build and run
times, peak memory.

    python benchmarks/bench_layouts.py [--quick]

Under load the wall times say little: each case also prints the CPU time of its process
(and of the compiler), which is what a quiet machine would take at most.  Every case
runs in a fresh Python process (its own compiled-code cache where the case says
"empty cache"), so that build times and peak memory are those a user sees:

1. 10 spans of 25 m, 3D vehicle, 40 km/h (run-in 25 m, run-out 10 m), empty cache: the
   first run's build (coupled model of the 2-unit girder window and its C compilation)
   and its whole wall time (``Simulation(...)`` and ``run()``);
2. the same in a new process with the cache filled: the cached build and the run's wall
   time against its simulated time (target: at most 0.25);
3. ten vehicles (d_v = 12.1 m) over the same 10 spans at 40 km/h (cached): wall time and
   the process's peak resident memory (target: at most 1 GB); ``--quick`` leaves it out;
4. compiled-code cache entries in an empty cache after each run of a sequence (1 span,
   2 spans, 10 spans, 1 and 10 vehicles, a speed sweep): one entry per window structure
   and number of vehicle slots.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LAYOUT = {"scenario.layout.n_spans": 10, "scenario.speed_kmh": 40.0, "scenario.layout.run_in_m": 25.0,
          "scenario.layout.run_out_m": 10.0}
TRAIN = {"scenario.n_vehicles": 10, "scenario.vehicle_spacing_m": 12.1}

_CASE = """
import json, resource, sys, time
t0 = time.perf_counter()
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.codegen import cache_dir
from maglev_ctrl.simulation.simulate import Simulation
def cpu():  # CPU seconds of this process and of the finished compiler processes
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime
out = []
for ov in json.loads(sys.argv[1]):
    t1, c1 = time.perf_counter(), cpu()
    sim = Simulation(load_scenario(overrides=ov))
    t2, c2 = time.perf_counter(), cpu()
    sim.window_kernels()  # the build (and compile): run() below finds the kernels made
    t3, c3 = time.perf_counter(), cpu()
    res = sim.run()
    out.append({"wall_s": time.perf_counter() - t1, "cpu_s": cpu() - c1, "build_s": t3 - t2, "build_cpu_s": c3 - c2,
                "run_s": res.timing["run_s"],
                "simulated_s": res.summary["simulated_time_s"], "entries": len(list(cache_dir().glob("*.so"))),
                "window_units": sim.plan.timeline.window_units, "slots": sim.plan.timeline.slots})
print(json.dumps({"runs": out, "import_s": t1 - t0 if not out else None,
                  "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def run_case(overrides: list[dict], cache: str) -> dict:
    """Run the scenarios in one new process with the compiled-code cache ``cache``."""
    env = {**os.environ, "MAGLEV_CTRL_CACHE": cache, "PYTHONPATH": str(ROOT)}
    env.pop("MAGLEV_CTRL_NO_COMPILE", None)
    res = subprocess.run([sys.executable, "-c", _CASE, json.dumps(overrides)], env=env, capture_output=True,
                         text=True)
    if res.returncode != 0:
        raise SystemExit(f"case failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="leave out the 10-vehicle run")
    a = ap.parse_args()
    print(f"{'case':<58} {'value':>10}  target")
    with tempfile.TemporaryDirectory() as cache:
        first = run_case([LAYOUT], cache)["runs"][0]
        print(f"{'10 spans 3D, first run: build + compile (empty cache), s':<58} {first['build_s']:10.2f}  <= 10")
        print(f"{'  the same, CPU time (with the compiler), s':<58} {first['build_cpu_s']:10.2f}")
        print(f"{'10 spans 3D, first run: whole wall time, s':<58} {first['wall_s']:10.2f}")
        print(f"{'10 spans 3D, first run: whole CPU time (with the compiler), s':<58} {first['cpu_s']:10.2f}")
        again = run_case([LAYOUT], cache)
        r = again["runs"][0]
        print(f"{'10 spans 3D, new process, cached build, s':<58} {r['build_s']:10.2f}  <= 1")
        print(f"{'  the same, CPU time, s':<58} {r['build_cpu_s']:10.2f}")
        print(f"{'10 spans 3D, 40 km/h: wall / simulated time':<58} {r['wall_s'] / r['simulated_s']:10.3f}  <= 0.25")
        print(f"{'10 spans 3D, 40 km/h: CPU / simulated time':<58} {r['cpu_s'] / r['simulated_s']:10.3f}")
        print(f"{'  (wall s, simulated s, window units, vehicle slots)':<58} {r['wall_s']:10.2f}  "
              f"{r['simulated_s']:.2f} s, {r['window_units']}, {r['slots']}")
        if not a.quick:
            tr = run_case([{**LAYOUT, **TRAIN}], cache)
            t = tr["runs"][0]
            print(f"{'10 vehicles, 10 spans, 40 km/h: peak RSS, MB':<58} {tr['peak_rss_MB']:10.0f}  <= 1024")
            print(f"{'10 vehicles, 10 spans, 40 km/h: CPU (with build) / simulated':<58} "
                  f"{t['cpu_s'] / t['simulated_s']:10.3f}")
            print(f"{'10 vehicles, 10 spans, 40 km/h: run (no build) / simulated':<58} "
                  f"{t['run_s'] / t['simulated_s']:10.3f}")
            print(f"{'  (wall s incl. build, build s, simulated s, window, slots)':<58} {t['wall_s']:10.2f}  "
                  f"{t['build_s']:.2f} s, {t['simulated_s']:.2f} s, {t['window_units']}, {t['slots']}")
    seq = [("1 span", {"scenario.layout.n_spans": 1}), ("2 spans", {"scenario.layout.n_spans": 2}),
           ("10 spans", {"scenario.layout.n_spans": 10}),
           ("10 spans, 10 vehicles", {"scenario.layout.n_spans": 10, **TRAIN})]
    seq += [("10 spans, 150 km/h", {"scenario.layout.n_spans": 10, "scenario.speed_kmh": 150.0}),
            ("10 spans, 10 vehicles, 250 km/h", {"scenario.layout.n_spans": 10, **TRAIN, "scenario.speed_kmh": 250.0})]
    seq += [("1 span, 10 vehicles", {"scenario.layout.n_spans": 1, **TRAIN})]
    if a.quick:
        seq = [s for s in seq if "10 vehicles" not in s[0]]
    with tempfile.TemporaryDirectory() as cache:
        runs = run_case([{"scenario.irregularity.grade": "none", **ov} for _, ov in seq], cache)["runs"]
    prev = 0
    for (name, _), r in zip(seq, runs):
        print(f"{'cache entries after: ' + name:<58} {r['entries']:10d}  (+{r['entries'] - prev}; window "
              f"{r['window_units']} units, {r['slots']} slots)")
        prev = r["entries"]
    return 0


if __name__ == "__main__":
    sys.exit(main())
